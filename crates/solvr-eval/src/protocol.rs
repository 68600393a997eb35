//! The evaluation protocol of docs/DESIGN.md, stage 6 as pure functions over positions, rankings and registration
//! results, so that each rule can be checked on hand-computed cases.

use serde::Serialize;
use solvr_core::Iso3;
use std::borrow::Borrow;

/// docs/DESIGN.md, stage 5: a registration succeeds with RRE ≤ 5° and RTE ≤ 2 m.
pub const SUCCESS_RRE_DEG: f64 = 5.0;
pub const SUCCESS_RTE_M: f64 = 2.0;

pub use solvr_core::ground::Geometry;

/// Recall@1..N at one radius.
#[derive(Clone, Debug, Serialize)]
pub struct Recall {
    pub radius_m: f64,
    /// Queries with at least one map scan within the radius (the others are not evaluated).
    pub evaluated: usize,
    /// `at[n-1]` = Recall@n; `None` when no query was evaluated.
    pub at: Vec<Option<f64>>,
}

impl Recall {
    pub fn at_n(&self, n: usize) -> Option<f64> {
        self.at.get(n.checked_sub(1)?).copied().flatten()
    }
}

/// Recall@n for n = 1..=max_n: the fraction of evaluated queries for which at least one of the
/// first n retrieved entries lies within `radius_m`. `ranked[q]` is the retrieval order of query q.
pub fn recall(geo: &Geometry, ranked: &[Vec<usize>], radius_m: f64, max_n: usize) -> Recall {
    let mut hits = vec![0usize; max_n];
    let mut evaluated = 0;
    for (q, r) in ranked.iter().enumerate() {
        if geo.within(q, radius_m).is_empty() {
            continue;
        }
        evaluated += 1;
        if let Some(first) = r.iter().position(|&j| geo.distance(q, j) <= radius_m) {
            for h in hits.iter_mut().skip(first) {
                *h += 1;
            }
        }
    }
    Recall {
        radius_m,
        evaluated,
        at: hits
            .into_iter()
            .map(|h| (evaluated > 0).then(|| h as f64 / evaluated as f64))
            .collect(),
    }
}

/// Recall@1 of a retrieval that picks a map scan at random: the mean, over evaluated queries, of
/// the fraction of the map within `radius_m`. The bar any descriptor must clear.
pub fn chance_recall_at_1(geo: &Geometry, radius_m: f64) -> Option<f64> {
    let n = geo.db_xyz.len();
    let fr: Vec<f64> = (0..geo.query_xyz.len())
        .map(|q| geo.within(q, radius_m).len())
        .filter(|&k| k > 0)
        .map(|k| k as f64 / n as f64)
        .collect();
    (!fr.is_empty()).then(|| fr.iter().sum::<f64>() / fr.len() as f64)
}

/// Top-1 setup: (query, its top-1 scan) for queries whose top-1 retrieval is within `radius_m`.
pub fn top1_pairs(geo: &Geometry, ranked: &[Vec<usize>], radius_m: f64) -> Vec<(usize, usize)> {
    ranked
        .iter()
        .enumerate()
        .filter_map(|(q, r)| {
            let j = *r.first()?;
            (geo.distance(q, j) <= radius_m).then_some((q, j))
        })
        .collect()
}

/// Comprehensive setup: every (query, scan) pair within `radius_m`, whatever was retrieved.
pub fn comprehensive_pairs(geo: &Geometry, radius_m: f64) -> Vec<(usize, usize)> {
    (0..geo.query_xyz.len())
        .flat_map(|q| geo.within(q, radius_m).into_iter().map(move |j| (q, j)))
        .collect()
}

/// One registration of a query to a map scan, scored against ground truth.
#[derive(Clone, Debug, Serialize)]
pub struct PairResult {
    pub query: usize,
    pub db: usize,
    pub distance_m: f64,
    pub rre_deg: f64,
    pub rte_m: f64,
    pub success: bool,
    pub inliers: usize,
    pub ms: f64,
    /// The registration returned an error (too few correspondences, degenerate); it is scored as
    /// the identity estimate, so it counts as a failure with the full ground-truth offset as error.
    pub failed: bool,
    /// Verification's fit of the registered pose (`None` when registration failed; set for
    /// each query's top-1 only).
    pub confidence: Option<f64>,
    /// Verification accepted the pose: it fits, and (for a query's top-1) it agrees with a
    /// neighbouring query's estimate carried over by the trajectory.
    pub localized: bool,
    /// The estimate has the support verification asks for along the run (set for each query's
    /// top-1 only).
    pub agrees: bool,
    /// The queries near it along the run whose estimates, carried over by the trajectory, agree
    /// with this one (each query's top-1 only).
    pub agreeing: Vec<usize>,
    /// The map scan's place in the query's descriptor ranking (0: the top-1); set for each
    /// query's answer, the best-fitting of its registered candidates.
    pub rank: usize,
    /// The estimated `velo_db_from_vvelo`.
    #[serde(skip)]
    pub estimate: Option<Iso3>,
}

/// RRE and RTE of an estimate against the ground truth (solvr-core's, one definition).
pub use solvr_core::se3::pose_error;

/// The success rule: RRE ≤ 5° and RTE ≤ 2 m.
pub fn is_success(rre_deg: f64, rte_m: f64) -> bool {
    rre_deg <= SUCCESS_RRE_DEG && rte_m <= SUCCESS_RTE_M
}

