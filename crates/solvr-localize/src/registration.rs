//! register and verify: a query place against a map entry, by the method the localiser was
//! configured with, and the one test of a registered pose whatever the method.

use crate::agreement::Agreement;
use crate::describer::Place;
use serde::{Deserialize, Serialize};
use solvr_core::{Iso3, Result};
use solvr_place::KeypointsRef;
use solvr_reg::{RegResult, Solver, Verdict, VerifyConfig};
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
            verify: VerifyConfig::default(),
            agreement: Agreement::default(),
        }
    }
}

impl RegistrationConfig {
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
    /// `target_from_source` of a query place and a map entry (its keypoints and structure
    /// points): from descriptor correspondences (docs/DESIGN.md, stage 5), or by correlative matching.
    pub fn register(
        &self,
        source: &Place,
        target: KeypointsRef<'_>,
        target_structure: &[[f32; 3]],
    ) -> Result<RegResult> {
        let t = Instant::now();
        let solver = &self.solver;
        if solver.method == Method::Csm {
            return solvr_reg::csm(&source.structure, target_structure, &solver.csm);
        }
        let s = source.keypoints.view();
        let pairs = solvr_reg::correspondences(s, target, solver.mutual);
        let (a, b) = solvr_reg::paired_points(s, target, &pairs);
        let mut r = solver.solve_pairs(&a, &b)?;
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
