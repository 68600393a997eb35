//! `solvr stereo-eval`: the stereo matcher on Middlebury and on KITTI frames that have LiDAR.

use solvr_stereo::SgmConfig;
use solvr_stereo::eval::{eval_kitti, eval_middlebury, with_threads};
use std::path::PathBuf;

#[derive(clap::Args)]
#[command(
    long_about = "Measure the stereo matcher. Middlebury: bad-2.0 (pixels without a disparity \
    counted as bad), bad-2.0 over valid pixels, density and mean absolute error, with the scene's ndisp. \
    KITTI (odometry, raw or KITTI-360): the LiDAR points projected into the rectified left image are \
    the ground truth; coverage = fraction of them with a stereo depth, median relative depth error over \
    the covered ones, overall and within 30 m (no depth cut is applied). A sequence without LiDAR is \
    only timed. ms_per_pair is the median time of the matcher alone (KITTI when given)."
)]
pub struct Args {
    /// Middlebury scene folder (im0.png, im1.png, disp0GT.pfm, calib.txt).
    #[arg(long)]
    pub middlebury: Option<PathBuf>,
    /// KITTI dataset folder.
    #[arg(long)]
    pub kitti: Option<PathBuf>,
    /// Sequence or drive of the KITTI dataset.
    #[arg(long)]
    pub seq: Option<String>,
    /// KITTI frames to use (those with a LiDAR scan, from the first).
    #[arg(long, default_value_t = 5)]
    pub frames: usize,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Runs per pair for the timing (median).
    #[arg(long, default_value_t = 1)]
    pub repeats: usize,
    /// Aggregation paths: 3, 4, 5 or 8.
    #[arg(long)]
    pub paths: Option<solvr_stereo::Paths>,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if args.middlebury.is_none() && args.kitti.is_none() {
        anyhow::bail!("nothing to measure: give --middlebury DIR and/or --kitti DATASET");
    }
    let mut config = SgmConfig::default();
    if let Some(p) = args.paths {
        config.paths = p;
    }
    let mut out = serde_json::Map::new();
    let mut ms = None;
    let (result, threads) = with_threads(args.threads, || -> anyhow::Result<()> {
        if let Some(dir) = &args.middlebury {
            let r = eval_middlebury(&config, dir, args.repeats)?;
            ms = Some(r.ms_per_pair);
            out.insert("middlebury".into(), serde_json::to_value(&r)?);
        }
        if let Some(ds) = &args.kitti {
            let pb = crate::progress::bar(args.frames as u64, "stereo");
            let r = eval_kitti(
                &config,
                ds,
                args.seq.as_deref(),
                args.frames,
                args.repeats,
                &|k| pb.set_position(k as u64),
            )?;
            pb.finish_and_clear();
            ms = Some(r.ms_per_pair);
            out.insert("kitti".into(), serde_json::to_value(&r)?);
        }
        Ok(())
    })?;
    result?;
    out.insert("ms_per_pair".into(), serde_json::json!(ms));
    out.insert("threads".into(), serde_json::json!(threads));
    out.insert("paths".into(), serde_json::to_value(config.paths)?);
    if args.json {
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    for (part, v) in &out {
        match v.as_object() {
            Some(o) => {
                for (k, x) in o {
                    println!("{:<34} {}", format!("{part}.{k}"), fmt(x));
                }
            }
            None => println!("{part:<34} {}", fmt(v)),
        }
    }
    Ok(())
}

fn fmt(v: &serde_json::Value) -> String {
    match v.as_f64() {
        Some(x) if !v.is_u64() => format!("{x:.4}"),
        _ => v.to_string(),
    }
}
