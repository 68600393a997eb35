//! Spectral matching (Leordeanu & Hebert 2005, as PointDSC and SOLVR use it) followed by a
//! weighted least-squares fit (SPEC §5).
//!
//! The consistency matrix M is symmetric with a zero diagonal, so only its strict upper triangle
//! is computed and stored. It is kept dense (packed rows) when most pairs are consistent and as a
//! sparse matrix when few are (high outlier ratios), whichever the measured density favours.

use crate::{RegResult, check_pairs, kabsch::weighted_kabsch};
use serde::{Deserialize, Serialize};
use solvr_core::{Error, Result};
use std::time::Instant;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SpectralConfig {
    /// Length-consistency scale d_thr (m): m_ij = max(0, 1 − d_ij²/d_thr²).
    pub d_thr: f32,
    /// Power-iteration cap.
    pub max_iters: usize,
    /// Stop when the unit eigenvector estimate moves by less than this (L2).
    pub tol: f32,
    /// Inlier-likelihood threshold τ on the unit-norm eigenvector.
    pub tau: f32,
    /// With K equally consistent inliers e_i ≈ 1/√K, so a fixed τ = 0.05 drops every inlier once
    /// K > 400. The threshold actually used is min(τ, this × max e_i), which equals τ whenever
    /// K ≤ ~100 and keeps the dominant cluster above that. `None` is the literal SPEC rule.
    pub tau_max_fraction: Option<f32>,
    /// One refit after the weighted fit, on the kept correspondences whose residual is below
    /// min(d_thr, max(1 mm, this × their median residual)), weights e_i. A random outlier that
    /// lands near its true position is consistent with many inliers and biases the plain fit;
    /// this removes it. `None` is the plain SPEC fit.
    pub refine_factor: Option<f32>,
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
        }
    }
}

/// Upper-triangle storage of the consistency matrix.
enum Consistency {
    /// Row i holds columns i+1..n, rows concatenated.
    Packed { n: usize, vals: Vec<f32> },
    /// Row i holds (column > i, value) pairs.
    Sparse {
        row_ptr: Vec<u32>,
        cols: Vec<u32>,
        vals: Vec<f32>,
    },
}

/// Dense packed storage above this density (the sparse product gathers and scatters, the
/// packed one streams).
const PACKED_MIN_DENSITY: f64 = 0.25;
/// Packed storage is considered only up to this size (n²/2 floats, 18 MB).
const PACKED_MAX_N: usize = 3000;

struct Soa {
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
}

impl Soa {
    fn new(p: &[[f32; 3]]) -> Self {
        Soa {
            x: p.iter().map(|p| p[0]).collect(),
            y: p.iter().map(|p| p[1]).collect(),
            z: p.iter().map(|p| p[2]).collect(),
        }
    }
}

/// Values m_ij for j in i+1..n into `out` (length n−i−1). Written as plain slices so the loop
/// vectorises (two square roots per pair dominate).
#[inline]
fn row_values(a: &Soa, b: &Soa, i: usize, inv_thr2: f32, out: &mut [f32]) {
    let (ax, ay, az) = (a.x[i], a.y[i], a.z[i]);
    let (bx, by, bz) = (b.x[i], b.y[i], b.z[i]);
    let s = i + 1;
    let (axs, ays, azs) = (&a.x[s..], &a.y[s..], &a.z[s..]);
    let (bxs, bys, bzs) = (&b.x[s..], &b.y[s..], &b.z[s..]);
    let n = out.len();
    let (axs, ays, azs, bxs, bys, bzs) = (
        &axs[..n],
        &ays[..n],
        &azs[..n],
        &bxs[..n],
        &bys[..n],
        &bzs[..n],
    );
    for k in 0..n {
        let (dx, dy, dz) = (axs[k] - ax, ays[k] - ay, azs[k] - az);
        let (ex, ey, ez) = (bxs[k] - bx, bys[k] - by, bzs[k] - bz);
        let d = (dx * dx + dy * dy + dz * dz).sqrt() - (ex * ex + ey * ey + ez * ez).sqrt();
        out[k] = (1.0 - d * d * inv_thr2).max(0.0);
    }
}

fn build(src: &[[f32; 3]], dst: &[[f32; 3]], d_thr: f32) -> Consistency {
    let n = src.len();
    let (a, b) = (Soa::new(src), Soa::new(dst));
    let inv_thr2 = 1.0 / (d_thr * d_thr);
    if n <= PACKED_MAX_N {
        let mut vals = vec![0.0f32; n * (n - 1) / 2];
        let mut off = 0;
        for i in 0..n {
            let len = n - i - 1;
            row_values(&a, &b, i, inv_thr2, &mut vals[off..off + len]);
            off += len;
        }
        let nnz = vals.iter().filter(|v| **v > 0.0).count();
        if nnz as f64 >= PACKED_MIN_DENSITY * vals.len() as f64 {
            return Consistency::Packed { n, vals };
        }
        let (mut row_ptr, mut cols, mut out) = (
            Vec::with_capacity(n + 1),
            Vec::with_capacity(nnz),
            Vec::with_capacity(nnz),
        );
        row_ptr.push(0u32);
        let mut off = 0;
        for i in 0..n {
            let len = n - i - 1;
            compact(&vals[off..off + len], i + 1, &mut cols, &mut out);
            off += len;
            row_ptr.push(cols.len() as u32);
        }
        return Consistency::Sparse {
            row_ptr,
            cols,
            vals: out,
        };
    }
    let mut row = vec![0.0f32; n];
    let (mut row_ptr, mut cols, mut vals) = (vec![0u32], Vec::new(), Vec::new());
    for i in 0..n {
        let len = n - i - 1;
        row_values(&a, &b, i, inv_thr2, &mut row[..len]);
        compact(&row[..len], i + 1, &mut cols, &mut vals);
        row_ptr.push(cols.len() as u32);
    }
    Consistency::Sparse {
        row_ptr,
        cols,
        vals,
    }
}

