//! `solvr eval`: the paper's protocol (docs/DESIGN.md, stage 6) on any folder the readers accept.

use crate::progress::bar;
use anyhow::Context;
use solvr_core::Iso3;
use solvr_eval::runner::{self, Labels};
use solvr_eval::{EvalReport, pooled, report};
use solvr_io::Sequence;
use solvr_localize::{
    Classical, Describer, Method, RegistrationConfig, SubmapStream, make_describer,
};
use solvr_net::Branch;
use solvr_place::DescriptorKind;
use solvr_place::MapDb;
use solvr_stereo::{Sgm, SgmConfig};
use solvr_submap::Submap;
use solvr_submap::{Mode, SubmapConfig};
use std::path::{Path, PathBuf};

/// What the queries are.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum QuerySource {
    /// Stereo submaps of the query run (cross-modal: the paper's task).
    Stereo,
    /// The query run's own LiDAR scans, one per 2 m of travel (LiDAR to LiDAR: EgoNN's task).
    Lidar,
}

impl std::fmt::Display for QuerySource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            QuerySource::Stereo => "stereo",
            QuerySource::Lidar => "lidar",
        })
    }
}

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
    pub map: Option<String>,
    /// Query dataset, `PATH[:SEQ]` (its stereo submaps are the queries); may equal --map.
    #[arg(long, required_unless_present = "sim_seeds")]
    pub query: Option<String>,
    /// Evaluate on freshly simulated towns instead: for each seed, the two runs
    /// `solvr simulate --seed S` writes, rendered in memory with the same sensor noise (map =
    /// sequence 00's LiDAR, queries = sequence 01), pooled over the towns with a per-town
    /// breakdown, e.g. `--sim-seeds 7,11,12,13`.
    #[arg(long, value_delimiter = ',', conflicts_with_all = ["map", "query"])]
    pub sim_seeds: Vec<u64>,
    /// Frames of each simulated run (with --sim-seeds).
    #[arg(long, default_value_t = 400)]
    pub sim_frames: usize,
    /// Where --sim-seeds keeps the towns' query submaps between runs (they do not depend on
    /// the descriptors). Default: $XDG_CACHE_HOME/solvr or ~/.cache/solvr.
    #[arg(long)]
    pub cache: Option<PathBuf>,
    /// The queries: `stereo` submaps (cross-modal) or the query run's `lidar` scans.
    #[arg(long, value_enum, default_value_t = QuerySource::Stereo)]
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
    #[arg(long, default_value = "spectral", value_delimiter = ',')]
    pub registration: Vec<Method>,
    /// Trained weights (safetensors) for `--descriptors learned`.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Learned keypoints kept per cloud, the most salient first (1–10000; default: the
    /// weights' 128).
    #[arg(long, value_parser = super::range::within(1usize, 10_000))]
    pub keypoints: Option<usize>,
    /// Submap mode(s), comma-separated for an ablation: bayes, naive, single.
    #[arg(long, default_value = "bayes", value_delimiter = ',')]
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
    /// Print one JSON object (an array for an ablation) instead of tables.
    #[arg(long)]
    pub json: bool,
}

pub fn open(s: &str) -> anyhow::Result<Box<dyn Sequence>> {
    let (p, seq) = solvr_io::split_dataset_spec(s);
    solvr_io::open(&p, seq.as_deref(), None).with_context(|| format!("opening dataset {s}"))
}

/// Everything `eval` and `demo` share: build the map, then per mode the queries, then per
/// registration method the protocol.
pub struct Plan<'a> {
    pub map: &'a dyn Sequence,
    pub query: &'a dyn Sequence,
    pub same: bool,
    pub descriptors: DescriptorKind,
    pub model: Option<&'a Path>,
    pub keypoints: Option<usize>,
    pub modes: &'a [Mode],
    pub registrations: &'a [Method],
    pub window: Option<usize>,
    pub split_seconds: Option<f64>,
    pub max_query_frames: Option<usize>,
    pub query_source: QuerySource,
    pub fov_crop: bool,
    /// Keep the query submaps here (a folder per configuration).
    pub cache: Option<PathBuf>,
    /// Fuse the query submaps from this simulated run's exact depth instead of stereo.
    pub true_depth: Option<&'a solvr_sim::SimSequence>,
    pub quiet: bool,
}

/// One report and the per-query hits at 5 m it was scored from.
pub struct Evaluated {
    pub report: EvalReport,
    pub hits: Vec<pooled::QueryHit>,
}

fn describer_for(p: &Plan) -> anyhow::Result<Box<dyn Describer>> {
    if p.descriptors == DescriptorKind::ScanContext {
        return Ok(Box::new(Classical {
            submap_elevation_deg: p
                .fov_crop
                .then_some(solvr_core::elevation::HDL64_ELEVATION_DEG),
            ..Classical::default()
        }));
    }
    Ok(make_describer(p.descriptors, p.model, p.keypoints)?)
}

