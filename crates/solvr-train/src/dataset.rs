//! Training sets: submaps (anchors) and LiDAR scans (candidates) with their world poses.

use solvr_core::{Iso3, PointCloud};

/// A cloud in its own (virtual) LiDAR frame and that frame's world pose.
#[derive(Clone, Debug)]
pub struct Place {
    pub cloud: PointCloud,
    pub world_from_frame: Iso3,
}

/// One sequence's anchors (submaps) and candidates (scans); poses share one world frame.
#[derive(Clone, Debug)]
pub struct TrainSet {
    pub name: String,
    pub submaps: Vec<Place>,
    pub scans: Vec<Place>,
}

impl TrainSet {
    pub fn submap_pairs(&self) -> Vec<(&PointCloud, Iso3)> {
        self.submaps
            .iter()
            .map(|p| (&p.cloud, p.world_from_frame))
            .collect()
    }
    pub fn scan_pairs(&self) -> Vec<(&PointCloud, Iso3)> {
        self.scans
            .iter()
            .map(|p| (&p.cloud, p.world_from_frame))
            .collect()
    }
}

/// The training and validation sets a config asks for.
pub fn from_config(cfg: &crate::TrainConfig) -> (Vec<TrainSet>, Vec<TrainSet>) {
    use rayon::prelude::*;
    let build = |seeds: &[u64]| -> Vec<TrainSet> {
        seeds
            .par_iter()
            .map(|s| crate::synthetic::toy_town(*s, &cfg.data.toy))
            .collect()
    };
    (build(&cfg.data.toy_seeds), build(&cfg.data.toy_val_seeds))
}
