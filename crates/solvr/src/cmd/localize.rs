//! `solvr localize`: localise the stereo submaps of a query sequence in a map database.

use crate::progress::bar;
use solvr_core::{Iso3, se3};
use solvr_eval::Outcome;
use solvr_io::Sequence;
use solvr_localize::{Agreement, along_the_run};
use solvr_localize::{
    Describer, Localization, Localizer, Method, RegistrationConfig, Settings, SubmapStream,
    make_describer,
};
use solvr_place::MapDb;
use solvr_stereo::Sgm;
use solvr_submap::Mode;
use solvr_submap::Submap;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Map database written by `solvr index`.
    pub map: PathBuf,
    #[command(flatten)]
    pub data: super::dataset::DatasetArgs,
    /// Weights for a learned map (default: the `model` recorded in the database).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// spectral (the paper's, on descriptor correspondences), ransac, or csm (correlative scan
    /// matching, no descriptors: the default unless the settings file chooses, because it is
    /// the one that registers a stereo submap to a LiDAR scan here; see BENCHMARK.md).
    #[arg(long)]
    pub registration: Option<Method>,
    /// How many of the nearest map scans by descriptor are registered and verified; the answer
    /// is the best-fitting (1–100; default: the settings file's, else 25; 1 is the paper's
    /// pipeline, the top-1 alone).
    #[arg(long, value_parser = super::range::within(1usize, solvr_localize::MAX_CANDIDATES))]
    pub candidates: Option<usize>,
    /// Submap mode: bayes (occupancy fusion, the default), naive (concatenation) or single
    /// (one frame).
    #[arg(long)]
    pub mode: Option<Mode>,
    /// Partial submaps per complete submap (odd). Default: the learned weights' window, else 7.
    #[arg(long)]
    pub window: Option<usize>,
    /// Output prefix: writes PREFIX.kitti.txt and PREFIX.tum.txt (estimated world_from_cam of
    /// each accepted submap's reference frame), PREFIX.gt.kitti.txt / .gt.tum.txt (the dataset's
    /// poses of the same frames) and PREFIX.png (top view: map scans and every estimate, accepted
    /// or rejected by verification).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// The query dataset's poses are in the map's world frame (e.g. the simulator's two drives of
    /// one town), so each result's error against them is printed. Implied when the map was
    /// indexed from the query's own sequence.
    #[arg(long)]
    pub same_world: bool,
    /// Settings file (TOML, one table per stage; `solvr config dump` prints the defaults).
    /// Flags win over it, it wins over the defaults.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// One JSON object per line instead of the table.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if let Some(prefix) = &args.out {
        solvr_io::output::check_file(prefix, &[])?;
    }
    let settings = Settings::load_or_default(args.config.as_deref())?;
    let db = MapDb::load(&args.map)?;
    let describer = describer_of(&db, &args, &settings)?;
    let seq = args.data.open()?;
    eprintln!(
        "map {} ({} scans, {}); descriptors: {}",
        db.name,
        db.len(),
        db.describer.kind,
        describer.describe_self()
    );
    let subs = submaps(seq.as_ref(), describer.as_ref(), &args, &settings)?;
    let reg = registration(&args, &settings);
    let loc = Localizer {
        db: &db,
        describer: describer.as_ref(),
        registration: &reg,
        top_k: 5,
        cam_from_velo: seq.calib().cam_from_velo,
    };
    let same_world = args.same_world || db.name == seq.name();
    if !args.json {
        print_header(same_world);
    }
    let pb = bar(subs.len() as u64, "localize");
    let mut rows = Vec::new();
    let mut estimates = Vec::new();
    for s in &subs {
        let t = std::time::Instant::now();
        let l = loc.localize(s)?;
        estimates.push(l.world_from_vvelo);
        rows.push(Row::new(&l, s, seq.as_ref(), &db, same_world, t.elapsed()));
        pb.inc(1);
    }
    pb.finish_and_clear();
    let trajectory: Vec<Iso3> = subs.iter().map(|s| s.world_from_vvelo).collect();
    let tol = reg.agreement;
    let cam_from_velo = seq.calib().cam_from_velo;
    verify_along_the_run(&mut rows, &estimates, &trajectory, &tol, cam_from_velo);
    for row in &rows {
        if args.json {
            println!("{}", row.json());
        } else {
            row.print(cam_from_velo);
        }
    }
    let accepted = rows.iter().filter(|r| r.localized).count();
    eprintln!(
        "{accepted} of {} submaps localised (each registered to the best-fitting of its {} nearest map scans; accepted by verification: fit ≥ {:.2} and the estimates of at least {} submaps within {} places along the run agree, none better supported contradicting it)",
        rows.len(),
        reg.shortlist().min(db.len()),
        reg.verify.min_fit,
        tol.min_support,
        tol.window
    );
    if same_world {
        let wrong = rows.iter().filter(|r| r.localized && !r.correct()).count();
        eprintln!(
            "{wrong} accepted result(s) off by more than 5° or 2 m against the dataset's poses"
        );
    }
    if let Some(prefix) = &args.out {
        write_outputs(prefix, &rows, &db)?;
    }
    Ok(())
}

