//! `solvr demo`: the whole pipeline on a small simulated town, nothing to download.
//!
//! Two runs through one town (mapping and query) are rendered in process, on demand, behind the
//! same `Sequence` interface the dataset readers give, so the demo exercises exactly the code
//! `solvr eval` runs on KITTI.

use super::eval::{Bars, print_tables};
use anyhow::Context;
use solvr_eval::{Plan, QuerySource, Setup};
use solvr_io::Sequence;
use solvr_place::DescriptorKind;
use solvr_sim::TownConfig;
use solvr_submap::Mode;
use std::path::PathBuf;

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum Size {
    /// CI-sized: a 2×2-block town, 80 + 80 frames (about a minute in release).
    Tiny,
    /// The default: a 3×3-block town, 240 + 240 frames (a few minutes on 2 cores).
    Small,
}

#[derive(clap::Args)]
pub struct Args {
    /// How big a town to simulate.
    #[arg(long, value_enum, default_value = "small")]
    pub size: Size,
    /// The town's seed (7 is the town the figures in BENCHMARK.md were measured on).
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
    /// Output folder for tables and plots (default: target/solvr-demo).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Also run the ablation: single / naive / bayes submaps × spectral / RANSAC / csm.
    #[arg(long)]
    pub ablation: bool,
    /// Print the report as JSON (for scripts and tests) after the tables.
    #[arg(long)]
    pub json: bool,
    /// Descriptors: `learned` (the network; the committed weights/solvr-small.safetensors unless
    /// --model says otherwise; the default when those weights are present) or `scancontext`
    /// (ScanContext retrieval + FPFH keypoints, the classical baseline and the fallback).
    #[arg(long)]
    pub descriptors: Option<DescriptorKind>,
    /// Weights for the learned descriptors (default: weights/solvr-small.safetensors).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Registration methods, comma-separated: spectral, ransac (both on descriptor
    /// correspondences) and csm (correlative scan matching, no descriptors). Default:
    /// spectral,csm, and with --ablation spectral,ransac,csm.
    #[arg(long, value_delimiter = ',')]
    pub registration: Vec<solvr_localize::Method>,
    /// Learned keypoints kept per cloud, the most salient first (1–10000; default 256,
    /// twice the weights' 128).
    #[arg(long, value_parser = super::range::within(1usize, 10_000))]
    pub keypoints: Option<usize>,
    /// Partial submaps fused into each complete submap (odd; the sliding window of
    /// docs/DESIGN.md). Default 3, the window the committed weights were trained on; the paper
    /// uses 7.
    #[arg(long)]
    pub window: Option<usize>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let t0 = std::time::Instant::now();
    if let Some(window) = args.window {
        // Before the minutes of simulation and indexing, not after.
        solvr_submap::SubmapConfig {
            window,
            ..Default::default()
        }
        .validate()
        .map_err(|e| anyhow::anyhow!("--window: {e}"))?;
    }
    let (town_cfg, frames, window) = match args.size {
        Size::Tiny => (town(2), 80, 3),
        Size::Small => (town(3), 240, 3),
    };
    eprintln!("simulating a {:?} town (seed {}) ...", args.size, args.seed);
    let (town, mapping, query) = solvr_sim::town_runs(args.seed, &town_cfg, frames)?;
    eprintln!(
        "town {:.0} × {:.0} m, {} buildings; mapping run {} frames, query run {} frames",
        town.stats.extent_m[0],
        town.stats.extent_m[1],
        town.stats.buildings,
        mapping.len(),
        query.len()
    );
    let (descriptors, weights) = descriptors(&args)?;
    let modes: Vec<Mode> = if args.ablation {
        vec![Mode::Single, Mode::Naive, Mode::Bayes]
    } else {
        vec![Mode::Bayes]
    };
    let out = out_dir(&args);
    // The baseline below reuses the query submaps instead of fusing them a second time.
    let cache = out.join(".query-submaps");
    let runs = Runs {
        mapping: &mapping,
        query: &query,
        window: args.window.unwrap_or(window),
        cache: &cache,
        settings: solvr_localize::Settings::default(),
    };
    let result = (|| -> anyhow::Result<Vec<solvr_eval::EvalReport>> {
        let registrations = registrations(&args);
        let mut reports = runs.evaluate(&Setup {
            model: weights.as_deref(),
            keypoints: args.keypoints,
            modes: &modes,
            registrations: &registrations,
            ..runs.setup(descriptors)
        })?;
        if descriptors == DescriptorKind::Learned {
            // ScanContext beside the learned descriptors, on the same submaps and scans: what
            // the network has to beat (its paper's baseline; BENCHMARK.md, "Learned descriptors").
            reports.extend(runs.evaluate(&runs.setup(DescriptorKind::ScanContext))?);
        }
        Ok(reports)
    })();
    let _ = std::fs::remove_dir_all(&cache);
    let mut reports = result?;
    // The main table row is the paper's configuration (bayes, spectral) whatever the order.
    if let Some(k) = reports
        .iter()
        .position(|r| r.mode == "bayes" && r.registration == "spectral")
    {
        let main = reports.remove(k);
        reports.insert(0, main);
    }
    write_and_print(&out, &reports)?;
    println!("demo finished in {:.0} s", t0.elapsed().as_secs_f64());
    if args.json {
        println!("{}", serde_json::to_string(&reports[0])?);
    }
    Ok(())
}

