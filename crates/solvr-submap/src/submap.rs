//! Partial submaps (the 20 % / 10-frame rule) and complete submaps from a sliding window of
//! partials, in the three modes of the ablation (docs/DESIGN.md, stage 2).
//!
//! Segmentation is the same in every mode: it always runs the occupancy map (rule (b) needs
//! "occupied in S"), so `single`, `naive` and `bayes` submaps share reference frames and frame
//! ranges and the ablation compares like with like.

use crate::config::{Mode, SubmapConfig};
use crate::occupancy::{OccupancyMap, block_of, check_depth, check_pose};
use rayon::prelude::*;
use rustc_hash::FxHashMap;
use solvr_core::{Calibration, DepthImage, Iso3, PointCloud, Result, invalid};
use std::collections::VecDeque;
use std::ops::Range;
use std::time::Instant;

/// A complete submap.
#[derive(Clone, Debug)]
pub struct Submap {
    /// Points in the virtual LiDAR frame of the reference pose (docs/DESIGN.md, Frames).
    pub cloud: PointCloud,
    pub world_from_vvelo: Iso3,
    /// The frame whose camera pose is the reference (the middle frame of the centre partial).
    pub ref_frame: usize,
    /// Every frame fused into it (the union of its window's partials; contiguous).
    pub frames: Range<usize>,
    pub mode: Mode,
}

/// One partial submap as segmented.
#[derive(Clone, Debug, PartialEq)]
pub struct PartialInfo {
    pub frames: Range<usize>,
    pub ref_frame: usize,
    /// Volumetric intersection with the previous partial of the frame that closed this one
    /// (`None` when the end of the sequence closed it).
    pub closing_intersection: Option<f32>,
    /// Occupancy map bytes when it closed.
    pub map_bytes: usize,
}

/// Everything `build_submaps` measured along the way.
#[derive(Clone, Debug, Default)]
pub struct BuildReport {
    pub submaps: Vec<Submap>,
    pub partials: Vec<PartialInfo>,
    /// Per frame: the volumetric intersection with the previous partial (when there was one).
    pub intersections: Vec<Option<f32>>,
    /// Per frame: ms spent integrating it into the occupancy map.
    pub integrate_ms: Vec<f64>,
    /// Per frame: ms of the whole submap stage for it (projection, segmentation, fusion,
    /// accumulation), excluding the depth callback.
    pub frame_ms: Vec<f64>,
    /// Per complete submap: bytes of its fused representation (merged map, voxel sums or cloud).
    pub submap_bytes: Vec<usize>,
    /// Peak bytes held by the live partials' maps at once.
    pub peak_bytes: usize,
}

struct Partial {
    frames: Range<usize>,
    map: OccupancyMap,
    /// Naive mode: world voxel key → (sum of points, count), exact voxel downsampling of the
    /// concatenation once several partials' sums are added.
    sums: FxHashMap<[i32; 3], ([f64; 3], u32)>,
    /// Single mode: each frame's downsampled world cloud, until the partial closes; then only
    /// the reference frame's.
    frame_clouds: Vec<Vec<[f32; 3]>>,
    ref_frame: usize,
    closing_intersection: Option<f32>,
}

impl Partial {
    fn new(start: usize, voxel: f32) -> Self {
        Self {
            frames: start..start,
            map: OccupancyMap::new(voxel),
            sums: FxHashMap::default(),
            frame_clouds: Vec::new(),
            ref_frame: start,
            closing_intersection: None,
        }
    }

    fn close(&mut self, closing_intersection: Option<f32>) {
        let n = self.frames.len();
        self.ref_frame = self.frames.start + n / 2;
        if !self.frame_clouds.is_empty() {
            let keep = std::mem::take(&mut self.frame_clouds[n / 2]);
            self.frame_clouds = vec![keep];
        }
        self.closing_intersection = closing_intersection;
    }

