//! `solvr simulate`: a procedural town, two drives through it, written in KITTI odometry layout.

use anyhow::{Context, bail};
use solvr_sim::{SimConfig, write_dataset};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Town seed: the same seed gives byte-identical output; towns of different seeds differ.
    #[arg(long, default_value_t = 7)]
    seed: u64,
    /// Frames of the mapping run (sequences/00).
    #[arg(long, default_value_t = 400)]
    frames: usize,
    /// Frames of the query run (sequences/01); defaults to --frames.
    #[arg(long)]
    frames_query: Option<usize>,
    /// Output folder (must be empty unless --force).
    #[arg(long)]
    out: PathBuf,
    /// Do not render the stereo pair (nor the depth images).
    #[arg(long, conflicts_with = "no_lidar")]
    no_stereo: bool,
    /// Do not render the LiDAR.
    #[arg(long)]
    no_lidar: bool,
    /// Write into a non-empty folder (replaces a previous simulation's sequences and poses).
    #[arg(long)]
    force: bool,
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if args.frames == 0 {
        bail!("--frames must be at least 1");
    }
    let mut cfg = SimConfig {
        seed: args.seed,
        ..SimConfig::default()
    };
    cfg.runs.frames_mapping = args.frames;
    cfg.runs.frames_query = args.frames_query.unwrap_or(args.frames);
    cfg.write_lidar = !args.no_lidar;
    cfg.write_stereo = !args.no_stereo;
    let total = (cfg.runs.frames_mapping + cfg.runs.frames_query) as u64;
    let bar = crate::progress::bar(total, "simulate");
    let report = write_dataset(&args.out, &cfg, args.force, &|done| {
        bar.set_position(done as u64)
    })
    .with_context(|| format!("simulate into {}", args.out.display()))?;
    bar.finish_and_clear();
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(());
    }
    let t = &report.town;
    println!("wrote {}", report.out.display());
    println!(
        "  town       seed {}, {:.0} × {:.0} m, {} streets, {} intersections, {} buildings, {} trees, {} poles, {} cars, {} triangles",
        args.seed,
        t.extent_m[0],
        t.extent_m[1],
        t.streets,
        t.intersections,
        t.buildings,
        t.trees,
        t.poles,
        t.cars,
        t.triangles
    );
    println!(
        "  frames     {} mapping (00), {} query (01)",
        report.frames_mapping, report.frames_query
    );
    println!(
        "  revisits   {} query frames within 5 m, {} at 5–20 m, {} beyond 20 m; {} in reverse",
        report.revisits_0_5m,
        report.revisits_5_20m,
        report.novel_over_20m,
        report.reverse_within_20m
    );
    if cfg.write_lidar {
        println!(
            "  lidar      {:.0} points per scan, {:.1} frames/s",
            report.lidar_points_mean, report.lidar_fps
        );
    }
    if cfg.write_stereo {
        println!(
            "  stereo     {:.1} frames/s (pair + true depth)",
            report.stereo_fps
        );
    }
    println!(
        "  surfaces   {} ground-truth samples (gt_surface.ply)",
        report.surface_points
    );
    println!("  total      {:.1} s", report.seconds);
    Ok(())
}
