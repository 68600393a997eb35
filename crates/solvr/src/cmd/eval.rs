//! `solvr eval`: the paper's protocol (docs/DESIGN.md, stage 6) on any folder the readers accept.

use crate::progress::bar;
use anyhow::Context;
use solvr_eval::{
    EvalReport, Observer, Plan, QuerySource, Setup, SimTowns, TownsEvaluated, report,
};
use solvr_io::{DatasetSpec, Sequence};
use solvr_localize::Method;
use solvr_place::DescriptorKind;
use solvr_submap::Mode;
use std::path::PathBuf;

/// Where the query submaps' depth comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum DepthSource {
    Sgm,
    True,
}

#[derive(clap::Args)]
pub struct Args {
    /// Map dataset, `PATH[:SEQ]` (its LiDAR scans form the database).
    #[arg(long, required_unless_present = "sim_seeds")]
    pub map: Option<DatasetSpec>,
    /// Query dataset, `PATH[:SEQ]` (its stereo submaps are the queries); may equal --map.
    #[arg(long, required_unless_present = "sim_seeds")]
    pub query: Option<DatasetSpec>,
    /// Evaluate on freshly simulated towns instead: for each seed, the two runs
    /// `solvr simulate --seed S` writes, rendered in memory with the same sensor noise (map =
    /// sequence 00's LiDAR, queries = sequence 01), pooled over the towns with a per-town
    /// breakdown, e.g. `--sim-seeds 7,11,12,13`.
    #[arg(long, value_delimiter = ',', conflicts_with_all = ["map", "query"])]
    pub sim_seeds: Vec<u64>,
    /// Frames of each simulated run (with --sim-seeds; 20–100000).
    #[arg(long, default_value_t = 400, value_parser = super::range::within(20usize, 100_000))]
    pub sim_frames: usize,
    /// Where --sim-seeds keeps the towns' query submaps between runs (they do not depend on
    /// the descriptors). Default: $XDG_CACHE_HOME/solvr or ~/.cache/solvr.
    #[arg(long)]
    pub cache: Option<PathBuf>,
    /// The queries: `stereo` submaps (cross-modal) or the query run's `lidar` scans.
    #[arg(long, default_value = "stereo")]
    pub query_source: QuerySource,
    /// Depth of the --sim-seeds query submaps: `sgm` (stereo matching, what a robot has) or
    /// `true` (the simulator's exact depth: separates stereo noise from the rest).
    #[arg(long, value_enum, default_value_t = DepthSource::Sgm)]
    pub depth: DepthSource,
    /// ScanContext / FPFH see the whole submap instead of the part the map's LiDAR could see
    /// (the network's crop, the default for both).
    #[arg(long)]
    pub no_fov_crop: bool,
    /// `learned` (the network of --model) or `scancontext` (ScanContext + FPFH keypoints).
    /// Default: learned when --model is given, else scancontext.
    #[arg(long)]
    pub descriptors: Option<DescriptorKind>,
    /// Registration method(s), comma-separated for an ablation: spectral, ransac, csm.
    /// Default: the settings file's method, else spectral.
    #[arg(long, value_delimiter = ',')]
    pub registration: Vec<Method>,
    /// How many of each query's nearest map scans by descriptor are registered and verified;
    /// the answer (`recall.answer_r1_5m`, the localisation table) is the best-fitting (1–100;
    /// default: the settings file's, else 25); 1 is the paper's pipeline, the top-1 alone.
    #[arg(long, value_parser = super::range::within(1usize, solvr_localize::MAX_CANDIDATES))]
    pub candidates: Option<usize>,
    /// Skip the Comprehensive setup (every map scan within 20 m of a query registered: most of
    /// a csm evaluation's time); recall, Top-1 and the localisation table are still scored.
    #[arg(long)]
    pub no_comprehensive: bool,
    /// Trained weights (safetensors) for `--descriptors learned`.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Learned keypoints kept per cloud, the most salient first (1–10000; default 256,
    /// twice the weights' 128).
    #[arg(long, value_parser = super::range::within(1usize, 10_000))]
    pub keypoints: Option<usize>,
    /// Submap mode(s), comma-separated for an ablation: bayes, naive, single (one with
    /// --sim-seeds). Default: the settings file's mode, else bayes.
    #[arg(long, value_delimiter = ',')]
    pub mode: Vec<Mode>,
    /// Partial submaps per complete submap (odd). Default: the window the learned weights were
    /// trained on, else 7.
    #[arg(long)]
    pub window: Option<usize>,
    /// With the same dataset for map and query: map = the first T seconds, queries = the rest.
    #[arg(long)]
    pub split_seconds: Option<f64>,
    /// Only the first N query frames (quick looks).
    #[arg(long)]
    pub max_query_frames: Option<usize>,
    /// Write tables (Markdown, CSV), report.json and plots here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Settings file (TOML, one table per stage; `solvr config dump` prints the defaults).
    /// Flags win over it, it wins over the defaults.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Print one JSON object (an array for an ablation) instead of tables.
    #[arg(long)]
    pub json: bool,
}

fn open(s: &DatasetSpec) -> anyhow::Result<Box<dyn Sequence>> {
    s.open().with_context(|| format!("opening dataset {s}"))
}

/// Progress bars and lines on stderr; nothing with `quiet` (`--json`) but the bars, which
/// hide themselves when stderr is not a terminal.
pub struct Bars {
    pub quiet: bool,
    bar: std::sync::Mutex<Option<indicatif::ProgressBar>>,
}

impl Bars {
    pub fn new(quiet: bool) -> Self {
        Bars {
            quiet,
            bar: Default::default(),
        }
    }
}

