//! The LiDAR map of a sequence: its scans moved into the world by their poses.

use crate::Sequence;
use solvr_core::voxel::voxel_downsample;
use solvr_core::{Error, PointCloud, Result};
use std::ops::Range;

/// Scans of `frames` (indices of the sequence) in world coordinates, concatenated, with
/// `voxel` downsampling when given. Frames without a scan are passed over; the count of scans
/// used is returned beside the cloud. `progress` is called with each frame done.
pub fn lidar_map(
    seq: &dyn Sequence,
    frames: Range<usize>,
    voxel: Option<f32>,
    progress: &dyn Fn(usize),
) -> Result<(PointCloud, usize)> {
    if frames.end > seq.len() || frames.start >= frames.end {
        return Err(Error::invalid(format!(
            "{}: frames {}..{} outside 0..{}",
            seq.name(),
            frames.start,
            frames.end,
            seq.len()
        )));
    }
    if let Some(v) = voxel
        && !(v > 0.0 && v.is_finite())
    {
        return Err(Error::invalid(format!(
            "voxel size must be positive, got {v}"
        )));
    }
    let mut map = PointCloud::default();
    let mut used = 0;
    // Downsampling the growing map now and then keeps memory bounded on long sequences.
    let mut since = 0usize;
    for i in frames {
        if let Some(scan) = seq.lidar(i)? {
            let mut world = scan.finite().transformed(&seq.world_from_velo(i));
            if let Some(v) = voxel {
                world = voxel_downsample(&world, v);
            }
            since += world.len();
            map.extend(&world);
            used += 1;
            if let Some(v) = voxel
                && since > 4_000_000
            {
                map = voxel_downsample(&map, v);
                since = 0;
            }
        }
        progress(i);
    }
    if let Some(v) = voxel {
        map = voxel_downsample(&map, v);
    }
    Ok((map, used))
}
