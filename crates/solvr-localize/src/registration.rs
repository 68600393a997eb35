//! register and verify: a query place against a map entry, by the method the localiser was
//! configured with, and the one test of a registered pose whatever the method.

use crate::agreement::Agreement;
use crate::describer::Place;
use serde::{Deserialize, Serialize};
use solvr_core::{Iso3, Result};
use solvr_place::{DescriptorKind, KeypointsRef};
use solvr_reg::{RegResult, Solver, Verdict, VerifyConfig};
use std::borrow::Cow;
use std::time::Instant;

/// The registration a localiser runs: solvr-reg's methods on the map's stored keypoints.
pub use solvr_reg::Method;

/// The most candidates a localiser registers.
pub const MAX_CANDIDATES: usize = 100;

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default)]
pub struct RegistrationConfig {
    /// How many of the nearest map entries by descriptor are registered and verified; the
    /// answer is the one whose registered pose fits best (1: the top-1 alone, the paper's
    /// pipeline). The descriptor shortlists, geometry chooses: on simulated towns 101, 102,
    /// 201 and 202 (csm, committed weights, 143 queries) 1 / 5 / 10 / 25 candidates gave 29 /
    /// 59 / 69 / 88 correct results, none of them wrong once verified along the run
    /// (docs/DESIGN.md, retrieval).
    pub candidates: usize,
    /// The method and its settings; mutual matching is on by default, as FPFH's one-way
    /// matches are mostly outliers across modalities.
    #[serde(flatten)]
    pub solver: Solver,
    /// How learned keypoints are paired and scored, where FPFH's follow `solver`.
    pub learned: LearnedMatching,
    /// How a registered pose is judged: the same test whatever the method produced it.
    pub verify: VerifyConfig,
    /// How many estimates along the run must agree with a pose for it to be accepted.
    pub agreement: Agreement,
}

impl Default for RegistrationConfig {
    fn default() -> Self {
        Self {
            candidates: 25,
            solver: Solver::default(),
            learned: LearnedMatching::default(),
            verify: VerifyConfig::default(),
            agreement: Agreement::default(),
        }
    }
}

/// The correspondence rule and consistency scale of learned keypoints. A stereo submap's
/// learned keypoints miss their LiDAR partners more often, and by more, than FPFH's miss theirs
/// between two scans: on the selection towns (201, 202, 301, 302; 4,344 cross-modal
/// Comprehensive pairs, committed weights) each keypoint with its nearest both ways at d_thr 1 m
/// registers 36.8 % of the pairs against 27.5 % for mutual matches at 0.5 m, while FPFH loses
/// with the both-ways rule (0.1 against 0.3 %; docs/DESIGN.md, stage 5).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LearnedMatching {
    /// Each keypoint paired with its this many nearest on the other side, both ways
    /// ([`solvr_reg::knn_correspondences`]); 0: the solver's rule (`mutual`).
    pub neighbours: usize,
    /// The distance scale of learned keypoints' matches, m: spectral matching's
    /// length-consistency d_thr, and RANSAC's inlier distance so the baseline has the same.
    pub d_thr: f32,
    /// The solver's answer and up to this many other hypotheses (spectral matching's seeds,
    /// RANSAC's runners-up) are judged by the fit of the query's structure on the map entry's,
    /// the verification's measure; 0: the solver's answer alone. The correspondences of a
    /// street often support a pose shifted along it as well as the true one (docs/DESIGN.md,
    /// stage 5).
    pub hypotheses: usize,
}

impl Default for LearnedMatching {
    fn default() -> Self {
        Self {
            neighbours: 1,
            d_thr: 1.0,
            hypotheses: 10,
        }
    }
}

