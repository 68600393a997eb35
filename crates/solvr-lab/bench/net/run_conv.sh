#!/bin/sh
# One sparse conv layer, solvr vs PyTorch, back to back at the same thread count.
# Usage: SOLVR_DATA=/work/shared/data crates/solvr-lab/bench/net/run_conv.sh [THREADS]
set -e
T=${1:-2}
cd "$(dirname "$0")/../../../.."
OUT=target/bench-conv
RAYON_NUM_THREADS=$T cargo run --release -q -p solvr-lab --example bench_conv -- \
       "$SOLVR_DATA/kitti-raw/2011_09_26/2011_09_26_drive_0005_sync/velodyne_points/data/0000000000.bin" "$OUT" 15
[ -x target/venv-torch/bin/python ] || crates/solvr-lab/bench/net/setup_venv.sh
OMP_NUM_THREADS=$T target/venv-torch/bin/python crates/solvr-lab/bench/net/torch_conv.py "$OUT" "$T" 15
# Again with the allocator settings the solvr binaries use (solvr_core::alloc), for a like-for-like view.
GLIBC_TUNABLES=glibc.malloc.mmap_threshold=33554432:glibc.malloc.trim_threshold=1073741824 \
  OMP_NUM_THREADS=$T target/venv-torch/bin/python crates/solvr-lab/bench/net/torch_conv.py "$OUT" "$T" 15