/// verify, across the run: a fitting pose is accepted when enough submaps near it along the run
/// have estimates that agree with it; each answer becomes the run's consensus of them.
fn verify_along_the_run(
    rows: &mut [Row],
    world_from_vvelo: &[Option<Iso3>],
    trajectory: &[Iso3],
    tol: &Agreement,
    cam_from_velo: Iso3,
) {
    let run = along_the_run(world_from_vvelo, trajectory, tol);
    for (row, v) in rows.iter_mut().zip(run) {
        row.support = v.agreeing.len();
        row.agrees = v.agrees;
        row.localized &= v.agrees;
        if let Some(p) = v.world_from_submap {
            let world_from_cam = p * cam_from_velo.inverse();
            row.world_from_cam = Some(world_from_cam);
            row.error = row
                .error
                .map(|_| solvr_eval::protocol::pose_error(&world_from_cam, &row.gt_world_from_cam));
        }
    }
}

/// The file's registration settings, with the method of `--registration`, else the file's,
/// else csm.
fn registration(args: &Args, settings: &Settings) -> RegistrationConfig {
    let mut reg = settings.registration.clone();
    let from_file = settings
        .gives("registration.method")
        .then_some(reg.solver.method);
    reg.solver.method = args.registration.or(from_file).unwrap_or(Method::Csm);
    if let Some(n) = args.candidates {
        reg.candidates = n;
    }
    reg
}

fn describer_of(
    db: &MapDb,
    args: &Args,
    settings: &Settings,
) -> anyhow::Result<Box<dyn Describer>> {
    let spec = &db.describer;
    let model = args
        .model
        .clone()
        .or_else(|| spec.model.as_ref().map(PathBuf::from));
    let describer = make_describer(
        spec.kind,
        model.as_deref(),
        spec.keypoints,
        &settings.classical,
    )?;
    describer
        .check_map(db)
        .map_err(|e| anyhow::anyhow!("{}: {e}", args.map.display()))?;
    Ok(describer)
}

/// depth → fuse, the submaps made the way the weights' training submaps were unless told otherwise.
fn submaps(
    seq: &dyn Sequence,
    describer: &dyn Describer,
    args: &Args,
    settings: &Settings,
) -> anyhow::Result<Vec<Submap>> {
    let mode = args.mode.unwrap_or(settings.submap.mode);
    let cfg = describer.submap_config(&settings.submap, mode, args.window);
    let pb = bar(seq.len() as u64, "submaps");
    let subs = SubmapStream::from_sequence(
        seq,
        0..seq.len(),
        &Sgm::new(settings.stereo.clone()),
        &cfg,
        &|k| pb.set_position(k as u64 + 1),
    )?;
    pb.finish_and_clear();
    eprintln!(
        "{} {} submaps (window {})",
        subs.len(),
        cfg.mode,
        cfg.window
    );
    Ok(subs)
}

/// One submap's answer.
struct Row {
    ref_frame: usize,
    time: f64,
    retrieved_frame: Option<usize>,
    /// The answer's place in the descriptor ranking (0: the top-1).
    rank: Option<usize>,
    descriptor_distance: Option<f32>,
    world_from_cam: Option<Iso3>,
    /// The dataset's pose of the reference frame.
    gt_world_from_cam: Iso3,
    inliers: usize,
    confidence: Option<f64>,
    /// How many submaps near it along the run have estimates that, carried over by the
    /// trajectory, agree with this one.
    support: usize,
    /// The support reaches what verification asks for.
    agrees: bool,
    localized: bool,
    /// (RRE °, RTE m) against the dataset's pose, when it is in the map's world.
    error: Option<(f64, f64)>,
    ms: f64,
    note: String,
}

impl Row {
    fn new(
        l: &Localization,
        s: &Submap,
        seq: &dyn Sequence,
        db: &MapDb,
        same_world: bool,
        took: std::time::Duration,
    ) -> Row {
        let (inliers, note) = match &l.registration {
            Some(Ok(r)) => (r.inliers, String::new()),
            Some(Err(e)) => (0, e.clone()),
            None => (0, "empty map".into()),
        };
        let gt = seq.world_from_cam(s.ref_frame);
        let error = l
            .world_from_cam
            .filter(|_| same_world)
            .map(|p| solvr_eval::protocol::pose_error(&p, &gt));
        Row {
            ref_frame: s.ref_frame,
            time: seq.timestamp(s.ref_frame),
            retrieved_frame: l.retrieved.map(|j| db.frame(j)),
            rank: l.rank,
            descriptor_distance: l.rank.and_then(|k| l.ranked.get(k)).map(|r| r.1),
            world_from_cam: l.world_from_cam,
            gt_world_from_cam: gt,
            inliers,
            confidence: l.verdict.map(|v| v.confidence),
            support: 0,
            agrees: false,
            localized: l.verdict.is_some_and(|v| v.localized),
            error,
            ms: took.as_secs_f64() * 1e3,
            note,
        }
    }

