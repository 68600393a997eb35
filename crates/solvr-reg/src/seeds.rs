//! Seeded spectral matching: every correspondence is tried as a seed (docs/DESIGN.md, stage 5).
//!
//! With a handful of inliers (6 of 128 at 95 % outliers) the leading eigenvector of the whole
//! consistency matrix can be taken by a chance clique of outliers, which is as large as the true
//! one. Locally it is not: the leading eigenvector of the consistency matrix restricted to a seed
//! and its consistent neighbours picks the seed's clique, and a weighted fit of that clique is one
//! hypothesis, as in the seeding of SC²-PCR. The hypothesis that the most correspondences agree
//! with (residual below d_thr) is spectral matching's fallback when its global solution is weakly
//! supported; the best-supported distinct ones are the alternatives a caller judges by the clouds'
//! fit (`crate::spectral_hypotheses`), since along a street a shifted pose can gather more
//! correspondences than the true one.

use crate::consistency::{Isa, Soa, values};
use crate::kabsch::weighted_kabsch;
use solvr_core::Iso3;

/// Whether `t` maps p to within `d_thr` of q.
fn agrees(m: &nalgebra::Matrix4<f32>, p: &[f32; 3], q: &[f32; 3], d_thr: f32) -> bool {
    let r = m.transform_point(&nalgebra::Point3::from(*p));
    (r.x - q[0]).powi(2) + (r.y - q[1]).powi(2) + (r.z - q[2]).powi(2) < d_thr * d_thr
}

/// How many correspondences `t` maps to within `d_thr` of their target.
pub(crate) fn support(src: &[[f32; 3]], dst: &[[f32; 3]], t: &Iso3, d_thr: f32) -> usize {
    let m = t.to_homogeneous().cast::<f32>();
    src.iter()
        .zip(dst)
        .filter(|(p, q)| agrees(&m, p, q, d_thr))
        .count()
}

/// The best-supported seeded hypothesis, refitted on the correspondences that support it, and
/// that support; `None` when no seed has a clique of 3.
pub(crate) fn best_seeded(src: &[[f32; 3]], dst: &[[f32; 3]], d_thr: f32) -> Option<(Iso3, usize)> {
    best_of(src, dst, &seeded_hypotheses(src, dst, d_thr), d_thr)
}

/// [`best_seeded`] of hypotheses already tried (the first of the best-supported).
pub(crate) fn best_of(
    src: &[[f32; 3]],
    dst: &[[f32; 3]],
    seeded: &[(Iso3, usize)],
    d_thr: f32,
) -> Option<(Iso3, usize)> {
    let best = seeded.iter().reduce(|a, b| if b.1 > a.1 { b } else { a });
    let &(t, _) = best?;
    Some(refit_on_support(src, dst, t, d_thr))
}

/// Every seed's hypothesis and its support, in seed order (first-order consistency).
pub(crate) fn seeded_hypotheses(
    src: &[[f32; 3]],
    dst: &[[f32; 3]],
    d_thr: f32,
) -> Vec<(Iso3, usize)> {
    let n = src.len();
    let (isa, inv_thr2) = (Isa::detect(), 1.0 / (d_thr * d_thr));
    let (all_src, all_dst) = (Soa::new(src), Soa::new(dst));
    let mut out = Vec::new();
    let mut row = vec![0f32; n];
    for s in 0..n {
        // One row of M (the kernel gives the seed m = 1 with itself; M's diagonal is 0).
        values(
            isa,
            src[s],
            dst[s],
            all_src.all(),
            all_dst.all(),
            inv_thr2,
            &mut row,
        );
        row[s] = 0.0;
        let Some(t) = seed_hypothesis(s, &row, src, dst, isa, inv_thr2) else {
            continue;
        };
        out.push((t, support(src, dst, &t, d_thr)));
    }
    out
}

/// The `k` best-supported of the `seeded` hypotheses that differ ([`crate::same_pose`] at d_thr
/// from a better one), each refitted on its support, best first.
pub(crate) fn distinct_hypotheses(
    src: &[[f32; 3]],
    dst: &[[f32; 3]],
    mut seeded: Vec<(Iso3, usize)>,
    d_thr: f32,
    k: usize,
) -> Vec<(Iso3, usize)> {
    seeded.sort_by_key(|h| std::cmp::Reverse(h.1));
    let mut out: Vec<(Iso3, usize)> = Vec::new();
    for (t, _) in seeded {
        if out.len() >= k {
            break;
        }
        let r = refit_on_support(src, dst, t, d_thr);
        if !out.iter().any(|o| crate::same_pose(&o.0, &r.0, d_thr)) {
            out.push(r);
        }
    }
    out
}

