#!/usr/bin/env python3
"""OctoMap peer for examples/bench_integrate.rs: insertPointCloud of the same points.

Usage: octomap_peer.py POINTS.bin RESOLUTION MAX_RANGE REPEATS [FRAMES_DIR]
POINTS.bin: float32 little-endian records (x, y, z, ox, oy, oz): world points with the sensor
origin of their frame (one origin per frame; consecutive frames are concatenated).
Prints one JSON object: ms per single-frame insert into an empty tree (median of REPEATS) and
ms for inserting all frames into one tree.
"""
import json, statistics, sys, time
import numpy as np

try:
    import pyoctomap as om
except ImportError:  # octomap-python
    import octomap as om


def main():
    path, res, max_range, repeats = sys.argv[1], float(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4])
    rec = np.fromfile(path, dtype="<f4").reshape(-1, 6).astype(np.float64)
    origins, idx = np.unique(rec[:, 3:], axis=0, return_inverse=True)
    idx = idx.reshape(-1)
    # Keep the file's frame order.
    order = []
    for i in idx:
        if not order or order[-1] != i:
            if i not in order:
                order.append(i)
    frames = [(rec[idx == i, :3].copy(), origins[i].copy()) for i in order]
    pts0, o0 = frames[0]
    single = []
    for _ in range(repeats):
        tree = om.OcTree(res)
        t = time.perf_counter()
        tree.insertPointCloud(pts0, o0, max_range=max_range)
        single.append((time.perf_counter() - t) * 1e3)
    tree = om.OcTree(res)
    t = time.perf_counter()
    for pts, o in frames:
        tree.insertPointCloud(pts, o, max_range=max_range)
    all_ms = (time.perf_counter() - t) * 1e3
    print(json.dumps({
        "points_frame0": int(len(pts0)),
        "frames": len(frames),
        "ms_single_median": statistics.median(single),
        "ms_all_frames": all_ms,
        "leaf_nodes": int(tree.getNumLeafNodes()),
        "memory_bytes": int(tree.memoryUsage()),
    }))


if __name__ == "__main__":
    main()
