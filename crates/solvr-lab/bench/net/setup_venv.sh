#!/bin/sh
# Bench-only virtual environment for the PyTorch peer (never used by CI).
# torch from PyPI is the CUDA build (~3 GB with its nvidia-* wheels); it runs on the CPU here.
set -e
VENV=/work/main/target/venv-torch
[ -x "$VENV/bin/python" ] || python3 -m venv "$VENV"
"$VENV/bin/pip" install --quiet --upgrade pip
"$VENV/bin/pip" install --quiet torch numpy
"$VENV/bin/python" -c "import torch; print('torch', torch.__version__)"
