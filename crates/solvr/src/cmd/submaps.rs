//! `solvr submaps`: stereo depth per frame → partial submaps → complete submaps (docs/DESIGN.md, stage 2),
//! written as KITTI `.bin` + PLY with an index of reference poses and frame ranges.

use anyhow::{Context, bail};
use solvr_core::Iso3;
use solvr_io::Sequence;
use solvr_stereo::{DepthEstimator, Sgm, SgmConfig};
use solvr_submap::{Mode, SubmapConfig, metrics};
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Args)]
pub struct Args {
    /// Dataset folder (KITTI odometry, KITTI raw, KITTI-360; detected).
    pub dataset: PathBuf,
    /// Sequence or drive (e.g. 06, 0005).
    #[arg(long)]
    pub seq: Option<String>,
    /// Dataset format, when detection is not wanted: kitti, kitti360, kitti-raw.
    #[arg(long)]
    pub format: Option<solvr_io::Format>,
    /// single | naive | bayes.
    #[arg(long, default_value = "bayes")]
    pub mode: Mode,
    /// Output folder (created): NNNNNN.bin / .ply, index.txt and poses.txt (world_from_vvelo
    /// of each submap, KITTI format), written under a temporary name and renamed when complete.
    #[arg(long)]
    pub out: PathBuf,
    /// Replace the contents of a non-empty output folder.
    #[arg(long)]
    pub force: bool,
    /// Partial submaps per complete submap (odd; the paper uses 7; short sequences need 1 or 3).
    #[arg(long)]
    pub window: Option<usize>,
    /// Voxel size (m, 0.02–2; default 0.1).
    #[arg(long, value_parser = super::range::within(0.02f32, 2.0))]
    pub voxel: Option<f32>,
    /// Crop radius (m, 1–500) around the reference pose, in the virtual LiDAR frame's xy plane.
    #[arg(long, value_parser = super::range::within(1.0f32, 500.0))]
    pub radius: Option<f32>,
    /// Camera trajectory (KITTI or TUM format) to use instead of the ground-truth poses.
    #[arg(long)]
    pub poses: Option<PathBuf>,
    /// Compute each frame's depth and fusion one after the other instead of overlapping the
    /// next frame's depth with this frame's fusion (to time each stage alone).
    #[arg(long)]
    pub sequential: bool,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    solvr_io::output::check_folder(&args.out, args.force)?;
    let seq = solvr_io::open(&args.dataset, args.seq.as_deref(), args.format)?;
    let n = seq.len();
    if n == 0 {
        bail!("{}: no frames with a pose", args.dataset.display());
    }
    let defaults = SubmapConfig::default();
    let config = SubmapConfig {
        mode: args.mode,
        window: args.window.unwrap_or(defaults.window),
        voxel: args.voxel.unwrap_or(defaults.voxel),
        radius: args.radius.unwrap_or(defaults.radius),
        ..defaults
    };
    config.validate()?;
    let poses = load_poses(seq.as_ref(), args.poses.as_ref())?;
    let calib = seq.calib().clone();
    let mut notes: Vec<String> = seq.notes().to_vec();
    if config.window < 7 {
        notes.push(format!(
            "window {} (the paper fuses 7 partial submaps): {} is too short for 7",
            config.window,
            seq.name()
        ));
    }

    let sgm = Sgm::new(SgmConfig {
        max_depth: config.sensor.max_depth,
        ..SgmConfig::default()
    });
    let pb = crate::progress::bar(n as u64, "submaps");
    let started = Instant::now();
    let depth_ms = std::sync::Mutex::new(0.0);
    let depth = |i: usize| {
        let t = Instant::now();
        let (l, r) = seq.stereo(i)?;
        let d = sgm.estimate(&l, &r, &calib);
        *depth_ms.lock().unwrap_or_else(|e| e.into_inner()) += t.elapsed().as_secs_f64() * 1e3;
        d
    };
    let progress = |k: usize| pb.set_position(k as u64);
    let report = if args.sequential {
        solvr_submap::build_submaps_report(&mut |i| depth(i), n, &poses, &calib, &config, &progress)
    } else {
        // Depth of the next frame is computed while this one is fused (same output, less wall
        // time).
        solvr_core::pipeline::prefetch(n, depth, |next| {
            solvr_submap::build_submaps_report(next, n, &poses, &calib, &config, &progress)
        })
    }
    .with_context(|| format!("building submaps of {}", seq.name()))?;
    let depth_ms = depth_ms.into_inner().unwrap_or_else(|e| e.into_inner());
    pb.finish_and_clear();
    let total_ms = started.elapsed().as_secs_f64() * 1e3;

    if report.submaps.iter().all(|s| s.cloud.is_empty()) {
        bail!(
            "{}: no submap has a point ({} submaps from {n} frames); nothing written to {}",
            seq.name(),
            report.submaps.len(),
            args.out.display()
        );
    }
    solvr_io::posed::replace_dir(&args.out, |dir| write_submaps(dir, &report.submaps))
        .with_context(|| format!("writing {}", args.out.display()))?;

