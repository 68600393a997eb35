//! Place recognition: the map database (one versioned safetensors file), exact top-k retrieval by
//! L2 over global descriptors, and ScanContext (Kim & Kim, IROS 2018) as the classical baseline.
//!
//! The protocol (solvr-eval) sees one [`MapDb`] and one [`MapDb::retrieve`] whatever the descriptor
//! kind: learned globals are ranked by L2, ScanContext by ring-key pre-selection and its own
//! column-shift distance.

pub mod db;
pub mod knn;
pub mod scancontext;

pub use db::{DescriberSpec, DescriptorKind, Keypoints, KeypointsRef, MapDb, MapEntry, Query};
pub use knn::{top_k_l2, top_k_l2_batch};
pub use scancontext::{ScanContext, ScanContextConfig};
