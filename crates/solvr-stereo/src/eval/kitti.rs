//! Stereo depth against LiDAR: the scan projected into the rectified left image is the ground
//! truth (`cam_from_velo` already includes the rectifying rotation, docs/DESIGN.md, Frames).

use crate::Disparity;
use serde::Serialize;
use solvr_core::{Calibration, PointCloud};

/// LiDAR points that land in the image: pixel (rounded) and depth z (m) along the optical axis.
#[derive(Clone, Debug, Default)]
pub struct LidarTruth {
    pub pixel: Vec<(u32, u32)>,
    pub z: Vec<f32>,
}

pub fn lidar_truth(cloud: &PointCloud, calib: &Calibration) -> LidarTruth {
    let mut t = LidarTruth::default();
    let m = calib.cam_from_velo.to_homogeneous();
    for p in &cloud.points {
        let (x, y, z) = (p[0] as f64, p[1] as f64, p[2] as f64);
        let c = [
            m[(0, 0)] * x + m[(0, 1)] * y + m[(0, 2)] * z + m[(0, 3)],
            m[(1, 0)] * x + m[(1, 1)] * y + m[(1, 2)] * z + m[(1, 3)],
            m[(2, 0)] * x + m[(2, 1)] * y + m[(2, 2)] * z + m[(2, 3)],
        ];
        if c[2] < 0.5 {
            continue;
        }
        let Some((u, v)) = calib.project(&c) else {
            continue;
        };
        let (u, v) = (u.round(), v.round());
        if u >= 0.0 && v >= 0.0 && (u as usize) < calib.width && (v as usize) < calib.height {
            t.pixel.push((u as u32, v as u32));
            t.z.push(c[2] as f32);
        }
    }
    t
}

/// One covered LiDAR point: stereo and LiDAR disparity and the cost curvature (for σ_d).
#[derive(Clone, Copy, Debug)]
pub struct Sample {
    pub z_lidar: f32,
    pub z_stereo: f32,
    pub d_err_px: f32,
    pub curvature: f32,
}

/// Pools frames: every projected point, covered or not.
#[derive(Clone, Debug, Default)]
pub struct Accumulator {
    pub points: usize,
    pub points_30m: usize,
    pub samples: Vec<Sample>,
    pub frames: usize,
}

impl Accumulator {
    pub fn add(&mut self, disp: &Disparity, calib: &Calibration, truth: &LidarTruth) {
        let fb = (calib.fx * calib.baseline) as f32;
        self.frames += 1;
        for (&(u, v), &z) in truth.pixel.iter().zip(&truth.z) {
            self.points += 1;
            if z <= 30.0 {
                self.points_30m += 1;
            }
            let i = v as usize * disp.width + u as usize;
            let d = disp.disp[i];
            if d > 0.0 {
                self.samples.push(Sample {
                    z_lidar: z,
                    z_stereo: fb / d,
                    d_err_px: d - fb / z,
                    curvature: disp.curvature[i],
                });
            }
        }
    }

    pub fn metrics(&self) -> KittiMetrics {
        let rel = |max_z: f32| {
            let mut e: Vec<f32> = self
                .samples
                .iter()
                .filter(|s| s.z_lidar <= max_z)
                .map(|s| (s.z_stereo - s.z_lidar).abs() / s.z_lidar)
                .collect();
            let n = e.len();
            (median(&mut e), n)
        };
        let (all, n_all) = rel(f32::INFINITY);
        let (near, n_near) = rel(30.0);
        let frac = |a: usize, b: usize| if b > 0 { a as f64 / b as f64 } else { f64::NAN };
        KittiMetrics {
            median_rel_err: all,
            lidar_coverage: frac(n_all, self.points),
            median_rel_err_30m: near,
            lidar_coverage_30m: frac(n_near, self.points_30m),
            frames_used: self.frames,
            lidar_points: self.points,
        }
    }
}

#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct KittiMetrics {
    /// Median of |z_stereo − z_lidar| / z_lidar over the covered points (a fraction).
    pub median_rel_err: f64,
    /// Fraction of the LiDAR points in the image that have a stereo depth.
    pub lidar_coverage: f64,
    pub median_rel_err_30m: f64,
    pub lidar_coverage_30m: f64,
    pub frames_used: usize,
    pub lidar_points: usize,
}

pub fn median(v: &mut [f32]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, |a, b| a.total_cmp(b));
    *m as f64
}

/// How well a σ_d model explains the disparity errors: the mean Gaussian negative
/// log-likelihood of the errors (clipped at `clip_px`, since gross outliers are the validity
/// checks' business, not σ's), with the model's overall scale fitted. Lower is better.
pub fn sigma_nll(samples: &[Sample], sigma_d: impl Fn(f32) -> f32, clip_px: f32) -> (f64, f64) {
    let mut best = (f64::INFINITY, 1.0);
    for k in 0..240 {
        let scale = 1e-3 * 1.08f64.powi(k);
        let mut nll = 0.0;
        for s in samples {
            let sig = (sigma_d(s.curvature) as f64 * scale).max(1e-3);
            let e = (s.d_err_px.abs().min(clip_px)) as f64;
            nll += 0.5 * (e / sig).powi(2) + sig.ln();
        }
        let nll = nll / samples.len().max(1) as f64;
        if nll < best.0 {
            best = (nll, scale);
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use solvr_core::Iso3;

    #[test]
    fn projected_points_and_errors() {
        let calib = Calibration {
            fx: 100.0,
            fy: 100.0,
            cx: 5.0,
            cy: 5.0,
            baseline: 0.5,
            width: 10,
            height: 10,
            cam_from_velo: Iso3::identity(),
            cam_from_velo_is_default: false,
        };
        // On the axis at 10 m → pixel (5, 5); one behind the camera and one outside the image.
        let cloud = PointCloud::new(vec![
            [0.0, 0.0, 10.0],
            [0.0, 0.0, -3.0],
            [5.0, 0.0, 1.0],
            [0.1, 0.0, 50.0],
        ]);
        let t = lidar_truth(&cloud, &calib);
        assert_eq!(t.pixel, vec![(5, 5), (5, 5)]);
        let mut disp = Disparity {
            width: 10,
            height: 10,
            disp: vec![f32::NAN; 100],
            curvature: vec![0.0; 100],
        };
        disp.disp[55] = 5.0 * 1.02; // 10 m true → 2 % near
        let mut acc = Accumulator::default();
        acc.add(&disp, &calib, &t);
        let m = acc.metrics();
        assert_eq!(m.lidar_coverage, 1.0);
        assert_eq!(m.lidar_coverage_30m, 1.0);
        assert!((m.median_rel_err_30m - (1.0 - 1.0 / 1.02)).abs() < 1e-5);
    }
}
