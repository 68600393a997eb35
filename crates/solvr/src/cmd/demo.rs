//! `solvr demo`: the whole pipeline on a small simulated town, nothing to download.
//!
//! Two runs through one town (mapping and query) are rendered in process, on demand, behind the
//! same `Sequence` interface the dataset readers give, so the demo exercises exactly the code
//! `solvr eval` runs on KITTI.

use super::eval::{Plan, execute, print_tables};
use solvr_io::Sequence;
use solvr_place::DescriptorKind;
use solvr_sim::{RunConfig, SimSequence, Town, TownConfig};
use solvr_submap::Mode;
use std::path::PathBuf;
use std::sync::Arc;

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum Size {
    /// CI-sized: a 2×2-block town, 80 + 80 frames (about a minute in release).
    Tiny,
    /// The default: a 3×3-block town, 240 + 240 frames (a few minutes on 2 cores).
    Small,
}

#[derive(clap::Args)]
pub struct Args {
    #[arg(long, value_enum, default_value = "small")]
    pub size: Size,
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
    /// Output folder for tables and plots (default: target/solvr-demo).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Also run the ablation: single / naive / bayes submaps × spectral / RANSAC.
    #[arg(long)]
    pub ablation: bool,
    /// Print the report as JSON (for scripts and tests) after the tables.
    #[arg(long)]
    pub json: bool,
}

/// The weights the training issue publishes; used as soon as they exist.
fn trained_weights() -> Option<PathBuf> {
    let repo =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../weights/solvr-small.safetensors");
    let cwd = PathBuf::from("weights/solvr-small.safetensors");
    [cwd, repo].into_iter().find(|p| p.is_file())
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let t0 = std::time::Instant::now();
    let (town_cfg, frames, window) = match args.size {
        Size::Tiny => (
            TownConfig {
                blocks_x: 2,
                blocks_y: 2,
                ..TownConfig::default()
            },
            80,
            3,
        ),
        Size::Small => (
            TownConfig {
                blocks_x: 3,
                blocks_y: 3,
                ..TownConfig::default()
            },
            240,
            3,
        ),
    };
    eprintln!("simulating a {:?} town (seed {}) ...", args.size, args.seed);
    let town = Arc::new(Town::generate(args.seed, &town_cfg));
    let calib = solvr_sim::kitti_calibration();
    let run_cfg = RunConfig {
        frames_mapping: frames,
        frames_query: frames,
        ..RunConfig::default()
    };
    let runs = solvr_sim::plan_runs(&town, &run_cfg, &calib.cam_from_velo)?;
    let seq = |name: &str, run: &solvr_sim::Run, key: u64| {
        SimSequence::new(
            format!("sim/seed{}-{name}", args.seed),
            town.clone(),
            &runs,
            run,
            calib.clone(),
            key,
        )
    };
    let mapping = seq("mapping", &runs.mapping, args.seed.wrapping_mul(31) + 1);
    let query = seq("query", &runs.query, args.seed.wrapping_mul(31) + 2);
    eprintln!(
        "town {:.0} × {:.0} m, {} buildings; mapping run {} frames, query run {} frames",
        town.stats.extent_m[0],
        town.stats.extent_m[1],
        town.stats.buildings,
        mapping.len(),
        query.len()
    );
    let weights = trained_weights();
    let descriptors = if weights.is_some() {
        DescriptorKind::Learned
    } else {
        eprintln!(
            "no trained weights (weights/solvr-small.safetensors): using the classical descriptors \
             (ScanContext retrieval + FPFH registration)"
        );
        DescriptorKind::ScanContext
    };
    let modes: Vec<Mode> = if args.ablation {
        vec![Mode::Single, Mode::Naive, Mode::Bayes]
    } else {
        vec![Mode::Bayes]
    };
    let regs = if args.ablation {
        vec![
            solvr_eval::pipeline::Method::Spectral,
            solvr_eval::pipeline::Method::Ransac,
        ]
    } else {
        vec![solvr_eval::pipeline::Method::Spectral]
    };
    let mut reports = execute(&Plan {
        map: &mapping,
        query: &query,
        same: false,
        descriptors,
        model: weights.as_deref(),
        modes: &modes,
        registrations: &regs,
        window: Some(window),
        split_seconds: None,
        max_query_frames: None,
        quiet: false,
    })?;
    // The main table row is the paper's configuration (bayes, spectral) whatever the order.
    if let Some(k) = reports
        .iter()
        .position(|r| r.mode == "bayes" && r.registration == "spectral")
    {
        let main = reports.remove(k);
        reports.insert(0, main);
    }
    let out = args.out.unwrap_or_else(|| {
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../target/solvr-demo")
    });
    let files = solvr_eval::write_outputs(&out, &reports)?;
    println!();
    print_tables(&reports);
    println!("plots and tables:");
    for f in files
        .iter()
        .filter(|f| f.extension().is_some_and(|e| e == "png" || e == "md"))
    {
        println!("  {}", f.display());
    }
    println!("demo finished in {:.0} s", t0.elapsed().as_secs_f64());
    if args.json {
        println!("{}", serde_json::to_string(&reports[0])?);
    }
    Ok(())
}
