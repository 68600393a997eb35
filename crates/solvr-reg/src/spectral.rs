//! Spectral matching (Leordeanu & Hebert 2005, as PointDSC and SOLVR use it) followed by a
//! weighted least-squares fit (docs/DESIGN.md, stage 5).
//!
//! The consistency matrix (`crate::consistency`) is built once; power iteration starts from its
//! row sums M·1, which is the first step from a vector of ones, so a run of at most `max_iters`
//! products is the paper's iteration from ones.
//!
//! **Large inputs.** The exact matrix has n(n−1)/2 entries (12.5 M at n = 5,000, tens of ms).
//! Above [`SpectralConfig::max_matrix_size`] correspondences the leading eigenvector is computed
//! on a deterministic strided subset of that size (every (n/m)-th correspondence, so no region
//! or descriptor rank is favoured); the subset's inliers (the same τ rule) are ranked by e and
//! the strongest [`SpectralConfig::anchors`] of them become anchors. Every correspondence k is
//! then scored by its e-weighted mean consistency with the anchors,
//! s_k = Σ_a e_a m_ka / Σ_a e_a ∈ [0, 1] (one row of M against the anchors: n × anchors pairs),
//! those with s_k above `tau_max_fraction` × max s are kept and the weighted fit runs on all of
//! them with weights s_k. This is the eigenvector equation e ∝ M e restricted to the anchor
//! columns, so it keeps every correspondence the subset's inlier cluster agrees with; it fails
//! only when the subset itself holds too few inliers to form a dominant cluster (at n = 5,000 and
//! 97 % outliers a subset of 1,000 still holds ~30, which the exact method solves at n = 1,000).

use crate::consistency::{Consistency, Isa, Soa, values};
use crate::{RegResult, check_pairs, kabsch::weighted_kabsch};
use serde::{Deserialize, Serialize};
use solvr_core::{Error, Iso3, Result};
use std::time::Instant;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SpectralConfig {
    /// Length-consistency scale d_thr (m): m_ij = max(0, 1 − d_ij²/d_thr²).
    pub d_thr: f32,
    /// Power-iteration cap (matrix products, the free first one from the row sums included).
    pub max_iters: usize,
    /// Stop when the unit eigenvector estimate moves by less than this (L2).
    pub tol: f32,
    /// Inlier-likelihood threshold τ on the unit-norm eigenvector.
    pub tau: f32,
    /// With K equally consistent inliers e_i ≈ 1/√K, so a fixed τ = 0.05 drops every inlier once
    /// K > 400. The threshold actually used is min(τ, this × max e_i), which equals τ whenever
    /// K ≤ ~100 and keeps the dominant cluster above that. `None` is the literal rule of the paper.
    pub tau_max_fraction: Option<f32>,
    /// One refit after the weighted fit, on the kept correspondences whose residual is below
    /// min(d_thr, max(1 mm, this × their median residual)), weights e_i. A random outlier that
    /// lands near its true position is consistent with many inliers and biases the plain fit;
    /// this removes it. `None` is the plain fit of the paper.
    pub refine_factor: Option<f32>,
    /// Above this many correspondences the eigenvector is computed on a strided subset of this
    /// size and every correspondence is scored against the subset's inliers (module docs).
    /// `None` always builds the exact matrix.
    pub max_matrix_size: Option<usize>,
    /// How many of the subset's strongest inliers score the rest (large inputs only).
    pub anchors: usize,
    /// When the spectral fit is supported by fewer than this many correspondences (residual
    /// below d_thr) and the input has at most `seed_max_n` of them, also try every
    /// correspondence as a seed of a local spectral clique and keep the best-supported
    /// hypothesis (`crate::seeds`). `None` is the plain method of the paper.
    pub seed_fallback_below: Option<usize>,
    pub seed_max_n: usize,
}

