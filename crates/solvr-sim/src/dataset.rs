//! A whole simulation — town, both runs, both sensors — in process ([`Simulation`]) or written
//! to disk in KITTI odometry layout ([`write_dataset`]):
//!
//! ```text
//! OUT/sequences/00/              the mapping run; 01 the query run
//!     calib.txt times.txt        P0..P3, Tr (= KITTI's cam0_from_velo); 10 Hz
//!     image_0/NNNNNN.png         rectified left grey; image_1 the right
//!     velodyne/NNNNNN.bin        x y z reflectance, float32, LiDAR frame
//!     depth_0/NNNNNN.png         true depth of the left camera: uint16 millimetres, 0 = none
//!                                (sky, or farther than 65.535 m)
//! OUT/poses/00.txt, 01.txt       world_from_cam0, 3×4; world = cam0 of frame 0 of run 00
//! OUT/gt_surface.ply             surfaces near the runs sampled every `surface_spacing` m, world frame
//! OUT/sim.json                   configuration, town statistics, revisit counts, timings
//! ```

use crate::render::{CameraConfig, LidarConfig, StereoFrame, kitti_calibration};
use crate::runs::{Run, RunConfig, Runs, plan_runs, revisit_distances};
use crate::town::Town;
use crate::{TownConfig, geom};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use solvr_core::{Calibration, Error, Iso3, PointCloud, Result, invalid};
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default)]
pub struct SimConfig {
    pub seed: u64,
    pub town: TownConfig,
    pub runs: RunConfig,
    pub lidar: LidarConfig,
    pub camera: CameraConfig,
    pub write_lidar: bool,
    pub write_stereo: bool,
    /// Ground-truth depth PNGs beside the images (only with stereo).
    pub write_depth: bool,
    /// Spacing (m) of the ground-truth surface samples; 0 = do not write them.
    pub surface_spacing: f64,
    /// Surfaces farther than this from every pose (ground plane) are not sampled.
    pub surface_radius: f64,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            seed: 7,
            town: TownConfig::default(),
            runs: RunConfig::default(),
            lidar: LidarConfig::default(),
            camera: CameraConfig::default(),
            write_lidar: true,
            write_stereo: true,
            write_depth: true,
            surface_spacing: 0.2,
            surface_radius: 40.0,
        }
    }
}

