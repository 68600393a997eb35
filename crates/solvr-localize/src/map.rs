//! describe, for the map: the database a localiser retrieves from, built from LiDAR scans.

use crate::describer::Describer;
use solvr_core::Result;
use solvr_io::Sequence;
use solvr_net::Branch;
use solvr_place::{MapDb, MapEntry};
use std::collections::HashSet;

/// Builds the map database from the LiDAR scans of `frames`, skipping scans closer than
/// `min_spacing_m` to the previously kept one (EgoNN's rule) and frames without a scan.
pub fn build_map(
    seq: &dyn Sequence,
    frames: impl IntoIterator<Item = usize>,
    describer: &dyn Describer,
    min_spacing_m: f64,
    progress: &dyn Fn(usize),
) -> Result<MapDb> {
    let sc = describer.scancontext().cloned().unwrap_or_default();
    let mut db = MapDb::new(describer.kind(), seq.name(), &sc);
    let frames: Vec<usize> = frames.into_iter().collect();
    let kept: HashSet<usize> =
        solvr_io::spaced_lidar_frames(seq, frames.iter().copied(), min_spacing_m)
            .into_iter()
            .collect();
    for (k, &i) in frames.iter().enumerate() {
        progress(k);
        if !kept.contains(&i) {
            continue;
        }
        let pose = seq.world_from_velo(i);
        let Some(cloud) = seq.lidar(i)? else { continue };
        let place = describer.place(&cloud, Branch::Lidar)?;
        db.push(MapEntry {
            frame: i,
            timestamp: seq.timestamp(i),
            world_from_velo: pose,
            global: place.query.global,
            scancontext: place.query.scancontext,
            keypoints: place.keypoints,
            structure: place.structure,
        })?;
    }
    Ok(db)
}
