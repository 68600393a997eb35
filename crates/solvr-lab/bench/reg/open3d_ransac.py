"""Open3D's RANSAC on the correspondences written by `--example synthetic`, with solvr's timings.

    OMP_NUM_THREADS=1 target/venv-open3d/bin/python crates/solvr-lab/bench/reg/open3d_ransac.py target/reg-bench

Open3D: registration_ransac_based_on_correspondence, 0.5 m, 3-point samples, edge-length 0.8 and
distance checkers, RANSACConvergenceCriteria(10000, 0.999). Success: RRE <= 5 deg, RTE <= 2 m.
"""
import glob, json, os, re, sys, time
import numpy as np
import open3d as o3d

reg = o3d.pipelines.registration


def read_pairs(path):
    raw = open(path, "rb").read()
    n = int(np.frombuffer(raw[:4], dtype="<u4")[0])
    xyz = np.frombuffer(raw[4:4 + n * 24], dtype="<f4").reshape(n, 6).astype(np.float64)
    gt = np.frombuffer(raw[4 + n * 24:4 + n * 24 + 128], dtype="<f8").reshape(4, 4)
    return xyz[:, :3], xyz[:, 3:], gt


def success(est, gt):
    r = est[:3, :3].T @ gt[:3, :3]
    rre = np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1)))
    return rre <= 5.0 and np.linalg.norm(est[:3, 3] - gt[:3, 3]) <= 2.0


def main(d):
    ours = {(r["n"], int(round(r["outliers"]))): r for r in json.load(open(os.path.join(d, "solvr_speed.json")))}
    cells = {}
    for f in sorted(glob.glob(os.path.join(d, "pairs_*.bin"))):
        n, ratio, _ = map(int, re.match(r".*pairs_(\d+)_(\d+)_(\d+)\.bin", f).groups())
        src, dst, gt = read_pairs(f)
        ps, pt = o3d.geometry.PointCloud(), o3d.geometry.PointCloud()
        ps.points, pt.points = o3d.utility.Vector3dVector(src), o3d.utility.Vector3dVector(dst)
        corr = o3d.utility.Vector2iVector(np.stack([np.arange(n), np.arange(n)], 1).astype(np.int32))
        t0 = time.perf_counter()
        res = reg.registration_ransac_based_on_correspondence(
            ps, pt, corr, 0.5, reg.TransformationEstimationPointToPoint(False), 3,
            [reg.CorrespondenceCheckerBasedOnEdgeLength(0.8), reg.CorrespondenceCheckerBasedOnDistance(0.5)],
            reg.RANSACConvergenceCriteria(10000, 0.999))
        ms = (time.perf_counter() - t0) * 1e3
        c = cells.setdefault((n, ratio), [[], 0])
        c[0].append(ms)
        c[1] += int(success(np.asarray(res.transformation), gt))
    print(f"open3d {o3d.__version__}, OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}\n")
    print("| n | outliers | solvr spectral ms | solvr RANSAC-10k ms | Open3D RANSAC ms | Open3D / spectral | spectral ok | Open3D ok |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|")
    for (n, ratio), (times, ok) in sorted(cells.items()):
        o = ours.get((n, ratio), {})
        med = float(np.median(times))
        sp = o.get("spectral_ms", float("nan"))
        print(f"| {n} | {ratio} % | {sp:.3f} | {o.get('ransac10k_ms', float('nan')):.2f} | {med:.2f} | "
              f"{med / sp:.0f}x | {o.get('spectral_ok', '?')}/{o.get('instances', '?')} | {ok}/{len(times)} |")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "target/reg-bench")