impl SimConfig {
    /// A small town for tests, the demo and training: `frames` per run.
    pub fn small(seed: u64, frames: usize) -> SimConfig {
        SimConfig {
            seed,
            town: TownConfig {
                blocks_x: 3,
                blocks_y: 2,
                ..TownConfig::default()
            },
            runs: RunConfig {
                frames_mapping: frames,
                frames_query: frames,
                ..RunConfig::default()
            },
            ..SimConfig::default()
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum RunId {
    Mapping,
    Query,
}

impl RunId {
    pub fn sequence(self) -> &'static str {
        match self {
            RunId::Mapping => "00",
            RunId::Query => "01",
        }
    }
}

/// The sensor-noise keys of one frame.
#[derive(Clone, Copy, Debug)]
pub(crate) struct FrameKeys {
    pub lidar: u64,
    pub stereo: u64,
}

/// The keys of frame `i` of a written dataset's run.
pub(crate) fn dataset_keys(seed: u64, id: RunId, i: usize) -> FrameKeys {
    let lidar = geom::hash64(seed ^ ((id as u64 + 1) << 56) ^ (i as u64).wrapping_mul(0x9E37_79B9));
    FrameKeys {
        lidar,
        stereo: lidar ^ 0xC0FFEE,
    }
}

/// Town + runs + calibration, rendering frames on demand.
pub struct Simulation {
    pub config: SimConfig,
    pub town: Town,
    pub runs: Runs,
    pub calib: Calibration,
}

impl Simulation {
    pub fn new(config: &SimConfig) -> Result<Simulation> {
        let town = Town::generate(config.seed, &config.town);
        let calib = kitti_calibration();
        let runs = plan_runs(&town, &config.runs, &calib.cam_from_velo)?;
        Ok(Simulation {
            config: config.clone(),
            town,
            runs,
            calib,
        })
    }

    pub fn run(&self, id: RunId) -> &Run {
        match id {
            RunId::Mapping => &self.runs.mapping,
            RunId::Query => &self.runs.query,
        }
    }

    /// Left camera pose in the dataset's world frame (as written to `poses/XX.txt`).
    pub fn world_from_cam(&self, id: RunId, i: usize) -> Iso3 {
        self.runs.town_from_world.inverse() * self.run(id).town_from_cam[i]
    }

    pub fn world_from_velo(&self, id: RunId, i: usize) -> Iso3 {
        self.world_from_cam(id, i) * self.calib.cam_from_velo
    }

    fn keys(&self, id: RunId, i: usize) -> FrameKeys {
        dataset_keys(self.config.seed, id, i)
    }

    /// The LiDAR scan of frame `i` (LiDAR frame, intensity = reflectance).
    pub fn lidar(&self, id: RunId, i: usize) -> PointCloud {
        self.town.render_lidar(
            &self.run(id).town_from_velo[i],
            &self.config.lidar,
            self.keys(id, i).lidar,
        )
    }

    /// The stereo pair of frame `i` and the left camera's true depth.
    pub fn stereo(&self, id: RunId, i: usize) -> StereoFrame {
        let p = &self.run(id).town_from_cam[i];
        self.town
            .render_stereo(p, &self.calib, &self.config.camera, self.keys(id, i).stereo)
    }

    /// Distance (m) from a world-frame point to the nearest true surface, if within `max_dist`.
    pub fn surface_distance(&self, p_world: [f64; 3], max_dist: f32) -> Option<f32> {
        let p = self.runs.town_from_world * nalgebra::Point3::from(p_world);
        self.town.surface_distance([p.x, p.y, p.z], max_dist)
    }

    /// Surfaces within `radius` (ground plane) of any pose, sampled every `spacing` metres, in the
    /// world frame; intensity = the material's LiDAR reflectance.
    pub fn surface_samples(&self, spacing: f64, radius: f64) -> PointCloud {
        let poses: Vec<[f64; 2]> = self
            .runs
            .mapping
            .town_from_velo
            .iter()
            .chain(&self.runs.query.town_from_velo)
            .map(|p| [p.translation.x, p.translation.y])
            .collect();
        let cloud = crate::surface::sample(&self.town, spacing, &poses, radius);
        cloud.transformed(&self.runs.town_from_world.inverse())
    }
}

/// What [`write_dataset`] did, with its speed.
#[derive(Clone, Debug, Default, Serialize)]
pub struct SimReport {
    pub out: PathBuf,
    pub frames_mapping: usize,
    pub frames_query: usize,
    pub town: crate::TownStats,
    /// Query frames whose nearest mapping frame is within 0–5 m, 5–20 m, beyond 20 m; and the
    /// query frames within 20 m of a mapping frame driven the other way (heading > 135° apart).
    pub revisits_0_5m: usize,
    pub revisits_5_20m: usize,
    pub novel_over_20m: usize,
    pub reverse_within_20m: usize,
    pub lidar_points_mean: f64,
    pub lidar_fps: f64,
    pub stereo_fps: f64,
    pub surface_points: usize,
    pub seconds: f64,
}

/// Refuses an output folder that cannot be used (`solvr_io::output::check_folder`: a file, not
/// empty unless `force`, not writable), then clears what an earlier simulation wrote there.
pub fn prepare_output(out: &Path, force: bool) -> Result<()> {
    solvr_io::output::check_folder(out, force)?;
    // Only what a previous simulation wrote, so stale frames cannot outlive it.
    for sub in ["sequences/00", "sequences/01", "poses"] {
        let p = out.join(sub);
        if p.exists() {
            std::fs::remove_dir_all(&p).map_err(|e| Error::io(&p, e))?;
        }
    }
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))
}

