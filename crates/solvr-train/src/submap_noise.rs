//! What real data does to a submap that the simulated towns do not: a different stereo coverage
//! and drifting poses. Applied to the training submaps only, before the augmentation, and off by
//! default (no random draw is made then, so configs without it train bit-identically).
//!
//! - Coverage: real SGM depth covers ~72 % of a KITTI image against ~34 % of a simulated one, so
//!   the surfaces a submap shows vary with the camera and the scene. Erasing a random fraction of
//!   coarse cells trains the network on submaps whose coverage varies by town, frame and surface.
//! - Drift: the product fuses with OXTS or odometry poses, whose error grows along the window. A
//!   constant-rate heading, pitch and scale drift bends the submap along its forward axis as a
//!   drifting trajectory would, about the reference frame (the submap origin), where the error is
//!   zero.

use crate::augment::normal;
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use solvr_core::PointCloud;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SubmapNoiseConfig {
    /// Each submap loses a fraction drawn uniformly in [0, cell_drop_max] of its `cell_drop_m`
    /// cubes (0 = off).
    pub cell_drop_max: f64,
    pub cell_drop_m: f32,
    /// σ of the drift rates per metre along the submap's forward axis: heading and pitch (°/m)
    /// and scale (fraction). All 0 = off.
    pub drift_yaw_deg_per_m: f64,
    pub drift_pitch_deg_per_m: f64,
    pub drift_scale: f64,
}

impl Default for SubmapNoiseConfig {
    fn default() -> Self {
        Self {
            cell_drop_max: 0.0,
            cell_drop_m: 2.0,
            drift_yaw_deg_per_m: 0.0,
            drift_pitch_deg_per_m: 0.0,
            drift_scale: 0.0,
        }
    }
}

impl SubmapNoiseConfig {
    pub fn is_off(&self) -> bool {
        self.cell_drop_max <= 0.0 && !self.drifts()
    }

    fn drifts(&self) -> bool {
        self.drift_yaw_deg_per_m > 0.0 || self.drift_pitch_deg_per_m > 0.0 || self.drift_scale > 0.0
    }
}

/// `cloud` with the configured coverage loss and drift; `None` when the config is off (and then
/// nothing is drawn from `rng`).
pub fn apply(
    cloud: &PointCloud,
    cfg: &SubmapNoiseConfig,
    rng: &mut ChaCha8Rng,
) -> Option<PointCloud> {
    if cfg.is_off() {
        return None;
    }
    let mut pts = cloud.points.clone();
    if cfg.cell_drop_max > 0.0 {
        let frac = rng.random::<f64>() * cfg.cell_drop_max;
        let salt: u64 = rng.random();
        let cell = cfg.cell_drop_m.max(1e-3);
        pts.retain(|p| {
            let key = p.map(|v| (v / cell).floor() as i64);
            unit_hash(key, salt) >= frac
        });
    }
    if cfg.drifts() {
        let yaw_rate = (normal(rng) * cfg.drift_yaw_deg_per_m).to_radians();
        let pitch_rate = (normal(rng) * cfg.drift_pitch_deg_per_m).to_radians();
        let scale = normal(rng) * cfg.drift_scale;
        for p in &mut pts {
            *p = drifted(*p, yaw_rate, pitch_rate, scale);
        }
    }
    Some(PointCloud::new(pts))
}

/// Where a point seen from the trajectory at its own forward coordinate `s` lands when the pose
/// there has drifted: the heading error ω·s turns the point's offset from the trajectory and
/// integrates to a lateral error ω·s²/2 (pitch alike, in z); the scale error stretches s.
fn drifted(p: [f32; 3], yaw_rate: f64, pitch_rate: f64, scale: f64) -> [f32; 3] {
    let (s, y, z) = (p[0] as f64, p[1] as f64, p[2] as f64);
    let (yaw, pitch) = (yaw_rate * s, pitch_rate * s);
    let (sy, cy) = yaw.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    let x = s * (1.0 + scale) - y * sy + z * sp;
    let y = y * cy + yaw_rate * s * s / 2.0;
    let z = z * cp - pitch_rate * s * s / 2.0;
    [x as f32, y as f32, z as f32]
}

/// A cell's uniform draw in [0, 1) for one submap: every point of a cell goes or stays together.
fn unit_hash(key: [i64; 3], salt: u64) -> f64 {
    let mut h = salt ^ 0x9e37_79b9_7f4a_7c15;
    for k in key {
        h ^= k as u64;
        h = h.wrapping_mul(0xbf58_476d_1ce4_e5b9);
        h ^= h >> 31;
    }
    (h >> 11) as f64 / (1u64 << 53) as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn grid() -> PointCloud {
        let mut pts = Vec::new();
        for i in -40..40 {
            for j in -20..20 {
                pts.push([i as f32 * 0.5, j as f32 * 0.5, ((i + j) % 5) as f32 * 0.4]);
            }
        }
        PointCloud::new(pts)
    }

    #[test]
    fn off_draws_nothing_and_returns_none() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let before = rng.clone();
        assert!(apply(&grid(), &SubmapNoiseConfig::default(), &mut rng).is_none());
        assert_eq!(rng, before);
    }

    #[test]
    fn cell_drop_removes_whole_cells_up_to_the_fraction() {
        let cfg = SubmapNoiseConfig {
            cell_drop_max: 0.6,
            ..SubmapNoiseConfig::default()
        };
        let c = grid();
        let mut fracs = Vec::new();
        for seed in 0..20 {
            let out = apply(&c, &cfg, &mut ChaCha8Rng::seed_from_u64(seed)).unwrap();
            // Whole cells: a cell either keeps all its points or none.
            let cell_of = |p: &[f32; 3]| p.map(|v| (v / cfg.cell_drop_m).floor() as i64);
            let kept: std::collections::HashSet<_> = out.points.iter().map(cell_of).collect();
            let expected = c
                .points
                .iter()
                .filter(|p| kept.contains(&cell_of(p)))
                .count();
            assert_eq!(out.len(), expected);
            fracs.push(1.0 - out.len() as f64 / c.len() as f64);
        }
        let mean = fracs.iter().sum::<f64>() / fracs.len() as f64;
        assert!(fracs.iter().all(|&f| f <= 0.85), "{fracs:?}");
        assert!((0.15..0.45).contains(&mean), "mean removed {mean}");
    }

    #[test]
    fn drift_is_zero_at_the_origin_and_grows_along_the_track() {
        let cfg = SubmapNoiseConfig {
            drift_yaw_deg_per_m: 0.1,
            ..SubmapNoiseConfig::default()
        };
        let c = PointCloud::new(vec![[0.0, 3.0, 1.0], [5.0, 3.0, 1.0], [20.0, 3.0, 1.0]]);
        let out = apply(&c, &cfg, &mut ChaCha8Rng::seed_from_u64(4)).unwrap();
        let err: Vec<f32> = out
            .points
            .iter()
            .zip(&c.points)
            .map(|(a, b)| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt())
            .collect();
        assert!(err[0] < 1e-4, "{err:?}");
        assert!(err[1] > 0.0 && err[2] > 4.0 * err[1], "{err:?}");
        // Heights are untouched by a heading drift.
        assert!(out.points.iter().zip(&c.points).all(|(a, b)| a[2] == b[2]));
    }
}