    // Cleanliness against the LiDAR scans of each submap's frames, where there are any.
    let mut evals = Vec::new();
    for s in &report.submaps {
        let mut scans = Vec::new();
        for j in s.frames.clone().filter(|&j| seq.has_lidar(j)) {
            if let Some(scan) = seq.lidar(j)? {
                scans.push((seq.world_from_velo(j), scan));
            }
        }
        if scans.is_empty() {
            continue;
        }
        evals.push(metrics::against_scans(
            &s.cloud,
            &s.world_from_vvelo,
            &scans,
            &poses[s.frames.clone()],
            &calib,
            config.sensor.near,
            config.sensor.max_depth,
            config.radius,
            0.3,
        ));
    }
    if !report.submaps.is_empty() && evals.len() < report.submaps.len() && !evals.is_empty() {
        notes.push(format!(
            "precision/completeness over the {} of {} submaps whose frames have LiDAR scans",
            evals.len(),
            report.submaps.len()
        ));
    }
    let mean = |f: &dyn Fn(&metrics::Cleanliness) -> f64| {
        (!evals.is_empty()).then(|| evals.iter().map(f).sum::<f64>() / evals.len() as f64)
    };
    let precision = mean(&|c| c.precision);
    let completeness = mean(&|c| c.completeness);
    let points_mean = if report.submaps.is_empty() {
        0.0
    } else {
        report.submaps.iter().map(|s| s.cloud.len()).sum::<usize>() as f64
            / report.submaps.len() as f64
    };
    let fusion_ms = report.frame_ms.iter().sum::<f64>() / n as f64;
    let integrate_ms = report.integrate_ms.iter().sum::<f64>() / n as f64;
    let mb_mean = report.submap_bytes.iter().sum::<usize>() as f64
        / report.submap_bytes.len().max(1) as f64
        / 1e6;

    if args.json {
        let mut v = serde_json::json!({
            "dataset": seq.name(),
            "mode": config.mode.to_string(),
            "window": config.window,
            "voxel": config.voxel,
            "radius": config.radius,
            "frames": n,
            "partials": report.partials.len(),
            "submaps": report.submaps.len(),
            "points_mean": points_mean,
            "ms_per_frame": total_ms / n as f64,
            "ms_depth_per_frame": depth_ms / n as f64,
            "ms_fusion_per_frame": fusion_ms,
            "ms_integrate_per_frame": integrate_ms,
            "overlapped": !args.sequential,
            "submap_mb_mean": mb_mean,
            "peak_map_mb": report.peak_bytes as f64 / 1e6,
            "out": args.out.display().to_string(),
            "notes": notes,
        });
        if let (Some(p), Some(c)) = (precision, completeness) {
            v["precision_0_3m"] = p.into();
            v["completeness_0_3m"] = c.into();
            v["submaps_evaluated"] = evals.len().into();
        }
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        for note in &notes {
            println!("note: {note}");
        }
        println!("{:<22}{}", "dataset", seq.name());
        println!(
            "{:<22}{} (window {}, voxel {} m, radius {} m)",
            "mode", config.mode, config.window, config.voxel, config.radius
        );
        println!(
            "{:<22}{} from {n} frames",
            "partial submaps",
            report.partials.len()
        );
        for p in &report.partials {
            println!(
                "{:<22}frames {}..{} (ref {})",
                "", p.frames.start, p.frames.end, p.ref_frame
            );
        }
        println!("{:<22}{}", "complete submaps", report.submaps.len());
        println!("{:<22}{points_mean:.0}", "points (mean)");
        println!(
            "{:<22}{:.1} ms wall (depth {:.1} and fusion {:.1}{})",
            "per frame",
            total_ms / n as f64,
            depth_ms / n as f64,
            fusion_ms,
            if args.sequential { "" } else { ", overlapped" }
        );
        println!(
            "{:<22}{mb_mean:.1} MB per submap, peak {:.1} MB live",
            "memory",
            report.peak_bytes as f64 / 1e6
        );
        if let (Some(p), Some(c)) = (precision, completeness) {
            println!(
                "{:<22}{:.1} % / {:.1} % (vs LiDAR, {} submaps)",
                "precision / compl.",
                100.0 * p,
                100.0 * c,
                evals.len()
            );
        }
        println!("{:<22}{}", "written to", args.out.display());
    }
    Ok(())
}

/// The folder's files: each submap as `.bin` and `.ply`, `index.txt`, and `poses.txt`.
fn write_submaps(
    dir: &std::path::Path,
    submaps: &[solvr_submap::Submap],
) -> solvr_core::Result<()> {
    let mut index = String::from("# id ref_frame first_frame end_frame points mode\n");
    for (k, s) in submaps.iter().enumerate() {
        solvr_io::bin::write_bin(&dir.join(format!("{k:06}.bin")), &s.cloud)?;
        solvr_io::ply::write_ply(&dir.join(format!("{k:06}.ply")), &s.cloud, &[])?;
        index.push_str(&format!(
            "{k:06} {} {} {} {} {}\n",
            s.ref_frame,
            s.frames.start,
            s.frames.end,
            s.cloud.len(),
            s.mode
        ));
    }
    let ref_poses: Vec<Iso3> = submaps.iter().map(|s| s.world_from_vvelo).collect();
    solvr_io::trajectory::write_kitti(&dir.join("poses.txt"), &ref_poses)?;
    solvr_core::atomic::write_atomic(dir.join("index.txt"), index.as_bytes())
}

fn load_poses(seq: &dyn Sequence, path: Option<&PathBuf>) -> anyhow::Result<Vec<Iso3>> {
    let n = seq.len();
    let Some(path) = path else {
        return Ok((0..n).map(|i| seq.world_from_cam(i)).collect());
    };
    let traj = solvr_io::trajectory::read_trajectory(path)?;
    if traj.len() != n {
        bail!(
            "{}: {} poses, but {} has {n} frames (one pose per frame, in order)",
            path.display(),
            traj.len(),
            seq.name()
        );
    }
    Ok(traj.into_iter().map(|(_, p)| p).collect())
}
