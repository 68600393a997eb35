//! `solvr register`: two point clouds, FPFH features, spectral matching or RANSAC, optional ICP.

use anyhow::{Context, bail};
use solvr_reg::fpfh::FpfhConfig;
use solvr_reg::icp::{IcpConfig, IcpMethod};
use solvr_reg::{Method, PipelineConfig, register_clouds};
use std::path::PathBuf;

#[derive(clap::Args)]
#[command(
    long_about = "Estimate target_from_source, the rigid transform that maps SOURCE points \
    into TARGET's frame. Both clouds (.bin, .ply, .pcd) are voxel-downsampled, described with FPFH \
    (normals 1.0 m, features 1.5 m) on uniformly sampled keypoints, matched by mutual nearest \
    neighbour in descriptor space and registered by spectral matching + weighted least squares \
    (default) or RANSAC (3-point samples, 10,000 iterations, 0.5 m). --method csm skips features: \
    correlative scan matching searches yaw and a ±20 m xy grid for the pose that puts the most \
    non-ground source points on occupied target cells (both clouds gravity-aligned sensor frames), \
    then refines by ICP; it is the method that works between a stereo submap and a LiDAR scan. \
    --icp refines the result \
    point-to-plane against the full clouds. --json prints one object: target_from_source (4×4 \
    row-major), inliers, ms."
)]
pub struct Args {
    /// Cloud to move.
    pub source: PathBuf,
    /// Cloud that stays.
    pub target: PathBuf,
    /// Local features (only fpfh is available before a network is trained).
    #[arg(long, default_value = "fpfh")]
    pub features: String,
    /// spectral, ransac or csm.
    #[arg(long, default_value = "spectral")]
    pub method: Method,
    /// Voxel size (m, 0.05–5) before features.
    #[arg(long, default_value_t = 0.3, value_parser = super::range::within(0.05f32, 5.0))]
    pub voxel: f32,
    /// Keypoint grid (m, 0.1–20): one keypoint per cell.
    #[arg(long, default_value_t = 1.0, value_parser = super::range::within(0.1f32, 20.0))]
    pub keypoint_voxel: f32,
    /// Refine with point-to-plane ICP.
    #[arg(long)]
    pub icp: bool,
    /// RANSAC seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// One JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if args.features != "fpfh" {
        bail!("--features {}: only fpfh is available", args.features);
    }
    if !(args.voxel > 0.0 && args.keypoint_voxel > 0.0) {
        bail!("--voxel and --keypoint-voxel must be positive");
    }
    let read =
        |p: &PathBuf| solvr_io::read_cloud(p).with_context(|| format!("reading {}", p.display()));
    let (source, target) = (read(&args.source)?, read(&args.target)?);
    let cfg = PipelineConfig {
        fpfh: FpfhConfig {
            voxel: args.voxel,
            keypoints: solvr_reg::fpfh::KeypointMode::Uniform {
                voxel: args.keypoint_voxel,
            },
            ..Default::default()
        },
        solver: solvr_reg::Solver {
            method: args.method,
            seed: args.seed,
            ..Default::default()
        },
        icp: args.icp.then(|| IcpConfig {
            method: IcpMethod::PointToPlane,
            voxel: args.voxel,
            ..Default::default()
        }),
    };
    let (res, stats) = register_clouds(&source, &target, &cfg).with_context(|| {
        format!(
            "registering {} to {}",
            args.source.display(),
            args.target.display()
        )
    })?;
    let m = solvr_core::se3::iso_to_4x4(&res.target_from_source);
    if args.json {
        let v = serde_json::json!({
            "target_from_source": m,
            "inliers": res.inliers,
            "ms": res.ms,
            "method": args.method.to_string(),
            "correspondences": stats.correspondences,
        });
        println!("{}", serde_json::to_string(&v)?);
        return Ok(());
    }
    println!("target_from_source:");
    for r in 0..4 {
        println!(
            "  {:>12.6} {:>12.6} {:>12.6} {:>12.6}",
            m[r * 4],
            m[r * 4 + 1],
            m[r * 4 + 2],
            m[r * 4 + 3]
        );
    }
    println!("method            {}", args.method);
    println!(
        "keypoints         {} source, {} target",
        stats.source_keypoints, stats.target_keypoints
    );
    println!("correspondences   {}", stats.correspondences);
    println!("inliers           {}", res.inliers);
    println!(
        "time              {:.1} ms (features {:.1}, matching {:.1}, solve {:.2}, icp {:.1})",
        res.ms, stats.features_ms, stats.matching_ms, stats.solve_ms, stats.icp_ms
    );
    Ok(())
}