/// The demo's two runs through its town, and what every evaluation of them shares.
struct Runs<'a> {
    mapping: &'a solvr_sim::SimSequence,
    query: &'a solvr_sim::SimSequence,
    window: usize,
    cache: &'a std::path::Path,
    settings: solvr_localize::Settings,
}

impl Runs<'_> {
    /// The bayes submaps with spectral registration and `descriptors`' defaults; the caller
    /// overrides what differs.
    fn setup(&self, descriptors: DescriptorKind) -> Setup<'_> {
        Setup {
            descriptors,
            model: None,
            keypoints: None,
            modes: &[Mode::Bayes],
            registrations: &[solvr_localize::Method::Spectral],
            settings: &self.settings,
            window: Some(self.window),
            split_seconds: None,
            max_query_frames: None,
            query_source: QuerySource::Stereo,
            fov_crop: true,
            cache: Some(self.cache.to_path_buf()),
            comprehensive: true,
        }
    }

    fn evaluate(&self, setup: &Setup) -> anyhow::Result<Vec<solvr_eval::EvalReport>> {
        let plan = Plan {
            map: self.mapping,
            query: self.query,
            same: false,
            true_depth: None,
            setup: setup.clone(),
        };
        Ok(solvr_eval::run(&plan, &Bars::new(false))?
            .into_iter()
            .map(|e| e.report)
            .collect())
    }
}

fn town(blocks: usize) -> TownConfig {
    TownConfig {
        blocks_x: blocks,
        blocks_y: blocks,
        ..TownConfig::default()
    }
}

/// The descriptors the demo runs and, for the learned ones, their weights. The project's own
/// trained weights are the default once they exist; without them the classical descriptors
/// stand in.
fn descriptors(args: &Args) -> anyhow::Result<(DescriptorKind, Option<PathBuf>)> {
    let descriptors = args.descriptors.unwrap_or(
        if args.model.is_some() || super::weights::committed().is_some() {
            DescriptorKind::Learned
        } else {
            DescriptorKind::ScanContext
        },
    );
    let weights = match descriptors {
        DescriptorKind::Learned => {
            let w = match &args.model {
                Some(m) => m.clone(),
                None => super::weights::required().context("--descriptors learned")?,
            };
            eprintln!(
                "learned descriptors ({}); `--descriptors scancontext` runs the classical \
                 baseline (BENCHMARK.md compares them)",
                w.display()
            );
            Some(w)
        }
        DescriptorKind::ScanContext => {
            eprintln!(
                "classical descriptors (ScanContext retrieval, FPFH keypoints for spectral/RANSAC \
                 registration; csm needs no descriptors){}",
                if args.descriptors.is_some() {
                    String::new()
                } else {
                    format!(": {}", super::weights::not_found())
                }
            );
            None
        }
    };
    Ok((descriptors, weights))
}

/// Spectral is the paper's registration; csm is the one that works across modalities with
/// classical features (BENCHMARK.md), so the demo shows both.
fn registrations(args: &Args) -> Vec<solvr_localize::Method> {
    use solvr_localize::Method;
    if !args.registration.is_empty() {
        args.registration.clone()
    } else if args.ablation {
        vec![Method::Spectral, Method::Ransac, Method::Csm]
    } else {
        vec![Method::Spectral, Method::Csm]
    }
}

/// `--out`, or the repository's target/solvr-demo when the binary runs from its build tree,
/// else ./solvr-demo.
fn out_dir(args: &Args) -> PathBuf {
    args.out.clone().unwrap_or_else(|| {
        let repo = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../target");
        if repo.is_dir() {
            repo.join("solvr-demo")
        } else {
            PathBuf::from("solvr-demo")
        }
    })
}

/// Tables and plots into `out`, and the tables on stdout.
fn write_and_print(
    out: &std::path::Path,
    reports: &[solvr_eval::EvalReport],
) -> anyhow::Result<()> {
    let files = solvr_eval::write_outputs(out, reports)?;
    println!();
    print_tables(reports);
    println!("plots and tables:");
    for f in files
        .iter()
        .filter(|f| f.extension().is_some_and(|e| e == "png" || e == "md"))
    {
        println!("  {}", f.display());
    }
    Ok(())
}
