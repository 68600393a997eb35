#!/bin/bash
# solvr-stereo vs OpenCV StereoSGBM on the same inputs, in one run.
#   crates/solvr-lab/bench/stereo/run.sh [DATA=/work/shared/data] [REPEATS=3]
# Makes the venv target/venv-opencv (opencv-python-headless), builds the solvr example, runs
# both on 1 and 2 threads and prints the table (markdown) plus the raw JSON under target/.
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/../../../.." && pwd)"
DATA="${1:-${SOLVR_DATA:-/work/shared/data}}"
REPEATS="${2:-3}"
VENV="$ROOT/target/venv-opencv"
OUT="$ROOT/target/stereo-bench"
mkdir -p "$OUT"
if [ ! -x "$VENV/bin/python" ]; then
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install -q opencv-python-headless numpy
fi
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$ROOT/target}"
cargo build --release -q -p solvr-lab --example stereo_bench
"$CARGO_TARGET_DIR/release/examples/stereo_bench" --data "$DATA" --threads 1,2 --repeats "$REPEATS" \
  --frames 5 > "$OUT/solvr.json"
for paths in five eight; do
  "$CARGO_TARGET_DIR/release/examples/stereo_bench" --data "$DATA" --threads 1,2 --repeats "$REPEATS" \
    --frames 5 --config "{\"paths\":\"$paths\"}" > "$OUT/solvr-$paths.json"
done
"$VENV/bin/python" "$ROOT/crates/solvr-lab/bench/stereo/opencv_peer.py" \
  --middlebury "$DATA/middlebury-motorcycle" --kitti-raw "$DATA/kitti-raw/2011_09_26" \
  --odometry "$DATA/kitti-odometry/sequences/06" --frames 5 --repeats "$REPEATS" > "$OUT/opencv.json"
python3 "$ROOT/crates/solvr-lab/bench/stereo/table.py" "$OUT"
