"""PyTorch peer of examples/bench_conv.rs: the same sparse convolution (same pairs, features and
weights, exported by the Rust example) as 27 × (index_select → mm → index_add_), on the CPU.

    crates/solvr-lab/bench/net/setup_venv.sh
    /work/main/target/venv-torch/bin/python crates/solvr-lab/bench/net/torch_conv.py target/bench-conv [THREADS] [RUNS]
"""
import json
import os
import sys
import time

import numpy as np
import torch

d = sys.argv[1]
meta = json.load(open(f"{d}/meta.json"))
threads = int(sys.argv[2]) if len(sys.argv) > 2 else meta["threads"]
runs = int(sys.argv[3]) if len(sys.argv) > 3 else 15
torch.set_num_threads(threads)
n, c, k = meta["n"], meta["c"], meta["k"]
triples = np.fromfile(f"{d}/pairs.u32", dtype=np.uint32).reshape(-1, 3).astype(np.int64)
x = torch.from_numpy(np.fromfile(f"{d}/x.f32", dtype=np.float32).reshape(n, c)).requires_grad_()
w = torch.from_numpy(np.fromfile(f"{d}/w.f32", dtype=np.float32).reshape(k, c, c)).requires_grad_()
g = torch.from_numpy(np.fromfile(f"{d}/g.f32", dtype=np.float32).reshape(n, c))
y_rust = torch.from_numpy(np.fromfile(f"{d}/y.f32", dtype=np.float32).reshape(n, c))
groups = []
for kk in range(k):
    sel = triples[:, 2] == kk
    if sel.any():
        groups.append((kk, torch.from_numpy(triples[sel, 0]), torch.from_numpy(triples[sel, 1])))


def conv():
    out = torch.zeros(n, c)
    for kk, i, o in groups:
        out.index_add_(0, o, x.index_select(0, i).mm(w[kk]))
    return out


def median_ms(f):
    f()
    t = []
    for _ in range(runs):
        s = time.perf_counter()
        f()
        t.append((time.perf_counter() - s) * 1e3)
    return sorted(t)[len(t) // 2]


with torch.no_grad():
    diff = (conv() - y_rust).abs().max().item()
    fwd = median_ms(conv)


def fwd_bwd():
    x.grad = None
    w.grad = None
    (conv() * g).sum().backward()


fb = median_ms(fwd_bwd)
print(f"torch {torch.__version__}, {threads} threads, {n} voxels, {len(triples)} pairs; max |y_torch - y_solvr| = {diff:.2e}")
print("| variant | forward ms | forward + backward ms |")
print("|---|---|---|")
alloc = " (glibc keeps freed memory, as solvr)" if "trim_threshold" in os.environ.get("GLIBC_TUNABLES", "") else ""
print(f"| PyTorch index_select/mm/index_add_{alloc} | {fwd:.1f} | {fb:.1f} |")
print(f"| solvr fused (same run of bench_conv) | {meta['solvr_fwd_ms']:.1f} | {meta['solvr_fwd_bwd_ms']:.1f} |")
print(f"| ratio solvr / PyTorch | {meta['solvr_fwd_ms'] / fwd:.2f} | {meta['solvr_fwd_bwd_ms'] / fb:.2f} |")
