//! `solvr eval`: the paper's protocol (SPEC §6) on any folder the readers accept.

use crate::progress::bar;
use anyhow::Context;
use solvr_eval::pipeline::{Method, RegistrationConfig, make_describer, query_submaps};
use solvr_eval::runner::{self, Labels};
use solvr_eval::{EvalReport, report};
use solvr_io::Sequence;
use solvr_place::DescriptorKind;
use solvr_stereo::{Sgm, SgmConfig};
use solvr_submap::{Mode, SubmapConfig};
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct Args {
    /// Map dataset, `PATH[:SEQ]` (its LiDAR scans form the database).
    #[arg(long)]
    pub map: String,
    /// Query dataset, `PATH[:SEQ]` (its stereo submaps are the queries); may equal --map.
    #[arg(long)]
    pub query: String,
    #[arg(long, default_value = "scancontext")]
    pub descriptors: DescriptorKind,
    /// Registration method(s), comma-separated for an ablation: spectral, ransac, csm.
    #[arg(long, default_value = "spectral", value_delimiter = ',')]
    pub registration: Vec<Method>,
    /// Trained weights (safetensors) for `--descriptors learned`.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Learned keypoints kept per cloud, the most salient first (default: the weights' 128).
    #[arg(long)]
    pub keypoints: Option<usize>,
    /// Submap mode(s), comma-separated for an ablation: bayes, naive, single.
    #[arg(long, default_value = "bayes", value_delimiter = ',')]
    pub mode: Vec<Mode>,
    /// Partial submaps per complete submap (odd).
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

/// Everything `eval` and `demo` share: build the map, then per mode the submaps, then per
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
    pub quiet: bool,
}

pub fn execute(p: &Plan) -> anyhow::Result<Vec<EvalReport>> {
    let describer = make_describer(p.descriptors, p.model, p.keypoints)?;
    let say = |s: &str| {
        if !p.quiet {
            eprintln!("{s}");
        }
    };
    say(&format!("descriptors: {}", describer.describe_self()));
    let split = runner::split(p.map, p.query, p.same, p.split_seconds)?;
    say(&split.note);
    let mut notes: Vec<String> = vec![split.note.clone()];
    notes.extend(p.map.notes().iter().cloned());
    if !p.same {
        notes.extend(p.query.notes().iter().cloned());
    }
    let t = std::time::Instant::now();
    let pb = bar(split.map_frames.len() as u64, "index");
    let db = solvr_eval::pipeline::build_map(
        p.map,
        split.map_frames.iter().copied(),
        describer.as_ref(),
        0.1,
        &|k| pb.set_position(k as u64 + 1),
    )?;
    pb.finish_and_clear();
    let index_s = t.elapsed().as_secs_f64();
    say(&format!(
        "map: {} LiDAR scans indexed in {index_s:.1} s",
        db.len()
    ));
    if db.is_empty() {
        anyhow::bail!("{}: no LiDAR scans in the map frames", p.map.name());
    }
    let mut q = split.query_frames.clone();
    if let Some(n) = p.max_query_frames {
        q.end = q.end.min(q.start + n);
    }
    let sgm = Sgm::new(SgmConfig::default());
    let mut reports = Vec::new();
    for &mode in p.modes {
        let mut cfg = SubmapConfig {
            mode,
            ..SubmapConfig::default()
        };
        if let Some(w) = p.window {
            cfg.window = w;
        }
        let t = std::time::Instant::now();
        let pb = bar(q.len() as u64, &format!("{mode} submaps"));
        let subs = query_submaps(p.query, q.clone(), &sgm, &cfg, &|k| {
            pb.set_position(k as u64 + 1)
        })?;
        pb.finish_and_clear();
        let submap_s = t.elapsed().as_secs_f64();
        say(&format!(
            "{} {mode} submaps (window {}) from {} frames in {submap_s:.1} s",
            subs.len(),
            cfg.window,
            q.len()
        ));
        if subs.is_empty() {
            anyhow::bail!(
                "{}: no complete submap in frames {:?} (window {})",
                p.query.name(),
                q,
                cfg.window
            );
        }
        let pb = bar(subs.len() as u64, "describe");
        let mut described = runner::describe_queries(&db, &subs, describer.as_ref(), &|k| {
            pb.set_position(k as u64)
        })?;
        pb.finish_and_clear();
        described.timings.add("index map (total)", index_s * 1e3);
        described
            .timings
            .add("depth + fuse submaps (total)", submap_s * 1e3);
        let labels = Labels {
            map: p.map.name().to_string(),
            query: p.query.name().to_string(),
            descriptors: p.descriptors.to_string(),
            mode: mode.to_string(),
            window: cfg.window,
            notes: notes.clone(),
        };
        for &method in p.registrations {
            let reg = RegistrationConfig {
                method,
                ..RegistrationConfig::default()
            };
            let pb = bar(0, &format!("{method}"));
            let r = runner::score(&db, &subs, &described, &reg, &labels, &|k| {
                pb.set_position(k as u64)
            })?;
            pb.finish_and_clear();
            reports.push(r);
        }
    }
    Ok(reports)
}

pub fn print_tables(reports: &[EvalReport]) {
    for (_, t) in report::tables(reports) {
        println!("{}", t.to_text());
    }
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let map = open(&args.map)?;
    let same = args.map == args.query;
    let query = if same { None } else { Some(open(&args.query)?) };
    let query_ref: &dyn Sequence = query.as_deref().unwrap_or(map.as_ref());
    let reports = execute(&Plan {
        map: map.as_ref(),
        query: query_ref,
        same,
        descriptors: args.descriptors,
        model: args.model.as_deref(),
        keypoints: args.keypoints,
        modes: &args.mode,
        registrations: &args.registration,
        window: args.window,
        split_seconds: args.split_seconds,
        max_query_frames: args.max_query_frames,
        quiet: args.json,
    })?;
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
