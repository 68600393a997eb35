//! RANSAC over given correspondences, as Open3D's `registration_ransac_based_on_correspondence`
//! (and the feature-matching variant EgoNN uses) does it: 3-point samples, an edge-length
//! checker and a distance checker, best hypothesis by inlier count (ties by RMSE), an adaptive
//! iteration count from the confidence, and a final least-squares refit on the inliers.

use crate::kabsch::{kabsch_indexed, kabsch_sample};
use crate::{RegResult, check_pairs};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use solvr_core::{Iso3, Result};
use std::time::Instant;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RansacConfig {
    pub max_iters: usize,
    /// Open3D's early stop: iterations ≥ log(1 − c)/log(1 − w³) for inlier fraction w.
    /// 1.0 runs every iteration (the paper's fixed "RANSAC-10k").
    pub confidence: f64,
    /// A correspondence is an inlier when ‖T s − t‖ < this (m).
    pub inlier_dist: f32,
    /// Edge-length checker: every sampled pair must satisfy ℓ_s ≥ s·ℓ_t and ℓ_t ≥ s·ℓ_s.
    pub edge_similarity: Option<f32>,
    /// Distance checker: every sampled correspondence must itself be an inlier of its hypothesis.
    pub distance_check: bool,
}

impl Default for RansacConfig {
    fn default() -> Self {
        Self {
            max_iters: 10_000,
            confidence: 0.999,
            inlier_dist: 0.5,
            edge_similarity: Some(0.8),
            distance_check: true,
        }
    }
}

struct Soa {
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
}

fn soa(p: &[[f32; 3]]) -> Soa {
    Soa {
        x: p.iter().map(|p| p[0]).collect(),
        y: p.iter().map(|p| p[1]).collect(),
        z: p.iter().map(|p| p[2]).collect(),
    }
}

/// Inlier count and summed squared residual of the inliers under `t` (vectorisable f32 loop).
fn evaluate(t: &Iso3, s: &Soa, d: &Soa, thr2: f32) -> (usize, f64) {
    let m = t.to_homogeneous().cast::<f32>();
    let (r00, r01, r02, r10, r11, r12, r20, r21, r22) = (
        m[(0, 0)],
        m[(0, 1)],
        m[(0, 2)],
        m[(1, 0)],
        m[(1, 1)],
        m[(1, 2)],
        m[(2, 0)],
        m[(2, 1)],
        m[(2, 2)],
    );
    let (tx, ty, tz) = (m[(0, 3)], m[(1, 3)], m[(2, 3)]);
    let n = s.x.len();
    let (sx, sy, sz, dx, dy, dz) = (
        &s.x[..n],
        &s.y[..n],
        &s.z[..n],
        &d.x[..n],
        &d.y[..n],
        &d.z[..n],
    );
    let (mut count, mut sse) = (0u32, 0.0f32);
    for k in 0..n {
        let ex = r00 * sx[k] + r01 * sy[k] + r02 * sz[k] + tx - dx[k];
        let ey = r10 * sx[k] + r11 * sy[k] + r12 * sz[k] + ty - dy[k];
        let ez = r20 * sx[k] + r21 * sy[k] + r22 * sz[k] + tz - dz[k];
        let e2 = ex * ex + ey * ey + ez * ez;
        let inl = e2 < thr2;
        count += inl as u32;
        sse += if inl { e2 } else { 0.0 };
    }
    (count as usize, sse as f64)
}