impl Default for SpectralConfig {
    fn default() -> Self {
        Self {
            d_thr: 0.5,
            max_iters: 10,
            tol: 1e-4,
            tau: 0.05,
            tau_max_fraction: Some(0.5),
            refine_factor: Some(3.0),
            max_matrix_size: Some(1000),
            anchors: 128,
            seed_fallback_below: Some(12),
            seed_max_n: 256,
        }
    }
}

/// Leading eigenvector of a symmetric non-negative operator by power iteration from ones,
/// normalised to unit L2 norm each step. Returns the vector and the iterations run; `None` when
/// the operator maps the vector to zero (no consistent pair).
pub fn power_iteration(
    n: usize,
    mut matvec: impl FnMut(&[f32], &mut [f32]),
    max_iters: usize,
    tol: f32,
) -> Option<(Vec<f32>, usize)> {
    let mut y = vec![0.0f32; n];
    matvec(&vec![1.0; n], &mut y);
    power_iteration_from(y, matvec, max_iters, tol)
}

/// Power iteration continued from `first` = M·1 (the first step from ones), which counts as
/// one of the `max_iters`.
pub fn power_iteration_from(
    first: Vec<f32>,
    mut matvec: impl FnMut(&[f32], &mut [f32]),
    max_iters: usize,
    tol: f32,
) -> Option<(Vec<f32>, usize)> {
    let n = first.len();
    let mut x = first;
    if !normalise(&mut x) {
        return None;
    }
    let mut y = vec![0.0f32; n];
    for it in 2..=max_iters.max(1) {
        matvec(&x, &mut y);
        if !normalise(&mut y) {
            return None;
        }
        let change: f32 = x.iter().zip(&y).map(|(a, b)| (a - b) * (a - b)).sum();
        std::mem::swap(&mut x, &mut y);
        if change.sqrt() < tol {
            return Some((x, it));
        }
    }
    Some((x, max_iters.max(1)))
}

/// Scales to unit L2 norm; false for a zero or non-finite vector.
fn normalise(v: &mut [f32]) -> bool {
    let norm = v
        .iter()
        .map(|v| (*v as f64) * (*v as f64))
        .sum::<f64>()
        .sqrt() as f32;
    if !(norm > 0.0 && norm.is_finite()) {
        return false;
    }
    let inv = 1.0 / norm;
    v.iter_mut().for_each(|v| *v *= inv);
    true
}

fn check_cfg(cfg: &SpectralConfig) -> Result<()> {
    if !(cfg.d_thr > 0.0 && cfg.d_thr.is_finite()) {
        solvr_core::invalid!("spectral: d_thr must be positive, got {}", cfg.d_thr);
    }
    Ok(())
}

/// The inlier likelihoods e (unit norm) of paired correspondences from the exact matrix, and
/// the iterations used.
pub fn inlier_likelihood(
    src: &[[f32; 3]],
    dst: &[[f32; 3]],
    cfg: &SpectralConfig,
) -> Result<(Vec<f32>, usize)> {
    check_pairs(src, dst)?;
    check_cfg(cfg)?;
    exact_likelihood(src, dst, cfg)
}

fn exact_likelihood(
    src: &[[f32; 3]],
    dst: &[[f32; 3]],
    cfg: &SpectralConfig,
) -> Result<(Vec<f32>, usize)> {
    let m = Consistency::build(src, dst, cfg.d_thr);
    let first = m.row_sums.clone();
    power_iteration_from(first, |x, y| m.matvec(x, y), cfg.max_iters, cfg.tol)
        .ok_or_else(|| Error::invalid("spectral: no two correspondences are length-consistent"))
}

/// The paper's threshold on e, with the cap for large clusters.
fn keep_threshold(e: &[f32], cfg: &SpectralConfig) -> f32 {
    let max_e = e.iter().copied().fold(0.0f32, f32::max);
    cfg.tau_max_fraction
        .map_or(cfg.tau, |f| cfg.tau.min(f * max_e))
}

