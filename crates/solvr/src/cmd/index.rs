//! `solvr index`: the map database of a sequence's LiDAR scans.

use crate::progress::bar;
use solvr_place::DescriptorKind;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub data: super::dataset::DatasetArgs,
    /// scancontext (classical, no weights) or learned (--model, else the committed weights).
    #[arg(long, default_value = "scancontext")]
    pub descriptors: DescriptorKind,
    /// Trained weights for `--descriptors learned` (default: the committed weights).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Learned keypoints kept per scan (1–10000; default 256, twice the weights'
    /// 128); `localize` uses the same.
    #[arg(long, value_parser = super::range::within(1usize, 10_000))]
    pub keypoints: Option<usize>,
    /// Only scans of the first T seconds (the map part of a time split).
    #[arg(long)]
    pub until_seconds: Option<f64>,
    /// Skip scans closer than this to the previously kept one (m, 0–1000).
    #[arg(long, default_value_t = 0.1, value_parser = super::range::within(0.0f64, 1000.0))]
    pub min_spacing: f64,
    /// Settings file (TOML, one table per stage; `solvr config dump` prints the defaults).
    /// Flags win over it, it wins over the defaults.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The map database to write (one safetensors file).
    #[arg(long)]
    pub out: PathBuf,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    solvr_io::output::check_file(&args.out, &[])?;
    let settings = solvr_localize::Settings::load_or_default(args.config.as_deref())?;
    let seq = args.data.open()?;
    // Learned descriptors without --model: the committed weights.
    let model = match (&args.model, args.descriptors) {
        (None, DescriptorKind::Learned) => Some(super::weights::required()?),
        (m, _) => m.clone(),
    };
    let describer = solvr_localize::make_describer(
        args.descriptors,
        model.as_deref(),
        args.keypoints,
        &settings.classical,
    )?;
    eprintln!("descriptors: {}", describer.describe_self());
    for n in seq.notes() {
        eprintln!("note: {n}");
    }
    let t0 = if seq.is_empty() {
        0.0
    } else {
        seq.timestamp(0)
    };
    let frames: Vec<usize> = (0..seq.len())
        .filter(|&i| args.until_seconds.is_none_or(|t| seq.timestamp(i) - t0 < t))
        .collect();
    let t = std::time::Instant::now();
    let pb = bar(frames.len() as u64, "index");
    let mut db = solvr_localize::build_map(
        seq.as_ref(),
        frames,
        describer.as_ref(),
        args.min_spacing,
        &|k| pb.set_position(k as u64 + 1),
    )?;
    pb.finish_and_clear();
    if db.is_empty() {
        anyhow::bail!("{}: no LiDAR scans to index", seq.name());
    }
    if let Some(m) = &model {
        db.describer.model = Some(m.display().to_string());
        // The count the entries hold, so a later default cannot mismatch this map's queries.
        db.describer.keypoints = Some(args.keypoints.unwrap_or(solvr_localize::LEARNED_KEYPOINTS));
    }
    db.save(&args.out)?;
    if args.json {
        let v = serde_json::json!({
            "dataset": seq.name(),
            "scans": db.len(),
            "descriptors": db.describer.kind.to_string(),
            "global_dim": db.global_dim,
            "keypoint_dim": db.kp_dim,
            "seconds": t.elapsed().as_secs_f64(),
            "out": args.out.display().to_string(),
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    println!(
        "{}: {} scans, {} descriptors (global dim {}, keypoint dim {}), {:.1} s → {}",
        seq.name(),
        db.len(),
        db.describer.kind,
        db.global_dim,
        db.kp_dim,
        t.elapsed().as_secs_f64(),
        args.out.display()
    );
    Ok(())
}
