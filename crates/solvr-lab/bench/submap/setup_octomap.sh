#!/bin/sh
# Bench-only virtual environment for the OctoMap peer (pyoctomap bundles OctoMap 1.10).
set -e
cd "$(dirname "$0")/../../../.."
python3 -m venv target/venv-octomap
target/venv-octomap/bin/pip install -q pyoctomap numpy
