//! `solvr submaps`: stereo depth per frame → partial submaps → complete submaps (docs/DESIGN.md, stage 2),
//! written as KITTI `.bin` + PLY with an index of reference poses and frame ranges.

use anyhow::{Context, bail};
use solvr_core::Iso3;
use solvr_eval::cleanliness;
use solvr_io::Sequence;
use solvr_localize::{Fusion, SubmapStream};
use solvr_stereo::{DepthEstimator, Sgm, SgmConfig};
use solvr_submap::{Mode, SubmapConfig, metrics};
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub data: super::dataset::DatasetArgs,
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
    let seq = args.data.open()?;
    let n = seq.len();
    if n == 0 {
        bail!("{}: no frames with a pose", args.data.dataset.display());
    }
    let config = submap_config(&args)?;
    let poses = load_poses(seq.as_ref(), args.poses.as_ref())?;
    let mut notes: Vec<String> = seq.notes().to_vec();
    if config.window < 7 {
        notes.push(format!(
            "window {} (the paper fuses 7 partial submaps): {} is too short for 7",
            config.window,
            seq.name()
        ));
    }
    let built = build(seq.as_ref(), &poses, &config, args.sequential)?;
    let report = &built.report;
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
    let evals = cleanliness::against_lidar(seq.as_ref(), &report.submaps, &poses, &config)?;
    if evals.len() < report.submaps.len() && !evals.is_empty() {
        notes.push(format!(
            "precision/completeness over the {} of {} submaps whose frames have LiDAR scans",
            evals.len(),
            report.submaps.len()
        ));
    }
    let summary = Summary::new(seq.name(), &config, &built, &evals, &args, notes);
    if args.json {
        println!("{}", serde_json::to_string_pretty(&summary.json())?);
    } else {
        summary.print(report);
    }
    Ok(())
}

fn submap_config(args: &Args) -> anyhow::Result<SubmapConfig> {
    let defaults = SubmapConfig::default();
    let config = SubmapConfig {
        mode: args.mode,
        window: args.window.unwrap_or(defaults.window),
        voxel: args.voxel.unwrap_or(defaults.voxel),
        radius: args.radius.unwrap_or(defaults.radius),
        ..defaults
    };
    config.validate()?;
    Ok(config)
}

/// The submaps of a run and what building them cost.
struct Built {
    report: solvr_submap::BuildReport,
    frames: usize,
    depth_ms: f64,
    total_ms: f64,
}

/// depth → fuse over the whole run, timing the depth of each frame; with `sequential` the
/// next frame's depth is not computed while this one is fused (to time each stage alone).
fn build(
    seq: &dyn Sequence,
    poses: &[Iso3],
    config: &SubmapConfig,
    sequential: bool,
) -> anyhow::Result<Built> {
    let (n, calib) = (seq.len(), seq.calib().clone());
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
    let fusion = Fusion {
        world_from_cam: Some(poses),
        sequential,
    };
    let report = SubmapStream::measured(seq, 0..n, depth, config, &fusion, &progress)
        .with_context(|| format!("building submaps of {}", seq.name()))?;
    pb.finish_and_clear();
    Ok(Built {
        report,
        frames: n,
        depth_ms: depth_ms.into_inner().unwrap_or_else(|e| e.into_inner()),
        total_ms: started.elapsed().as_secs_f64() * 1e3,
    })
}

/// What the command reports, per frame where it is a time.
struct Summary {
    dataset: String,
    config: SubmapConfig,
    frames: usize,
    partials: usize,
    submaps: usize,
    points_mean: f64,
    ms_per_frame: f64,
    ms_depth_per_frame: f64,
    ms_fusion_per_frame: f64,
    ms_integrate_per_frame: f64,
    overlapped: bool,
    submap_mb_mean: f64,
    peak_map_mb: f64,
    /// Precision and completeness (0.3 m) and the number of submaps scored.
    clean: Option<(f64, f64, usize)>,
    out: PathBuf,
    notes: Vec<String>,
}

