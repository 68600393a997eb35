//! `solvr localize`: localise the stereo submaps of a query sequence in a map database.

use crate::progress::bar;
use solvr_eval::pipeline::{Localizer, Method, RegistrationConfig, make_describer, query_submaps};
use solvr_place::MapDb;
use solvr_stereo::{Sgm, SgmConfig};
use solvr_submap::{Mode, SubmapConfig};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Map database written by `solvr index`.
    pub map: PathBuf,
    /// Query dataset folder.
    pub dataset: PathBuf,
    /// Sequence within the dataset (KITTI odometry: 06; KITTI raw: the drive number).
    #[arg(long)]
    pub seq: Option<String>,
    /// Weights for a learned map (default: the `model` recorded in the database).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// spectral (the paper's, on descriptor correspondences), ransac, or csm (correlative scan
    /// matching, no descriptors: the default, because it is the one that registers a stereo
    /// submap to a LiDAR scan here; see BENCHMARK.md).
    #[arg(long, default_value = "csm")]
    pub registration: Method,
    /// Submap mode: bayes (occupancy fusion), naive (concatenation) or single (one frame).
    #[arg(long, default_value = "bayes")]
    pub mode: Mode,
    /// Partial submaps per complete submap (odd). Default: the learned weights' window, else 7.
    #[arg(long)]
    pub window: Option<usize>,
    /// Trajectory prefix: writes PREFIX.kitti.txt and PREFIX.tum.txt (estimated world_from_cam of
    /// each localised submap's reference frame) and PREFIX.gt.kitti.txt / .gt.tum.txt.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// One JSON object per line instead of the table.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if let Some(prefix) = &args.out {
        solvr_io::output::check_file(prefix, &[])?;
    }
    let db = MapDb::load(&args.map)?;
    let model = args
        .model
        .clone()
        .or_else(|| db.meta.get("model").map(PathBuf::from));
    let keypoints = match db.meta.get("keypoints") {
        Some(n) => Some(n.parse::<usize>().map_err(|_| {
            anyhow::anyhow!(
                "{}: meta \"keypoints\" = {n:?} is not a count",
                args.map.display()
            )
        })?),
        None => None,
    };
    let describer = make_describer(db.kind, model.as_deref(), keypoints)?;
    let seq = solvr_io::open(&args.dataset, args.seq.as_deref(), None)?;
    eprintln!(
        "map {} ({} scans, {}); descriptors: {}",
        db.name,
        db.len(),
        db.kind,
        describer.describe_self()
    );
    let mut cfg = SubmapConfig {
        mode: args.mode,
        ..SubmapConfig::default()
    };
    // The submaps are made the way the weights' training submaps were, unless told otherwise.
    if let Some(r) = describer.recipe() {
        cfg.window = r.window;
        cfg.voxel = r.fusion_voxel;
    }
    if let Some(w) = args.window {
        cfg.window = w;
    }
    let pb = bar(seq.len() as u64, "submaps");
    let subs = query_submaps(
        seq.as_ref(),
        0..seq.len(),
        &Sgm::new(SgmConfig::default()),
        &cfg,
        &|k| pb.set_position(k as u64 + 1),
    )?;
    pb.finish_and_clear();
    eprintln!(
        "{} {} submaps (window {})",
        subs.len(),
        args.mode,
        cfg.window
    );
    let reg = RegistrationConfig {
        method: args.registration,
        ..RegistrationConfig::default()
    };
    let loc = Localizer {
        db: &db,
        describer: describer.as_ref(),
        registration: &reg,
        top_k: 5,
        cam_from_velo: seq.calib().cam_from_velo,
    };
    if !args.json {
        println!(
            "{:>6} {:>9} {:>10} {:>9} {:>9} {:>9} {:>8} {:>8} {:>8}  note",
            "frame", "retrieved", "dist", "x", "y", "z", "yaw°", "inliers", "ms"
        );
    }
    let mut est = Vec::new();
    let mut gt = Vec::new();
    for s in &subs {
        let t = std::time::Instant::now();
        let l = loc.localize(s)?;
        let ms = t.elapsed().as_secs_f64() * 1e3;
        let retrieved = l.retrieved.map(|j| db.frame(j));
        let score = l.ranked.first().map(|r| r.1);
        let (inliers, note) = match &l.registration {
            Some(Ok(r)) => (r.inliers, String::new()),
            Some(Err(e)) => (0, e.clone()),
            None => (0, "empty map".into()),
        };
        let time = seq.timestamp(s.ref_frame);
        let gt_cam = seq.world_from_cam(s.ref_frame);
        if let Some(p) = l.world_from_cam {
            est.push((time, p));
            gt.push((time, gt_cam));
        }
        if args.json {
            let pose = l
                .world_from_cam
                .map(|p| solvr_core::se3::iso_to_3x4(&p).to_vec());
            println!(
                "{}",
                serde_json::json!({"ref_frame": s.ref_frame, "time": time, "retrieved_frame": retrieved,
                    "descriptor_distance": score, "world_from_cam": pose, "inliers": inliers, "ms": ms, "error": note})
            );
        } else {
            let (x, y, z, yaw) =
                l.world_from_cam
                    .map_or((f64::NAN, f64::NAN, f64::NAN, f64::NAN), |p| {
                        let t = p.translation.vector;
                        // Yaw of the virtual LiDAR (x forward, z up) is meaningful whatever the world.
                        let v = p * seq.calib().cam_from_velo;
                        (t.x, t.y, t.z, solvr_core::se3::yaw(&v).to_degrees())
                    });
            println!(
                "{:>6} {:>9} {:>10.4} {:>9.2} {:>9.2} {:>9.2} {:>8.1} {:>8} {:>8.1}  {note}",
                s.ref_frame,
                retrieved.map_or("-".into(), |f| f.to_string()),
                score.unwrap_or(f32::NAN),
                x,
                y,
                z,
                yaw,
                inliers,
                ms
            );
        }
    }
    if let Some(prefix) = &args.out {
        let with = |suffix: &str| {
            let mut p = prefix.clone().into_os_string();
            p.push(suffix);
            PathBuf::from(p)
        };
        let poses: Vec<_> = est.iter().map(|e| e.1).collect();
        let gt_poses: Vec<_> = gt.iter().map(|e| e.1).collect();
        solvr_io::trajectory::write_kitti(&with(".kitti.txt"), &poses)?;
        solvr_io::trajectory::write_tum(&with(".tum.txt"), &est)?;
        solvr_io::trajectory::write_kitti(&with(".gt.kitti.txt"), &gt_poses)?;
        solvr_io::trajectory::write_tum(&with(".gt.tum.txt"), &gt)?;
        eprintln!(
            "trajectories: {}.{{kitti,tum,gt.kitti,gt.tum}}.txt ({} poses)",
            prefix.display(),
            est.len()
        );
    }
    Ok(())
}
