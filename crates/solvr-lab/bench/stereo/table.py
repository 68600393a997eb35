#!/usr/bin/env python3
"""Markdown table of bench/stereo/run.sh's JSON files (solvr*.json, opencv.json in one folder)."""
import json, os, sys

d = sys.argv[1]
cv = json.load(open(os.path.join(d, "opencv.json")))
rows = []
for name, label in [("solvr.json", None), ("solvr-five.json", None), ("solvr-eight.json", None)]:
    p = os.path.join(d, name)
    if os.path.exists(p):
        j = json.load(open(p))
        rows.append((f"solvr {j['config']['paths']}", j, "solvr"))
for mode in ["3way", "sgbm5", "hh8"]:
    rows.append((f"OpenCV {mode}", {k.replace(mode + ".", ""): v for k, v in cv.items() if k.startswith(mode + ".")}, "cv"))


def g(j, key, field):
    v = j.get(key, {}).get(field)
    return v


fast = min((g(j, "t1.kitti", "cpu_ms_per_pair") for n, j, k in rows if k == "cv"), default=None)
print("| matcher | MB bad2 % | MB bad2 valid % | MB density | MB MAE px | KITTI med. rel. err % | KITTI coverage % | "
      "rel. err ≤30 m % | coverage ≤30 m % | raw pair ms 1 thr (CPU) | raw pair ms 2 thr wall | odo pair ms 1 thr (CPU) | odo 2 thr wall | CPU ratio vs OpenCV 3way |")
print("|" + "---|" * 15)
for n, j, k in rows:
    mb, kt = j.get("t1.middlebury", {}), j.get("t1.kitti", {})
    o1, o2, k2 = j.get("t1.odometry", {}), j.get("t2.odometry", {}), j.get("t2.kitti", {})
    cpu = kt.get("cpu_ms_per_pair")
    print(f"| {n} | {mb['bad2_pct']:.2f} | {mb['bad2_valid_pct']:.2f} | {mb['density']:.3f} | {mb['mae_px']:.3f} | "
          f"{100*kt['median_rel_err']:.2f} | {100*kt['lidar_coverage']:.1f} | {100*kt['median_rel_err_30m']:.2f} | "
          f"{100*kt['lidar_coverage_30m']:.1f} | {kt['ms_per_pair']:.0f} ({cpu:.0f}) | {k2['ms_per_pair']:.0f} | "
          f"{o1['ms_per_pair']:.0f} ({o1['cpu_ms_per_pair']:.0f}) | {o2['ms_per_pair']:.0f} | {cpu / fast:.2f} |")
