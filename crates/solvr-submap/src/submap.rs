//! Partial submaps (the 20 % / 10-frame rule) and complete submaps from a sliding window of
//! partials, in the three modes of the ablation (SPEC §2).
//!
//! Segmentation is the same in every mode: it always runs the occupancy map (rule (b) needs
//! "occupied in S"), so `single`, `naive` and `bayes` submaps share reference frames and frame
//! ranges and the ablation compares like with like.

use crate::config::{Mode, SubmapConfig};
use crate::occupancy::{OccupancyMap, check_depth, check_pose};
use rayon::prelude::*;
use rustc_hash::FxHashMap;
use solvr_core::{Calibration, DepthImage, Iso3, PointCloud, Result, invalid};
use std::collections::VecDeque;
use std::ops::Range;
use std::time::Instant;

/// A complete submap.
#[derive(Clone, Debug)]
pub struct Submap {
    /// Points in the virtual LiDAR frame of the reference pose (SPEC §0).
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

/// Fraction of the world voxels `keys` (each once) that are occupied in `map`.
pub fn volumetric_intersection(keys: &[[i32; 3]], map: &OccupancyMap) -> f32 {
    if keys.is_empty() {
        return 0.0;
    }
    let hit = keys
        .par_iter()
        .filter(|k| map.get(**k).is_some_and(|v| v.occupied()))
        .count();
    hit as f32 / keys.len() as f32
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

/// The voxels the points fall in, each once. Neighbouring pixels mostly share a voxel, so runs
/// are collapsed per chunk first; the rest are sorted as packed 64-bit keys, several times
/// faster than sorting `[i32; 3]` (keys beyond ±2²⁰ voxels take the slow path).
fn unique_voxel_keys(points: &[[f32; 3]], voxel: f32) -> Vec<[i32; 3]> {
    const OFF: i64 = 1 << 20;
    let pack = |k: [i32; 3]| -> Option<u64> {
        let mut out = 0u64;
        for c in k {
            let c = c as i64 + OFF;
            if !(0..2 * OFF).contains(&c) {
                return None;
            }
            out = (out << 21) | c as u64;
        }
        Some(out)
    };
    let unpack = |p: u64| -> [i32; 3] {
        let c = |shift: u32| (((p >> shift) & ((1 << 21) - 1)) as i64 - OFF) as i32;
        [c(42), c(21), c(0)]
    };
    let runs: Vec<[i32; 3]> = points
        .par_chunks(4096)
        .flat_map_iter(|chunk| {
            let mut out: Vec<[i32; 3]> = Vec::with_capacity(chunk.len() / 4);
            for p in chunk {
                let k = solvr_core::voxel::voxel_key(p, voxel);
                if out.last() != Some(&k) {
                    out.push(k);
                }
            }
            out
        })
        .collect();
    let packed: Option<Vec<u64>> = runs.par_iter().map(|k| pack(*k)).collect();
    match packed {
        Some(mut p) => {
            p.par_sort_unstable();
            p.dedup();
            p.into_par_iter().map(unpack).collect()
        }
        None => {
            let mut keys = runs;
            keys.par_sort_unstable();
            keys.dedup();
            keys
        }
    }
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
    config.validate()?;
    calib.validate()?;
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

    let voxel = config.voxel;
    let half = config.window / 2;
    let mut report = BuildReport::default();
    let mut window: VecDeque<Partial> = VecDeque::new();
    let mut current = Partial::new(0, voxel);
    let need_sigma = config.sensor.sigma_source == crate::SigmaSource::Stereo;

    for i in 0..n_frames {
        let depth = depth_frames(i)?;
        let t0 = Instant::now();
        let what = format!("frame {i}");
        check_depth(&depth, calib, &what, need_sigma)?;
        let pose = &world_from_cam[i];
        let (near, far) = (config.sensor.near, config.sensor.max_depth);
        let world = frame_in_world(&depth, calib, pose, near, far);
        let keys = unique_voxel_keys(&world, voxel);

        let intersection = window
            .back()
            .map(|prev| volumetric_intersection(&keys, &prev.map));
        report.intersections.push(intersection);
        let joins = current.frames.len() < config.min_partial_frames
            || intersection.is_some_and(|f| f > config.min_intersection);
        if !joins {
            let mut done = std::mem::replace(&mut current, Partial::new(i, voxel));
            done.close(intersection);
            report.partials.push(done.info());
            push_partial(
                &mut window,
                done,
                config,
                world_from_cam,
                calib,
                half,
                &mut report,
            )?;
        }

        let t1 = Instant::now();
        // Pose and depth were checked above (poses all at the start, this depth at the top).
        current
            .map
            .integrate_checked(&depth, pose, calib, &config.sensor);
        report.integrate_ms.push(t1.elapsed().as_secs_f64() * 1e3);
        match config.mode {
            Mode::Naive => {
                for (p, k) in world
                    .iter()
                    .map(|p| (p, solvr_core::voxel::voxel_key(p, voxel)))
                {
                    let e = current.sums.entry(k).or_insert(([0.0; 3], 0));
                    for a in 0..3 {
                        e.0[a] += p[a] as f64;
                    }
                    e.1 += 1;
                }
            }
            Mode::Single => current
                .frame_clouds
                .push(solvr_core::voxel::voxel_downsample(&PointCloud::new(world), voxel).points),
            Mode::Bayes => {}
        }
        current.frames.end = i + 1;
        let live: usize =
            window.iter().map(|p| p.map.memory_bytes()).sum::<usize>() + current.map.memory_bytes();
        report.peak_bytes = report.peak_bytes.max(live);
        report.frame_ms.push(t0.elapsed().as_secs_f64() * 1e3);
        progress(i + 1);
    }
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
    fn largest_odd_window() {
        assert_eq!(largest_odd(0), 0);
        assert_eq!(largest_odd(1), 1);
        assert_eq!(largest_odd(4), 3);
        assert_eq!(largest_odd(7), 7);
    }
}