    /// Adds a frame's world points to what `mode` keeps besides the occupancy map.
    fn accumulate(&mut self, world: Vec<[f32; 3]>, mode: Mode, voxel: f32) {
        match mode {
            Mode::Naive => {
                for (p, k) in world
                    .iter()
                    .map(|p| (p, solvr_core::voxel::voxel_key(p, voxel)))
                {
                    let e = self.sums.entry(k).or_insert(([0.0; 3], 0));
                    for a in 0..3 {
                        e.0[a] += p[a] as f64;
                    }
                    e.1 += 1;
                }
            }
            Mode::Single => self
                .frame_clouds
                .push(solvr_core::voxel::voxel_downsample(&PointCloud::new(world), voxel).points),
            Mode::Bayes => {}
        }
    }

    fn info(&self) -> PartialInfo {
        PartialInfo {
            frames: self.frames.clone(),
            ref_frame: self.ref_frame,
            closing_intersection: self.closing_intersection,
            map_bytes: self.map.memory_bytes(),
        }
    }
}

/// The largest odd window ≤ `partials`.
fn largest_odd(partials: usize) -> usize {
    if partials == 0 {
        0
    } else {
        partials - (1 - partials % 2)
    }
}

/// Volumetric intersection of a depth projection with a partial submap: the fraction of the
/// world voxels holding at least one of `points` (each voxel once) that are occupied in `map`.
///
/// The voxels are collected as 512-bit masks per 8³ block, so deduplicating ~300k points costs
/// one hash lookup per run of points in the same block instead of a sort.
pub fn volumetric_intersection(points: &[[f32; 3]], map: &OccupancyMap) -> f32 {
    let voxel = map.voxel();
    let mut blocks: FxHashMap<[i32; 3], [u64; 8]> = FxHashMap::default();
    let parts: Vec<Vec<([i32; 3], [u64; 8])>> = points
        .par_chunks(16_384)
        .map(|chunk| {
            let mut index: FxHashMap<[i32; 3], usize> = FxHashMap::default();
            let mut masks: Vec<([i32; 3], [u64; 8])> = Vec::new();
            let mut last = ([i32::MIN; 3], 0usize);
            for p in chunk {
                let (b, i) = block_of(solvr_core::voxel::voxel_key(p, voxel));
                if b != last.0 {
                    let slot = *index.entry(b).or_insert_with(|| {
                        masks.push((b, [0; 8]));
                        masks.len() - 1
                    });
                    last = (b, slot);
                }
                masks[last.1].1[i / 64] |= 1 << (i % 64);
            }
            masks
        })
        .collect();
    for (b, m) in parts.into_iter().flatten() {
        let e = blocks.entry(b).or_insert([0; 8]);
        for w in 0..8 {
            e[w] |= m[w];
        }
    }
    let (hit, total) = blocks
        .par_iter()
        .map(|(b, m)| {
            let total: u32 = m.iter().map(|w| w.count_ones()).sum();
            let Some(blk) = map.block(b) else {
                return (0, total as usize);
            };
            let mut hit = 0;
            for (w, &bits) in m.iter().enumerate() {
                let mut bits = bits;
                while bits != 0 {
                    let i = 64 * w + bits.trailing_zeros() as usize;
                    hit += blk[i].occupied() as usize;
                    bits &= bits - 1;
                }
            }
            (hit, total as usize)
        })
        .reduce(|| (0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
    if total == 0 {
        return 0.0;
    }
    hit as f32 / total as f32
}

/// The depth projection's points with depth in [near, far], in the world, rows in parallel: at
/// ~300k points per KITTI frame the serial version cost a third of the frame's fusion time.
fn frame_in_world(
    depth: &DepthImage,
    calib: &Calibration,
    world_from_cam: &Iso3,
    near: f32,
    far: f32,
) -> Vec<[f32; 3]> {
    let m = world_from_cam.to_homogeneous();
    let w = depth.width;
    depth
        .depth
        .par_chunks(w.max(1))
        .enumerate()
        .flat_map_iter(|(v, row)| {
            row.iter().enumerate().filter_map(move |(u, &z)| {
                if !(z.is_finite() && z >= near && z <= far) {
                    return None;
                }
                let z = z as f64;
                let p = [
                    (u as f64 - calib.cx) * z / calib.fx,
                    (v as f64 - calib.cy) * z / calib.fy,
                    z,
                ];
                let q = |r: usize| {
                    (m[(r, 0)] * p[0] + m[(r, 1)] * p[1] + m[(r, 2)] * p[2] + m[(r, 3)]) as f32
                };
                Some([q(0), q(1), q(2)])
            })
        })
        .collect()
}

/// Frames in order: the depth of each frame and its camera pose. `progress` is called with the
/// number of frames done.
pub fn build_submaps(
    depth_frames: &mut dyn FnMut(usize) -> Result<DepthImage>,
    n_frames: usize,
    world_from_cam: &[Iso3],
    calib: &Calibration,
    config: &SubmapConfig,
    progress: &dyn Fn(usize),
) -> Result<Vec<Submap>> {
    Ok(build_submaps_report(
        depth_frames,
        n_frames,
        world_from_cam,
        calib,
        config,
        progress,
    )?
    .submaps)
}

/// [`build_submaps`] with the segmentation, timings and memory it measured.
pub fn build_submaps_report(
    depth_frames: &mut dyn FnMut(usize) -> Result<DepthImage>,
    n_frames: usize,
    world_from_cam: &[Iso3],
    calib: &Calibration,
    config: &SubmapConfig,
    progress: &dyn Fn(usize),
) -> Result<BuildReport> {
    check_build(n_frames, world_from_cam, calib, config)?;
    let mut builder = Builder::new(world_from_cam, calib, config);
    for i in 0..n_frames {
        let depth = depth_frames(i)?;
        builder.add_frame(i, &depth)?;
        progress(i + 1);
    }
    builder.finish()
}

/// Refuses a run before any work: bad settings or calibration, more memory than there is, no
/// frames, a frame without a valid pose, or a window longer than the frames can fill.
fn check_build(
    n_frames: usize,
    world_from_cam: &[Iso3],
    calib: &Calibration,
    config: &SubmapConfig,
) -> Result<()> {
    config.validate()?;
    calib.validate()?;
    config.check_memory(
        calib.width * calib.height,
        solvr_core::alloc::available_memory_bytes(),
    )?;
    if n_frames == 0 {
        invalid!("no frames to build submaps from");
    }
    if world_from_cam.len() < n_frames {
        invalid!(
            "{} poses for {n_frames} frames: every frame needs a pose",
            world_from_cam.len()
        );
    }
    for (i, p) in world_from_cam[..n_frames].iter().enumerate() {
        check_pose(p, &format!("frame {i}"))?;
    }
    // Every partial but the last holds at least min_partial_frames frames.
    let max_partials = n_frames.div_ceil(config.min_partial_frames);
    if config.window > max_partials {
        invalid!(
            "window {} is longer than the sequence allows: {n_frames} frames give at most \
             {max_partials} partial submaps of {} frames, so the largest window is {}",
            config.window,
            config.min_partial_frames,
            largest_odd(max_partials)
        );
    }
    Ok(())
}

/// The partial being fused, the window of closed ones and what was measured, frame by frame.
struct Builder<'a> {
    world_from_cam: &'a [Iso3],
    calib: &'a Calibration,
    config: &'a SubmapConfig,
    half: usize,
    need_sigma: bool,
    window: VecDeque<Partial>,
    current: Partial,
    report: BuildReport,
}

impl<'a> Builder<'a> {
    fn new(world_from_cam: &'a [Iso3], calib: &'a Calibration, config: &'a SubmapConfig) -> Self {
        Self {
            world_from_cam,
            calib,
            config,
            half: config.window / 2,
            need_sigma: config.sensor.sigma_source == crate::SigmaSource::Stereo,
            window: VecDeque::new(),
            current: Partial::new(0, config.voxel),
            report: BuildReport::default(),
        }
    }

    /// Segments frame `i` (closing the current partial when the frame does not join it), then
    /// fuses it into the current partial.
    fn add_frame(&mut self, i: usize, depth: &DepthImage) -> Result<()> {
        let t0 = Instant::now();
        let (config, calib) = (self.config, self.calib);
        let what = format!("frame {i}");
        check_depth(depth, calib, &what, self.need_sigma)?;
        let pose = &self.world_from_cam[i];
        let (near, far) = (config.sensor.near, config.sensor.max_depth);
        let world = frame_in_world(depth, calib, pose, near, far);

        let intersection = self
            .window
            .back()
            .map(|prev| volumetric_intersection(&world, &prev.map));
        self.report.intersections.push(intersection);
        let joins = self.current.frames.len() < config.min_partial_frames
            || intersection.is_some_and(|f| f > config.min_intersection);
        if !joins {
            let mut done = std::mem::replace(&mut self.current, Partial::new(i, config.voxel));
            done.close(intersection);
            self.report.partials.push(done.info());
            push_partial(
                &mut self.window,
                done,
                config,
                self.world_from_cam,
                calib,
                self.half,
                &mut self.report,
            )?;
        }

        let t1 = Instant::now();
        // Pose and depth were checked above (poses all at the start, this depth at the top).
        self.current
            .map
            .integrate_checked(depth, pose, calib, &config.sensor);
        self.report
            .integrate_ms
            .push(t1.elapsed().as_secs_f64() * 1e3);
        self.current.accumulate(world, config.mode, config.voxel);
        self.current.frames.end = i + 1;
        let live: usize = self
            .window
            .iter()
            .map(|p| p.map.memory_bytes())
            .sum::<usize>()
            + self.current.map.memory_bytes();
        self.report.peak_bytes = self.report.peak_bytes.max(live);
        self.report.frame_ms.push(t0.elapsed().as_secs_f64() * 1e3);
        Ok(())
    }

    /// Closes the last partial, emits the last submap and refuses a window longer than the
    /// partials.
    fn finish(self) -> Result<BuildReport> {
        let Builder {
            world_from_cam,
            calib,
            config,
            half,
            mut window,
            mut current,
            mut report,
            ..
        } = self;
        current.close(None);
        report.partials.push(current.info());
        let total = report.partials.len();
        push_partial(
            &mut window,
            current,
            config,
            world_from_cam,
            calib,
            half,
            &mut report,
        )?;
        if total < config.window {
            invalid!(
                "window {} is longer than the sequence allows: it gave {total} partial submaps, so the \
                 largest window is {}",
                config.window,
                largest_odd(total)
            );
        }
        Ok(report)
    }
}

/// Adds a closed partial to the sliding window and emits the complete submap centred in it once
/// the window is full.
fn push_partial(
    window: &mut VecDeque<Partial>,
    partial: Partial,
    config: &SubmapConfig,
    world_from_cam: &[Iso3],
    calib: &Calibration,
    half: usize,
    report: &mut BuildReport,
) -> Result<()> {
    // Keep one partial even at window 1: the next one's rule (b) needs its predecessor.
    if window.len() == config.window.max(1) {
        window.pop_front();
    }
    window.push_back(partial);
    if window.len() == config.window {
        let parts: Vec<&Partial> = window.iter().collect();
        let (submap, bytes) = complete(&parts, half, config, world_from_cam, calib)?;
        report.submaps.push(submap);
        report.submap_bytes.push(bytes);
    }
    Ok(())
}

/// Fuses a window of partials into the complete submap of the centre one.
fn complete(
    parts: &[&Partial],
    centre: usize,
    config: &SubmapConfig,
    world_from_cam: &[Iso3],
    calib: &Calibration,
) -> Result<(Submap, usize)> {
    let c = parts[centre];
    let (world_points, bytes) = match config.mode {
        Mode::Bayes => {
            let maps: Vec<&OccupancyMap> = parts.iter().map(|p| &p.map).collect();
            let merged;
            let map = if maps.len() == 1 {
                maps[0]
            } else {
                merged = OccupancyMap::merged(&maps)?;
                &merged
            };
            let pts = if config.surface_only {
                map.surface_centres_min(config.min_hits)
            } else {
                map.occupied_centres_min(config.min_hits)
            };
            (pts, map.memory_bytes())
        }
        Mode::Naive => {
            let mut sums: FxHashMap<[i32; 3], ([f64; 3], u32)> = FxHashMap::default();
            for p in parts {
                for (k, (s, n)) in &p.sums {
                    let e = sums.entry(*k).or_insert(([0.0; 3], 0));
                    for a in 0..3 {
                        e.0[a] += s[a];
                    }
                    e.1 += n;
                }
            }
            let bytes = sums.capacity() * (std::mem::size_of::<([i32; 3], ([f64; 3], u32))>() + 1);
            let mut entries: Vec<_> = sums.into_iter().collect();
            entries.sort_unstable_by_key(|e| e.0);
            let pts = entries
                .iter()
                .map(|(_, (s, n))| {
                    let n = *n as f64;
                    [(s[0] / n) as f32, (s[1] / n) as f32, (s[2] / n) as f32]
                })
                .collect();
            (pts, bytes)
        }
        Mode::Single => {
            let pts = c.frame_clouds.first().cloned().unwrap_or_default();
            let bytes = pts.len() * 12;
            (pts, bytes)
        }
    };
    let world_from_vvelo = world_from_cam[c.ref_frame] * calib.cam_from_velo;
    let cloud = PointCloud::new(world_points)
        .transformed(&world_from_vvelo.inverse())
        .cropped_xy(config.radius);
    let frames = parts[0].frames.start..parts[parts.len() - 1].frames.end;
    Ok((
        Submap {
            cloud,
            world_from_vvelo,
            ref_frame: c.ref_frame,
            frames,
            mode: config.mode,
        },
        bytes,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn volumetric_intersection_counts_each_voxel_once() {
        let mut map = OccupancyMap::new(0.5);
        // Occupied: the voxels of (0.1, 0.1, 0.1) and (-3.2, 7.9, 0.3); free: (1.2, 0, 0).
        map.get_mut_or_insert(map.voxel_key(&[0.1, 0.1, 0.1]))
            .update(2.0);
        map.get_mut_or_insert(map.voxel_key(&[-3.2, 7.9, 0.3]))
            .update(1.0);
        map.get_mut_or_insert(map.voxel_key(&[1.2, 0.0, 0.0]))
            .update(-1.0);
        let mut points = vec![[0.1, 0.1, 0.1]; 500];
        points.extend([
            [0.4, 0.2, 0.3],
            [-3.1, 7.8, 0.4],
            [1.2, 0.1, 0.0],
            [40.0, 0.0, 0.0],
        ]);
        // The 20,000 copies of one more voxel land in several parallel chunks.
        points.extend(vec![[9.9, 9.9, 9.9]; 20_000]);
        // Voxels: the first (occupied, 501 points), the second (occupied), the free one, one in
        // an unallocated block, and the repeated one: 2 of 5.
        assert!((volumetric_intersection(&points, &map) - 0.4).abs() < 1e-6);
        assert_eq!(volumetric_intersection(&[], &map), 0.0);
    }

    #[test]
    fn largest_odd_window() {
        assert_eq!(largest_odd(0), 0);
        assert_eq!(largest_odd(1), 1);
        assert_eq!(largest_odd(4), 3);
        assert_eq!(largest_odd(7), 7);
    }
}
