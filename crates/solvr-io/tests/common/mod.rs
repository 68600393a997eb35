//! Small synthetic datasets written with the crate's own writers.
#![allow(dead_code)]

use nalgebra::Vector3;
use solvr_core::{Calibration, Gray8, Iso3, PointCloud};
use std::path::{Path, PathBuf};

pub fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("solvr-io-it-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

pub fn calib() -> Calibration {
    Calibration {
        fx: 700.5,
        fy: 701.25,
        cx: 6.5,
        cy: 3.25,
        baseline: 0.54,
        width: 12,
        height: 6,
        cam_from_velo: solvr_core::calib::kitti_cam_from_velo(),
        cam_from_velo_is_default: false,
    }
}

pub fn pose(i: usize) -> Iso3 {
    let f = i as f64;
    Iso3::new(
        Vector3::new(0.1 * f, -0.02 * f, 1.2 * f),
        Vector3::new(0.0, 0.05 * f, 0.01),
    )
}

pub fn image(i: usize, right: bool) -> Gray8 {
    let c = calib();
    let data = (0..c.width * c.height)
        .map(|k| ((k * 7 + i * 13 + right as usize * 50) % 256) as u8)
        .collect();
    Gray8::new(c.width, c.height, data)
}

pub fn scan(i: usize) -> PointCloud {
    let pts = (0..50)
        .map(|k| [k as f32 * 0.5 + i as f32, (k % 7) as f32 - 3.0, -1.7])
        .collect();
    PointCloud::with_intensity(pts, (0..50).map(|k| k as f32 / 50.0).collect())
}

/// ROOT/sequences/07 + ROOT/poses/07.txt with `n` frames, scans for every frame but `no_scan`.
pub fn write_odometry(root: &Path, n: usize, no_scan: Option<usize>) -> PathBuf {
    let s = root.join("sequences/07");
    for d in ["image_0", "image_1", "velodyne"] {
        std::fs::create_dir_all(s.join(d)).unwrap();
    }
    std::fs::create_dir_all(root.join("poses")).unwrap();
    solvr_io::kitti::write_calib(&s.join("calib.txt"), &calib()).unwrap();
    let times: Vec<f64> = (0..n).map(|i| i as f64 * 0.1037).collect();
    solvr_io::kitti::write_times(&s.join("times.txt"), &times).unwrap();
    let poses: Vec<Iso3> = (0..n).map(pose).collect();
    solvr_io::trajectory::write_kitti(&root.join("poses/07.txt"), &poses).unwrap();
    for i in 0..n {
        solvr_io::png::write_gray8(&s.join(format!("image_0/{i:06}.png")), &image(i, false))
            .unwrap();
        solvr_io::png::write_gray8(&s.join(format!("image_1/{i:06}.png")), &image(i, true))
            .unwrap();
        if Some(i) != no_scan {
            solvr_io::bin::write_bin(&s.join(format!("velodyne/{i:06}.bin")), &scan(i)).unwrap();
        }
    }
    s
}

pub fn close(a: &Iso3, b: &Iso3, tol: f64) -> bool {
    (a.to_homogeneous() - b.to_homogeneous()).abs().max() < tol
}