/// Simulates and writes both runs (layout in the module docs). `progress(done)` is called after
/// each rendered frame (of `frames_mapping + frames_query`). The folder must be empty unless
/// `force`.
pub fn write_dataset(
    out: &Path,
    cfg: &SimConfig,
    force: bool,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<SimReport> {
    if cfg.runs.frames_mapping == 0 {
        invalid!("--frames must be at least 1");
    }
    if !cfg.write_lidar && !cfg.write_stereo {
        invalid!("nothing to write: both the LiDAR and the stereo output are off");
    }
    prepare_output(out, force)?;
    let t0 = Instant::now();
    let sim = Simulation::new(cfg)?;
    let mut report = SimReport {
        out: out.to_path_buf(),
        frames_mapping: sim.runs.mapping.len(),
        frames_query: sim.runs.query.len(),
        town: sim.town.stats.clone(),
        ..SimReport::default()
    };
    count_revisits(&sim.runs, &mut report);
    std::fs::create_dir_all(out.join("poses")).map_err(|e| Error::io(out.join("poses"), e))?;
    let mut tally = RenderTally::default();
    for id in [RunId::Mapping, RunId::Query] {
        if !sim.run(id).is_empty() {
            write_run(out, &sim, id, &mut tally, progress)?;
        }
    }
    let frames = (report.frames_mapping + report.frames_query) as f64;
    if cfg.write_lidar {
        report.lidar_fps = frames / tally.lidar_s.max(1e-9);
        report.lidar_points_mean = tally.points as f64 / frames;
    }
    if cfg.write_stereo {
        report.stereo_fps = frames / tally.stereo_s.max(1e-9);
    }
    if cfg.surface_spacing > 0.0 {
        let surface = sim.surface_samples(cfg.surface_spacing, cfg.surface_radius);
        report.surface_points = surface.len();
        solvr_io::ply::write_ply(&out.join("gt_surface.ply"), &surface, &[])?;
    }
    report.seconds = t0.elapsed().as_secs_f64();
    write_metadata(out, &sim, &report)?;
    Ok(report)
}

fn count_revisits(runs: &Runs, report: &mut SimReport) {
    for (d, dh) in revisit_distances(runs) {
        match d {
            d if d <= 5.0 => report.revisits_0_5m += 1,
            d if d <= 20.0 => report.revisits_5_20m += 1,
            _ => report.novel_over_20m += 1,
        }
        if d <= 20.0 && dh > 135f64.to_radians() {
            report.reverse_within_20m += 1;
        }
    }
}

/// Rendering time, LiDAR points and frames so far, over both runs.
#[derive(Default)]
struct RenderTally {
    lidar_s: f64,
    stereo_s: f64,
    points: usize,
    done: usize,
}

/// One run's sequence folder (calibration, times, frames) and its poses file.
fn write_run(
    out: &Path,
    sim: &Simulation,
    id: RunId,
    tally: &mut RenderTally,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<()> {
    let cfg = &sim.config;
    let run = sim.run(id);
    let seq = out.join("sequences").join(id.sequence());
    for d in sequence_dirs(cfg)
        .iter()
        .map(|d| seq.join(d))
        .chain([seq.clone()])
    {
        std::fs::create_dir_all(&d).map_err(|e| Error::io(&d, e))?;
    }
    solvr_io::kitti::write_calib(&seq.join("calib.txt"), &sim.calib)?;
    solvr_io::kitti::write_times(&seq.join("times.txt"), &run.times)?;
    let poses: Vec<Iso3> = (0..run.len()).map(|i| sim.world_from_cam(id, i)).collect();
    solvr_io::trajectory::write_kitti(
        &out.join("poses").join(format!("{}.txt", id.sequence())),
        &poses,
    )?;
    for i in 0..run.len() {
        write_frame(&seq, sim, id, i, tally)?;
        tally.done += 1;
        progress(tally.done);
    }
    Ok(())
}

/// The frame folders of a sequence for the sensors `cfg` writes.
fn sequence_dirs(cfg: &SimConfig) -> Vec<&'static str> {
    let mut dirs = vec![];
    if cfg.write_lidar {
        dirs.push("velodyne");
    }
    if cfg.write_stereo {
        dirs.extend(["image_0", "image_1"]);
        if cfg.write_depth {
            dirs.push("depth_0");
        }
    }
    dirs
}

/// Renders and writes frame `i` of run `id`, timing the rendering alone.
fn write_frame(
    seq: &Path,
    sim: &Simulation,
    id: RunId,
    i: usize,
    tally: &mut RenderTally,
) -> Result<()> {
    let cfg = &sim.config;
    let name = format!("{i:06}");
    if cfg.write_lidar {
        let t = Instant::now();
        let scan = sim.lidar(id, i);
        tally.lidar_s += t.elapsed().as_secs_f64();
        tally.points += scan.len();
        solvr_io::bin::write_bin(&seq.join("velodyne").join(format!("{name}.bin")), &scan)?;
    }
    if cfg.write_stereo {
        let t = Instant::now();
        let st = sim.stereo(id, i);
        tally.stereo_s += t.elapsed().as_secs_f64();
        write_stereo(seq, &name, &st, cfg.write_depth)?;
    }
    Ok(())
}

/// `sim.json`: the configuration, the report and the world frame.
fn write_metadata(out: &Path, sim: &Simulation, report: &SimReport) -> Result<()> {
    let meta = serde_json::json!({
        "config": &sim.config,
        "report": report,
        "depth_png": "uint16 millimetres, 0 = no surface or beyond 65.535 m",
        "world_frame": "cam0 of frame 0 of sequence 00 (both runs share it)",
        "town_from_world": solvr_core::se3::iso_to_4x4(&sim.runs.town_from_world),
    });
    let text = serde_json::to_string_pretty(&meta).map_err(|e| Error::invalid(e.to_string()))?;
    solvr_core::atomic::write_atomic(out.join("sim.json"), text.as_bytes())
}

fn write_stereo(seq: &Path, name: &str, st: &StereoFrame, depth: bool) -> Result<()> {
    let file = |d: &str| seq.join(d).join(format!("{name}.png"));
    let jobs: Vec<u8> = if depth { vec![0, 1, 2] } else { vec![0, 1] };
    jobs.par_iter()
        .map(|&k| match k {
            0 => solvr_io::png::write_gray8(&file("image_0"), &st.left),
            1 => solvr_io::png::write_gray8(&file("image_1"), &st.right),
            _ => {
                let mm: Vec<u16> = st
                    .depth
                    .depth
                    .iter()
                    .map(|&z| {
                        let v = (z as f64 * 1000.0).round();
                        if z.is_finite() && (1.0..=65535.0).contains(&v) {
                            v as u16
                        } else {
                            0
                        }
                    })
                    .collect();
                solvr_io::png::write_gray16(&file("depth_0"), st.depth.width, st.depth.height, &mm)
            }
        })
        .collect::<Result<Vec<()>>>()?;
    Ok(())
}

/// Reads a depth PNG written by [`write_dataset`] back into metres (NaN where 0).
pub fn read_depth_png(path: &Path) -> Result<solvr_core::DepthImage> {
    let (w, h, mm) = solvr_io::png::read_gray16(path)?;
    let mut d = solvr_core::DepthImage::new(w, h);
    for (k, &v) in mm.iter().enumerate() {
        if v > 0 {
            d.depth[k] = v as f32 / 1000.0;
            d.sigma[k] = 0.001;
        }
    }
    Ok(d)
}
