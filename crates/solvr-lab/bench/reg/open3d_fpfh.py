"""Open3D FPFH + RANSAC on the moved scans written by `--example kitti_pairs`.

    OMP_NUM_THREADS=1 target/venv-open3d/bin/python crates/solvr-lab/bench/reg/open3d_fpfh.py target/reg-bench/kitti

Voxel 0.3 m, normals hybrid(1.0 m, 30), FPFH hybrid(1.5 m, 100), registration_ransac_based_on_feature_matching
(mutual filter off, 0.5 m, 3 points, edge 0.8 + distance checkers, 10,000 iterations, confidence 0.999).
The time is end to end: downsampling, normals, features of both clouds and RANSAC.
"""
import json, os, sys, time
import numpy as np
import open3d as o3d

reg = o3d.pipelines.registration


def load(path):
    xyz = np.fromfile(path, dtype="<f4").reshape(-1, 4)[:, :3].astype(np.float64)
    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(xyz)
    return pc


def features(pc):
    d = pc.voxel_down_sample(0.3)
    d.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=1.0, max_nn=30))
    f = reg.compute_fpfh_feature(d, o3d.geometry.KDTreeSearchParamHybrid(radius=1.5, max_nn=100))
    return d, f


def main(d):
    rows = [json.loads(l) for l in open(os.path.join(d, "manifest.jsonl"))]
    ok, rre, rte, ms, feat = 0, [], [], [], []
    for r in rows:
        src, dst = load(r["source"]), load(r["target"])
        gt = np.array(r["gt"]).reshape(4, 4)
        t0 = time.perf_counter()
        (ds, fs), (dd, fd) = features(src), features(dst)
        t1 = time.perf_counter()
        res = reg.registration_ransac_based_on_feature_matching(
            ds, dd, fs, fd, False, 0.5, reg.TransformationEstimationPointToPoint(False), 3,
            [reg.CorrespondenceCheckerBasedOnEdgeLength(0.8), reg.CorrespondenceCheckerBasedOnDistance(0.5)],
            reg.RANSACConvergenceCriteria(10000, 0.999))
        t2 = time.perf_counter()
        est = np.asarray(res.transformation)
        c = np.clip((np.trace(est[:3, :3].T @ gt[:3, :3]) - 1) / 2, -1, 1)
        er, et = np.degrees(np.arccos(c)), np.linalg.norm(est[:3, 3] - gt[:3, 3])
        if er <= 5 and et <= 2:
            ok += 1
            rre.append(er)
            rte.append(et)
        ms.append((t2 - t0) * 1e3)
        feat.append((t1 - t0) * 1e3)
        print(f"{os.path.basename(r['source'])}: {er:.2f} deg {et:.2f} m {ms[-1]:.0f} ms", file=sys.stderr)
    print(f"open3d {o3d.__version__}, OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}\n")
    print("| method | success | RRE deg (mean, successes) | RTE m (mean, successes) | ms end to end (median) | features ms (median, both clouds) |")
    print("|---|---:|---:|---:|---:|---:|")
    print(f"| Open3D FPFH + RANSAC | {ok}/{len(rows)} | {np.mean(rre) if rre else float('nan'):.2f} | "
          f"{np.mean(rte) if rte else float('nan'):.2f} | {np.median(ms):.0f} | {np.median(feat):.0f} |")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "target/reg-bench/kitti")
