//! Realism (docs/DESIGN.md, stage 7): the statistics of simulated scans beside the real KITTI raw drive's, and the
//! rendering speed.
//!
//! `cargo run --release -p solvr-lab --example realism -- [--seed 7] [--frames 20] [--real DIR] [--data DIR]`
//! `--real` defaults to `DATA/kitti-raw/2011_09_26/2011_09_26_drive_0005_sync/velodyne_points/data`,
//! `--data` to `$SOLVR_DATA`.
use clap::Parser;
use solvr_sim::stats::{ScanStats, mean_stats, scan_stats};
use solvr_sim::*;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Parser)]
#[command(
    about = "Statistics of simulated scans beside the real KITTI raw drive's, and the rendering speed"
)]
struct Args {
    /// Seed of the simulated town.
    #[arg(long, default_value_t = 7)]
    seed: u64,
    /// Frames rendered per run.
    #[arg(long, default_value_t = 20)]
    frames: usize,
    /// Folder of the real `.bin` scans.
    #[arg(long)]
    real: Option<PathBuf>,
    /// The data folder, for the default real scans.
    #[arg(long, env = "SOLVR_DATA")]
    data: Option<PathBuf>,
}

fn row(name: &str, s: &ScanStats) {
    println!(
        "| {name} | {} | {:.1} / {:.1} / {:.1} | {:.1} | {:.1} % | {:.1} % | {:.1}° … {:.1}° | {:.3} |",
        s.points,
        s.range_p10,
        s.range_p50,
        s.range_p90,
        s.range_max,
        100.0 * s.within_40m,
        100.0 * s.ground,
        s.elevation_p005_deg,
        s.elevation_p995_deg,
        s.mean_reflectance
    );
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let Args {
        seed,
        frames,
        real,
        data,
    } = Args::parse();
    let real = real.or_else(|| {
        data.as_deref()
            .map(|d| solvr_lab::raw_drive(d).join("velodyne_points/data"))
    });
    println!(
        "| scans | points | range p10 / p50 / p90 (m) | max (m) | within 40 m | ground (z < −1.5 m) | elevation p0.5 … p99.5 | mean reflectance |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    if let Some(dir) = real {
        let mut files: Vec<_> = std::fs::read_dir(&dir)?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .collect();
        files.sort();
        let stats: Vec<ScanStats> = files
            .iter()
            .filter(|p| p.extension().is_some_and(|e| e == "bin"))
            .map(|p| solvr_io::bin::read_bin(p).map(|c| scan_stats(&c)))
            .collect::<Result<_, _>>()?;
        row(
            &format!("KITTI raw 0005 ({} scans)", stats.len()),
            &mean_stats(&stats),
        );
    } else {
        println!("(real scans skipped: no --real, --data or SOLVR_DATA)");
    }
    let t = Instant::now();
    let sim = Simulation::new(&SimConfig {
        seed,
        runs: RunConfig {
            frames_mapping: frames,
            frames_query: frames,
            ..RunConfig::default()
        },
        ..SimConfig::default()
    })?;
    let town_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let mut stats = Vec::new();
    for id in [RunId::Mapping, RunId::Query] {
        for i in 0..frames {
            stats.push(scan_stats(&sim.lidar(id, i)));
        }
    }
    let lidar_fps = stats.len() as f64 / t.elapsed().as_secs_f64();
    row(
        &format!("simulated, seed {seed} ({} scans)", stats.len()),
        &mean_stats(&stats),
    );
    let t = Instant::now();
    let n_st = frames.min(10);
    for i in 0..n_st {
        std::hint::black_box(sim.stereo(RunId::Mapping, i));
    }
    let stereo_fps = n_st as f64 / t.elapsed().as_secs_f64();
    println!();
    println!(
        "town generation {:.2} s ({} triangles); LiDAR {:.1} frames/s; stereo pair + depth {:.1} frames/s; {} threads",
        town_s,
        sim.town.stats.triangles,
        lidar_fps,
        stereo_fps,
        rayon::current_num_threads()
    );
    Ok(())
}
