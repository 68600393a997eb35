//! How clean a run's submaps are: precision and completeness of each submap against the LiDAR
//! scans of its own frames (`solvr_submap::metrics`), for the submaps whose frames have scans.

use solvr_core::{Iso3, Result};
use solvr_io::Sequence;
use solvr_submap::metrics::{self, Cleanliness};
use solvr_submap::{Submap, SubmapConfig};

/// A point of a submap is precise, and a scan point covered, within this distance (m).
pub const MATCH_DIST_M: f32 = 0.3;

/// Each submap with LiDAR in its frames, scored against those scans; `world_from_cam` are the
/// poses the submaps were fused with (one per frame of `seq`).
pub fn against_lidar(
    seq: &dyn Sequence,
    submaps: &[Submap],
    world_from_cam: &[Iso3],
    config: &SubmapConfig,
) -> Result<Vec<Cleanliness>> {
    let mut evals = Vec::new();
    for s in submaps {
        let mut scans = Vec::new();
        for j in s.frames.clone().filter(|&j| seq.has_lidar(j)) {
            if let Some(scan) = seq.lidar(j)? {
                scans.push((seq.world_from_velo(j), scan));
            }
        }
        if scans.is_empty() {
            continue;
        }
        evals.push(metrics::against_scans(
            &s.cloud,
            &s.world_from_vvelo,
            &scans,
            &world_from_cam[s.frames.clone()],
            seq.calib(),
            config.sensor.near,
            config.sensor.max_depth,
            config.radius,
            MATCH_DIST_M,
        ));
    }
    Ok(evals)
}

/// The mean of `f` over the scored submaps (`None` when none was scored).
pub fn mean(evals: &[Cleanliness], f: impl Fn(&Cleanliness) -> f64) -> Option<f64> {
    (!evals.is_empty()).then(|| evals.iter().map(f).sum::<f64>() / evals.len() as f64)
}