/// Per-correspondence weights (0 = dropped): e above the threshold for the exact matrix, the
/// anchor score above its threshold for large inputs.
pub fn inlier_weights(
    src: &[[f32; 3]],
    dst: &[[f32; 3]],
    cfg: &SpectralConfig,
) -> Result<Vec<f32>> {
    check_pairs(src, dst)?;
    check_cfg(cfg)?;
    let n = src.len();
    let cap = cfg.max_matrix_size.unwrap_or(usize::MAX).max(3);
    if n <= cap {
        let (mut e, _) = exact_likelihood(src, dst, cfg)?;
        let thr = keep_threshold(&e, cfg);
        e.iter_mut().for_each(|v| {
            if *v <= thr {
                *v = 0.0
            }
        });
        return Ok(e);
    }
    let sub: Vec<usize> = (0..cap).map(|k| k * n / cap).collect();
    let (ss, sd): (Vec<[f32; 3]>, Vec<[f32; 3]>) = sub.iter().map(|&i| (src[i], dst[i])).unzip();
    let (e, _) = exact_likelihood(&ss, &sd, cfg)?;
    let thr = keep_threshold(&e, cfg);
    let mut ranked: Vec<usize> = (0..cap).filter(|&k| e[k] > thr).collect();
    ranked.sort_by(|&a, &b| e[b].total_cmp(&e[a]).then(a.cmp(&b)));
    ranked.truncate(cfg.anchors.max(3));
    if ranked.len() < 3 {
        solvr_core::invalid!(
            "spectral: {} of the {cap}-correspondence subset above τ = {thr:.3}, at least 3 are needed",
            ranked.len()
        );
    }
    let anchors: Vec<usize> = ranked.iter().map(|&k| sub[k]).collect();
    let w: Vec<f32> = ranked.iter().map(|&k| e[k]).collect();
    let wsum: f32 = w.iter().sum();
    let pick = |p: &[[f32; 3]]| Soa::new(&anchors.iter().map(|&i| p[i]).collect::<Vec<_>>());
    let (aa, ab) = (pick(src), pick(dst));
    let isa = Isa::detect();
    let inv_thr2 = 1.0 / (cfg.d_thr * cfg.d_thr);
    let mut row = vec![0.0f32; anchors.len()];
    let mut score: Vec<f32> = (0..n)
        .map(|k| {
            values(isa, src[k], dst[k], aa.all(), ab.all(), inv_thr2, &mut row);
            dot(&row, &w) / wsum
        })
        .collect();
    // The kernel gives an anchor m = 1 with itself; M's diagonal is 0.
    for (&i, &wi) in anchors.iter().zip(&w) {
        score[i] -= wi / wsum;
    }
    let max_s = score.iter().copied().fold(0.0f32, f32::max);
    let thr = cfg.tau_max_fraction.unwrap_or(0.5) * max_s;
    score.iter_mut().for_each(|v| {
        if *v <= thr {
            *v = 0.0
        }
    });
    Ok(score)
}

