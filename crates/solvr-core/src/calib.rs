//! Per-sequence calibration of the rectified stereo rig and the LiDAR.

use crate::{Iso3, Result, invalid};
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// Stereo baseline (m), > 0.
    pub baseline: f64,
    pub width: usize,
    pub height: usize,
    /// Rectified left camera from LiDAR.
    pub cam_from_velo: Iso3,
    /// False when the dataset has no LiDAR calibration and [`kitti_cam_from_velo`] stands in.
    pub cam_from_velo_is_default: bool,
}

impl Calibration {
    /// Checks the numbers a reader parsed: positive focal lengths, baseline and size.
    pub fn validate(&self) -> Result<()> {
        if !(self.fx > 0.0 && self.fy > 0.0) {
            invalid!(
                "focal length must be positive (fx {}, fy {})",
                self.fx,
                self.fy
            );
        }
        if !(self.baseline > 0.0 && self.baseline.is_finite()) {
            invalid!("stereo baseline must be positive, got {}", self.baseline);
        }
        if self.width == 0 || self.height == 0 {
            invalid!(
                "image size must be positive, got {}x{}",
                self.width,
                self.height
            );
        }
        Ok(())
    }

    pub fn velo_from_cam(&self) -> Iso3 {
        self.cam_from_velo.inverse()
    }

    /// Pixel of a camera-frame point, `None` behind the camera.
    #[inline]
    pub fn project(&self, p: &[f64; 3]) -> Option<(f64, f64)> {
        (p[2] > 1e-6).then(|| {
            (
                self.fx * p[0] / p[2] + self.cx,
                self.fy * p[1] / p[2] + self.cy,
            )
        })
    }
}

/// KITTI odometry's `Tr` for sequences 04–12 (cam0 from velo), used when a dataset has no
/// LiDAR calibration of its own (docs/DESIGN.md, Frames: "and say so").
pub fn kitti_cam_from_velo() -> Iso3 {
    let r = Matrix3::new(
        -1.857739385241e-03,
        -9.999659513510e-01,
        -8.039975204516e-03,
        -6.481465826011e-03,
        8.051860151134e-03,
        -9.999466081774e-01,
        9.999773098287e-01,
        -1.805528627661e-03,
        -6.496203536139e-03,
    );
    let t = Vector3::new(
        -4.784029760483e-03,
        -7.337429464231e-02,
        -3.339968064433e-01,
    );
    crate::se3::iso_from_rt(&r, &t).expect("KITTI's Tr is a rotation")
}
