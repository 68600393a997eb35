//! Depth images with per-pixel uncertainty and their back-projection (docs/DESIGN.md, stage 1).

use crate::{Calibration, Gray8, PointCloud};

/// Metric depth of the rectified left camera. Invalid pixels hold `f32::NAN` in `depth`.
#[derive(Clone, Debug)]
pub struct DepthImage {
    pub width: usize,
    pub height: usize,
    /// z along the optical axis (m), row-major; NaN = no depth.
    pub depth: Vec<f32>,
    /// σ_z (m) per pixel; meaningless where depth is NaN.
    pub sigma: Vec<f32>,
}

impl DepthImage {
    pub fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            depth: vec![f32::NAN; width * height],
            sigma: vec![f32::NAN; width * height],
        }
    }

    #[inline]
    pub fn at(&self, u: usize, v: usize) -> Option<(f32, f32)> {
        let i = v * self.width + u;
        let z = self.depth[i];
        z.is_finite().then(|| (z, self.sigma[i]))
    }

    pub fn valid_count(&self) -> usize {
        self.depth.iter().filter(|z| z.is_finite()).count()
    }

    /// The depth projection D_i (docs/DESIGN.md, stage 1): every valid pixel back-projected into the camera
    /// frame, with σ_z as the intensity channel unless `grey` is given (then grey / 255).
    pub fn project(&self, calib: &Calibration, grey: Option<&Gray8>) -> DepthProjection {
        let mut points = Vec::with_capacity(self.valid_count());
        let mut sigma = Vec::with_capacity(points.capacity());
        let mut value = Vec::with_capacity(points.capacity());
        for v in 0..self.height {
            for u in 0..self.width {
                if let Some((z, s)) = self.at(u, v) {
                    let x = (u as f64 - calib.cx) * z as f64 / calib.fx;
                    let y = (v as f64 - calib.cy) * z as f64 / calib.fy;
                    points.push([x as f32, y as f32, z]);
                    sigma.push(s);
                    value.push(grey.map_or(0.0, |g| g.at(u, v) as f32 / 255.0));
                }
            }
        }
        DepthProjection {
            cloud: PointCloud::with_intensity(points, value),
            sigma,
        }
    }
}

/// Points in the camera frame with their depth uncertainty.
#[derive(Clone, Debug, Default)]
pub struct DepthProjection {
    pub cloud: PointCloud,
    pub sigma: Vec<f32>,
}
