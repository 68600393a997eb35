//! Disparity → depth z = fx·b/d with σ_z = z²·σ_d/(fx·b) (docs/DESIGN.md, stage 1).

use crate::Disparity;
use serde::{Deserialize, Serialize};
use solvr_core::{Calibration, DepthImage};

/// Where σ_d (px) comes from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "model", rename_all = "lowercase")]
pub enum SigmaModel {
    /// The same σ_d for every pixel.
    Constant { sigma_d_px: f32 },
    /// σ_d = sqrt(scale / c) from the curvature c of the aggregated cost at the winner (a sharp
    /// minimum is a confident match), clamped to [min_px, max_px].
    Curvature {
        scale: f32,
        min_px: f32,
        max_px: f32,
    },
}

impl Default for SigmaModel {
    fn default() -> Self {
        SigmaModel::Constant { sigma_d_px: 0.5 }
    }
}

impl SigmaModel {
    #[inline]
    pub fn sigma_d(&self, curvature: f32) -> f32 {
        match *self {
            SigmaModel::Constant { sigma_d_px } => sigma_d_px,
            SigmaModel::Curvature {
                scale,
                min_px,
                max_px,
            } => {
                if curvature > 0.0 {
                    (scale / curvature).sqrt().clamp(min_px, max_px)
                } else {
                    max_px
                }
            }
        }
    }
}

/// Depth image of a disparity map. Pixels without disparity, with d ≤ 0, beyond `max_depth`
/// or with σ_z above `max_sigma_z` are NaN.
pub fn disparity_to_depth(
    disp: &Disparity,
    calib: &Calibration,
    sigma: &SigmaModel,
    max_depth: f32,
    max_sigma_z: f32,
) -> DepthImage {
    let mut out = DepthImage::new(disp.width, disp.height);
    let fb = (calib.fx * calib.baseline) as f32;
    for i in 0..disp.disp.len() {
        let d = disp.disp[i];
        if d.is_nan() || d <= 0.0 {
            continue;
        }
        let z = fb / d;
        let sz = z * z * sigma.sigma_d(disp.curvature[i]) / fb;
        if z <= max_depth && sz <= max_sigma_z {
            out.depth[i] = z;
            out.sigma[i] = sz;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_and_sigma_follow_the_formulas() {
        let calib = Calibration {
            fx: 700.0,
            fy: 700.0,
            cx: 2.0,
            cy: 1.0,
            baseline: 0.5,
            width: 4,
            height: 1,
            cam_from_velo: solvr_core::Iso3::identity(),
            cam_from_velo_is_default: true,
        };
        let disp = Disparity {
            width: 4,
            height: 1,
            disp: vec![35.0, f32::NAN, 0.0, 3.5],
            curvature: vec![4.0, 0.0, 0.0, 4.0],
        };
        let s = SigmaModel::Constant { sigma_d_px: 0.5 };
        let d = disparity_to_depth(&disp, &calib, &s, 50.0, f32::INFINITY);
        assert!((d.depth[0] - 10.0).abs() < 1e-5);
        assert!((d.sigma[0] - 100.0 * 0.5 / 350.0).abs() < 1e-5);
        assert!(d.depth[1].is_nan() && d.depth[2].is_nan());
        assert!(d.depth[3].is_nan(), "100 m is beyond max_depth");
        let c = SigmaModel::Curvature {
            scale: 1.0,
            min_px: 0.1,
            max_px: 2.0,
        };
        assert!((c.sigma_d(4.0) - 0.5).abs() < 1e-6);
        assert_eq!(c.sigma_d(0.0), 2.0);
    }
}
