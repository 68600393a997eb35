//! Cleanliness of the three submap modes: precision / completeness at 0.3 m and point counts,
//! on the real raw drive (vs its LiDAR scans) and on the simulated town (vs its true surfaces).
//!
//! cargo run --release -p solvr-lab --example cleanliness -- \
//!     [--data DIR (default $SOLVR_DATA)] [--real-window 1] [--sim-frames 120] [--sim-window 7] \
//!     [--voxels 0.1] [--skip-real] [--skip-sim] [--variants]
//!
//! Real: `kitti-raw/2011_09_26` drive 0005, SGM depth of all 91 frames; each submap whose
//! frames include scans (frames 0–4) is compared with those scans moved into the world: precision
//! over the submap points inside some scan's view (80 m, −24.9°…+2°), completeness over the scan
//! points inside the view of the submap's cameras (≤ max depth) and within the crop radius.
//! Simulated: the town of seed 7 (default TownConfig), its mapping run; precision = fraction of
//! submap points within 0.3 m of a true surface; completeness = fraction of the true surface
//! points seen by the submap's cameras (their exact depth, ≤ max depth, voxel-downsampled at
//! 0.1 m, within the crop radius) that have a submap point within 0.3 m.
//! `--variants` adds the bayes variants (all occupied voxels; ≥ 2, 3, 5 hits; stereo σ).

use clap::Parser;
use solvr_core::{Calibration, DepthImage, Iso3, KdTree3, PointCloud};
use solvr_stereo::{DepthEstimator, Sgm, SgmConfig};
use solvr_submap::{Mode, SigmaSource, SubmapConfig, build_submaps_report};
use std::path::PathBuf;
use std::time::Instant;

struct Variant {
    name: String,
    config: SubmapConfig,
}

fn variants(voxels: &[f32], window: usize, extra: bool) -> Vec<Variant> {
    let mut out = Vec::new();
    for &voxel in voxels {
        for mode in [Mode::Single, Mode::Naive, Mode::Bayes] {
            let config = SubmapConfig {
                mode,
                voxel,
                window,
                ..Default::default()
            };
            out.push(Variant {
                name: mode.to_string(),
                config,
            });
        }
        if extra {
            let mut c = SubmapConfig {
                voxel,
                window,
                surface_only: false,
                ..Default::default()
            };
            out.push(Variant {
                name: "bayes, all occupied".into(),
                config: c.clone(),
            });
            c.surface_only = true;
            for min_hits in [2, 3, 5] {
                out.push(Variant {
                    name: format!("bayes, ≥ {min_hits} hits"),
                    config: SubmapConfig {
                        min_hits,
                        ..c.clone()
                    },
                });
            }
            c.sensor.sigma_source = SigmaSource::Stereo;
            out.push(Variant {
                name: "bayes, stereo σ".into(),
                config: c,
            });
        }
    }
    out
}

fn stereo_depths(
    n: usize,
    mut pair: impl FnMut(usize) -> (solvr_core::Gray8, solvr_core::Gray8),
    calib: &Calibration,
) -> Vec<DepthImage> {
    let sgm = Sgm::new(SgmConfig {
        max_depth: 40.0,
        ..SgmConfig::default()
    });
    let t = Instant::now();
    let d: Vec<DepthImage> = (0..n)
        .map(|i| {
            let (l, r) = pair(i);
            sgm.estimate(&l, &r, calib).expect("stereo")
        })
        .collect();
    eprintln!("stereo: {n} frames in {:.1} s", t.elapsed().as_secs_f64());
    d
}

