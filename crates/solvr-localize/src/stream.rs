//! depth → fuse: the one composition of a run's stereo frames into complete submaps, so every
//! caller fuses with the same poses, the same overlap of depth and fusion, and the same frame
//! numbering.

use solvr_core::{Calibration, DepthImage, Iso3, Result};
use solvr_io::Sequence;
use solvr_stereo::DepthEstimator;
use solvr_submap::{BuildReport, Submap, SubmapConfig};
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
        let fusion = Fusion::default();
        Ok(Self::measured(seq, frames, depth_of, config, &fusion, progress)?.submaps)
    }

    /// [`SubmapStream::from_depth`] with what fusion measured (segmentation, timings, memory),
    /// on the poses and with the overlap `fusion` chooses.
    pub fn measured(
        seq: &dyn Sequence,
        frames: Range<usize>,
        depth_of: impl Fn(usize) -> Result<DepthImage> + Sync,
        config: &SubmapConfig,
        fusion: &Fusion,
        progress: &dyn Fn(usize),
    ) -> Result<BuildReport> {
        let first = frames.start;
        let n = frames.len();
        let poses: Vec<Iso3> = match fusion.world_from_cam {
            Some(given) if given.len() < frames.end => solvr_core::invalid!(
                "{}: {} poses given for frames up to {}",
                seq.name(),
                given.len(),
                frames.end
            ),
            Some(given) => given[frames].to_vec(),
            None => frames.map(|i| seq.world_from_cam(i)).collect(),
        };
        let build = |next: &mut dyn FnMut(usize) -> Result<DepthImage>| {
            solvr_submap::build_submaps_report(next, n, &poses, seq.calib(), config, progress)
        };
        let mut report = if fusion.sequential {
            build(&mut |i| depth_of(i))?
        } else {
            // The next frame's depth is computed while this one is fused.
            solvr_core::prefetch(n, depth_of, build)?
        };
        for s in &mut report.submaps {
            s.ref_frame += first;
            s.frames = s.frames.start + first..s.frames.end + first;
        }
        for p in &mut report.partials {
            p.ref_frame += first;
            p.frames = p.frames.start + first..p.frames.end + first;
        }
        Ok(report)
    }
}

/// How [`SubmapStream::measured`] fuses a run.
#[derive(Clone, Copy, Debug, Default)]
pub struct Fusion<'a> {
    /// `world_from_cam` of every frame of the sequence (from another source than the
    /// sequence's own, e.g. odometry); `None`: the sequence's poses.
    pub world_from_cam: Option<&'a [Iso3]>,
    /// Compute a frame's depth only once the previous frame is fused, to time each stage
    /// alone; by default the two overlap.
    pub sequential: bool,
}
