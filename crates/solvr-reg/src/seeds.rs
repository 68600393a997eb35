//! A fallback for spectral matching when very few inliers exist (SPEC §5 extension).
//!
//! With a handful of inliers (6 of 128 at 95 % outliers) the leading eigenvector of the whole
//! consistency matrix can be taken by a chance clique of outliers, which is as large as the true
//! one. Locally it is not: every correspondence is tried as a seed, the leading eigenvector of
//! the consistency matrix restricted to the seed and its consistent neighbours picks the seed's
//! clique, a weighted fit of that clique is one hypothesis, and the hypothesis that the most
//! correspondences agree with (residual below d_thr) wins, as in the seeding of SC²-PCR. It runs
//! only when the global solution is weakly supported and the input is small, so the usual case
//! keeps the plain method's cost.

use crate::kabsch::weighted_kabsch;
use solvr_core::Iso3;

/// m_ij of SPEC §5: max(0, 1 − (‖p_i − p_j‖ − ‖q_i − q_j‖)² / d_thr²).
fn consistency(src: &[[f32; 3]], dst: &[[f32; 3]], i: usize, j: usize, d_thr: f32) -> f32 {
    let d = |a: &[f32; 3], b: &[f32; 3]| {
        ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
    };
    let diff = d(&src[i], &src[j]) - d(&dst[i], &dst[j]);
    (1.0 - diff * diff / (d_thr * d_thr)).max(0.0)
}

/// How many correspondences `t` maps to within `d_thr` of their target.
pub(crate) fn support(src: &[[f32; 3]], dst: &[[f32; 3]], t: &Iso3, d_thr: f32) -> usize {
    let m = t.to_homogeneous().cast::<f32>();
    src.iter()
        .zip(dst)
        .filter(|(p, q)| {
            let r = m.transform_point(&nalgebra::Point3::from(**p));
            (r.x - q[0]).powi(2) + (r.y - q[1]).powi(2) + (r.z - q[2]).powi(2) < d_thr * d_thr
        })
        .count()
}

/// The best-supported seeded hypothesis, refitted on the correspondences that support it, and
/// that support; `None` when no seed has a clique of 3.
pub(crate) fn best_seeded(src: &[[f32; 3]], dst: &[[f32; 3]], d_thr: f32) -> Option<(Iso3, usize)> {
    let n = src.len();
    let mut best: Option<(Iso3, usize)> = None;
    let mut row = vec![0f32; n];
    for s in 0..n {
        for (j, r) in row.iter_mut().enumerate() {
            *r = if j == s {
                0.0
            } else {
                consistency(src, dst, s, j, d_thr)
            };
        }
        let mut nb: Vec<usize> = (0..n).filter(|&j| row[j] > 0.0).collect();
        if nb.len() < 2 {
            continue;
        }
        nb.push(s);
        let k = nb.len();
        let mut m = vec![0f32; k * k];
        for a in 0..k {
            for b in a + 1..k {
                let v = consistency(src, dst, nb[a], nb[b], d_thr);
                m[a * k + b] = v;
                m[b * k + a] = v;
            }
        }
        // Power iteration from ones on the neighbourhood (as the global method does).
        let mut e = vec![1f32; k];
        for _ in 0..10 {
            let next: Vec<f32> = (0..k)
                .map(|a| (0..k).map(|b| m[a * k + b] * e[b]).sum())
                .collect();
            let norm = next.iter().map(|v| v * v).sum::<f32>().sqrt();
            if norm <= 0.0 {
                break;
            }
            e = next.into_iter().map(|v| v / norm).collect();
        }
        let top = e.iter().copied().fold(0.0, f32::max);
        let clique: Vec<usize> = (0..k).filter(|&a| e[a] > 0.5 * top).collect();
        if clique.len() < 3 {
            continue;
        }
        let cs: Vec<[f32; 3]> = clique.iter().map(|&a| src[nb[a]]).collect();
        let cd: Vec<[f32; 3]> = clique.iter().map(|&a| dst[nb[a]]).collect();
        let w: Vec<f64> = clique.iter().map(|&a| e[a] as f64).collect();
        let Ok(t) = weighted_kabsch(&cs, &cd, Some(&w)) else {
            continue;
        };
        let count = support(src, dst, &t, d_thr);
        if best.as_ref().is_none_or(|(_, c)| count > *c) {
            best = Some((t, count));
        }
    }
    let (t, _) = best?;
    // Refit on everything the winner explains.
    let m = t.to_homogeneous().cast::<f32>();
    let (is, id): (Vec<[f32; 3]>, Vec<[f32; 3]>) = src
        .iter()
        .zip(dst)
        .filter(|(p, q)| {
            let r = m.transform_point(&nalgebra::Point3::from(**p));
            (r.x - q[0]).powi(2) + (r.y - q[1]).powi(2) + (r.z - q[2]).powi(2) < d_thr * d_thr
        })
        .map(|(p, q)| (*p, *q))
        .unzip();
    let refit = weighted_kabsch(&is, &id, None).unwrap_or(t);
    let count = support(src, dst, &refit, d_thr);
    Some((refit, count))
}

#[cfg(test)]
mod tests {
    use crate::spectral::{SpectralConfig, spectral};
    use crate::synth::synth_pairs;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// 6 inliers among 128 (95 % outliers): the plain method loses most of these to chance
    /// cliques of outliers (6 of 20 in the speed benchmark); the seeds solve them.
    #[test]
    fn seeds_rescue_six_inliers_in_128() {
        let (mut plain_ok, mut seeded_ok) = (0, 0);
        let plain_cfg = SpectralConfig {
            seed_fallback_below: None,
            ..SpectralConfig::default()
        };
        for trial in 0..20 {
            let mut rng = ChaCha8Rng::seed_from_u64(1000 + trial);
            let p = synth_pairs(&mut rng, 128, 0.95, 0.05);
            let ok = |cfg: &SpectralConfig| {
                spectral(&p.src, &p.dst, cfg).is_ok_and(|r| {
                    crate::metrics::success(&r.target_from_source, &p.target_from_source)
                })
            };
            plain_ok += ok(&plain_cfg) as usize;
            seeded_ok += ok(&SpectralConfig::default()) as usize;
        }
        assert!(
            seeded_ok >= 18,
            "seeded spectral solved only {seeded_ok}/20"
        );
        assert!(
            seeded_ok > plain_ok,
            "seeds {seeded_ok}/20 vs plain {plain_ok}/20"
        );
    }
}
