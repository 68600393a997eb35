//! EgoNN-style training augmentation (docs/DESIGN.md, learning), seeded and returning the rigid part so that the
//! ground-truth transform of a pair can be composed with it.

use nalgebra::{Translation3, UnitQuaternion, Vector3};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use solvr_core::{Iso3, PointCloud};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AugmentConfig {
    pub enabled: bool,
    /// Per-axis jitter σ (m) and its clip (m).
    pub jitter_sigma: f32,
    pub jitter_clip: f32,
    /// A fraction drawn uniformly in [0, remove_max] of the points is removed.
    pub remove_max: f32,
    /// Per-axis translation σ (m).
    pub translation_sigma: f64,
    /// Rotation about z, uniform in ±rotation_deg.
    pub rotation_deg: f64,
    /// Probability of erasing a random xy box, its area fraction range and aspect-ratio range.
    pub block_p: f64,
    pub block_scale: [f64; 2],
    pub block_ratio: [f64; 2],
    /// Local pairs: an extra yaw (±pair_yaw_deg) and xy shift (±pair_shift_m) of the scan.
    pub pair_yaw_deg: f64,
    pub pair_shift_m: f64,
    /// When > 0, every yaw above is rounded to a multiple of this (°). The network quantises in
    /// cylindrical coordinates (1° steps; the local head's coarsest input, level 4, has 16° cells),
    /// so a turn by a multiple of 16° shifts the local head's grids exactly, while other turns
    /// change their phase, which the `small` network does not learn to ignore
    /// (docs/bench/solvr-train.md). 0 = continuous.
    pub yaw_step_deg: f64,
}

impl Default for AugmentConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            jitter_sigma: 0.1,
            jitter_clip: 0.2,
            remove_max: 0.1,
            translation_sigma: 0.3,
            rotation_deg: 180.0,
            block_p: 0.4,
            block_scale: [0.02, 0.33],
            block_ratio: [0.3, 3.3],
            pair_yaw_deg: 180.0,
            pair_shift_m: 5.0,
            yaw_step_deg: 0.0,
        }
    }
}

/// Standard normal by Box–Muller (rand_distr is not on rand 0.10 yet; this is reproducible).
pub fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// A yaw drawn uniformly in ±range_deg, rounded to the config's step.
fn draw_yaw(cfg: &AugmentConfig, range_deg: f64, rng: &mut ChaCha8Rng) -> f64 {
    let yaw = rng.random_range(-range_deg..=range_deg);
    if cfg.yaw_step_deg > 0.0 {
        (yaw / cfg.yaw_step_deg).round() * cfg.yaw_step_deg
    } else {
        yaw
    }
}

fn yaw_shift(yaw_deg: f64, t: [f64; 3]) -> Iso3 {
    Iso3::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_deg.to_radians()),
    )
}

/// An augmented copy of `cloud` and the rigid transform `aug_from_orig` it underwent (jitter,
/// point and box removal are not rigid and are not part of it). Intensities are dropped: the
/// network's input feature is the constant 1.
pub fn augment(
    cloud: &PointCloud,
    cfg: &AugmentConfig,
    rng: &mut ChaCha8Rng,
) -> (PointCloud, Iso3) {
    if !cfg.enabled {
        return (PointCloud::new(cloud.points.clone()), Iso3::identity());
    }
    let mut pts: Vec<[f32; 3]> = cloud
        .points
        .iter()
        .map(|p| {
            let mut q = *p;
            for v in &mut q {
                let j = (normal(rng) as f32 * cfg.jitter_sigma)
                    .clamp(-cfg.jitter_clip, cfg.jitter_clip);
                *v += j;
            }
            q
        })
        .collect();
    // Random removal: a partial Fisher–Yates picks which points go.
    let frac = rng.random::<f32>() * cfg.remove_max;
    let n_remove = ((pts.len() as f32) * frac) as usize;
    if n_remove > 0 {
        let n = pts.len();
        let mut order: Vec<usize> = (0..n).collect();
        for i in 0..n_remove {
            let j = rng.random_range(i..n);
            order.swap(i, j);
        }
        let mut keep = vec![true; n];
        for &i in &order[..n_remove] {
            keep[i] = false;
        }
        pts = pts
            .into_iter()
            .zip(keep)
            .filter(|(_, k)| *k)
            .map(|(p, _)| p)
            .collect();
    }
    // Random box erasure in xy over the cloud's extent (EgoNN's RemoveRandomBlock).
    if rng.random_bool(cfg.block_p.clamp(0.0, 1.0))
        && let Some((lo, hi)) = PointCloud::new(pts.clone()).bounds()
    {
        let (w, h) = ((hi[0] - lo[0]) as f64, (hi[1] - lo[1]) as f64);
        let area = w * h * rng.random_range(cfg.block_scale[0]..=cfg.block_scale[1]);
        let ratio = rng
            .random_range(cfg.block_ratio[0].ln()..=cfg.block_ratio[1].ln())
            .exp();
        let (bw, bh) = ((area * ratio).sqrt().min(w), (area / ratio).sqrt().min(h));
        let x0 = lo[0] as f64 + rng.random::<f64>() * (w - bw);
        let y0 = lo[1] as f64 + rng.random::<f64>() * (h - bh);
        pts.retain(|p| {
            let (x, y) = (p[0] as f64, p[1] as f64);
            !(x >= x0 && x <= x0 + bw && y >= y0 && y <= y0 + bh)
        });
    }
    let yaw = draw_yaw(cfg, cfg.rotation_deg, rng);
    let t = [
        normal(rng) * cfg.translation_sigma,
        normal(rng) * cfg.translation_sigma,
        normal(rng) * cfg.translation_sigma,
    ];
    let aug_from_orig = yaw_shift(yaw, t);
    (
        PointCloud::new(pts).transformed(&aug_from_orig),
        aug_from_orig,
    )
}