fn dist(a: &[f32; 3], b: &[f32; 3]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// Twice the triangle area below this fraction of the longest edge squared: too thin to fix a rotation.
const THIN_SAMPLE: f32 = 1e-6;

fn collinear(p: &[[f32; 3]], idx: &[usize; 3]) -> bool {
    let (a, b, c) = (p[idx[0]], p[idx[1]], p[idx[2]]);
    let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
    let v = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
    let cr = [
        u[1] * v[2] - u[2] * v[1],
        u[2] * v[0] - u[0] * v[2],
        u[0] * v[1] - u[1] * v[0],
    ];
    let area2 = cr[0] * cr[0] + cr[1] * cr[1] + cr[2] * cr[2];
    let l2 = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).max(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
    // Written so that NaN also counts as thin.
    area2.partial_cmp(&(THIN_SAMPLE * l2 * l2)) != Some(std::cmp::Ordering::Greater)
}

/// RANSAC over paired correspondences `src[i] ↔ dst[i]`, reproducible for a given `seed`.
pub fn ransac(
    src: &[[f32; 3]],
    dst: &[[f32; 3]],
    cfg: &RansacConfig,
    seed: u64,
) -> Result<RegResult> {
    let t0 = Instant::now();
    let mut best = ransac_hypotheses(src, dst, cfg, seed, 0)?;
    Ok(RegResult {
        ms: t0.elapsed().as_secs_f64() * 1e3,
        ..best.swap_remove(0)
    })
}

/// Plain RANSAC's answer and up to `k` other hypotheses (the best-supported samples that differ
/// from it and from each other, with 3 inliers or more), each refitted on its inliers,
/// best-supported first: for a caller that can judge them by more than the correspondences
/// (the clouds' fit).
pub fn ransac_hypotheses(
    src: &[[f32; 3]],
    dst: &[[f32; 3]],
    cfg: &RansacConfig,
    seed: u64,
    k: usize,
) -> Result<Vec<RegResult>> {
    check_pairs(src, dst)?;
    let n = src.len();
    let pairs = Pairs {
        src,
        dst,
        s: soa(src),
        d: soa(dst),
        thr2: cfg.inlier_dist * cfg.inlier_dist,
    };
    let (best, it) = pairs.best_hypotheses(cfg, seed, k + 1);
    let Some(&(count, _, _)) = best.first() else {
        solvr_core::invalid!(
            "ransac: no hypothesis passed the checkers in {it} iterations ({n} correspondences)"
        );
    };
    if count < 3 {
        solvr_core::invalid!(
            "ransac: the best hypothesis has {count} inliers, at least 3 are needed"
        );
    }
    Ok(best
        .iter()
        .filter(|h| h.0 >= 3)
        .map(|&(count, _, t)| {
            let (target_from_source, inliers) = pairs.refit(&t, count);
            RegResult {
                target_from_source,
                inliers,
                ms: 0.0,
            }
        })
        .collect())
}

/// The correspondences, also as arrays for [`evaluate`], and the squared inlier distance.
struct Pairs<'a> {
    src: &'a [[f32; 3]],
    dst: &'a [[f32; 3]],
    s: Soa,
    d: Soa,
    thr2: f32,
}

impl Pairs<'_> {
    /// The `keep` best (inliers, their squared residual, transform) of the samples that differ
    /// ([`crate::same_pose`] at the inlier distance), best first, and how many
    /// samples were drawn; empty when no sample passed the checkers with an inlier. The early
    /// stop follows the best alone, so `keep` = 1 is plain RANSAC.
    fn best_hypotheses(
        &self,
        cfg: &RansacConfig,
        seed: u64,
        keep: usize,
    ) -> (Vec<(usize, f64, Iso3)>, usize) {
        let n = self.src.len();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut best: Vec<(usize, f64, Iso3)> = Vec::new();
        let mut est_k = cfg.max_iters;
        let mut it = 0;
        let beats = |c: usize, e: f64, o: &(usize, f64, Iso3)| c > o.0 || (c == o.0 && e < o.1);
        while it < est_k.min(cfg.max_iters) {
            it += 1;
            let idx = draw_sample(&mut rng, n);
            let Some(t) = self.checked_hypothesis(&idx, cfg) else {
                continue;
            };
            let (count, sse) = evaluate(&t, &self.s, &self.d, self.thr2);
            if count == 0 {
                continue;
            }
            let new_best = best.first().is_none_or(|b| beats(count, sse, b));
            // A pose near a kept one replaces it when better; another one takes a free place,
            // or the worst's when better (the list is kept best first).
            let slot = match best
                .iter()
                .position(|o| crate::same_pose(&o.2, &t, cfg.inlier_dist))
            {
                Some(i) => Some(i).filter(|&i| beats(count, sse, &best[i])),
                None if best.len() < keep.max(1) => {
                    best.push((count, sse, t));
                    Some(best.len() - 1)
                }
                None => Some(best.len() - 1).filter(|&i| beats(count, sse, &best[i])),
            };
            if let Some(i) = slot {
                best[i] = (count, sse, t);
                best.sort_by(|a, b| b.0.cmp(&a.0).then(a.1.total_cmp(&b.1)));
            }
            if let Some(k) = iterations_needed(count, n, cfg.confidence).filter(|_| new_best) {
                est_k = est_k.min(k);
            }
        }
        (best, it)
    }

    /// The sample's transform, unless a checker rejects the sample or the fit.
    #[inline]
    fn checked_hypothesis(&self, idx: &[usize; 3], cfg: &RansacConfig) -> Option<Iso3> {
        let (src, dst) = (self.src, self.dst);
        if let Some(sim) = cfg.edge_similarity {
            let ok = [(0, 1), (0, 2), (1, 2)].iter().all(|&(a, b)| {
                let ls = dist(&src[idx[a]], &src[idx[b]]);
                let lt = dist(&dst[idx[a]], &dst[idx[b]]);
                ls >= sim * lt && lt >= sim * ls
            });
            if !ok {
                return None;
            }
        }
        if collinear(src, idx) || collinear(dst, idx) {
            return None;
        }
        let t = kabsch_sample(src, dst, idx).ok()?;
        if cfg.distance_check {
            let m = t.to_homogeneous().cast::<f32>();
            let ok = idx.iter().all(|&i| {
                let p = m.transform_point(&nalgebra::Point3::from(src[i]));
                dist(&[p.x, p.y, p.z], &dst[i]) < cfg.inlier_dist
            });
            if !ok {
                return None;
            }
        }
        Some(t)
    }

    /// The least-squares refit of `t` on its inliers when it keeps at least the `count` inliers
    /// of `t`, else `t`; and the inliers of the one returned.
    fn refit(&self, t: &Iso3, count: usize) -> (Iso3, usize) {
        let (src, dst, thr2) = (self.src, self.dst, self.thr2);
        let m = t.to_homogeneous().cast::<f32>();
        let inliers: Vec<usize> = (0..src.len())
            .filter(|&i| {
                let p = m.transform_point(&nalgebra::Point3::from(src[i]));
                let e = [p.x - dst[i][0], p.y - dst[i][1], p.z - dst[i][2]];
                e[0] * e[0] + e[1] * e[1] + e[2] * e[2] < thr2
            })
            .collect();
        // The refit can only fail on a degenerate inlier set; the sample's transform stands then.
        let refit = kabsch_indexed(src, dst, &inliers).unwrap_or(*t);
        let (final_count, _) = evaluate(&refit, &self.s, &self.d, thr2);
        let target_from_source = if final_count >= count { refit } else { *t };
        (target_from_source, final_count.max(count))
    }
}

