//! Synthetic correspondences with a known transform, for tests and benchmarks: inliers are
//! `gt · p` plus Gaussian noise, outliers are uniform in the target box.

use nalgebra::{Point3, Vector3};
use rand::{Rng, RngExt};
use solvr_core::Iso3;

pub struct SynthPairs {
    pub src: Vec<[f32; 3]>,
    pub dst: Vec<[f32; 3]>,
    pub target_from_source: Iso3,
    pub is_inlier: Vec<bool>,
}

/// A standard normal draw (Box–Muller).
pub fn gauss(rng: &mut impl Rng) -> f64 {
    let u1: f64 = rng.random_range(f64::EPSILON..1.0);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// A LiDAR-like random transform: yaw ±180°, roll/pitch ±5°, shift ±10 m in x/y, ±1 m in z.
pub fn random_transform(rng: &mut impl Rng) -> Iso3 {
    let a = 5f64.to_radians();
    let rot = nalgebra::UnitQuaternion::from_euler_angles(
        rng.random_range(-a..a),
        rng.random_range(-a..a),
        rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
    );
    let t = Vector3::new(
        rng.random_range(-10.0..10.0),
        rng.random_range(-10.0..10.0),
        rng.random_range(-1.0..1.0),
    );
    Iso3::from_parts(t.into(), rot)
}

/// `n` correspondences, a fraction `outlier_ratio` of them outliers, noise σ (m) on inliers.
/// Source points are uniform in a 60 × 60 × 6 m box (a LiDAR scan's extent at 30 m range).
pub fn synth_pairs(rng: &mut impl Rng, n: usize, outlier_ratio: f64, sigma: f64) -> SynthPairs {
    let gt = random_transform(rng);
    let n_out = ((n as f64) * outlier_ratio).round() as usize;
    let mut src = Vec::with_capacity(n);
    let mut dst = Vec::with_capacity(n);
    let mut is_inlier = Vec::with_capacity(n);
    for i in 0..n {
        let p = Point3::new(
            rng.random_range(-30.0..30.0),
            rng.random_range(-30.0..30.0),
            rng.random_range(-3.0..3.0),
        );
        let q = if i < n - n_out {
            let q = gt * p;
            Point3::new(
                q.x + sigma * gauss(rng),
                q.y + sigma * gauss(rng),
                q.z + sigma * gauss(rng),
            )
        } else {
            let c = gt.translation.vector;
            Point3::new(
                c.x + rng.random_range(-30.0..30.0),
                c.y + rng.random_range(-30.0..30.0),
                c.z + rng.random_range(-3.0..3.0),
            )
        };
        src.push([p.x as f32, p.y as f32, p.z as f32]);
        dst.push([q.x as f32, q.y as f32, q.z as f32]);
        is_inlier.push(i < n - n_out);
    }
    SynthPairs {
        src,
        dst,
        target_from_source: gt,
        is_inlier,
    }
}

/// A repeated structure's trap: `true_n` correspondences under `target_from_source`, `decoy_n`
/// (more of them) under the same pose moved `decoy_shift` m along x, and `outliers` uniform
/// ones; the pose the correspondences support best is the wrong one.
pub fn decoy_pairs(
    rng: &mut impl Rng,
    true_n: usize,
    decoy_n: usize,
    outliers: usize,
    decoy_shift: f64,
) -> SynthPairs {
    let gt = random_transform(rng);
    let decoy = Iso3::translation(decoy_shift, 0.0, 0.0) * gt;
    let mut p = SynthPairs {
        src: Vec::new(),
        dst: Vec::new(),
        target_from_source: gt,
        is_inlier: Vec::new(),
    };
    for k in 0..true_n + decoy_n + outliers {
        let s = box_point(rng);
        let d = match k {
            k if k < true_n => gt * s,
            k if k < true_n + decoy_n => decoy * s,
            _ => box_point(rng),
        };
        p.src.push([s.x as f32, s.y as f32, s.z as f32]);
        p.dst.push([d.x as f32, d.y as f32, d.z as f32]);
        p.is_inlier.push(k < true_n);
    }
    p
}

/// Uniform in a 60 × 60 × 6 m box.
fn box_point(rng: &mut impl Rng) -> Point3<f64> {
    Point3::new(
        rng.random_range(-30.0..30.0),
        rng.random_range(-30.0..30.0),
        rng.random_range(-3.0..3.0),
    )
}

/// The check of the solvers' alternatives: over ten of `decoy_pairs`' traps (8 true matches, 12
/// shifted 6 m, 80 outliers), `answer` takes the decoy, and `hypotheses` (at most six) begin with
/// that answer and include the true pose.
#[cfg(test)]
pub(crate) fn check_decoy_traps(
    answer: impl Fn(&SynthPairs) -> crate::RegResult,
    hypotheses: impl Fn(&SynthPairs) -> Vec<crate::RegResult>,
) {
    use rand::SeedableRng;
    for trial in 0..10 {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(300 + trial);
        let p = decoy_pairs(&mut rng, 8, 12, 80, 6.0);
        let ok = |t: &Iso3| crate::metrics::success(t, &p.target_from_source);
        let a = answer(&p);
        assert!(!ok(&a.target_from_source), "trial {trial}: no trap");
        let hyps = hypotheses(&p);
        assert_eq!(hyps[0].target_from_source, a.target_from_source);
        assert_eq!(hyps[0].inliers, a.inliers);
        assert!(hyps.len() <= 6);
        assert!(
            hyps.iter().any(|h| ok(&h.target_from_source)),
            "trial {trial}: the true pose is not among {} hypotheses",
            hyps.len()
        );
    }
}