impl RegistrationConfig {
    /// The solver for keypoints of `kind`: `solver`, with `learned`'s rule for learned ones.
    pub fn solver_for(&self, kind: DescriptorKind) -> Cow<'_, Solver> {
        if kind != DescriptorKind::Learned {
            return Cow::Borrowed(&self.solver);
        }
        let mut s = self.solver.clone();
        if self.learned.neighbours > 0 {
            s.neighbours = Some(self.learned.neighbours);
        }
        s.spectral.d_thr = self.learned.d_thr;
        s.ransac.inlier_dist = self.learned.d_thr;
        // The seeds' cap bounds FPFH's thousands of matches; learned ones are at most twice the
        // keypoint count, and above the cap the alternatives would silently vanish.
        s.spectral.seed_max_n = usize::MAX;
        Cow::Owned(s)
    }

    /// These settings with the solver's answer alone, no alternatives judged by the fit: the
    /// evidence that ranks candidate places. Each candidate's best fit over eleven poses would
    /// favour wrong places, whose fit the choice raises more than a right place's (sixteen
    /// towns: 242 correct answers against 299 when candidates were ranked so); the chosen
    /// place's pose then comes from `register` with the alternatives.
    pub fn answer_only(&self) -> Cow<'_, Self> {
        if self.learned.hypotheses == 0 {
            return Cow::Borrowed(self);
        }
        let mut plain = self.clone();
        plain.learned.hypotheses = 0;
        Cow::Owned(plain)
    }

    /// How many retrievals are registered: `candidates` within 1..=`MAX_CANDIDATES`.
    pub fn shortlist(&self) -> usize {
        self.candidates.clamp(1, MAX_CANDIDATES)
    }

    /// The answer among registered candidates, in rank order, each with the fit of its pose
    /// (`None`: registration failed, which fits worse than any pose): the best fit, the earlier
    /// rank on a tie. `localize` and the evaluation choose by this one rule.
    pub fn best_fitting<T>(
        candidates: impl IntoIterator<Item = T>,
        fit: impl Fn(&T) -> Option<f64>,
    ) -> Option<T> {
        let score = |c: &T| fit(c).unwrap_or(-1.0);
        candidates
            .into_iter()
            .reduce(|best, c| if score(&c) > score(&best) { c } else { best })
    }

    /// The default settings with `method`.
    pub fn with_method(method: Method) -> Self {
        Self {
            solver: Solver {
                method,
                ..Solver::default()
            },
            ..Self::default()
        }
    }
}

impl RegistrationConfig {
    /// `target_from_source` of a query place and a map entry (its keypoints, described as
    /// `kind`, and structure points): from descriptor correspondences (docs/DESIGN.md, stage 5),
    /// or by correlative matching.
    pub fn register(
        &self,
        kind: DescriptorKind,
        source: &Place,
        target: KeypointsRef<'_>,
        target_structure: &[[f32; 3]],
    ) -> Result<RegResult> {
        let t = Instant::now();
        let solver = self.solver_for(kind);
        if solver.method == Method::Csm {
            return solvr_reg::csm(&source.structure, target_structure, &solver.csm);
        }
        let s = source.keypoints.view();
        let pairs = solver.pairs(s, target);
        let (a, b) = solvr_reg::paired_points(s, target, &pairs);
        let mut r = match self.learned.hypotheses {
            k if kind == DescriptorKind::Learned && k > 0 => {
                let hypotheses = solver.hypotheses(&a, &b, k)?;
                let fit = solvr_reg::FitTarget::new(target_structure, &self.verify);
                Self::best_fitting(hypotheses, |h| {
                    Some(fit.fit(&source.structure, &h.target_from_source))
                })
                .expect("a solver gives at least one hypothesis or an error")
            }
            _ => solver.solve_pairs(&a, &b)?,
        };
        // Correspondence search is part of registration time, as in the paper's figure.
        r.ms = t.elapsed().as_secs_f64() * 1e3;
        Ok(r)
    }