/// Three distinct indices below `n`, uniformly.
#[inline]
fn draw_sample(rng: &mut ChaCha8Rng, n: usize) -> [usize; 3] {
    let i0 = rng.random_range(0..n);
    let mut i1 = rng.random_range(0..n - 1);
    i1 += (i1 >= i0) as usize;
    let mut i2 = rng.random_range(0..n - 2);
    let (lo, hi) = (i0.min(i1), i0.max(i1));
    i2 += (i2 >= lo) as usize;
    i2 += (i2 >= hi) as usize;
    [i0, i1, i2]
}

/// Open3D's early stop for a hypothesis with `count` of `n` inliers: the iterations that draw an
/// all-inlier sample with probability `confidence`; `None` when it does not stop early.
#[inline]
fn iterations_needed(count: usize, n: usize, confidence: f64) -> Option<usize> {
    if confidence < 1.0 {
        let w = count as f64 / n as f64;
        let k = (1.0 - confidence).ln() / (1.0 - w * w * w).ln();
        if k.is_finite() && k >= 0.0 {
            return Some(k.ceil() as usize);
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The decoy of `synth::decoy_pairs` wins plain RANSAC; the true pose is among the others,
    /// and the first hypothesis is plain RANSAC's answer.
    #[test]
    fn the_hypotheses_keep_a_pose_the_correspondences_outvote() {
        let cfg = RansacConfig {
            inlier_dist: 1.0,
            ..RansacConfig::default()
        };
        crate::synth::check_decoy_traps(
            |p| ransac(&p.src, &p.dst, &cfg, 7).unwrap(),
            |p| ransac_hypotheses(&p.src, &p.dst, &cfg, 7, 5).unwrap(),
        );
    }

    #[test]
    fn sampling_draws_three_distinct_indices_and_errors_are_values() {
        let c = RansacConfig::default();
        let p = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        // n = 3: every sample is the whole set; a wrong draw would be collinear/degenerate.
        let r = ransac(&p, &p, &c, 1).unwrap();
        assert_eq!(r.inliers, 3);
        assert!(ransac(&p[..2], &p[..2], &c, 1).is_err());
        assert!(ransac(&p, &p[..2], &c, 1).is_err());
        let line: Vec<[f32; 3]> = (0..10).map(|i| [i as f32, 0.0, 0.0]).collect();
        assert!(ransac(&line, &line, &c, 1).is_err());
        let mut nan = p;
        nan[0][2] = f32::NAN;
        assert!(ransac(&nan, &p, &c, 1).is_err());
    }
}
