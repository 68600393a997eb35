//! Runs the docs/DESIGN.md, stage 6 protocol: map and queries from datasets, descriptions, retrieval, Top-1 and
//! Comprehensive registration, and the report.

use crate::plot::Outcome;
use crate::protocol::{self, Geometry, PairResult};
use crate::report::{EvalReport, QueryRow, RecallReport};
use rayon::prelude::*;
use solvr_core::{Iso3, Result};
use solvr_io::Sequence;
use solvr_localize::{Describer, Place, RegistrationConfig, Timings};
use solvr_net::Branch;
use solvr_place::MapDb;
use solvr_submap::Submap;
use std::borrow::Cow;
use std::collections::HashMap;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Recall@1…25, as the paper's curve.
pub const MAX_N: usize = 25;
/// Positives for Top-1 and Comprehensive registration (and the 20 m recall).
pub const RADIUS_M: f64 = 20.0;

/// Comprehensive pairs in 2 m bins of query–scan distance, to [`RADIUS_M`]: one evaluation's
/// and many towns' pooled alike.
pub fn by_distance(pairs: &[PairResult]) -> Vec<protocol::DistanceBin> {
    protocol::success_by_distance(pairs, 2.0, RADIUS_M)
}

/// Which frames form the map and which the queries.
#[derive(Clone, Debug)]
pub struct Split {
    pub map_frames: Vec<usize>,
    pub query_frames: std::ops::Range<usize>,
    pub note: String,
}

/// Map = LiDAR frames, queries = stereo frames. With the same sequence for both and a split of
/// T seconds, the map is the first T seconds and the queries the rest (EgoNN's KITTI-00 rule);
/// without a split, the map is the whole run's LiDAR and the queries its own stereo submaps.
pub fn split(
    map: &dyn Sequence,
    query: &dyn Sequence,
    same: bool,
    split_s: Option<f64>,
) -> Result<Split> {
    let lidar = |s: &dyn Sequence, r: std::ops::Range<usize>| -> Vec<usize> {
        r.filter(|&i| s.has_lidar(i)).collect()
    };
    match (same, split_s) {
        (true, Some(t)) => {
            if map.is_empty() {
                solvr_core::invalid!("{}: no frames", map.name());
            }
            let t0 = map.timestamp(0);
            let cut = (0..map.len())
                .find(|&i| map.timestamp(i) - t0 >= t)
                .unwrap_or(map.len());
            if cut == 0 || cut == map.len() {
                solvr_core::invalid!(
                    "{}: a split at {t} s leaves no map or no queries ({} frames, {:.1} s)",
                    map.name(),
                    map.len(),
                    map.timestamp(map.len() - 1) - t0
                );
            }
            Ok(Split {
                map_frames: lidar(map, 0..cut),
                query_frames: cut..map.len(),
                note: format!(
                    "time split at {t} s: map = LiDAR of frames 0..{cut}, queries = stereo submaps of frames {cut}..{}",
                    map.len()
                ),
            })
        }
        (true, None) => Ok(Split {
            map_frames: lidar(map, 0..map.len()),
            query_frames: 0..query.len(),
            note: "same run: map = its LiDAR scans, queries = its stereo submaps (cross-modal)"
                .into(),
        }),
        (false, _) => Ok(Split {
            map_frames: lidar(map, 0..map.len()),
            query_frames: 0..query.len(),
            note: format!(
                "map = LiDAR of {}, queries = stereo submaps of {}",
                map.name(),
                query.name()
            ),
        }),
    }
}

/// What is known about the queries after describing and retrieving (shared by every
/// registration method of an ablation).
pub struct Described {
    pub places: Vec<Place>,
    pub ranked: Vec<Vec<usize>>,
    pub timings: Timings,
}