/// Scores `est` against `gt` (both `velo_j_from_vvelo`).
pub fn score(
    query: usize,
    db: usize,
    distance_m: f64,
    est: Option<(&Iso3, usize, f64)>,
    gt: &Iso3,
) -> PairResult {
    let id = Iso3::identity();
    let (e, inliers, ms) = est.unwrap_or((&id, 0, 0.0));
    let (rre_deg, rte_m) = pose_error(e, gt);
    PairResult {
        query,
        db,
        distance_m,
        rre_deg,
        rte_m,
        success: est.is_some() && is_success(rre_deg, rte_m),
        inliers,
        ms,
        failed: est.is_none(),
        confidence: None,
        localized: false,
        agrees: false,
        agreeing: Vec::new(),
        rank: 0,
        estimate: est.map(|e| *e.0),
    }
}

/// Localisation as a robot meets it: each query registered to its top-1 retrieval, near or not,
/// and judged by verification. A result is correct when it meets the success rule against the
/// ground truth.
#[derive(Clone, Debug, Default, Serialize)]
pub struct AcceptanceSummary {
    /// Queries localised (those with a top-1).
    pub queries: usize,
    pub correct: usize,
    pub accepted: usize,
    pub accepted_wrong: usize,
    /// Share of the accepted results that are wrong (the figure that must be 0).
    pub wrong_acceptance: Option<f64>,
    /// Share of the correct results that are accepted.
    pub correct_acceptance: Option<f64>,
}

pub fn acceptance_summary(pairs: &[PairResult]) -> AcceptanceSummary {
    let count = |f: &dyn Fn(&PairResult) -> bool| pairs.iter().filter(|p| f(p)).count();
    let correct = count(&|p| p.success);
    let accepted = count(&|p| p.localized);
    let accepted_wrong = count(&|p| p.localized && !p.success);
    let share = |a: usize, b: usize| (b > 0).then(|| a as f64 / b as f64);
    AcceptanceSummary {
        queries: pairs.len(),
        correct,
        accepted,
        accepted_wrong,
        wrong_acceptance: share(accepted_wrong, accepted),
        correct_acceptance: share(accepted - accepted_wrong, correct),
    }
}

/// Accuracy and mean errors of a set of registrations.
#[derive(Clone, Debug, Default, Serialize)]
pub struct RegSummary {
    pub pairs: usize,
    pub successes: usize,
    pub acc: Option<f64>,
    pub rre_deg: Option<f64>,
    pub rte_m: Option<f64>,
    pub ms: Option<f64>,
}

fn mean(v: impl Iterator<Item = f64>) -> Option<f64> {
    let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    (n > 0).then(|| s / n as f64)
}

/// Over owned pairs or borrowed ones, so a subset is summarised without copying it.
fn summarise<P: Borrow<PairResult>>(pairs: &[P], errors_over_successes_only: bool) -> RegSummary {
    let pairs = || pairs.iter().map(Borrow::borrow);
    let successes = pairs().filter(|p| p.success).count();
    let pick = |p: &&PairResult| !errors_over_successes_only || p.success;
    let n = pairs().len();
    RegSummary {
        pairs: n,
        successes,
        acc: (n > 0).then(|| successes as f64 / n as f64),
        rre_deg: mean(pairs().filter(pick).map(|p| p.rre_deg)),
        rte_m: mean(pairs().filter(pick).map(|p| p.rte_m)),
        ms: mean(pairs().filter(|p| !p.failed).map(|p| p.ms)),
    }
}

/// Top-1 setup: accuracy over the registered pairs; RRE and RTE over the successes only.
pub fn top1_summary(pairs: &[PairResult]) -> RegSummary {
    summarise(pairs, true)
}

/// Comprehensive setup: accuracy, RRE and RTE over all pairs, successful or not.
pub fn comprehensive_summary(pairs: &[PairResult]) -> RegSummary {
    summarise(pairs, false)
}

/// The pairs EgoNN's own task registers, and the LiDAR-to-LiDAR rung asks for: up to 10 m
/// apart. The Comprehensive setup reaches 20 m, where few keypoints of two clouds repeat.
pub const NEAR_PAIR_M: f64 = 10.0;

/// [`comprehensive_summary`] of the pairs at most `max_m` apart.
pub fn comprehensive_within(pairs: &[PairResult], max_m: f64) -> RegSummary {
    let near: Vec<&PairResult> = pairs.iter().filter(|p| p.distance_m <= max_m).collect();
    summarise(&near, false)
}

#[derive(Clone, Debug, Serialize)]
pub struct DistanceBin {
    pub lo_m: f64,
    pub hi_m: f64,
    pub pairs: usize,
    pub successes: usize,
    pub acc: Option<f64>,
    pub rre_deg: Option<f64>,
    pub rte_m: Option<f64>,
}

/// Pairs binned by query–scan distance: [0, w), [w, 2w), … up to `max_m` (the last bin closed).
pub fn success_by_distance(pairs: &[PairResult], width_m: f64, max_m: f64) -> Vec<DistanceBin> {
    let n = (max_m / width_m).ceil().max(1.0) as usize;
    (0..n)
        .map(|b| {
            let (lo, hi) = (b as f64 * width_m, (b + 1) as f64 * width_m);
            let inside: Vec<&PairResult> = pairs
                .iter()
                .filter(|p| {
                    p.distance_m >= lo && (p.distance_m < hi || (b == n - 1 && p.distance_m <= hi))
                })
                .collect();
            let s = summarise(&inside, false);
            DistanceBin {
                lo_m: lo,
                hi_m: hi,
                pairs: s.pairs,
                successes: s.successes,
                acc: s.acc,
                rre_deg: s.rre_deg,
                rte_m: s.rte_m,
            }
        })
        .collect()
}

#[cfg(test)]
#[path = "protocol_tests.rs"]
mod tests;
