#!/usr/bin/env python3
"""OpenCV StereoSGBM peer for solvr-stereo: the same inputs and measures as `solvr stereo-eval`.

Modes: 3WAY, SGBM (5 paths, one pass) and HH (8 paths). Block size 5, P1 = 8*bs^2, P2 = 32*bs^2,
uniqueness 10, speckle window 100 / range 2, disp12MaxDiff 1. Prints one JSON object.
"""
import argparse, glob, json, os, statistics, time
import numpy as np
import cv2

CPU = []  # process CPU ms of every timed run since the last reset
MODES = {"3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY, "sgbm5": cv2.STEREO_SGBM_MODE_SGBM, "hh8": cv2.STEREO_SGBM_MODE_HH}


def matcher(mode, ndisp):
    bs = 5
    return cv2.StereoSGBM.create(minDisparity=0, numDisparities=ndisp, blockSize=bs, P1=8 * bs * bs,
                                 P2=32 * bs * bs, disp12MaxDiff=1, uniquenessRatio=10,
                                 speckleWindowSize=100, speckleRange=2, mode=MODES[mode])


def disparity(m, left, right):
    d = m.compute(left, right).astype(np.float32) / 16.0
    d[d < 0] = np.nan  # OpenCV marks invalid pixels with (minDisparity - 1)
    return d


def timed(m, left, right, repeats):
    ts, d = [], None
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        d = disparity(m, left, right)
        ts.append((time.perf_counter() - t) * 1e3)
        CPU.append((time.process_time() - c) * 1e3)
    return d, ts


def read_pfm(path):
    with open(path, "rb") as f:
        assert f.readline().strip() == b"Pf"
        w, h = map(int, f.readline().split())
        scale = float(f.readline())
        data = np.frombuffer(f.read(w * h * 4), dtype="<f4" if scale < 0 else ">f4").reshape(h, w)
    return np.flipud(data).copy()


def middlebury(dirname, mode, repeats):
    # BGR → grey with BT.601 weights, as solvr's reader does.
    l = cv2.cvtColor(cv2.imread(os.path.join(dirname, "im0.png")), cv2.COLOR_BGR2GRAY)
    r = cv2.cvtColor(cv2.imread(os.path.join(dirname, "im1.png")), cv2.COLOR_BGR2GRAY)
    gt = read_pfm(os.path.join(dirname, "disp0GT.pfm"))
    ndisp = 64
    for line in open(os.path.join(dirname, "calib.txt")):
        if line.startswith("ndisp="):
            ndisp = int(line.split("=")[1])
    CPU.clear()
    d, ts = timed(matcher(mode, ndisp), l, r, repeats)
    has_gt = np.isfinite(gt)
    valid = has_gt & np.isfinite(d)
    err = np.abs(d[valid] - gt[valid])
    n_gt, n_valid = int(has_gt.sum()), int(valid.sum())
    bad = int((err > 2.0).sum())
    return {"bad2_pct": 100.0 * (bad + n_gt - n_valid) / n_gt, "bad2_valid_pct": 100.0 * bad / n_valid,
            "density": n_valid / n_gt, "mae_px": float(err.mean()), "ms_per_pair": statistics.median(ts),
            "cpu_ms_per_pair": statistics.mean(CPU)}


def kv(path):
    out = {}
    for line in open(path):
        if ":" in line:
            k, v = line.split(":", 1)
            try:
                out[k.strip()] = np.array([float(x) for x in v.split()])
            except ValueError:
                pass
    return out


def kitti_raw(date_dir, drive, mode, frames, repeats):
    cc = kv(os.path.join(date_dir, "calib_cam_to_cam.txt"))
    vc = kv(os.path.join(date_dir, "calib_velo_to_cam.txt"))
    p0 = cc["P_rect_00"].reshape(3, 4)
    p1 = cc["P_rect_01"].reshape(3, 4)
    fx, fy, cx, cy = p0[0, 0], p0[1, 1], p0[0, 2], p0[1, 2]
    baseline = -p1[0, 3] / p1[0, 0]
    rect = np.eye(4); rect[:3, :3] = cc["R_rect_00"].reshape(3, 3)
    velo = np.eye(4); velo[:3, :3] = vc["R"].reshape(3, 3); velo[:3, 3] = vc["T"]
    cam_from_velo = rect @ velo
    base = glob.glob(os.path.join(date_dir, f"*drive_{drive}_sync"))[0]
    scans = sorted(glob.glob(os.path.join(base, "velodyne_points", "data", "*.bin")))[:frames]
    m = matcher(mode, 128)
    rel, rel30, n_pts, n_pts30, times = [], [], 0, 0, []
    CPU.clear()
    for scan in scans:
        stem = os.path.splitext(os.path.basename(scan))[0]
        l = cv2.imread(os.path.join(base, "image_00", "data", stem + ".png"), cv2.IMREAD_GRAYSCALE)
        r = cv2.imread(os.path.join(base, "image_01", "data", stem + ".png"), cv2.IMREAD_GRAYSCALE)
        d, ts = timed(m, l, r, repeats)
        times += ts
        pts = np.fromfile(scan, dtype=np.float32).reshape(-1, 4)[:, :3].astype(np.float64)
        c = (cam_from_velo[:3, :3] @ pts.T).T + cam_from_velo[:3, 3]
        c = c[c[:, 2] >= 0.5]
        u = np.round(fx * c[:, 0] / c[:, 2] + cx)
        v = np.round(fy * c[:, 1] / c[:, 2] + cy)
        h, w = l.shape
        inside = (u >= 0) & (v >= 0) & (u < w) & (v < h)
        u, v, z = u[inside].astype(int), v[inside].astype(int), c[inside, 2]
        n_pts += len(z); n_pts30 += int((z <= 30).sum())
        ds = d[v, u]
        ok = ds > 0
        zs = fx * baseline / ds[ok]
        e = np.abs(zs - z[ok]) / z[ok]
        rel += list(e); rel30 += list(e[z[ok] <= 30])
    return {"median_rel_err": float(np.median(rel)), "lidar_coverage": len(rel) / n_pts,
            "median_rel_err_30m": float(np.median(rel30)), "lidar_coverage_30m": len(rel30) / n_pts30,
            "frames_used": len(scans), "lidar_points": n_pts, "ms_per_pair": statistics.median(times),
            "cpu_ms_per_pair": statistics.mean(CPU)}


def odometry(seq_dir, mode, frames, repeats):
    m = matcher(mode, 128)
    times = []
    CPU.clear()
    for p in sorted(glob.glob(os.path.join(seq_dir, "image_0", "*.png")))[:frames]:
        l = cv2.imread(p, cv2.IMREAD_GRAYSCALE)
        r = cv2.imread(p.replace("image_0", "image_1"), cv2.IMREAD_GRAYSCALE)
        times += timed(m, l, r, repeats)[1]
    return {"ms_per_pair": statistics.median(times), "cpu_ms_per_pair": statistics.mean(CPU), "pairs": frames}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--middlebury")
    ap.add_argument("--kitti-raw", help="the date folder, e.g. .../kitti-raw/2011_09_26")
    ap.add_argument("--drive", default="0005")
    ap.add_argument("--odometry", help="a sequence folder, e.g. .../sequences/06")
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--modes", default="3way,sgbm5,hh8")
    a = ap.parse_args()
    out = {"opencv": cv2.__version__}
    for t in [int(x) for x in a.threads.split(",")]:
        cv2.setNumThreads(t)
        for mode in a.modes.split(","):
            key = f"{mode}.t{t}"
            if a.middlebury:
                out[key + ".middlebury"] = middlebury(a.middlebury, mode, a.repeats)
            if a.kitti_raw:
                out[key + ".kitti"] = kitti_raw(a.kitti_raw, a.drive, mode, a.frames, a.repeats)
            if a.odometry:
                out[key + ".odometry"] = odometry(a.odometry, mode, a.frames, a.repeats)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