/// Describes and retrieves every query, ranking the `depth` nearest map entries (at least the
/// Recall@N curve's 25; more when registration re-ranks more candidates); `branch` says which
/// branch sees them (stereo submaps, or LiDAR scans for the LiDAR-to-LiDAR rung).
pub fn describe_queries(
    db: &MapDb,
    submaps: &[Submap],
    describer: &dyn Describer,
    branch: Branch,
    depth: usize,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<Described> {
    let depth = depth.max(MAX_N);
    let mut timings = Timings::default();
    let mut places = Vec::with_capacity(submaps.len());
    let mut ranked = Vec::with_capacity(submaps.len());
    for (k, s) in submaps.iter().enumerate() {
        let place = timings.time("describe query", || describer.place(&s.cloud, branch))?;
        let r = timings.time("retrieve", || db.retrieve(&place.query, depth));
        ranked.push(r.into_iter().map(|x| x.0).collect());
        places.push(place);
        progress(k + 1);
    }
    Ok(Described {
        places,
        ranked,
        timings,
    })
}

/// Labels that go into the report.
#[derive(Clone, Debug, Default)]
pub struct Labels {
    pub map: String,
    pub query: String,
    pub descriptors: String,
    pub mode: String,
    pub window: usize,
    pub notes: Vec<String>,
}

/// Registers every needed pair with `reg` and scores the protocol; without `comprehensive`
/// only each query's top-1 and its candidates are registered (the Comprehensive setup, every
/// map scan within 20 m, is most of a csm evaluation's time).
pub fn score(
    db: &MapDb,
    submaps: &[Submap],
    d: &Described,
    reg: &RegistrationConfig,
    labels: &Labels,
    comprehensive: bool,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<EvalReport> {
    let world_from_q: Vec<Iso3> = submaps.iter().map(|s| s.world_from_vvelo).collect();
    let geo = Geometry::new(&world_from_q, db.poses());
    let r5 = protocol::recall(&geo, &d.ranked, 5.0, MAX_N);
    let r20 = protocol::recall(&geo, &d.ranked, RADIUS_M, MAX_N);
    let pairs = Pairs {
        db,
        submaps,
        d,
        reg,
        geo: &geo,
        progress,
        done: AtomicUsize::new(0),
    };
    let (top1_res, comp_res, localised) = pairs.register_all(comprehensive);
    let mut answers = vec![Vec::new(); submaps.len()];
    for p in &localised {
        answers[p.query].push(p.db);
    }
    let answer_r1 = |radius_m| protocol::recall(&geo, &answers, radius_m, 1).at_n(1);

    let mut timings = d.timings.clone();
    for p in comp_res.iter().filter(|p| !p.failed) {
        timings.add(&format!("register ({})", reg.solver.method), p.ms);
    }
    let query_rows = query_rows(&geo, db, submaps, d, &top1_res, &localised);
    Ok(EvalReport {
        map: labels.map.clone(),
        query: labels.query.clone(),
        descriptors: labels.descriptors.clone(),
        registration: reg.solver.method.to_string(),
        mode: labels.mode.clone(),
        window: labels.window,
        queries: submaps.len(),
        candidates: db.len(),
        recall: RecallReport {
            chance_r1_5m: protocol::chance_recall_at_1(&geo, 5.0),
            chance_r1_20m: protocol::chance_recall_at_1(&geo, RADIUS_M),
            answer_r1_5m: answer_r1(5.0),
            answer_r1_20m: answer_r1(RADIUS_M),
            candidates: reg.shortlist(),
            ..RecallReport::new(&r5, &r20)
        },
        top1: protocol::top1_summary(&top1_res),
        comprehensive: protocol::comprehensive_summary(&comp_res),
        comprehensive_10m: protocol::comprehensive_within(&comp_res, protocol::NEAR_PAIR_M),
        localisation: protocol::acceptance_summary(&localised),
        by_distance: by_distance(&comp_res),
        timing_ms: timings.summary(),
        notes: labels.notes.clone(),
        map_xy: geo.db_xyz.iter().map(|p| geo.ground_xy(p)).collect(),
        query_rows,
        top1_pairs: top1_res,
        comprehensive_pairs: comp_res,
        localisation_pairs: localised,
    })
}

/// What registering a (query, map scan) pair needs, and the count of pairs done for `progress`.
struct Pairs<'a> {
    db: &'a MapDb,
    submaps: &'a [Submap],
    d: &'a Described,
    reg: &'a RegistrationConfig,
    geo: &'a Geometry,
    progress: &'a (dyn Fn(usize) + Sync),
    done: AtomicUsize,
}

impl Pairs<'_> {
    /// The Top-1 pairs, the Comprehensive pairs and every query's answer (verified), scored.
    fn register_all(
        &self,
        comprehensive: bool,
    ) -> (Vec<PairResult>, Vec<PairResult>, Vec<PairResult>) {
        let top1 = protocol::top1_pairs(self.geo, &self.d.ranked, RADIUS_M);
        let comp = match comprehensive {
            true => protocol::comprehensive_pairs(self.geo, RADIUS_M),
            false => Vec::new(),
        };
        // Top-1 pairs are a subset of the Comprehensive ones: register each pair once.
        let comp_res: Vec<PairResult> = comp.par_iter().map(|k| self.run(k)).collect();
        let lookup: HashMap<(usize, usize), &PairResult> =
            comp_res.iter().map(|p| ((p.query, p.db), p)).collect();
        let top1_res: Vec<PairResult> = top1.iter().map(|k| self.registered(&lookup, k)).collect();
        let mut localised = self.localised(&lookup);
        verify_along_the_run(&mut localised, self.db, self.submaps, &self.reg.agreement);
        (top1_res, comp_res, localised)
    }

    /// Registers query `q` to map scan `j` and scores it.
    fn run(&self, k: &(usize, usize)) -> PairResult {
        self.run_with(self.reg, k)
    }

    /// [`Pairs::run`] with registration settings `reg`.
    fn run_with(&self, reg: &RegistrationConfig, &(q, j): &(usize, usize)) -> PairResult {
        let gt = self.db.world_from_velo(j).inverse() * self.submaps[q].world_from_vvelo;
        let est = reg
            .register(
                self.db.describer.kind,
                &self.d.places[q],
                self.db.keypoints(j),
                self.db.structure(j),
            )
            .ok();
        (self.progress)(self.done.fetch_add(1, Ordering::Relaxed) + 1);
        protocol::score(
            q,
            j,
            self.geo.distance(q, j),
            est.as_ref()
                .map(|r| (&r.target_from_source, r.inliers, r.ms)),
            &gt,
        )
    }

    /// The pair's result from `lookup` when it was registered already, else registered now.
    fn registered(
        &self,
        lookup: &HashMap<(usize, usize), &PairResult>,
        k: &(usize, usize),
    ) -> PairResult {
        lookup
            .get(k)
            .map(|p| (*p).clone())
            .unwrap_or_else(|| self.run(k))
    }

    /// Every query's answer, however far (what `localize` would have answered): the best fit
    /// among its first `candidates` retrievals, each registered and verified.
    fn localised(&self, lookup: &HashMap<(usize, usize), &PairResult>) -> Vec<PairResult> {
        let n = self.reg.shortlist();
        let queries: Vec<usize> = (0..self.d.ranked.len()).collect();
        // Places are ranked by the solver's answer alone, as `localize` ranks them
        // (`RegistrationConfig::answer_only`); the chosen one's pose is the full registration's.
        let ranking = self.reg.answer_only();
        queries
            .par_iter()
            .filter_map(|&q| {
                let candidates = self.d.ranked[q].iter().take(n).enumerate();
                let registered = candidates.map(|(rank, &j)| {
                    let p = match ranking {
                        Cow::Borrowed(_) => self.registered(lookup, &(q, j)),
                        Cow::Owned(ref plain) => self.run_with(plain, &(q, j)),
                    };
                    PairResult {
                        rank,
                        ..self.verified(p)
                    }
                });
                let best = RegistrationConfig::best_fitting(registered, |p| p.confidence)?;
                Some(match ranking {
                    Cow::Borrowed(_) => best,
                    Cow::Owned(_) => PairResult {
                        rank: best.rank,
                        ..self.verified(self.registered(lookup, &(q, best.db)))
                    },
                })
            })
            .collect()
    }

    /// The pair's result with verification's verdict on its pose.
    fn verified(&self, p: PairResult) -> PairResult {
        // Only these are verified: the Comprehensive pairs' verdicts would go unread.
        let verdict = p.estimate.map(|t| {
            self.reg
                .verdict(&self.d.places[p.query], self.db.structure(p.db), &t)
        });
        PairResult {
            confidence: verdict.map(|v| v.confidence),
            localized: verdict.is_some_and(|v| v.localized),
            ..p
        }
    }
}

