//! solvr-localize: where a stereo camera is in a LiDAR map, one call into a crate per stage, in
//! the spirit of KISS-ICP's `RegisterFrame`:
//!
//! ```text
//! stereo pairs ──depth (solvr-stereo)──fuse (solvr-submap)──▶ Submap          (SubmapStream)
//! LiDAR scans ──describe (Describer)──▶ MapDb                                 (build_map)
//! Submap ──describe (Describer)──retrieve (solvr-place)──register, verify (solvr-reg)──▶ Localization
//!                                                                             (Localizer::localize)
//! Localizations along a run ──agree with their neighbours──▶ accepted         (agreement)
//! ```
//!
//! Descriptors sit behind [`Describer`]: [`Classical`] (ScanContext + FPFH keypoints) before a
//! trained model exists, [`Learned`] (`solvr_net::Model::describe`) afterwards. Nothing
//! downstream knows which one it got, but the registration's correspondence rule
//! (`RegistrationConfig::learned`).

pub mod agreement;
pub mod describer;
pub mod localizer;
pub mod map;
pub mod registration;
pub mod settings;
pub mod stream;
pub mod timings;

pub use agreement::{Agreement, RunVerdict, agreeing, along_the_run, consensus};
pub use describer::{Classical, Describer, LEARNED_KEYPOINTS, Learned, Place, make_describer};
pub use localizer::{Localization, Localizer};
pub use map::build_map;
pub use registration::{LearnedMatching, MAX_CANDIDATES, Method, RegistrationConfig};
pub use settings::Settings;
pub use stream::{Fusion, SubmapStream};
pub use timings::{StageTime, Timings};