fn header(what: &str) {
    println!("\n{what}\n");
    println!(
        "| mode | voxel (m) | window | submaps | points (mean) | precision@0.3 m | completeness@0.3 m | fusion ms/frame | MB/submap |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
}

fn row(v: &Variant, submaps: usize, points: f64, p: f64, c: f64, ms: f64, mb: f64) {
    println!(
        "| {} | {} | {} | {submaps} | {points:.0} | {:.1} % | {:.1} % | {ms:.0} | {mb:.1} |",
        v.name,
        v.config.voxel,
        v.config.window,
        100.0 * p,
        100.0 * c
    );
}

type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

#[derive(Parser)]
#[command(
    about = "Cleanliness of the three submap modes on the real raw drive and the simulated town"
)]
struct Args {
    /// The data folder (its KITTI raw drive 0005); only the real part reads it.
    #[arg(long, env = "SOLVR_DATA")]
    data: Option<PathBuf>,
    /// Sliding window of the real submaps, frames.
    #[arg(long, default_value_t = 1)]
    real_window: usize,
    /// Frames of the simulated mapping run.
    #[arg(long, default_value_t = 120)]
    sim_frames: usize,
    /// Sliding window of the simulated submaps, frames.
    #[arg(long, default_value_t = 7)]
    sim_window: usize,
    /// Fusion voxel sizes, m.
    #[arg(long, value_delimiter = ',', default_value = "0.1")]
    voxels: Vec<f32>,
    /// Only the simulated town.
    #[arg(long)]
    skip_real: bool,
    /// Only the real drive.
    #[arg(long)]
    skip_sim: bool,
    /// Add the bayes variants.
    #[arg(long = "variants")]
    extra: bool,
}

fn main() -> Result<()> {
    let args = Args::parse();
    println!("machine: 2 cores shared with other jobs (timings noisy)");
    if !args.skip_real {
        let data = args
            .data
            .as_deref()
            .ok_or("give --data or set SOLVR_DATA")?;
        real(data, &args)?;
    }
    if !args.skip_sim {
        sim(&args)?;
    }
    Ok(())
}

/// The real raw drive against its LiDAR scans.
fn real(data: &std::path::Path, args: &Args) -> Result<()> {
    let (voxels, real_window, extra) = (&args.voxels, args.real_window, args.extra);
    let seq = solvr_io::open(&data.join("kitti-raw/2011_09_26"), Some("0005"), None)?;
    let calib = seq.calib().clone();
    let n = seq.len();
    let poses: Vec<Iso3> = (0..n).map(|i| seq.world_from_cam(i)).collect();
    let depths = stereo_depths(n, |i| seq.stereo(i).expect("stereo pair"), &calib);
    let scans = (0..n).filter(|&j| seq.has_lidar(j)).count();
    header(&format!(
        "{} ({n} frames), reference: its {scans} LiDAR scans",
        seq.name()
    ));
    for v in variants(voxels, real_window, extra) {
        let t = Instant::now();
        let r = build_submaps_report(
            &mut |i| Ok(depths[i].clone()),
            n,
            &poses,
            &calib,
            &v.config,
            &|_| {},
        )?;
        let _ = t;
        let evals =
            solvr_eval::cleanliness::against_lidar(seq.as_ref(), &r.submaps, &poses, &v.config)?;
        let k = evals.len().max(1) as f64;
        row(
            &v,
            r.submaps.len(),
            evals.iter().map(|e| e.points as f64).sum::<f64>() / k,
            evals.iter().map(|e| e.precision).sum::<f64>() / k,
            evals.iter().map(|e| e.completeness).sum::<f64>() / k,
            r.frame_ms.iter().sum::<f64>() / n as f64,
            r.submap_bytes.iter().sum::<usize>() as f64 / r.submap_bytes.len().max(1) as f64 / 1e6,
        );
        if v.config.mode == Mode::Bayes && v.name == "bayes" {
            let parts: Vec<String> = r
                .partials
                .iter()
                .map(|p| format!("{}..{}", p.frames.start, p.frames.end))
                .collect();
            eprintln!("real partials: {}", parts.join(" "));
        }
    }
    Ok(())
}

