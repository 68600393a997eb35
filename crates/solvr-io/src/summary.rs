//! The figures `solvr inspect` prints about a sequence.

use crate::Sequence;
use solvr_core::Result;

#[derive(Clone, Debug, serde::Serialize)]
pub struct Summary {
    pub name: String,
    pub format: String,
    pub frames: usize,
    pub frames_found: usize,
    pub duration_s: f64,
    /// Sum of the steps between consecutive positions of the pose sensor (the OXTS unit on
    /// KITTI raw, the camera otherwise).
    pub path_length_m: f64,
    /// The same along the camera's positions.
    pub camera_path_length_m: f64,
    pub stereo_baseline_m: f64,
    pub fx: f64,
    pub image_width: usize,
    pub image_height: usize,
    pub frames_with_lidar: usize,
    /// Mean points per scan over the frames that have one; `None` without LiDAR.
    pub mean_lidar_points: Option<f64>,
    /// Fraction of the frames found that have a pose.
    pub pose_coverage: f64,
    pub cam_from_velo_is_default: bool,
    pub notes: Vec<String>,
}

/// Reads no image; counts scan points from the file sizes where the format allows.
pub fn summarize(seq: &dyn Sequence) -> Result<Summary> {
    let n = seq.len();
    let step = |f: &dyn Fn(usize) -> solvr_core::Iso3| -> f64 {
        (1..n)
            .map(|i| (f(i).translation.vector - f(i - 1).translation.vector).norm())
            .sum()
    };
    let path = step(&|i| seq.world_from_pose_sensor(i));
    let cam_path = step(&|i| seq.world_from_cam(i));
    let (mut with, mut pts) = (0usize, 0usize);
    for i in 0..n {
        if let Some(c) = seq.lidar_points(i)? {
            with += 1;
            pts += c;
        }
    }
    let c = seq.calib();
    Ok(Summary {
        name: seq.name().to_string(),
        format: seq.format().to_string(),
        frames: n,
        frames_found: seq.frames_found(),
        duration_s: if n > 0 {
            seq.timestamp(n - 1) - seq.timestamp(0)
        } else {
            0.0
        },
        path_length_m: path,
        camera_path_length_m: cam_path,
        stereo_baseline_m: c.baseline,
        fx: c.fx,
        image_width: c.width,
        image_height: c.height,
        frames_with_lidar: with,
        mean_lidar_points: (with > 0).then(|| pts as f64 / with as f64),
        pose_coverage: if seq.frames_found() > 0 {
            n as f64 / seq.frames_found() as f64
        } else {
            0.0
        },
        cam_from_velo_is_default: c.cam_from_velo_is_default,
        notes: seq.notes().to_vec(),
    })
}