    /// Within the success rule (5°, 2 m) of the dataset's pose.
    fn correct(&self) -> bool {
        self.error
            .is_some_and(|(rre, rte)| solvr_eval::protocol::is_success(rre, rte))
    }

    fn json(&self) -> serde_json::Value {
        let pose = self
            .world_from_cam
            .map(|p| solvr_core::se3::iso_to_3x4(&p).to_vec());
        serde_json::json!({"ref_frame": self.ref_frame, "time": self.time,
            "retrieved_frame": self.retrieved_frame, "rank": self.rank, "descriptor_distance": self.descriptor_distance,
            "world_from_cam": pose, "inliers": self.inliers, "confidence": self.confidence,
            "agrees": self.agrees, "support": self.support, "localized": self.localized, "error_m": self.error.map(|e| e.1),
            "error_deg": self.error.map(|e| e.0), "ms": self.ms, "error": self.note})
    }

    fn print(&self, cam_from_velo: Iso3) {
        let (x, y, z, yaw) =
            self.world_from_cam
                .map_or((f64::NAN, f64::NAN, f64::NAN, f64::NAN), |p| {
                    let t = p.translation.vector;
                    // Yaw of the virtual LiDAR (x forward, z up) is meaningful whatever the world.
                    (t.x, t.y, t.z, se3::yaw(&(p * cam_from_velo)).to_degrees())
                });
        let error = self
            .error
            .map_or(String::new(), |(t, r)| format!(" {t:>8.2} {r:>7.1}"));
        println!(
            "{:>6} {:>9} {:>10.4} {:>9.2} {:>9.2} {:>9.2} {:>8.1} {:>8} {:>5.2} {:>3}{error} {:>8.1}  {}",
            self.ref_frame,
            self.retrieved_frame.map_or("-".into(), |f| f.to_string()),
            self.descriptor_distance.unwrap_or(f32::NAN),
            x,
            y,
            z,
            yaw,
            self.inliers,
            self.confidence.unwrap_or(0.0),
            if self.localized { "yes" } else { "no" },
            self.ms,
            self.note
        );
    }
}

fn print_header(same_world: bool) {
    let error = if same_world {
        format!(" {:>8} {:>7}", "err m", "err°")
    } else {
        String::new()
    };
    println!(
        "{:>6} {:>9} {:>10} {:>9} {:>9} {:>9} {:>8} {:>8} {:>5} {:>3}{error} {:>8}  note",
        "frame", "retrieved", "dist", "x", "y", "z", "yaw°", "inliers", "conf", "ok", "ms"
    );
}

/// The accepted trajectory, the dataset's poses of the same frames, and the top view.
fn write_outputs(prefix: &std::path::Path, rows: &[Row], db: &MapDb) -> anyhow::Result<()> {
    let with = |suffix: &str| {
        let mut p = prefix.to_path_buf().into_os_string();
        p.push(suffix);
        PathBuf::from(p)
    };
    let accepted: Vec<&Row> = rows.iter().filter(|r| r.localized).collect();
    let est: Vec<(f64, Iso3)> = accepted
        .iter()
        .filter_map(|r| Some((r.time, r.world_from_cam?)))
        .collect();
    let gt: Vec<(f64, Iso3)> = accepted
        .iter()
        .map(|r| (r.time, r.gt_world_from_cam))
        .collect();
    let poses: Vec<Iso3> = est.iter().map(|e| e.1).collect();
    let gt_poses: Vec<Iso3> = gt.iter().map(|e| e.1).collect();
    solvr_io::trajectory::write_kitti(&with(".kitti.txt"), &poses)?;
    solvr_io::trajectory::write_tum(&with(".tum.txt"), &est)?;
    solvr_io::trajectory::write_kitti(&with(".gt.kitti.txt"), &gt_poses)?;
    solvr_io::trajectory::write_tum(&with(".gt.tum.txt"), &gt)?;
    let geo = solvr_core::ground::Geometry::new(&[], db.poses());
    let map_xy: Vec<[f64; 2]> = geo.db_xyz.iter().map(|p| geo.ground_xy(p)).collect();
    let estimates: Vec<([f64; 2], Outcome)> = rows
        .iter()
        .filter_map(|r| {
            let p = r.world_from_cam?.translation.vector;
            let outcome = if r.localized {
                Outcome::Accepted
            } else {
                Outcome::Rejected
            };
            Some((geo.ground_xy(&p), outcome))
        })
        .collect();
    solvr_eval::plot::top_view(
        &with(".png"),
        &format!(
            "Map scans (grey) and the localised submaps ({} accepted)",
            accepted.len()
        ),
        &map_xy,
        &estimates,
    )?;
    eprintln!(
        "written: {}.{{kitti,tum,gt.kitti,gt.tum}}.txt ({} accepted poses) and {}.png",
        prefix.display(),
        est.len(),
        prefix.display()
    );
    Ok(())
}
