//! End-to-end solver checks on synthetic correspondences with a known transform.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use solvr_reg::metrics::{rre_deg, rte};
use solvr_reg::synth::synth_pairs;
use solvr_reg::{RansacConfig, SpectralConfig, ransac, spectral};

#[test]
fn noise_free_inliers_with_90_percent_outliers_are_exact() {
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    for trial in 0..10 {
        let s = synth_pairs(&mut rng, 1000, 0.9, 0.0);
        let r = spectral(&s.src, &s.dst, &SpectralConfig::default()).unwrap();
        let (e_r, e_t) = (
            rre_deg(&r.target_from_source, &s.target_from_source),
            rte(&r.target_from_source, &s.target_from_source),
        );
        assert!(
            e_r < 0.01 && e_t < 1e-3,
            "spectral trial {trial}: {e_r}° {e_t} m"
        );
        assert!(
            r.inliers >= 90,
            "spectral kept {} of 100 inliers",
            r.inliers
        );
        let r = ransac(&s.src, &s.dst, &RansacConfig::default(), trial).unwrap();
        let (e_r, e_t) = (
            rre_deg(&r.target_from_source, &s.target_from_source),
            rte(&r.target_from_source, &s.target_from_source),
        );
        assert!(
            e_r < 0.01 && e_t < 1e-3,
            "ransac trial {trial}: {e_r}° {e_t} m"
        );
        assert_eq!(
            r.inliers,
            100 + s
                .is_inlier
                .iter()
                .zip(&s.src)
                .zip(&s.dst)
                .filter(|((inl, p), q)| {
                    let m = r.target_from_source
                        * nalgebra::Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
                    !**inl
                        && (m - nalgebra::Point3::new(q[0] as f64, q[1] as f64, q[2] as f64)).norm()
                            < 0.5
                })
                .count()
        );
    }
}

#[test]
fn many_inliers_survive_the_threshold() {
    // 2,500 inliers: a fixed τ = 0.05 would drop them all (e_i ≈ 1/√K = 0.02).
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let s = synth_pairs(&mut rng, 5000, 0.5, 0.05);
    let r = spectral(&s.src, &s.dst, &SpectralConfig::default()).unwrap();
    assert!(rre_deg(&r.target_from_source, &s.target_from_source) < 0.5);
    assert!(rte(&r.target_from_source, &s.target_from_source) < 0.1);
    let literal = SpectralConfig {
        tau_max_fraction: None,
        ..Default::default()
    };
    assert!(spectral(&s.src, &s.dst, &literal).is_err());
}

#[test]
fn ransac_is_reproducible_for_a_seed() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let s = synth_pairs(&mut rng, 300, 0.7, 0.05);
    let cfg = RansacConfig::default();
    let (a, b) = (
        ransac(&s.src, &s.dst, &cfg, 9).unwrap(),
        ransac(&s.src, &s.dst, &cfg, 9).unwrap(),
    );
    assert_eq!(a.target_from_source, b.target_from_source);
    assert_eq!(a.inliers, b.inliers);
}
