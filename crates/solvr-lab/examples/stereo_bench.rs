//! solvr's side of the stereo benchmark (the OpenCV side is `bench/stereo/opencv_peer.py`; both
//! are run by `bench/stereo/run.sh`). Prints one JSON object: per thread count, the Middlebury
//! measures, the KITTI raw measures against LiDAR and the odometry timing.
//!
//! cargo run --release -p solvr-lab --example stereo_bench -- [--data DIR (default $SOLVR_DATA)]
//!     [--threads 1,2] [--repeats 3] [--frames 5] [--config '{"paths":"eight"}'] [--sigma]

use clap::Parser;
use solvr_stereo::SgmConfig;
use solvr_stereo::eval::{eval_kitti, eval_middlebury, kitti};
use std::path::PathBuf;

#[derive(Parser)]
#[command(about = "solvr's side of the stereo benchmark, as one JSON object")]
struct Args {
    /// The data folder (Middlebury motorcycle, KITTI raw and odometry).
    #[arg(long, env = "SOLVR_DATA")]
    data: PathBuf,
    /// Thread counts, each measured in its own pool.
    #[arg(long, value_delimiter = ',', default_value = "1,2")]
    threads: Vec<usize>,
    /// Timed runs per pair.
    #[arg(long, default_value_t = 3)]
    repeats: usize,
    /// KITTI frames per sequence.
    #[arg(long, default_value_t = 5)]
    frames: usize,
    /// The matcher's settings as JSON [default: SgmConfig::default()].
    #[arg(long)]
    config: Option<String>,
    /// Also compare a constant σ_d with σ_d from the cost curvature.
    #[arg(long = "sigma")]
    sigma_report: bool,
}

fn main() -> anyhow::Result<()> {
    let Args {
        data,
        threads,
        repeats,
        frames,
        config,
        sigma_report,
    } = Args::parse();
    let config: SgmConfig = match config {
        Some(j) => serde_json::from_str(&j)?,
        None => SgmConfig::default(),
    };
    let mut out = serde_json::Map::new();
    out.insert("config".into(), serde_json::to_value(&config)?);
    for &t in &threads {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(t).build()?;
        pool.install(|| -> anyhow::Result<()> {
            let mb = eval_middlebury(&config, &data.join("middlebury-motorcycle"), repeats)?;
            out.insert(format!("t{t}.middlebury"), serde_json::to_value(&mb)?);
            let raw = data.join("kitti-raw/2011_09_26");
            let kr = eval_kitti(&config, &raw, Some("0005"), frames, repeats, &|_| {})?;
            out.insert(format!("t{t}.kitti"), serde_json::to_value(&kr)?);
            if sigma_report && t == threads[0] {
                out.insert("sigma".into(), sigma_json(&kr.samples));
            }
            let odo = data.join("kitti-odometry");
            let ko = eval_kitti(&config, &odo, Some("06"), frames, repeats, &|_| {})?;
            out.insert(
                format!("t{t}.odometry"),
                serde_json::json!({"ms_per_pair": ko.ms_per_pair, "cpu_ms_per_pair": ko.cpu_ms_per_pair, "pairs": ko.pairs_timed}),
            );
            Ok(())
        })?;
    }
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(())
}

/// Constant σ_d against σ_d from the cost curvature: fitted Gaussian NLL of the disparity
/// errors (lower is better).
fn sigma_json(samples: &[kitti::Sample]) -> serde_json::Value {
    let (nll_const, s_const) = kitti::sigma_nll(samples, |_| 1.0, 3.0);
    let (nll_curv, s_curv) = kitti::sigma_nll(samples, |c| 1.0 / c.max(1.0).sqrt(), 3.0);
    let mut signed: Vec<f32> = samples.iter().map(|s| s.d_err_px).collect();
    let mut abs: Vec<f32> = signed.iter().map(|e| e.abs()).collect();
    let frac_1px = abs.iter().filter(|e| **e > 1.0).count() as f64 / abs.len().max(1) as f64;
    serde_json::json!({
        "median_signed_d_err_px": kitti::median(&mut signed),
        "median_abs_d_err_px": kitti::median(&mut abs),
        "frac_d_err_gt_1px": frac_1px,
        "samples": samples.len(),
        "constant": {"nll": nll_const, "sigma_d_px": s_const},
        "curvature": {"nll": nll_curv, "scale": s_curv * s_curv},
    })
}
