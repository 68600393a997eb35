"""PCD interoperability with Open3D (bench environment only: crates/solvr-lab/bench/reg/setup_venv.sh).

  write PATH   writes the reference cloud as Open3D's binary_compressed PCD (the fixture
               crates/solvr-io/tests/data/open3d-binary-compressed.pcd, which solvr-io's tests read)
  check A B    reads solvr's binary_compressed PCD A and its binary PCD B of the same cloud
               (`solvr export-ply … --out A --compress`, then `--out B`) and compares them

The reference cloud is a formula, so the Rust test rebuilds it without this script.
"""
import sys

import numpy as np
import open3d as o3d

N = 1500


def reference():
    i = np.arange(N, dtype=np.float64)
    xyz = np.stack(
        [np.sin(i * 0.37) * 20 + i * 0.01, np.cos(i * 0.11) * 15, (i % 17) * 0.25 - 1.0], 1
    ).astype(np.float32)
    return xyz, ((i % 101) / 100.0).astype(np.float32)


def main(mode, paths):
    if mode == "write":
        xyz, intensity = reference()
        path = paths[0]
        pc = o3d.t.geometry.PointCloud()
        pc.point.positions = o3d.core.Tensor(xyz)
        pc.point.intensity = o3d.core.Tensor(intensity[:, None])
        if not o3d.t.io.write_point_cloud(path, pc, write_ascii=False, compressed=True):
            sys.exit(f"{path}: Open3D could not write it")
    elif mode == "check":
        a, b = (o3d.t.io.read_point_cloud(p) for p in paths)
        pa, pb = a.point.positions.numpy(), b.point.positions.numpy()
        if pa.shape[0] == 0 or pa.shape != pb.shape:
            sys.exit(f"{paths[0]}: Open3D read {pa.shape[0]} points, {paths[1]} {pb.shape[0]}")
        err = np.abs(pa - pb).max()
        err_i = np.abs(a.point.intensity.numpy() - b.point.intensity.numpy()).max()
        print(f"Open3D {o3d.__version__} read {pa.shape[0]} points of {paths[0]}: "
              f"max |Δxyz| {err:g}, |Δi| {err_i:g} against {paths[1]}")
        if err > 0 or err_i > 0:
            sys.exit(1)
    else:
        sys.exit(__doc__)


if __name__ == "__main__":
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2:])