/// a · b in 16 lanes: a single f32 accumulator is a serial chain that does not vectorise.
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 16];
    let (ac, bc) = (a.chunks_exact(16), b.chunks_exact(16));
    let tail: f32 = ac
        .remainder()
        .iter()
        .zip(bc.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in ac.zip(bc) {
        for l in 0..16 {
            acc[l] += x[l] * y[l];
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// Spectral matching + weighted Kabsch over paired correspondences `src[i] ↔ dst[i]`.
pub fn spectral(src: &[[f32; 3]], dst: &[[f32; 3]], cfg: &SpectralConfig) -> Result<RegResult> {
    let t0 = Instant::now();
    let result = answer(src, dst, cfg, || {
        crate::seeds::best_seeded(src, dst, cfg.d_thr)
    })?;
    Ok(RegResult {
        ms: t0.elapsed().as_secs_f64() * 1e3,
        ..result
    })
}

/// The paper's fit, or, when it is weakly supported and the input small, the best-supported
/// seed (`best_seeded`, asked only then) if that one is better supported.
fn answer(
    src: &[[f32; 3]],
    dst: &[[f32; 3]],
    cfg: &SpectralConfig,
    best_seeded: impl FnOnce() -> Option<(Iso3, usize)>,
) -> Result<RegResult> {
    let plain = spectral_fit(src, dst, cfg);
    let Some(below) = cfg
        .seed_fallback_below
        .filter(|_| src.len() <= cfg.seed_max_n)
    else {
        return plain;
    };
    // Bad input (NaN, unequal lengths) is refused; only a weak or failed solution of valid
    // input goes on to the seeds.
    check_pairs(src, dst)?;
    let support = plain.as_ref().map_or(0, |r| {
        crate::seeds::support(src, dst, &r.target_from_source, cfg.d_thr)
    });
    if plain.is_ok() && support >= below {
        return plain;
    }
    match best_seeded() {
        Some((t, s)) if s > support && s >= 3 => Ok(RegResult {
            target_from_source: t,
            inliers: s,
            ms: 0.0,
        }),
        _ => plain,
    }
}

/// Spectral matching's answer and up to `k` other seeded hypotheses that differ from it, each
/// with its support (residual below d_thr): for a caller that can judge them by more than the
/// correspondences (the clouds' fit). Above `seed_max_n` correspondences, the answer alone.
pub fn spectral_hypotheses(
    src: &[[f32; 3]],
    dst: &[[f32; 3]],
    cfg: &SpectralConfig,
    k: usize,
) -> Result<Vec<RegResult>> {
    check_pairs(src, dst)?;
    if k == 0 || src.len() > cfg.seed_max_n {
        return spectral(src, dst, cfg).map(|r| vec![r]);
    }
    // Every seed is tried once, for the answer's fallback and for the alternatives.
    let seeded = crate::seeds::seeded_hypotheses(src, dst, cfg.d_thr);
    let answer = answer(src, dst, cfg, || {
        crate::seeds::best_of(src, dst, &seeded, cfg.d_thr)
    });
    let alternatives: Vec<RegResult> =
        crate::seeds::distinct_hypotheses(src, dst, seeded, cfg.d_thr, k)
            .into_iter()
            .map(|(t, s)| RegResult {
                target_from_source: t,
                inliers: s,
                ms: 0.0,
            })
            .collect();
    match answer {
        Ok(a) => Ok(std::iter::once(a).chain(alternatives).collect()),
        Err(e) if alternatives.is_empty() => Err(e),
        Err(_) => Ok(alternatives),
    }
}

/// The paper's spectral matching and weighted fit (+ the optional residual refit); the caller
/// times the whole call.
fn spectral_fit(src: &[[f32; 3]], dst: &[[f32; 3]], cfg: &SpectralConfig) -> Result<RegResult> {
    let e = inlier_weights(src, dst, cfg)?;
    let keep: Vec<usize> = (0..e.len()).filter(|&i| e[i] > 0.0).collect();
    if keep.len() < 3 {
        solvr_core::invalid!(
            "spectral: {} correspondences kept, at least 3 are needed",
            keep.len()
        );
    }
    let ks: Vec<[f32; 3]> = keep.iter().map(|&i| src[i]).collect();
    let kd: Vec<[f32; 3]> = keep.iter().map(|&i| dst[i]).collect();
    let w: Vec<f64> = keep.iter().map(|&i| e[i] as f64).collect();
    let mut target_from_source = weighted_kabsch(&ks, &kd, Some(&w))?;
    let mut inliers = keep.len();
    if let Some(k) = cfg.refine_factor {
        let m = target_from_source.to_homogeneous().cast::<f32>();
        let res: Vec<f32> = ks
            .iter()
            .zip(&kd)
            .map(|(p, q)| {
                let r = m.transform_point(&nalgebra::Point3::from(*p));
                ((r.x - q[0]).powi(2) + (r.y - q[1]).powi(2) + (r.z - q[2]).powi(2)).sqrt()
            })
            .collect();
        let mut sorted = res.clone();
        sorted.sort_by(f32::total_cmp);
        let thr = cfg.d_thr.min((k * sorted[sorted.len() / 2]).max(1e-3));
        let wr: Vec<f64> = w
            .iter()
            .zip(&res)
            .map(|(w, r)| if *r < thr { *w } else { 0.0 })
            .collect();
        let n = wr.iter().filter(|w| **w > 0.0).count();
        // A degenerate refined set keeps the plain fit rather than failing.
        if let Ok(t) = weighted_kabsch(&ks, &kd, Some(&wr)) {
            target_from_source = t;
            inliers = n;
        }
    }
    Ok(RegResult {
        target_from_source,
        inliers,
        ms: 0.0,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DMatrix;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn dense(src: &[[f32; 3]], dst: &[[f32; 3]], d_thr: f32) -> DMatrix<f64> {
        let n = src.len();
        let d = |p: &[f32; 3], q: &[f32; 3]| {
            ((0..3).map(|k| ((p[k] - q[k]) as f64).powi(2)).sum::<f64>()).sqrt()
        };
        DMatrix::from_fn(n, n, |i, j| {
            if i == j {
                return 0.0;
            }
            let dij = d(&src[i], &src[j]) - d(&dst[i], &dst[j]);
            (1.0 - dij * dij / (d_thr as f64).powi(2)).max(0.0)
        })
    }

    fn cloud(rng: &mut ChaCha8Rng, n: usize, half: f32) -> Vec<[f32; 3]> {
        (0..n)
            .map(|_| std::array::from_fn(|_| rng.random_range(-half..half)))
            .collect()
    }

    #[test]
    fn both_storages_equal_the_dense_matrix() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        // Small extent: most pairs consistent (every block stored); large extent: few (most
        // blocks empty and left out). 60 = 3 full blocks and a partial one.
        let mut stored = Vec::new();
        for half in [0.6f32, 40.0] {
            let (s, d) = (cloud(&mut rng, 60, half), cloud(&mut rng, 60, half));
            let m = Consistency::build(&s, &d, 0.5);
            stored.push(m.blocks());
            let reference = dense(&s, &d, 0.5);
            let x: Vec<f32> = (0..60).map(|_| rng.random_range(0.0..1.0)).collect();
            let mut y = vec![0.0; 60];
            m.matvec(&x, &mut y);
            let xr = nalgebra::DVector::from_iterator(60, x.iter().map(|v| *v as f64));
            let yr = &reference * xr;
            let ones = &reference * nalgebra::DVector::from_element(60, 1.0);
            for i in 0..60 {
                assert!(
                    (y[i] as f64 - yr[i]).abs() < 1e-4 * (1.0 + yr[i].abs()),
                    "{half} {i}"
                );
                assert!((m.row_sums[i] as f64 - ones[i]).abs() < 1e-4 * (1.0 + ones[i]));
            }
        }
        // Rows 0–14 span 4 blocks, 15–30 3, 31–46 2, 47–58 1: at most 152, nearly all non-zero.
        assert!(
            stored[0] <= 15 * 4 + 16 * 3 + 16 * 2 + 12 && stored[0] > 140,
            "{stored:?}"
        );
        assert!(stored[1] < stored[0] / 2, "{stored:?}");
    }

    #[test]
    fn the_subset_approximation_keeps_the_exact_solution() {
        use crate::metrics::{rre_deg, rte};
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let exact = SpectralConfig {
            max_matrix_size: None,
            ..Default::default()
        };
        let capped = SpectralConfig::default();
        for ratio in [0.5, 0.95] {
            let s = crate::synth::synth_pairs(&mut rng, 3000, ratio, 0.05);
            let (a, b) = (
                spectral(&s.src, &s.dst, &exact).unwrap(),
                spectral(&s.src, &s.dst, &capped).unwrap(),
            );
            let gt = &s.target_from_source;
            assert!(
                rre_deg(&b.target_from_source, gt) < 0.2 && rte(&b.target_from_source, gt) < 0.05
            );
            assert!(rre_deg(&a.target_from_source, &b.target_from_source) < 0.1);
            // The anchors' score reaches inliers outside the subset: most of them are kept.
            let w = inlier_weights(&s.src, &s.dst, &capped).unwrap();
            let kept_in = (0..3000).filter(|&i| s.is_inlier[i] && w[i] > 0.0).count();
            let kept_out = (0..3000).filter(|&i| !s.is_inlier[i] && w[i] > 0.0).count();
            let inl = s.is_inlier.iter().filter(|v| **v).count();
            assert!(kept_in * 10 >= inl * 9, "{ratio}: {kept_in} of {inl}");
            assert!(kept_out * 20 <= inl, "{ratio}: {kept_out} outliers kept");
            // Deterministic.
            let again = spectral(&s.src, &s.dst, &capped).unwrap();
            assert_eq!(again.target_from_source, b.target_from_source);
        }
    }

    #[test]
    fn power_iteration_matches_dense_eigensolver() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for trial in 0..10 {
            let n = 20 + trial * 15;
            // Random symmetric non-negative with a zero diagonal, some entries zeroed (sparse-ish).
            let mut a = DMatrix::<f64>::zeros(n, n);
            for i in 0..n {
                for j in i + 1..n {
                    let v = if rng.random_range(0.0..1.0) < 0.3 {
                        0.0
                    } else {
                        rng.random_range(0.0..1.0)
                    };
                    a[(i, j)] = v;
                    a[(j, i)] = v;
                }
            }
            let af: Vec<f32> = a.iter().map(|v| *v as f32).collect(); // column-major = row-major (symmetric)
            let (e, _) = power_iteration(
                n,
                |x, y| {
                    for i in 0..n {
                        y[i] = (0..n).map(|j| af[i * n + j] * x[j]).sum();
                    }
                },
                100,
                1e-7,
            )
            .unwrap();
            let eig = a.clone().symmetric_eigen();
            let k = eig.eigenvalues.imax();
            let mut v = eig.eigenvectors.column(k).into_owned();
            if v.sum() < 0.0 {
                v = -v;
            }
            for i in 0..n {
                assert!(
                    (e[i] as f64 - v[i]).abs() < 1e-4,
                    "trial {trial} i {i}: {} vs {}",
                    e[i],
                    v[i]
                );
                assert!(e[i] >= 0.0);
            }
        }
    }

    #[test]
    fn ten_iterations_separate_inliers_from_outliers() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let n = 300;
        let inl = 30;
        let src = cloud(&mut rng, n, 30.0);
        let mut dst = cloud(&mut rng, n, 30.0);
        for i in 0..inl {
            dst[i] = [src[i][1] + 5.0, -src[i][0], src[i][2] + 1.0];
        }
        let (e, _) = inlier_likelihood(&src, &dst, &SpectralConfig::default()).unwrap();
        let min_in = e[..inl].iter().copied().fold(f32::MAX, f32::min);
        let max_out = e[inl..].iter().copied().fold(0.0, f32::max);
        assert!(min_in > 0.05 && max_out < 0.05, "{min_in} {max_out}");
    }

    #[test]
    fn errors_not_nan() {
        let c = SpectralConfig::default();
        let p = [
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
        ];
        assert!(spectral(&p[..2], &p[..2], &c).is_err());
        assert!(spectral(&p, &p[..3], &c).is_err());
        let mut nan = p;
        nan[2][1] = f32::NAN;
        assert!(spectral(&nan, &p, &c).is_err());
        let line: Vec<[f32; 3]> = (0..10).map(|i| [i as f32, 0.0, 0.0]).collect();
        assert!(
            spectral(&line, &line, &c)
                .unwrap_err()
                .to_string()
                .contains("collinear")
        );
        let same = [[2.0f32, 2.0, 2.0]; 6];
        assert!(spectral(&same, &same, &c).is_err());
        // Every pair inconsistent: no eigenvector, an error rather than a division by zero.
        let far: Vec<[f32; 3]> = p
            .iter()
            .map(|q| [q[0] * 100.0, q[1] * 300.0, q[2] * 900.0])
            .collect();
        assert!(spectral(&p, &far, &c).is_err());
        assert!(spectral(&p, &p, &c).is_ok());
    }
}
