//! One evaluation as a library call: a [`Plan`] (map run, query run, descriptors, submap
//! modes, registrations) → [`run`] → one report per mode × registration, with the per-query
//! hits the pooled evaluation of many towns needs. The CLI's `eval` and `demo` are thin
//! front-ends of it; what a user sees of the work in progress goes through an [`Observer`].

use crate::pooled;
use crate::report::EvalReport;
use crate::runner::{self, Labels};
use solvr_core::{Iso3, Result};
use solvr_io::Sequence;
use solvr_localize::{Describer, Method, Settings, SubmapStream, make_describer};
use solvr_net::Branch;
use solvr_place::{DescriptorKind, MapDb};
use solvr_stereo::Sgm;
use solvr_submap::{Mode, Submap, SubmapConfig};
use std::path::{Path, PathBuf};

/// What the queries are.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum QuerySource {
    /// Stereo submaps of the query run (cross-modal: the paper's task).
    Stereo,
    /// The query run's own LiDAR scans, one per 2 m of travel (LiDAR to LiDAR: EgoNN's task).
    Lidar,
}

impl std::fmt::Display for QuerySource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            QuerySource::Stereo => "stereo",
            QuerySource::Lidar => "lidar",
        })
    }
}

impl std::str::FromStr for QuerySource {
    type Err = solvr_core::Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.to_ascii_lowercase().as_str() {
            "stereo" => Ok(QuerySource::Stereo),
            "lidar" => Ok(QuerySource::Lidar),
            _ => solvr_core::invalid!("unknown query source {s:?} (expected stereo or lidar)"),
        }
    }
}

/// What a long evaluation tells its user: lines, and the progress of each stage.
pub trait Observer: Sync {
    /// A line for the user (what is being done, with what).
    fn say(&self, line: &str);
    /// A stage of `total` steps begins (0: unknown).
    fn start(&self, stage: &str, total: usize);
    /// `done` steps of the current stage are done.
    fn progress(&self, done: usize);
    /// The current stage is done.
    fn finish(&self);
}

/// An observer that says nothing (tests, scripts).
pub struct Quiet;

impl Observer for Quiet {
    fn say(&self, _: &str) {}
    fn start(&self, _: &str, _: usize) {}
    fn progress(&self, _: usize) {}
    fn finish(&self) {}
}

/// Everything `eval` and `demo` share: build the map, then per mode the queries, then per
/// registration method the protocol.
pub struct Plan<'a> {
    pub map: &'a dyn Sequence,
    pub query: &'a dyn Sequence,
    pub same: bool,
    /// Fuse the query submaps from this simulated run's exact depth instead of stereo.
    pub true_depth: Option<&'a solvr_sim::SimSequence>,
    pub setup: Setup<'a>,
}

/// How a plan evaluates, whatever its runs: descriptors, submap modes, registrations and the
/// rest. One setup serves every town of a pooled evaluation ([`crate::towns`]).
#[derive(Clone)]
pub struct Setup<'a> {
    pub descriptors: DescriptorKind,
    pub model: Option<&'a Path>,
    pub keypoints: Option<usize>,
    pub modes: &'a [Mode],
    pub registrations: &'a [Method],
    /// Every stage's settings (the settings file's, or the defaults).
    pub settings: &'a Settings,
    pub window: Option<usize>,
    pub split_seconds: Option<f64>,
    pub max_query_frames: Option<usize>,
    pub query_source: QuerySource,
    pub fov_crop: bool,
    /// Keep the query submaps here (a folder per configuration).
    pub cache: Option<PathBuf>,
    /// Score the Comprehensive setup (every map scan within 20 m of a query registered).
    pub comprehensive: bool,
}

/// The fit a query's result must reach: the settings' `min_fit`, or for LiDAR queries, unless
/// the settings give one, their own higher threshold ([`solvr_reg::verify::LIDAR_QUERY_MIN_FIT`]).
fn min_fit(setup: &Setup) -> f64 {
    let verify = &setup.settings.registration.verify;
    match setup.query_source {
        QuerySource::Lidar if !setup.settings.gives("registration.verify.min_fit") => {
            solvr_reg::verify::LIDAR_QUERY_MIN_FIT
        }
        _ => verify.min_fit,
    }
}

/// The registration settings of one method: the settings' own, at the queries' [`min_fit`].
fn registration_for(setup: &Setup, method: Method) -> solvr_localize::RegistrationConfig {
    let mut reg = setup.settings.registration.clone();
    reg.solver.method = method;
    reg.verify.min_fit = min_fit(setup);
    reg
}

/// One report and the per-query hits at 5 m it was scored from.
pub struct Evaluated {
    pub report: EvalReport,
    pub hits: Vec<pooled::QueryHit>,
}