/// The submaps' configuration: the weights' recipe unless the command says otherwise.
fn submap_config(p: &Plan, mode: Mode, describer: &dyn Describer) -> SubmapConfig {
    let mut cfg = SubmapConfig {
        mode,
        ..SubmapConfig::default()
    };
    if let Some(r) = describer.recipe() {
        cfg.window = r.window;
        cfg.voxel = r.fusion_voxel;
    }
    if let Some(w) = p.window {
        cfg.window = w;
    }
    cfg
}

fn build_db(p: &Plan, frames: &[usize], describer: &dyn Describer) -> anyhow::Result<(MapDb, f64)> {
    let t = std::time::Instant::now();
    let pb = bar(frames.len() as u64, "index");
    let db = solvr_localize::build_map(p.map, frames.iter().copied(), describer, 0.1, &|k| {
        pb.set_position(k as u64 + 1)
    })?;
    pb.finish_and_clear();
    if db.is_empty() {
        anyhow::bail!("{}: no LiDAR scans in the map frames", p.map.name());
    }
    Ok((db, t.elapsed().as_secs_f64()))
}

/// The queries of one mode: stereo submaps (from the cache when it has them) or LiDAR scans.
fn queries(p: &Plan, q: std::ops::Range<usize>, cfg: &SubmapConfig) -> anyhow::Result<Vec<Submap>> {
    if p.query_source == QuerySource::Lidar {
        return Ok(pooled::lidar_queries(p.query, q, 2.0)?);
    }
    let make = || {
        let pb = bar(q.len() as u64, &format!("{} submaps", cfg.mode));
        let subs = match p.true_depth {
            Some(sim) => {
                true_depth_submaps(sim, q.clone(), cfg, &|k| pb.set_position(k as u64 + 1))
            }
            None => {
                let sgm = Sgm::new(SgmConfig::default());
                SubmapStream::from_sequence(p.query, q.clone(), &sgm, cfg, &|k| {
                    pb.set_position(k as u64 + 1)
                })
            }
        };
        pb.finish_and_clear();
        subs
    };
    let Some(cache) = &p.cache else {
        return Ok(make()?);
    };
    let mut key = serde_json::json!({
        "query": p.query.name(), "frames": [q.start, q.end], "submap": cfg, "sgm": SgmConfig::default(),
        "layout": "posed",
    });
    if p.true_depth.is_some() {
        key["true_depth"] = true.into();
    }
    let key = key.to_string();
    let dir = cache.join(format!(
        "{:016x}",
        solvr_core::hash::fnv1a(key.as_bytes(), solvr_core::hash::FNV_OFFSET)
    ));
    Ok(pooled::cached_submaps(&dir, &key, cfg, make)?)
}

/// Query submaps fused from a simulated run's exact depth (cut at the matcher's range).
fn true_depth_submaps(
    sim: &solvr_sim::SimSequence,
    q: std::ops::Range<usize>,
    cfg: &SubmapConfig,
    progress: &dyn Fn(usize),
) -> solvr_core::Result<Vec<Submap>> {
    let (first, max) = (q.start, SgmConfig::default().max_depth);
    SubmapStream::from_depth(
        sim,
        q,
        |i| Ok(sim.true_depth(first + i, max)),
        cfg,
        progress,
    )
}

pub fn execute(p: &Plan) -> anyhow::Result<Vec<Evaluated>> {
    let describer = describer_for(p)?;
    let say = |s: &str| {
        if !p.quiet {
            eprintln!("{s}");
        }
    };
    say(&format!("descriptors: {}", describer.describe_self()));
    if p.query_source == QuerySource::Lidar && p.same {
        anyhow::bail!("--query-source lidar needs a query run other than the map run");
    }
    let split = runner::split(p.map, p.query, p.same, p.split_seconds)?;
    say(&split.note);
    let mut notes: Vec<String> = vec![split.note.clone()];
    notes.extend(p.map.notes().iter().cloned());
    if !p.same {
        notes.extend(p.query.notes().iter().cloned());
    }
    let (db, index_s) = build_db(p, &split.map_frames, describer.as_ref())?;
    say(&format!(
        "map: {} LiDAR scans indexed in {index_s:.1} s",
        db.len()
    ));
    let mut q = split.query_frames.clone();
    if let Some(n) = p.max_query_frames {
        q.end = q.end.min(q.start + n);
    }
    let branch = match p.query_source {
        QuerySource::Stereo => Branch::Submap,
        QuerySource::Lidar => Branch::Lidar,
    };
    let mut out = Vec::new();
    for &mode in p.modes {
        let cfg = submap_config(p, mode, describer.as_ref());
        let run = ModeRun {
            db: &db,
            describer: describer.as_ref(),
            branch,
            index_s,
            notes: &notes,
        };
        out.extend(run.evaluate(p, q.clone(), &cfg, &say)?);
    }
    Ok(out)
}