/// The weighted fit of the correspondences `idx[a]` whose eigenvector weight `e[a]` is more
/// than half the top one; `None` below 3 of them or when the fit fails.
fn clique_fit(idx: &[usize], e: &[f32], src: &[[f32; 3]], dst: &[[f32; 3]]) -> Option<Iso3> {
    let top = e.iter().copied().fold(0.0, f32::max);
    let clique: Vec<usize> = (0..idx.len()).filter(|&a| e[a] > 0.5 * top).collect();
    if clique.len() < 3 {
        return None;
    }
    let cs: Vec<[f32; 3]> = clique.iter().map(|&a| src[idx[a]]).collect();
    let cd: Vec<[f32; 3]> = clique.iter().map(|&a| dst[idx[a]]).collect();
    let w: Vec<f64> = clique.iter().map(|&a| e[a] as f64).collect();
    weighted_kabsch(&cs, &cd, Some(&w)).ok()
}

/// The weighted fit of seed `s`'s clique: among the seed and its consistent neighbours (`row`
/// is M's row of the seed), those the leading eigenvector of their consistency matrix weighs at
/// more than half its top, weighted by it; `None` below 3 of them or when the fit fails.
fn seed_hypothesis(
    s: usize,
    row: &[f32],
    src: &[[f32; 3]],
    dst: &[[f32; 3]],
    isa: Isa,
    inv_thr2: f32,
) -> Option<Iso3> {
    let mut nb: Vec<usize> = (0..src.len()).filter(|&j| row[j] > 0.0).collect();
    if nb.len() < 2 {
        return None;
    }
    nb.push(s);
    let (ns, nd): (Vec<[f32; 3]>, Vec<[f32; 3]>) = nb.iter().map(|&j| (src[j], dst[j])).unzip();
    let e = leading_eigenvector(&consistency_matrix(&ns, &nd, isa, inv_thr2), nb.len());
    clique_fit(&nb, &e, src, dst)
}

/// The k × k consistency matrix (row-major, zero diagonal) of the k pairs `ns[a] ↔ nd[a]`.
fn consistency_matrix(ns: &[[f32; 3]], nd: &[[f32; 3]], isa: Isa, inv_thr2: f32) -> Vec<f32> {
    let k = ns.len();
    let (nb_src, nb_dst) = (Soa::new(ns), Soa::new(nd));
    let mut m = vec![0f32; k * k];
    for a in 0..k {
        values(
            isa,
            ns[a],
            nd[a],
            nb_src.all(),
            nb_dst.all(),
            inv_thr2,
            &mut m[a * k..(a + 1) * k],
        );
        m[a * k + a] = 0.0;
    }
    m
}

/// Ten power iterations on the k × k matrix `m` from ones (as the global method does).
fn leading_eigenvector(m: &[f32], k: usize) -> Vec<f32> {
    let mut e = vec![1f32; k];
    for _ in 0..10 {
        let next: Vec<f32> = (0..k)
            .map(|a| {
                m[a * k..(a + 1) * k]
                    .iter()
                    .zip(&e)
                    .map(|(x, y)| x * y)
                    .sum()
            })
            .collect();
        let norm = next.iter().map(|v| v * v).sum::<f32>().sqrt();
        if norm <= 0.0 {
            break;
        }
        e = next.into_iter().map(|v| v / norm).collect();
    }
    e
}

/// `t` refitted on every correspondence it explains (`t` itself when that fit fails), and the
/// refit's support.
fn refit_on_support(src: &[[f32; 3]], dst: &[[f32; 3]], t: Iso3, d_thr: f32) -> (Iso3, usize) {
    let m = t.to_homogeneous().cast::<f32>();
    let (is, id): (Vec<[f32; 3]>, Vec<[f32; 3]>) = src
        .iter()
        .zip(dst)
        .filter(|(p, q)| agrees(&m, p, q, d_thr))
        .map(|(p, q)| (*p, *q))
        .unzip();
    let refit = weighted_kabsch(&is, &id, None).unwrap_or(t);
    let count = support(src, dst, &refit, d_thr);
    (refit, count)
}

#[cfg(test)]
mod tests {
    use crate::spectral::{SpectralConfig, spectral};
    use crate::synth::synth_pairs;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// 8 true correspondences, 12 under a pose 6 m off along a street, 80 outliers: spectral
    /// matching answers the decoy, and the true pose is among its other hypotheses.
    #[test]
    fn the_hypotheses_keep_a_pose_the_correspondences_outvote() {
        let cfg = SpectralConfig::default();
        crate::synth::check_decoy_traps(
            |p| spectral(&p.src, &p.dst, &cfg).unwrap(),
            |p| crate::spectral::spectral_hypotheses(&p.src, &p.dst, &cfg, 5).unwrap(),
        );
    }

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