impl Bars {
    fn current(&self) -> std::sync::MutexGuard<'_, Option<indicatif::ProgressBar>> {
        self.bar.lock().unwrap_or_else(|e| e.into_inner())
    }
}

impl Observer for Bars {
    fn say(&self, line: &str) {
        if !self.quiet {
            eprintln!("{line}");
        }
    }
    fn start(&self, stage: &str, total: usize) {
        *self.current() = Some(bar(total as u64, stage));
    }
    fn progress(&self, done: usize) {
        if let Some(b) = self.current().as_ref() {
            b.set_position(done as u64);
        }
    }
    fn finish(&self) {
        if let Some(b) = self.current().take() {
            b.finish_and_clear();
        }
    }
}

pub fn print_tables(reports: &[EvalReport]) {
    for (_, t) in report::tables(reports) {
        println!("{}", t.to_text());
    }
}

/// The default cache of --sim-seeds: $XDG_CACHE_HOME/solvr, else ~/.cache/solvr.
fn default_cache() -> Option<PathBuf> {
    let base = std::env::var_os("XDG_CACHE_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache")))?;
    Some(base.join("solvr").join("eval"))
}

/// The settings file over the defaults, and the modes and methods the flags or it choose.
struct Chosen {
    settings: solvr_localize::Settings,
    modes: Vec<Mode>,
    registrations: Vec<Method>,
}

impl Chosen {
    fn of(args: &Args) -> anyhow::Result<Self> {
        let mut settings = solvr_localize::Settings::load_or_default(args.config.as_deref())?;
        if let Some(n) = args.candidates {
            settings.registration.candidates = n;
        }
        let modes = given_or(&args.mode, settings.submap.mode);
        let registrations = given_or(&args.registration, settings.registration.solver.method);
        Ok(Chosen {
            settings,
            modes,
            registrations,
        })
    }
}

/// The values given on the command line, else the settings' one.
fn given_or<T: Clone>(given: &[T], setting: T) -> Vec<T> {
    if given.is_empty() {
        vec![setting]
    } else {
        given.to_vec()
    }
}

fn setup<'a>(args: &'a Args, chosen: &'a Chosen) -> Setup<'a> {
    Setup {
        descriptors: args.descriptors.unwrap_or(match args.model {
            Some(_) => DescriptorKind::Learned,
            None => DescriptorKind::ScanContext,
        }),
        model: args.model.as_deref(),
        keypoints: args.keypoints,
        modes: &chosen.modes,
        registrations: &chosen.registrations,
        settings: &chosen.settings,
        window: args.window,
        split_seconds: args.split_seconds,
        max_query_frames: args.max_query_frames,
        query_source: args.query_source,
        fov_crop: !args.no_fov_crop,
        cache: None,
        comprehensive: !args.no_comprehensive,
    }
}

/// `--sim-seeds`: every town evaluated alone, then pooled per registration method.
fn run_towns(args: &Args) -> anyhow::Result<()> {
    let chosen = Chosen::of(args)?;
    // The towns are pooled per registration method; a mode ablation would be silently cut to
    // its first mode.
    if chosen.modes.len() > 1 {
        anyhow::bail!(
            "--sim-seeds evaluates one submap mode a run, not {} (--mode): run it once per mode",
            chosen.modes.len()
        );
    }
    let setup = Setup {
        cache: args.cache.clone().or_else(default_cache),
        ..setup(args, &chosen)
    };
    let towns = SimTowns {
        seeds: &args.sim_seeds,
        frames: args.sim_frames,
        true_depth: args.depth == DepthSource::True,
    };
    let TownsEvaluated { rows, pooled } =
        solvr_eval::run_towns(&towns, &setup, &Bars::new(args.json))?;
    if let Some(dir) = &args.out {
        let all: Vec<EvalReport> = rows.iter().flatten().map(|r| r.report.clone()).collect();
        solvr_eval::write_outputs(dir, &all)?;
        let json = serde_json::to_vec_pretty(&pooled)?;
        solvr_core::atomic::write_atomic(dir.join("pooled.json"), &json)?;
    }
    if args.json {
        let v = if pooled.len() == 1 {
            serde_json::to_string(&pooled[0])?
        } else {
            serde_json::to_string(&pooled)?
        };
        println!("{v}");
    } else {
        for t in report::pooled_tables(&pooled) {
            println!("{}", t.to_text());
        }
    }
    Ok(())
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if !args.sim_seeds.is_empty() {
        return run_towns(&args);
    }
    let (Some(map_spec), Some(query_spec)) = (&args.map, &args.query) else {
        anyhow::bail!("eval needs --map and --query, or --sim-seeds");
    };
    let map = open(map_spec)?;
    let same = map_spec == query_spec;
    let query = if same { None } else { Some(open(query_spec)?) };
    let query_ref: &dyn Sequence = query.as_deref().unwrap_or(map.as_ref());
    let chosen = Chosen::of(&args)?;
    let plan = Plan {
        map: map.as_ref(),
        query: query_ref,
        same,
        true_depth: None,
        setup: setup(&args, &chosen),
    };
    let reports: Vec<EvalReport> = solvr_eval::run(&plan, &Bars::new(args.json))?
        .into_iter()
        .map(|e| e.report)
        .collect();
    if let Some(dir) = &args.out {
        let files = solvr_eval::write_outputs(dir, &reports)?;
        if !args.json {
            println!(
                "written: {}",
                files
                    .iter()
                    .map(|f| f.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
    }
    if args.json {
        let v = if reports.len() == 1 {
            serde_json::to_string(&reports[0])?
        } else {
            serde_json::to_string(&reports)?
        };
        println!("{v}");
    } else {
        print_tables(&reports);
        for n in &reports[0].notes {
            println!("note: {n}");
        }
    }
    Ok(())
}