/// The simulated town against its true surfaces.
fn sim(args: &Args) -> Result<()> {
    let (voxels, sim_frames, sim_window, extra) =
        (&args.voxels, args.sim_frames, args.sim_window, args.extra);
    let town = solvr_sim::Town::generate(7, &solvr_sim::TownConfig::default());
    let calib = solvr_sim::kitti_calibration();
    let runs = solvr_sim::plan_runs(
        &town,
        &solvr_sim::RunConfig {
            frames_mapping: sim_frames,
            frames_query: 0,
            ..Default::default()
        },
        &calib.cam_from_velo,
    )?;
    let poses = runs.world_from_cam(&runs.mapping);
    let cam = solvr_sim::CameraConfig::default();
    let mut true_depths = Vec::new();
    let t = Instant::now();
    let frames: Vec<_> = runs
        .mapping
        .town_from_cam
        .iter()
        .enumerate()
        .map(|(i, p)| town.render_stereo(p, &calib, &cam, i as u64))
        .collect();
    eprintln!(
        "render: {} frames in {:.1} s",
        frames.len(),
        t.elapsed().as_secs_f64()
    );
    for f in &frames {
        true_depths.push(f.depth.clone());
    }
    let depths = stereo_depths(
        frames.len(),
        |i| (frames[i].left.clone(), frames[i].right.clone()),
        &calib,
    );
    drop(frames);
    let n = depths.len();
    header(&format!(
        "simulated town seed 7, mapping run ({n} frames, 1 m apart), reference: true surfaces"
    ));
    let town_from_world = runs.town_from_world;
    for v in variants(voxels, sim_window, extra) {
        let r = build_submaps_report(
            &mut |i| Ok(depths[i].clone()),
            n,
            &poses,
            &calib,
            &v.config,
            &|_| {},
        )?;
        let (mut p_sum, mut c_sum, mut pts) = (0.0, 0.0, 0.0);
        for s in &r.submaps {
            let town_from_vvelo = town_from_world * s.world_from_vvelo;
            let in_town = s.cloud.transformed(&town_from_vvelo);
            let precise = in_town
                .points
                .iter()
                .filter(|p| {
                    town.surface_distance([p[0] as f64, p[1] as f64, p[2] as f64], 0.3)
                        .is_some_and(|d| d <= 0.3)
                })
                .count();
            p_sum += precise as f64 / s.cloud.len().max(1) as f64;
            pts += s.cloud.len() as f64;
            // True surface points seen by the submap's cameras, in the submap's frame.
            let mut truth = PointCloud::default();
            let vvelo_from_world = s.world_from_vvelo.inverse();
            for j in s.frames.clone() {
                let seen = true_depths[j].project(&calib, None).cloud.filtered(|p| {
                    p[2] >= v.config.sensor.near && p[2] <= v.config.sensor.max_depth
                });
                truth.extend(&seen.transformed(&(vvelo_from_world * poses[j])));
            }
            let truth =
                solvr_core::voxel::voxel_downsample(&truth, 0.1).cropped_xy(v.config.radius);
            let tree = KdTree3::new(&s.cloud.points);
            let d = tree.nearest_distances(&truth.points);
            c_sum += d.iter().filter(|d| **d <= 0.3).count() as f64 / d.len().max(1) as f64;
        }
        let k = r.submaps.len().max(1) as f64;
        row(
            &v,
            r.submaps.len(),
            pts / k,
            p_sum / k,
            c_sum / k,
            r.frame_ms.iter().sum::<f64>() / n as f64,
            r.submap_bytes.iter().sum::<usize>() as f64 / r.submap_bytes.len().max(1) as f64 / 1e6,
        );
        if v.name == "bayes" {
            let parts: Vec<String> = r
                .partials
                .iter()
                .map(|p| format!("{}..{}", p.frames.start, p.frames.end))
                .collect();
            eprintln!("sim partials: {}", parts.join(" "));
        }
    }
    Ok(())
}
