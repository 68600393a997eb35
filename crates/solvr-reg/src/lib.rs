//! Registration of two point sets (docs/DESIGN.md, stage 5): descriptor correspondences, spectral matching with a
//! weighted least-squares fit (the paper's method), a RANSAC baseline that behaves like Open3D's,
//! handcrafted FPFH features so the pipeline runs before a network is trained, correlative scan
//! matching (a correspondence-free search over yaw and xy, for cross-modal pairs where descriptor
//! matches fail), ICP refinement and the registration metrics.
//!
//! Every solver returns an error value, never a NaN transform, for degenerate input (fewer than 3
//! usable correspondences, collinear or identical points, non-finite coordinates, unequal lengths).

mod consistency;
pub mod corr;
pub mod csm;
pub mod fpfh;
mod grid;
pub mod icp;
pub mod kabsch;
pub mod metrics;
pub mod pipeline;
pub mod ransac;
mod seeds;
pub mod spectral;
mod spfh;
pub mod synth;
pub mod verify;

pub use corr::{correspondences, knn_correspondences, paired_points, top_n_by_saliency};
pub use csm::{CsmConfig, csm, structure_points};
pub use kabsch::weighted_kabsch;
pub use solvr_core::{Keypoints, KeypointsRef};

pub use ransac::{RansacConfig, ransac, ransac_hypotheses};
pub use spectral::{SpectralConfig, power_iteration, spectral, spectral_hypotheses};
pub use verify::{FitTarget, Verdict, VerifyConfig, verify};

use solvr_core::Iso3;

/// The outcome of one registration: the transform mapping source points into the target frame,
/// how many correspondences support it and how long the solve took.
#[derive(Clone, Debug)]
pub struct RegResult {
    pub target_from_source: Iso3,
    pub inliers: usize,
    pub ms: f64,
}

/// Refuses input that would make a solver produce NaN or index out of bounds.
pub(crate) fn check_pairs(src: &[[f32; 3]], dst: &[[f32; 3]]) -> solvr_core::Result<()> {
    if src.len() != dst.len() {
        solvr_core::invalid!(
            "registration: {} source points but {} target points (they must be paired)",
            src.len(),
            dst.len()
        );
    }
    if src.len() < 3 {
        solvr_core::invalid!(
            "registration: {} correspondences, at least 3 are needed",
            src.len()
        );
    }
    for (i, (a, b)) in src.iter().zip(dst).enumerate() {
        if !a.iter().chain(b).all(|v| v.is_finite()) {
            solvr_core::invalid!("registration: correspondence {i} has a non-finite coordinate");
        }
    }
    Ok(())
}
pub use pipeline::{Method, PipelineConfig, PipelineStats, Solver, register_clouds};

/// Two poses a solver would not offer as alternatives to each other: within `dist` (m) in
/// translation and 2° in rotation.
pub(crate) fn same_pose(a: &Iso3, b: &Iso3, dist: f32) -> bool {
    (a.translation.vector - b.translation.vector).norm() < dist as f64
        && a.rotation.angle_to(&b.rotation) < 2f64.to_radians()
}