fn compact(row: &[f32], first_col: usize, cols: &mut Vec<u32>, vals: &mut Vec<f32>) {
    for (k, &m) in row.iter().enumerate() {
        if m > 0.0 {
            cols.push((first_col + k) as u32);
            vals.push(m);
        }
    }
}

impl Consistency {
    /// y = M x with M symmetric, from the upper triangle: each stored m_ij adds to y_i and y_j.
    fn matvec(&self, x: &[f32], y: &mut [f32]) {
        y.fill(0.0);
        match self {
            Consistency::Packed { n, vals } => {
                let mut off = 0;
                for i in 0..*n {
                    let len = n - i - 1;
                    let row = &vals[off..off + len];
                    off += len;
                    let xi = x[i];
                    let (xs, ys) = (&x[i + 1..], &mut y[i + 1..]);
                    let mut acc = [0.0f32; 8];
                    let chunks = len / 8;
                    for c in 0..chunks {
                        for l in 0..8 {
                            let k = c * 8 + l;
                            acc[l] += row[k] * xs[k];
                            ys[k] += row[k] * xi;
                        }
                    }
                    let mut dot: f32 = acc.iter().sum();
                    for k in chunks * 8..len {
                        dot += row[k] * xs[k];
                        ys[k] += row[k] * xi;
                    }
                    y[i] += dot;
                }
            }
            Consistency::Sparse {
                row_ptr,
                cols,
                vals,
            } => {
                for i in 0..row_ptr.len() - 1 {
                    let (s, e) = (row_ptr[i] as usize, row_ptr[i + 1] as usize);
                    let xi = x[i];
                    let mut dot = 0.0f32;
                    for k in s..e {
                        let j = cols[k] as usize;
                        dot += vals[k] * x[j];
                        y[j] += vals[k] * xi;
                    }
                    y[i] += dot;
                }
            }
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
    let mut x = vec![1.0 / (n as f32).sqrt(); n];
    let mut y = vec![0.0f32; n];
    for it in 1..=max_iters.max(1) {
        matvec(&x, &mut y);
        let norm = y
            .iter()
            .map(|v| (*v as f64) * (*v as f64))
            .sum::<f64>()
            .sqrt() as f32;
        if !(norm > 0.0 && norm.is_finite()) {
            return None;
        }
        let inv = 1.0 / norm;
        let mut change = 0.0f32;
        for (xi, yi) in x.iter_mut().zip(&y) {
            let v = yi * inv;
            change += (v - *xi) * (v - *xi);
            *xi = v;
        }
        if change.sqrt() < tol {
            return Some((x, it));
        }
    }
    Some((x, max_iters.max(1)))
}

/// The inlier likelihoods e (unit norm) of paired correspondences, and the iterations used.
pub fn inlier_likelihood(
    src: &[[f32; 3]],
    dst: &[[f32; 3]],
    cfg: &SpectralConfig,
) -> Result<(Vec<f32>, usize)> {
    check_pairs(src, dst)?;
    if !(cfg.d_thr > 0.0 && cfg.d_thr.is_finite()) {
        solvr_core::invalid!("spectral: d_thr must be positive, got {}", cfg.d_thr);
    }
    let m = build(src, dst, cfg.d_thr);
    power_iteration(src.len(), |x, y| m.matvec(x, y), cfg.max_iters, cfg.tol)
        .ok_or_else(|| Error::invalid("spectral: no two correspondences are length-consistent"))
}

/// Spectral matching + weighted Kabsch over paired correspondences `src[i] ↔ dst[i]`.
pub fn spectral(src: &[[f32; 3]], dst: &[[f32; 3]], cfg: &SpectralConfig) -> Result<RegResult> {
    let t0 = Instant::now();
    let (e, _) = inlier_likelihood(src, dst, cfg)?;
    let max_e = e.iter().copied().fold(0.0f32, f32::max);
    let thr = cfg
        .tau_max_fraction
        .map_or(cfg.tau, |f| cfg.tau.min(f * max_e));
    let keep: Vec<usize> = (0..e.len()).filter(|&i| e[i] > thr).collect();
    if keep.len() < 3 {
        solvr_core::invalid!(
            "spectral: {} correspondences above τ = {thr:.3}, at least 3 are needed",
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
        ms: t0.elapsed().as_secs_f64() * 1e3,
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
        // Small extent: most pairs consistent (packed); large extent: few (sparse).
        for (half, want_packed) in [(0.6f32, true), (40.0, false)] {
            let (s, d) = (cloud(&mut rng, 60, half), cloud(&mut rng, 60, half));
            let m = build(&s, &d, 0.5);
            assert_eq!(matches!(m, Consistency::Packed { .. }), want_packed);
            let reference = dense(&s, &d, 0.5);
            let x: Vec<f32> = (0..60).map(|_| rng.random_range(0.0..1.0)).collect();
            let mut y = vec![0.0; 60];
            m.matvec(&x, &mut y);
            let xr = nalgebra::DVector::from_iterator(60, x.iter().map(|v| *v as f64));
            let yr = &reference * xr;
            for i in 0..60 {
                assert!(
                    (y[i] as f64 - yr[i]).abs() < 1e-4 * (1.0 + yr[i].abs()),
                    "{half} {i}"
                );
            }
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