    /// verify: the fit of the query's structure on the map entry's under an estimated
    /// `target_from_source`.
    pub fn verdict(
        &self,
        source: &Place,
        target_structure: &[[f32; 3]],
        target_from_source: &Iso3,
    ) -> Verdict {
        solvr_reg::verify(
            &source.structure,
            target_structure,
            target_from_source,
            &self.verify,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn learned_keypoints_are_matched_by_their_own_rule() {
        let reg = RegistrationConfig::default();
        let fpfh = reg.solver_for(DescriptorKind::ScanContext);
        assert_eq!(*fpfh, Solver::default());
        assert!(fpfh.mutual && fpfh.neighbours.is_none());
        let learned = reg.solver_for(DescriptorKind::Learned);
        assert_eq!(learned.neighbours, Some(1));
        assert_eq!(learned.spectral.d_thr, 1.0);
        assert_eq!(learned.ransac.inlier_dist, 1.0);
        assert_eq!(learned.method, reg.solver.method);
        // neighbours = 0 gives learned keypoints the solver's rule back, at their own scale and
        // without the seeds' cap, which is FPFH's.
        let back = RegistrationConfig {
            learned: LearnedMatching {
                neighbours: 0,
                d_thr: 0.5,
                hypotheses: 0,
            },
            ..RegistrationConfig::default()
        };
        let mut own = back.solver.clone();
        own.spectral.seed_max_n = usize::MAX;
        assert_eq!(*back.solver_for(DescriptorKind::Learned), own);
    }

    /// A place whose keypoints pair one to one (one-hot descriptors) as `pairs` does, with a
    /// random structure seen by both sides under the true pose.
    fn decoy_places(pairs: &solvr_reg::synth::SynthPairs, seed: u64) -> (Place, Place) {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let structure: Vec<[f32; 3]> = (0..1500)
            .map(|_| {
                [
                    rng.random_range(-30.0..30.0),
                    rng.random_range(-30.0..30.0),
                    rng.random_range(-1.0..3.0),
                ]
            })
            .collect();
        let m = pairs.target_from_source.to_homogeneous().cast::<f32>();
        let seen = structure
            .iter()
            .map(|p| {
                let q = m.transform_point(&nalgebra::Point3::from(*p));
                [q.x, q.y, q.z]
            })
            .collect();
        let n = pairs.src.len();
        let one_hot: Vec<f32> = (0..n * n).map(|k| (k / n == k % n) as u8 as f32).collect();
        let place = |xyz: &[[f32; 3]], structure| Place {
            query: solvr_place::Query {
                global: Vec::new(),
                scancontext: None,
            },
            keypoints: solvr_reg::Keypoints {
                xyz: xyz.to_vec(),
                desc: one_hot.clone(),
                dim: n,
                sigma: None,
            },
            structure,
        };
        (place(&pairs.src, structure), place(&pairs.dst, seen))
    }

    fn learned_pose(reg: &RegistrationConfig, query: &Place, entry: &Place) -> Iso3 {
        let r = reg.register(
            DescriptorKind::Learned,
            query,
            entry.keypoints.view(),
            &entry.structure,
        );
        r.unwrap().target_from_source
    }

    #[test]
    fn alternatives_are_judged_however_many_keypoints_match() {
        use rand::SeedableRng;
        // 320 matches, past the seeds' cap for FPFH (256): 8 true, 12 shifted by 6 m, 300 noise.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let pairs = solvr_reg::synth::decoy_pairs(&mut rng, 8, 12, 300, 6.0);
        let (query, entry) = decoy_places(&pairs, 7);
        let reg = RegistrationConfig::with_method(Method::Spectral);
        assert!(pairs.src.len() > reg.solver.spectral.seed_max_n);
        let ok = |t: Iso3| solvr_reg::metrics::success(&t, &pairs.target_from_source);
        assert!(
            !ok(learned_pose(&reg.answer_only(), &query, &entry)),
            "no trap"
        );
        assert!(ok(learned_pose(&reg, &query, &entry)), "the decoy won");
    }

    #[test]
    fn places_are_ranked_by_the_answer_alone() {
        let reg = RegistrationConfig::default();
        assert!(reg.learned.hypotheses > 0);
        let ranking = reg.answer_only();
        assert!(matches!(ranking, Cow::Owned(_)));
        assert_eq!(ranking.learned.hypotheses, 0);
        assert_eq!(ranking.solver, reg.solver);
        assert_eq!(ranking.verify, reg.verify);
        assert_eq!(ranking.candidates, reg.candidates);
        assert!(matches!(ranking.answer_only(), Cow::Borrowed(_)));
    }

    #[test]
    fn the_pose_the_structure_fits_wins_over_the_best_supported() {
        use rand::SeedableRng;
        for trial in 0..5 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(40 + trial);
            let pairs = solvr_reg::synth::decoy_pairs(&mut rng, 8, 12, 60, 6.0);
            let (query, entry) = decoy_places(&pairs, trial);
            for method in [Method::Spectral, Method::Ransac] {
                let pose = |hypotheses| {
                    let mut reg = RegistrationConfig::with_method(method);
                    reg.learned.hypotheses = hypotheses;
                    learned_pose(&reg, &query, &entry)
                };
                let ok = |t: Iso3| solvr_reg::metrics::success(&t, &pairs.target_from_source);
                assert!(!ok(pose(0)), "{method} trial {trial}: no trap");
                assert!(ok(pose(10)), "{method} trial {trial}: the decoy won");
            }
        }
    }
}