fn describer_for(p: &Plan) -> Result<Box<dyn Describer>> {
    let mut classical = p.setup.settings.classical.clone();
    if !p.setup.fov_crop {
        classical.submap_elevation_deg = None;
    }
    make_describer(
        p.setup.descriptors,
        p.setup.model,
        p.setup.keypoints,
        &classical,
    )
}

fn build_db(
    p: &Plan,
    frames: &[usize],
    describer: &dyn Describer,
    obs: &dyn Observer,
) -> Result<(MapDb, f64)> {
    let t = std::time::Instant::now();
    obs.start("index", frames.len());
    let db = solvr_localize::build_map(p.map, frames.iter().copied(), describer, 0.1, &|k| {
        obs.progress(k + 1)
    })?;
    obs.finish();
    if db.is_empty() {
        solvr_core::invalid!("{}: no LiDAR scans in the map frames", p.map.name());
    }
    Ok((db, t.elapsed().as_secs_f64()))
}

/// The queries of one mode: stereo submaps (from the cache when it has them) or LiDAR scans.
fn queries(
    p: &Plan,
    q: std::ops::Range<usize>,
    cfg: &SubmapConfig,
    obs: &dyn Observer,
) -> Result<Vec<Submap>> {
    if p.setup.query_source == QuerySource::Lidar {
        return pooled::lidar_queries(p.query, q, 2.0);
    }
    // With one band per thread the query submaps, and every figure of an evaluation, depended on
    // how many threads ran it (town 401: 1,277 Comprehensive pairs on one thread, 1,280 on two;
    // R@1 at 5 m 7.1 against 10.7 %), and the cache read one thread count's back on another.
    let stereo = p.setup.settings.stereo.clone().reproducible();
    let make = || {
        obs.start(&format!("{} submaps", cfg.mode), q.len());
        let subs = match p.true_depth {
            Some(sim) => {
                let max = p.setup.settings.stereo.max_depth;
                true_depth_submaps(sim, q.clone(), max, cfg, &|k| obs.progress(k + 1))
            }
            None => {
                let sgm = Sgm::new(stereo.clone());
                SubmapStream::from_sequence(p.query, q.clone(), &sgm, cfg, &|k| obs.progress(k + 1))
            }
        };
        obs.finish();
        subs
    };
    let Some(cache) = &p.setup.cache else {
        return make();
    };
    let mut key = serde_json::json!({
        "query": p.query.name(), "frames": [q.start, q.end], "submap": cfg, "sgm": stereo,
        "layout": "posed",
    });
    if p.true_depth.is_some() {
        key["true_depth"] = true.into();
    }
    let key = key.to_string();
    let dir = cache.join(format!(
        "{:016x}",
        solvr_core::hash::fnv1a(key.as_bytes(), solvr_core::hash::FNV_OFFSET)
    ));
    pooled::cached_submaps(&dir, &key, cfg, make)
}

/// Query submaps fused from a simulated run's exact depth (cut at the matcher's range).
fn true_depth_submaps(
    sim: &solvr_sim::SimSequence,
    q: std::ops::Range<usize>,
    max_depth: f32,
    cfg: &SubmapConfig,
    progress: &dyn Fn(usize),
) -> solvr_core::Result<Vec<Submap>> {
    let (first, max) = (q.start, max_depth);
    SubmapStream::from_depth(
        sim,
        q,
        |i| Ok(sim.true_depth(first + i, max)),
        cfg,
        progress,
    )
}

/// build the map → per submap mode: the queries, their descriptions → per registration: the
/// protocol's report.
pub fn run(p: &Plan, obs: &dyn Observer) -> Result<Vec<Evaluated>> {
    let describer = describer_for(p)?;
    let say = |s: &str| obs.say(s);
    say(&format!("descriptors: {}", describer.describe_self()));
    if p.setup.query_source == QuerySource::Lidar && p.same {
        solvr_core::invalid!("--query-source lidar needs a query run other than the map run");
    }
    let split = runner::split(p.map, p.query, p.same, p.setup.split_seconds)?;
    say(&split.note);
    let mut notes: Vec<String> = vec![split.note.clone()];
    if p.setup.query_source == QuerySource::Lidar {
        let min_fit = min_fit(&p.setup);
        notes.push(format!(
            "LiDAR queries are accepted at a fit of {min_fit} or more"
        ));
    }
    notes.extend(p.map.notes().iter().cloned());
    if !p.same {
        notes.extend(p.query.notes().iter().cloned());
    }
    let (db, index_s) = build_db(p, &split.map_frames, describer.as_ref(), obs)?;
    say(&format!(
        "map: {} LiDAR scans indexed in {index_s:.1} s",
        db.len()
    ));
    let mut q = split.query_frames.clone();
    if let Some(n) = p.setup.max_query_frames {
        q.end = q.end.min(q.start + n);
    }
    let branch = match p.setup.query_source {
        QuerySource::Stereo => Branch::Submap,
        QuerySource::Lidar => Branch::Lidar,
    };
    let mut out = Vec::new();
    for &mode in p.setup.modes {
        let cfg = describer.submap_config(&p.setup.settings.submap, mode, p.setup.window);
        let run = ModeRun {
            db: &db,
            describer: describer.as_ref(),
            branch,
            index_s,
            notes: &notes,
        };
        out.extend(run.evaluate(p, q.clone(), &cfg, obs)?);
    }
    Ok(out)
}

