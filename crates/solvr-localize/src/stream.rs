//! depth → fuse: the one composition of a run's stereo frames into complete submaps, so every
//! caller fuses with the same poses, the same overlap of depth and fusion, and the same frame
//! numbering.

use solvr_core::{Calibration, DepthImage, Iso3, Result};
use solvr_io::Sequence;
use solvr_stereo::DepthEstimator;
use solvr_submap::{Submap, SubmapConfig};
use std::ops::Range;

/// The complete submaps of a range of a sequence's frames, with depth from a stereo matcher
/// ([`SubmapStream::from_sequence`]) or given per frame ([`SubmapStream::from_depth`]). Frame
/// indices in the submaps are the sequence's, whatever the range starts at.
pub struct SubmapStream;

impl SubmapStream {
    /// depth → fuse, with each frame's depth from `depth` on the sequence's stereo pair.
    pub fn from_sequence(
        seq: &dyn Sequence,
        frames: Range<usize>,
        depth: &dyn DepthEstimator,
        config: &SubmapConfig,
        progress: &dyn Fn(usize),
    ) -> Result<Vec<Submap>> {
        let calib: Calibration = seq.calib().clone();
        let first = frames.start;
        Self::from_depth(
            seq,
            frames,
            |i| {
                let (l, r) = seq.stereo(first + i)?;
                depth.estimate(&l, &r, &calib)
            },
            config,
            progress,
        )
    }

    /// fuse, with frame i's depth from `depth_of(i)`, i counted from the range's start (a
    /// matcher, or a simulator's exact depth).
    pub fn from_depth(
        seq: &dyn Sequence,
        frames: Range<usize>,
        depth_of: impl Fn(usize) -> Result<DepthImage> + Sync,
        config: &SubmapConfig,
        progress: &dyn Fn(usize),
    ) -> Result<Vec<Submap>> {
        let first = frames.start;
        let n = frames.len();
        let poses: Vec<Iso3> = frames.map(|i| seq.world_from_cam(i)).collect();
        // The next frame's depth is computed while this one is fused.
        let mut subs = solvr_core::pipeline::prefetch(n, depth_of, |next| {
            solvr_submap::build_submaps(next, n, &poses, seq.calib(), config, progress)
        })?;
        for s in &mut subs {
            s.ref_frame += first;
            s.frames = s.frames.start + first..s.frames.end + first;
        }
        Ok(subs)
    }
}