/// The extra rigid motion given to the scan of a local pair.
pub fn pair_motion(cfg: &AugmentConfig, rng: &mut ChaCha8Rng) -> Iso3 {
    if !cfg.enabled {
        return Iso3::identity();
    }
    let yaw = draw_yaw(cfg, cfg.pair_yaw_deg, rng);
    let s = cfg.pair_shift_m;
    yaw_shift(
        yaw,
        [rng.random_range(-s..=s), rng.random_range(-s..=s), 0.0],
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn cloud() -> PointCloud {
        PointCloud::new(
            (0..2000)
                .map(|i| {
                    let f = i as f32;
                    [
                        (f * 0.37).sin() * 20.0,
                        (f * 0.13).cos() * 20.0,
                        (f * 0.01).sin(),
                    ]
                })
                .collect(),
        )
    }

    #[test]
    fn seeded_and_rigid_part_is_returned() {
        let c = cloud();
        let cfg = AugmentConfig::default();
        let (a1, t1) = augment(&c, &cfg, &mut ChaCha8Rng::seed_from_u64(7));
        let (a2, t2) = augment(&c, &cfg, &mut ChaCha8Rng::seed_from_u64(7));
        assert_eq!(a1, a2);
        assert_eq!(t1, t2);
        assert!(a1.len() <= c.len() && a1.len() >= c.len() / 2);
        // Without jitter and removals the result is exactly the rigid transform of the input.
        let rigid = AugmentConfig {
            jitter_sigma: 0.0,
            remove_max: 0.0,
            block_p: 0.0,
            ..cfg.clone()
        };
        let (a, t) = augment(&c, &rigid, &mut ChaCha8Rng::seed_from_u64(3));
        let back = a.transformed(&t.inverse());
        for (p, q) in back.points.iter().zip(&c.points) {
            for k in 0..3 {
                assert!((p[k] - q[k]).abs() < 1e-3);
            }
        }
        // Jitter stays within its clip.
        let jit = AugmentConfig {
            remove_max: 0.0,
            block_p: 0.0,
            rotation_deg: 0.0,
            translation_sigma: 0.0,
            ..cfg
        };
        let (a, _) = augment(&c, &jit, &mut ChaCha8Rng::seed_from_u64(5));
        let max_dev = a
            .points
            .iter()
            .zip(&c.points)
            .flat_map(|(p, q)| (0..3).map(move |k| (p[k] - q[k]).abs()))
            .fold(0f32, f32::max);
        assert!(max_dev <= 0.2 + 1e-5 && max_dev > 0.1, "{max_dev}");
        // A yaw step rounds both yaws to its multiples.
        let stepped = AugmentConfig {
            yaw_step_deg: 16.0,
            ..rigid.clone()
        };
        for seed in 0..50 {
            let mut r = ChaCha8Rng::seed_from_u64(seed);
            let (_, t) = augment(&c, &stepped, &mut r);
            let m = pair_motion(&stepped, &mut r);
            for iso in [t, m] {
                let deg = iso.rotation.angle().to_degrees();
                let k = deg / 16.0;
                assert!((k - k.round()).abs() < 1e-6, "{deg}");
            }
        }
        let mut r = ChaCha8Rng::seed_from_u64(1);
        let mean = (0..20000).map(|_| normal(&mut r)).sum::<f64>() / 20000.0;
        assert!(mean.abs() < 0.03);
    }
}