/// One submap mode of a plan: its queries against the indexed map, scored per registration.
struct ModeRun<'a> {
    db: &'a MapDb,
    describer: &'a dyn Describer,
    branch: Branch,
    index_s: f64,
    notes: &'a [String],
}

impl ModeRun<'_> {
    fn evaluate(
        &self,
        p: &Plan,
        q: std::ops::Range<usize>,
        cfg: &SubmapConfig,
        obs: &dyn Observer,
    ) -> Result<Vec<Evaluated>> {
        let say = |s: &str| obs.say(s);
        let (db, mode) = (self.db, cfg.mode);
        let t = std::time::Instant::now();
        let subs = queries(p, q.clone(), cfg, obs)?;
        let submap_s = t.elapsed().as_secs_f64();
        say(&format!(
            "{} {} queries ({mode}, window {}) from {} frames in {submap_s:.1} s",
            subs.len(),
            p.setup.query_source,
            cfg.window,
            q.len()
        ));
        if subs.is_empty() {
            solvr_core::invalid!(
                "{}: no query in frames {:?} (window {})",
                p.query.name(),
                q,
                cfg.window
            );
        }
        obs.start("describe", subs.len());
        let depth = p.setup.settings.registration.shortlist();
        let mut described =
            runner::describe_queries(db, &subs, self.describer, self.branch, depth, &|k| {
                obs.progress(k)
            })?;
        obs.finish();
        described
            .timings
            .add("index map (total)", self.index_s * 1e3);
        described
            .timings
            .add("depth + fuse submaps (total)", submap_s * 1e3);
        let labels = Labels {
            map: p.map.name().to_string(),
            query: p.query.name().to_string(),
            descriptors: p.setup.descriptors.to_string(),
            mode: mode.to_string(),
            window: cfg.window,
            notes: self.notes.to_vec(),
        };
        let world_from_q: Vec<Iso3> = subs.iter().map(|s| s.world_from_vvelo).collect();
        let hits = pooled::hits_at_5m(&world_from_q, db.poses(), &described.ranked);
        let mut out = Vec::new();
        for &method in p.setup.registrations {
            let reg = registration_for(&p.setup, method);
            obs.start(&format!("{method}"), 0);
            let report = runner::score(
                db,
                &subs,
                &described,
                &reg,
                &labels,
                p.setup.comprehensive,
                &|k| obs.progress(k),
            )?;
            obs.finish();
            out.push(Evaluated {
                hits: pooled::with_answers(&hits, &report.localisation_pairs),
                report,
            });
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn setup(settings: &Settings, query_source: QuerySource) -> Setup<'_> {
        Setup {
            descriptors: DescriptorKind::ScanContext,
            model: None,
            keypoints: None,
            modes: &[],
            registrations: &[],
            settings,
            window: None,
            split_seconds: None,
            max_query_frames: None,
            query_source,
            fov_crop: true,
            cache: None,
            comprehensive: false,
        }
    }

    #[test]
    fn lidar_queries_ask_a_higher_fit_unless_the_settings_give_one() {
        let defaults = Settings::default();
        let stereo = registration_for(&setup(&defaults, QuerySource::Stereo), Method::Spectral);
        let lidar = registration_for(&setup(&defaults, QuerySource::Lidar), Method::Ransac);
        assert_eq!(stereo.verify.min_fit, defaults.registration.verify.min_fit);
        assert_eq!(stereo.solver.method, Method::Spectral);
        assert_eq!(lidar.verify.min_fit, solvr_reg::verify::LIDAR_QUERY_MIN_FIT);
        assert!(lidar.verify.min_fit > stereo.verify.min_fit);
        assert_eq!(lidar.solver.method, Method::Ransac);
        let given = Settings::parse("[registration.verify]\nmin_fit = 0.3\n").unwrap();
        let lidar = registration_for(&setup(&given, QuerySource::Lidar), Method::Spectral);
        assert_eq!(lidar.verify.min_fit, 0.3);
    }
}