/// verify, across the run: a fitting top-1 result is accepted when enough queries near it along
/// the run have estimates that, carried over by the query run's trajectory, agree with it; each
/// answer becomes the run's consensus of them, and is scored as that.
fn verify_along_the_run(
    localised: &mut [PairResult],
    db: &MapDb,
    submaps: &[Submap],
    tol: &solvr_localize::Agreement,
) {
    let mut estimates = vec![None; submaps.len()];
    for p in localised.iter() {
        estimates[p.query] = p.estimate.map(|e| db.world_from_velo(p.db) * e);
    }
    let trajectory: Vec<Iso3> = submaps.iter().map(|s| s.world_from_vvelo).collect();
    let run = solvr_localize::along_the_run(&estimates, &trajectory, tol);
    for p in localised.iter_mut() {
        let v = &run[p.query];
        p.agreeing = v.agreeing.clone();
        p.agrees = v.agrees;
        p.localized &= v.agrees;
        if let Some(world_from_vvelo) = v.world_from_submap {
            let velo_from_world = db.world_from_velo(p.db).inverse();
            let est = velo_from_world * world_from_vvelo;
            let gt = velo_from_world * submaps[p.query].world_from_vvelo;
            (p.rre_deg, p.rte_m) = protocol::pose_error(&est, &gt);
            p.success = protocol::is_success(p.rre_deg, p.rte_m);
            p.estimate = Some(est);
        }
    }
}

