//! `solvr describe`: run one branch of the network on a point cloud.

use anyhow::Context;
use solvr_net::{Branch, Model};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Point cloud (.bin, .ply, .pcd) in the (virtual) LiDAR frame.
    cloud: PathBuf,
    /// Which branch: `lidar` (scans) or `submap` (stereo submaps).
    #[arg(long, default_value = "lidar")]
    branch: String,
    /// A weight file written by `solvr train`, or a preset (`small`, `small-shared`, `medium`,
    /// `paper`, ...: seeded random weights).
    /// Default: the committed weights, found as `solvr demo` finds them.
    #[arg(long)]
    model: Option<String>,
    /// Seed of the random initialisation when no weight file is given.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print JSON instead of a summary.
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let branch: Branch = args.branch.parse()?;
    let name = match &args.model {
        Some(m) => m.clone(),
        None => super::weights::required()?.display().to_string(),
    };
    let mut model = match name.parse::<solvr_net::Preset>() {
        Ok(preset) => {
            let config = preset.config();
            eprintln!(
                "note: no weights given: `{}` model with a random initialisation (seed {}); \
                 its descriptors are not meaningful",
                name, args.seed
            );
            Model::new(config, args.seed)?
        }
        Err(_) => Model::load(std::path::Path::new(&name))?,
    };
    // The keypoints every other command keeps, so a described cloud matches a map entry.
    model.set_num_keypoints(solvr_localize::LEARNED_KEYPOINTS);
    let cloud = solvr_io::read_cloud(&args.cloud)
        .with_context(|| format!("reading {}", args.cloud.display()))?;
    let t0 = std::time::Instant::now();
    let d = model.describe(&cloud, branch)?;
    let ms = t0.elapsed().as_secs_f64() * 1e3;
    let dim = model.config().desc_dim;
    if args.json {
        let keypoints: Vec<serde_json::Value> = d
            .keypoints
            .iter()
            .enumerate()
            .map(|(i, xyz)| {
                serde_json::json!({
                    "xyz": xyz,
                    "sigma": d.sigma[i],
                    "descriptor": &d.descriptors[i * dim..(i + 1) * dim],
                })
            })
            .collect();
        let out = serde_json::json!({
            "branch": branch.to_string(),
            "model": model.config().name,
            "global": d.global,
            "keypoints": keypoints,
            "ms": ms,
        });
        println!("{}", serde_json::to_string(&out)?);
    } else {
        let norm = d.global.iter().map(|v| v * v).sum::<f32>().sqrt();
        println!("branch      {branch}");
        println!("model       {}", model.config().name);
        println!("points      {}", cloud.len());
        println!("global      {} numbers, |g| = {norm:.4}", d.global.len());
        println!("keypoints   {}", d.keypoints.len());
        if let (Some(lo), Some(hi)) = (d.sigma.first(), d.sigma.last()) {
            println!("sigma       {lo:.4} … {hi:.4}");
        }
        println!("ms          {ms:.1}");
    }
    Ok(())
}
