//! solvr-train: training tuples by inlier ratio (two thresholds), the four losses, and the
//! deterministic, resumable trainer of docs/DESIGN.md, learning.
//!
//! - [`inlier`]: the inlier ratio of a (submap, scan) pair and the cached table of a sequence;
//! - [`tuples`]: place-recognition / registration positives and negatives ([`tuples::Thresholds`],
//!   `Thresholds::single` for EgoNN's baseline);
//! - [`losses`]: batch-hard triplet, descriptor, probabilistic chamfer, point-to-point;
//! - [`augment`]: EgoNN's augmentation, seeded; [`submap_noise`]: real data's coverage and
//!   drift given to training submaps; [`adam`]: Adam with L2 decay and exposed moments;
//! - [`lidar_pairs`]: the second scan of a place for the optional LiDAR-pair descriptor loss;
//! - [`trainer::train`]: the loop, [`step`]: one batch's pairs, losses and update,
//!   [`validation`]: deployed-mode recall and memorisation, [`checkpoint`]: atomic per-epoch
//!   state, [`recall`]: Recall@1;
//! - [`sources`]: training sets from simulated towns and KITTI sequences (SGM submaps + scans,
//!   cached); [`synthetic`]: a toy world (not the simulator) for tests and smoke training.

pub mod adam;
pub mod augment;
pub mod checkpoint;
pub mod config;
pub mod dataset;
pub mod inlier;
pub mod lidar_pairs;
pub mod losses;
pub mod recall;
pub mod sources;
pub mod step;
pub mod submap_noise;
pub mod synthetic;
pub mod trainer;
pub mod tuples;
pub mod validation;

pub use config::TrainConfig;
pub use dataset::{PosedCloud, TrainSet};
pub use trainer::{Event, Resume, Summary, train};