impl Summary {
    fn new(
        dataset: &str,
        config: &SubmapConfig,
        built: &Built,
        evals: &[metrics::Cleanliness],
        args: &Args,
        notes: Vec<String>,
    ) -> Self {
        let r = &built.report;
        let n = built.frames.max(1) as f64;
        let per_frame = |v: &[f64]| v.iter().sum::<f64>() / n;
        let precision = cleanliness::mean(evals, |c| c.precision);
        let completeness = cleanliness::mean(evals, |c| c.completeness);
        Summary {
            dataset: dataset.to_string(),
            config: config.clone(),
            frames: built.frames,
            partials: r.partials.len(),
            submaps: r.submaps.len(),
            points_mean: r.submaps.iter().map(|s| s.cloud.len()).sum::<usize>() as f64
                / r.submaps.len().max(1) as f64,
            ms_per_frame: built.total_ms / n,
            ms_depth_per_frame: built.depth_ms / n,
            ms_fusion_per_frame: per_frame(&r.frame_ms),
            ms_integrate_per_frame: per_frame(&r.integrate_ms),
            overlapped: !args.sequential,
            submap_mb_mean: r.submap_bytes.iter().sum::<usize>() as f64
                / r.submap_bytes.len().max(1) as f64
                / 1e6,
            peak_map_mb: r.peak_bytes as f64 / 1e6,
            clean: precision
                .zip(completeness)
                .map(|(p, c)| (p, c, evals.len())),
            out: args.out.clone(),
            notes,
        }
    }

    fn json(&self) -> serde_json::Value {
        let c = &self.config;
        let mut v = serde_json::json!({
            "dataset": self.dataset,
            "mode": c.mode.to_string(),
            "window": c.window,
            "voxel": c.voxel,
            "radius": c.radius,
            "frames": self.frames,
            "partials": self.partials,
            "submaps": self.submaps,
            "points_mean": self.points_mean,
            "ms_per_frame": self.ms_per_frame,
            "ms_depth_per_frame": self.ms_depth_per_frame,
            "ms_fusion_per_frame": self.ms_fusion_per_frame,
            "ms_integrate_per_frame": self.ms_integrate_per_frame,
            "overlapped": self.overlapped,
            "submap_mb_mean": self.submap_mb_mean,
            "peak_map_mb": self.peak_map_mb,
            "out": self.out.display().to_string(),
            "notes": self.notes,
        });
        if let Some((p, c, k)) = self.clean {
            v["precision_0_3m"] = p.into();
            v["completeness_0_3m"] = c.into();
            v["submaps_evaluated"] = k.into();
        }
        v
    }

    fn print(&self, report: &solvr_submap::BuildReport) {
        let c = &self.config;
        for note in &self.notes {
            println!("note: {note}");
        }
        println!("{:<22}{}", "dataset", self.dataset);
        println!(
            "{:<22}{} (window {}, voxel {} m, radius {} m)",
            "mode", c.mode, c.window, c.voxel, c.radius
        );
        println!(
            "{:<22}{} from {} frames",
            "partial submaps", self.partials, self.frames
        );
        for p in &report.partials {
            println!(
                "{:<22}frames {}..{} (ref {})",
                "", p.frames.start, p.frames.end, p.ref_frame
            );
        }
        println!("{:<22}{}", "complete submaps", self.submaps);
        println!("{:<22}{:.0}", "points (mean)", self.points_mean);
        println!(
            "{:<22}{:.1} ms wall (depth {:.1} and fusion {:.1}{})",
            "per frame",
            self.ms_per_frame,
            self.ms_depth_per_frame,
            self.ms_fusion_per_frame,
            if self.overlapped { ", overlapped" } else { "" }
        );
        println!(
            "{:<22}{:.1} MB per submap, peak {:.1} MB live",
            "memory", self.submap_mb_mean, self.peak_map_mb
        );
        if let Some((p, c, k)) = self.clean {
            println!(
                "{:<22}{:.1} % / {:.1} % (vs LiDAR, {k} submaps)",
                "precision / compl.",
                100.0 * p,
                100.0 * c,
            );
        }
        println!("{:<22}{}", "written to", self.out.display());
    }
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