/// What happened to each query, for the top view and the per-query report.
fn query_rows(
    geo: &Geometry,
    db: &MapDb,
    submaps: &[Submap],
    d: &Described,
    top1_res: &[PairResult],
    localised: &[PairResult],
) -> Vec<QueryRow> {
    let top1_by_q: HashMap<usize, &PairResult> = top1_res.iter().map(|p| (p.query, p)).collect();
    let localised_by_q: HashMap<usize, &PairResult> =
        localised.iter().map(|p| (p.query, p)).collect();
    (0..submaps.len())
        .map(|q| {
            let top = d.ranked[q].first().copied();
            let outcome = if geo.within(q, RADIUS_M).is_empty() {
                Outcome::NoMapNearby
            } else {
                match top1_by_q.get(&q) {
                    Some(p) if p.success => Outcome::Localised,
                    Some(_) => Outcome::RegistrationFailed,
                    None => Outcome::WrongPlace,
                }
            };
            QueryRow {
                query: q,
                ref_frame: submaps[q].ref_frame,
                ground_xy: geo.ground_xy(&geo.query_xyz[q]),
                top1_db: top.map(|j| db.frame(j)),
                top1_distance_m: top.map(|j| geo.distance(q, j)),
                outcome,
                confidence: localised_by_q.get(&q).and_then(|p| p.confidence),
                localized: localised_by_q.get(&q).is_some_and(|p| p.localized),
            }
        })
        .collect()
}