/// One submap mode of a plan: its queries against the indexed map, scored per registration.
struct ModeRun<'a> {
    db: &'a MapDb,
    describer: &'a dyn Describer,
    branch: Branch,
    index_s: f64,
    notes: &'a [String],
}

impl ModeRun<'_> {
    fn evaluate(
        &self,
        p: &Plan,
        q: std::ops::Range<usize>,
        cfg: &SubmapConfig,
        say: &dyn Fn(&str),
    ) -> anyhow::Result<Vec<Evaluated>> {
        let (db, mode) = (self.db, cfg.mode);
        let t = std::time::Instant::now();
        let subs = queries(p, q.clone(), cfg)?;
        let submap_s = t.elapsed().as_secs_f64();
        say(&format!(
            "{} {} queries ({mode}, window {}) from {} frames in {submap_s:.1} s",
            subs.len(),
            p.query_source,
            cfg.window,
            q.len()
        ));
        if subs.is_empty() {
            anyhow::bail!(
                "{}: no query in frames {:?} (window {})",
                p.query.name(),
                q,
                cfg.window
            );
        }
        let pb = bar(subs.len() as u64, "describe");
        let mut described =
            runner::describe_queries(db, &subs, self.describer, self.branch, &|k| {
                pb.set_position(k as u64)
            })?;
        pb.finish_and_clear();
        described
            .timings
            .add("index map (total)", self.index_s * 1e3);
        described
            .timings
            .add("depth + fuse submaps (total)", submap_s * 1e3);
        let labels = Labels {
            map: p.map.name().to_string(),
            query: p.query.name().to_string(),
            descriptors: p.descriptors.to_string(),
            mode: mode.to_string(),
            window: cfg.window,
            notes: self.notes.to_vec(),
        };
        let world_from_q: Vec<Iso3> = subs.iter().map(|s| s.world_from_vvelo).collect();
        let hits = pooled::hits_at_5m(&world_from_q, db.poses(), &described.ranked);
        let mut out = Vec::new();
        for &method in p.registrations {
            let reg = RegistrationConfig {
                method,
                ..RegistrationConfig::default()
            };
            let pb = bar(0, &format!("{method}"));
            let report = runner::score(db, &subs, &described, &reg, &labels, &|k| {
                pb.set_position(k as u64)
            })?;
            pb.finish_and_clear();
            out.push(Evaluated {
                report,
                hits: hits.clone(),
            });
        }
        Ok(out)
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

fn plan<'a>(
    args: &'a Args,
    map: &'a dyn Sequence,
    query: &'a dyn Sequence,
    same: bool,
) -> Plan<'a> {
    Plan {
        map,
        query,
        same,
        descriptors: args.descriptors.unwrap_or(match args.model {
            Some(_) => DescriptorKind::Learned,
            None => DescriptorKind::ScanContext,
        }),
        model: args.model.as_deref(),
        keypoints: args.keypoints,
        modes: &args.mode,
        registrations: &args.registration,
        window: args.window,
        split_seconds: args.split_seconds,
        max_query_frames: args.max_query_frames,
        query_source: args.query_source,
        fov_crop: !args.no_fov_crop,
        cache: None,
        true_depth: None,
        quiet: args.json,
    }
}

/// `--sim-seeds`: every town evaluated alone, then pooled per registration method.
fn run_towns(args: &Args) -> anyhow::Result<()> {
    if args.sim_frames < 20 {
        anyhow::bail!("--sim-frames must be at least 20, got {}", args.sim_frames);
    }
    let cache = args.cache.clone().or_else(default_cache);
    let mut rows: Vec<Vec<pooled::TownRow>> = vec![Vec::new(); args.registration.len()];
    for &seed in &args.sim_seeds {
        let (_, mapping, query) =
            solvr_sim::simulated_runs(seed, &solvr_sim::TownConfig::default(), args.sim_frames)?;
        if !args.json {
            eprintln!("town {seed}: {} + {} frames", mapping.len(), query.len());
        }
        let mut p = plan(args, &mapping, &query, false);
        p.modes = &args.mode[..1];
        p.cache = cache.clone();
        if args.depth == DepthSource::True {
            p.true_depth = Some(&query);
        }
        for (k, e) in execute(&p)?.into_iter().enumerate() {
            rows[k].push(pooled::TownRow {
                seed,
                report: e.report,
                hits: e.hits,
            });
        }
    }
    let source = args.query_source.to_string();
    let pooled: Vec<pooled::Pooled> = rows
        .iter()
        .map(|r| pooled::pool(r, &source))
        .collect::<solvr_core::Result<_>>()?;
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
    let reports: Vec<EvalReport> = execute(&plan(&args, map.as_ref(), query_ref, same))?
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
