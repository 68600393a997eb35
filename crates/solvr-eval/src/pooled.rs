//! One evaluation over many simulated towns: each town's mapping run gives the map, its query
//! run the queries (stereo submaps, or LiDAR scans for the LiDAR-to-LiDAR rung), and the hits
//! are pooled over towns, with a per-town breakdown and recall split by revisit type (a query
//! driving the way the map did, the other way, or across it). The towns' query submaps do not
//! depend on the descriptors, so they are cached: a second evaluation of other weights on the
//! same towns only describes, retrieves and registers.

use crate::protocol::{self, AcceptanceSummary, Geometry, PairResult, RegSummary};
use crate::report::{EvalReport, RecallReport};
use nalgebra::Vector3;
use serde::Serialize;
use solvr_core::{Error, Iso3, Result};
use solvr_io::Sequence;
use solvr_submap::{Submap, SubmapConfig};
use std::path::Path;

/// How a query meets the map where it is evaluated.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Revisit {
    /// Within 45° of the nearest map scan's heading.
    Same,
    /// Within 45° of its opposite.
    Reverse,
    Crossing,
}

impl Revisit {
    pub const ALL: [Revisit; 3] = [Revisit::Same, Revisit::Reverse, Revisit::Crossing];

    /// From the two headings (the LiDAR x axes) in the ground plane.
    pub fn of(world_from_query: &Iso3, world_from_map: &Iso3, up: &Vector3<f64>) -> Revisit {
        let heading = |p: &Iso3| {
            let x = p.rotation * Vector3::x();
            (x - up * x.dot(up)).normalize()
        };
        let c = heading(world_from_query).dot(&heading(world_from_map));
        let deg = c.clamp(-1.0, 1.0).acos().to_degrees();
        if deg <= 45.0 {
            Revisit::Same
        } else if deg >= 135.0 {
            Revisit::Reverse
        } else {
            Revisit::Crossing
        }
    }
}

/// One query at 5 m: its revisit type, whether the top 1 and top 5 hold a scan within 5 m,
/// and whether the localiser's answer (the best-fitting candidate) is within 5 m.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct QueryHit {
    pub query: usize,
    pub revisit: Revisit,
    pub hit1: bool,
    pub hit5: bool,
    pub answer_hit: bool,
}

/// `hits` with each query's answer from a report's localisation pairs.
pub fn with_answers(hits: &[QueryHit], localised: &[PairResult]) -> Vec<QueryHit> {
    let near: std::collections::HashSet<usize> = (localised.iter())
        .filter(|p| p.distance_m <= 5.0)
        .map(|p| p.query)
        .collect();
    hits.iter()
        .map(|h| QueryHit {
            answer_hit: near.contains(&h.query),
            ..*h
        })
        .collect()
}

/// The queries evaluated at 5 m (a map scan within 5 m), in query order.
pub fn hits_at_5m(world_from_query: &[Iso3], map: &[Iso3], ranked: &[Vec<usize>]) -> Vec<QueryHit> {
    let geo = Geometry::new(world_from_query, map);
    (0..world_from_query.len())
        .filter_map(|q| {
            let nearest = (0..map.len())
                .map(|j| (j, geo.distance(q, j)))
                .min_by(|a, b| a.1.total_cmp(&b.1))?;
            if nearest.1 > 5.0 {
                return None;
            }
            let within = |n: usize| ranked[q].iter().take(n).any(|&j| geo.distance(q, j) <= 5.0);
            Some(QueryHit {
                query: q,
                revisit: Revisit::of(&world_from_query[q], &map[nearest.0], &geo.up),
                hit1: within(1),
                hit5: within(5),
                answer_hit: false,
            })
        })
        .collect()
}

/// Recall at 5 m of one group of queries.
#[derive(Clone, Debug, Default, Serialize)]
pub struct GroupRecall {
    pub evaluated: usize,
    pub r1_5m: Option<f64>,
    pub r5_5m: Option<f64>,
    pub answer_r1_5m: Option<f64>,
}

impl GroupRecall {
    fn of<'a>(hits: impl Iterator<Item = &'a QueryHit>) -> Self {
        let (mut n, mut h1, mut h5, mut ha) = (0, 0, 0, 0);
        for h in hits {
            n += 1;
            h1 += h.hit1 as usize;
            h5 += h.hit5 as usize;
            ha += h.answer_hit as usize;
        }
        let frac = |h: usize| (n > 0).then(|| h as f64 / n as f64);
        Self {
            evaluated: n,
            r1_5m: frac(h1),
            r5_5m: frac(h5),
            answer_r1_5m: frac(ha),
        }
    }
}

/// One town's figures.
#[derive(Clone, Debug, Serialize)]
pub struct TownRow {
    pub seed: u64,
    pub report: EvalReport,
    pub hits: Vec<QueryHit>,
}

#[derive(Clone, Debug, Serialize)]
pub struct PooledRevisit {
    pub revisit: Revisit,
    #[serde(flatten)]
    pub recall: GroupRecall,
}

/// The pooled evaluation of one (descriptors, registration) over many towns; `recall`, `top1`
/// and `comprehensive` have a single evaluation's keys.
#[derive(Clone, Debug, Serialize)]
pub struct Pooled {
    pub descriptors: String,
    pub registration: String,
    pub query_source: String,
    pub towns: Vec<u64>,
    pub queries: usize,
    pub recall: RecallReport,
    pub by_revisit: Vec<PooledRevisit>,
    pub top1: RegSummary,
    pub comprehensive: RegSummary,
    /// The Comprehensive pairs up to [`protocol::NEAR_PAIR_M`] apart.
    pub comprehensive_10m: RegSummary,
    /// The Comprehensive pairs by distance, 2 m bins.
    pub by_distance: Vec<protocol::DistanceBin>,
    pub localisation: AcceptanceSummary,
    pub per_town: Vec<TownSummary>,
    pub localisation_pairs: Vec<PairResult>,
}

/// One line of the per-town breakdown.
#[derive(Clone, Debug, Serialize)]
pub struct TownSummary {
    pub seed: u64,
    pub queries: usize,
    pub evaluated_5m: usize,
    pub r1_5m: Option<f64>,
    pub r5_5m: Option<f64>,
    pub comprehensive_pairs: usize,
    pub comprehensive_acc: Option<f64>,
}

/// The mean of per-town fractions weighted by how many queries each town evaluated: the
/// fraction over all towns' queries at once.
fn weighted(parts: impl Iterator<Item = (Option<f64>, usize)>) -> Option<f64> {
    let (s, n) = parts.fold((0.0, 0usize), |(s, n), (v, k)| match v {
        Some(v) => (s + v * k as f64, n + k),
        None => (s, n),
    });
    (n > 0).then(|| s / n as f64)
}

/// The towns' recall as one evaluation over all their queries.
fn pool_recall(reports: &[&EvalReport]) -> RecallReport {
    let r = |f: &dyn Fn(&RecallReport) -> (Option<f64>, usize)| {
        weighted(reports.iter().map(|e| f(&e.recall)))
    };
    let curve = |f: &dyn Fn(&RecallReport) -> (&[Option<f64>], usize)| -> Vec<Option<f64>> {
        let n = reports
            .iter()
            .map(|e| f(&e.recall).0.len())
            .max()
            .unwrap_or(0);
        (0..n)
            .map(|k| {
                weighted(
                    reports
                        .iter()
                        .map(|e| f(&e.recall))
                        .map(|(c, w)| (c.get(k).copied().flatten(), w)),
                )
            })
            .collect()
    };
    RecallReport {
        r1_5m: r(&|x| (x.r1_5m, x.evaluated_5m)),
        r5_5m: r(&|x| (x.r5_5m, x.evaluated_5m)),
        r1_20m: r(&|x| (x.r1_20m, x.evaluated_20m)),
        r5_20m: r(&|x| (x.r5_20m, x.evaluated_20m)),
        evaluated_5m: reports.iter().map(|e| e.recall.evaluated_5m).sum(),
        evaluated_20m: reports.iter().map(|e| e.recall.evaluated_20m).sum(),
        curve_5m: curve(&|x| (&x.curve_5m, x.evaluated_5m)),
        curve_20m: curve(&|x| (&x.curve_20m, x.evaluated_20m)),
        chance_r1_5m: r(&|x| (x.chance_r1_5m, x.evaluated_5m)),
        chance_r1_20m: r(&|x| (x.chance_r1_20m, x.evaluated_20m)),
        answer_r1_5m: r(&|x| (x.answer_r1_5m, x.evaluated_5m)),
        answer_r1_20m: r(&|x| (x.answer_r1_20m, x.evaluated_20m)),
        candidates: reports.first().map_or(1, |e| e.recall.candidates),
    }
}

/// Pools towns evaluated with one (descriptors, registration): recall over all their queries,
/// registration over all their pairs (the protocol's own summaries of the pooled pairs).
pub fn pool(rows: &[TownRow], query_source: &str) -> Result<Pooled> {
    let first = rows
        .first()
        .ok_or_else(|| Error::invalid("no town to pool"))?;
    let reports: Vec<&EvalReport> = rows.iter().map(|r| &r.report).collect();
    let hits: Vec<&QueryHit> = rows.iter().flat_map(|r| &r.hits).collect();
    let all = |f: &dyn Fn(&EvalReport) -> &Vec<PairResult>| -> Vec<PairResult> {
        reports.iter().flat_map(|e| f(e).iter().cloned()).collect()
    };
    let comprehensive = all(&|e| &e.comprehensive_pairs);
    let localisation_pairs = all(&|e| &e.localisation_pairs);
    Ok(Pooled {
        descriptors: first.report.descriptors.clone(),
        registration: first.report.registration.clone(),
        query_source: query_source.to_string(),
        towns: rows.iter().map(|t| t.seed).collect(),
        queries: rows.iter().map(|t| t.report.queries).sum(),
        recall: pool_recall(&reports),
        by_revisit: Revisit::ALL
            .iter()
            .map(|&k| PooledRevisit {
                revisit: k,
                recall: GroupRecall::of(hits.iter().copied().filter(|h| h.revisit == k)),
            })
            .collect(),
        top1: protocol::top1_summary(&all(&|e| &e.top1_pairs)),
        comprehensive: protocol::comprehensive_summary(&comprehensive),
        comprehensive_10m: protocol::comprehensive_within(&comprehensive, protocol::NEAR_PAIR_M),
        by_distance: crate::runner::by_distance(&comprehensive),
        localisation: protocol::acceptance_summary(&localisation_pairs),
        localisation_pairs,
        per_town: rows
            .iter()
            .map(|t| {
                let g = GroupRecall::of(t.hits.iter());
                TownSummary {
                    seed: t.seed,
                    queries: t.report.queries,
                    evaluated_5m: g.evaluated,
                    r1_5m: g.r1_5m,
                    r5_5m: g.r5_5m,
                    comprehensive_pairs: t.report.comprehensive.pairs,
                    comprehensive_acc: t.report.comprehensive.acc,
                }
            })
            .collect(),
    })
}

/// The LiDAR scans of `frames` as queries (the LiDAR-to-LiDAR rung): each scan one "submap" in
/// its own LiDAR frame, one per `spacing_m` of travel.
pub fn lidar_queries(
    seq: &dyn Sequence,
    frames: std::ops::Range<usize>,
    spacing_m: f64,
) -> Result<Vec<Submap>> {
    let mut out = Vec::new();
    for i in solvr_io::spaced_lidar_frames(seq, frames, spacing_m) {
        if let Some(cloud) = seq.lidar(i)? {
            out.push(Submap {
                cloud,
                world_from_vvelo: seq.world_from_velo(i),
                ref_frame: i,
                frames: i..i + 1,
                mode: solvr_submap::Mode::Single,
            });
        }
    }
    Ok(out)
}

/// Query submaps read from `dir` when a complete earlier build is there (`key.txt` equal to
/// `key`), otherwise made by `make` and written there whole ([`solvr_io::posed`]: the clouds
/// and poses, plus each submap's reference and frame range in `frames.txt`).
pub fn cached_submaps(
    dir: &Path,
    key: &str,
    config: &SubmapConfig,
    make: impl FnOnce() -> Result<Vec<Submap>>,
) -> Result<Vec<Submap>> {
    if std::fs::read_to_string(dir.join("key.txt")).is_ok_and(|k| k == key) {
        return read_submaps(dir, config);
    }
    let subs = make()?;
    solvr_io::posed::replace_dir(dir, |tmp| {
        let items = subs.iter().map(|s| (&s.cloud, s.world_from_vvelo));
        solvr_io::posed::write_posed(tmp, "submaps", items)?;
        let frames: String = (subs.iter())
            .map(|s| format!("{} {} {}\n", s.ref_frame, s.frames.start, s.frames.end))
            .collect();
        std::fs::write(tmp.join("frames.txt"), frames).map_err(|e| Error::io(tmp, e))?;
        std::fs::write(tmp.join("key.txt"), key).map_err(|e| Error::io(tmp, e))
    })?;
    Ok(subs)
}

fn read_submaps(dir: &Path, config: &SubmapConfig) -> Result<Vec<Submap>> {
    let posed = solvr_io::posed::read_posed(dir, "submaps")?;
    let path = dir.join("frames.txt");
    let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
    let frames: Vec<[usize; 3]> = text
        .lines()
        .enumerate()
        .map(|(n, l)| {
            let v: Vec<usize> = l
                .split_whitespace()
                .filter_map(|t| t.parse().ok())
                .collect();
            <[usize; 3]>::try_from(v)
                .map_err(|_| Error::parse(&path, n + 1, "want 3 frame numbers"))
        })
        .collect::<Result<_>>()?;
    if frames.len() != posed.len() {
        return Err(Error::file(dir, "submaps.txt and frames.txt disagree"));
    }
    Ok((posed.into_iter().zip(frames))
        .map(|((cloud, pose), [r, a, b])| Submap {
            cloud,
            world_from_vvelo: pose,
            ref_frame: r,
            frames: a..b,
            mode: config.mode,
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    fn at(x: f64, yaw_deg: f64) -> Iso3 {
        Iso3::from_parts(
            Vector3::new(x, 0.0, 0.0).into(),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_deg.to_radians()),
        )
    }

    #[test]
    fn revisits_are_typed_by_heading_and_hits_pool_by_type() {
        let up = Vector3::z();
        assert_eq!(
            Revisit::of(&at(0.0, 10.0), &at(0.0, -20.0), &up),
            Revisit::Same
        );
        assert_eq!(
            Revisit::of(&at(0.0, 170.0), &at(0.0, -20.0), &up),
            Revisit::Reverse
        );
        assert_eq!(
            Revisit::of(&at(0.0, 90.0), &at(0.0, 0.0), &up),
            Revisit::Crossing
        );
        // Map scans at 0 and 30 m; queries at 1 m (same way) and 29 m (reversed), and one at
        // 15 m with nothing within 5 m (not evaluated).
        let map = [at(0.0, 0.0), at(30.0, 0.0)];
        let q = [at(1.0, 5.0), at(29.0, 180.0), at(15.0, 0.0)];
        let ranked = vec![vec![0, 1], vec![0, 1], vec![0, 1]];
        let hits = hits_at_5m(&q, &map, &ranked);
        assert_eq!(hits.len(), 2);
        assert!(hits[0].hit1 && !hits[1].hit1 && hits[1].hit5);
        assert_eq!(
            (hits[0].revisit, hits[1].revisit),
            (Revisit::Same, Revisit::Reverse)
        );
        let g = GroupRecall::of(hits.iter());
        assert_eq!((g.evaluated, g.r1_5m, g.r5_5m), (2, Some(0.5), Some(1.0)));
        // The second query's answer, its rank-2 candidate re-ranked first, is within 5 m.
        let answer = |query, db, distance_m| PairResult {
            rank: 1,
            ..protocol::score(query, db, distance_m, None, &Iso3::identity())
        };
        let hits = with_answers(&hits, &[answer(0, 1, 29.0), answer(1, 1, 1.0)]);
        assert!(!hits[0].answer_hit && hits[1].answer_hit);
        assert_eq!(GroupRecall::of(hits.iter()).answer_r1_5m, Some(0.5));
    }
}

#[cfg(test)]
mod cache_tests {
    use super::*;
    use solvr_core::PointCloud;

    #[test]
    fn cached_submaps_round_trip_and_a_new_key_rebuilds() {
        let dir = tempfile::tempdir().unwrap();
        let at = dir.path().join("town");
        let cfg = SubmapConfig::default();
        let sub = Submap {
            cloud: PointCloud::new(vec![[1.0, 2.0, 3.0]]),
            world_from_vvelo: Iso3::translation(4.0, 5.0, 6.0),
            ref_frame: 7,
            frames: 3..12,
            mode: cfg.mode,
        };
        let made = cached_submaps(&at, "k1", &cfg, || Ok(vec![sub.clone()])).unwrap();
        let read = cached_submaps(&at, "k1", &cfg, || Err(Error::invalid("rebuilt"))).unwrap();
        assert_eq!(made.len(), 1);
        assert_eq!(read[0].cloud.points, sub.cloud.points);
        assert_eq!((read[0].ref_frame, read[0].frames.clone()), (7, 3..12));
        assert!((read[0].world_from_vvelo.translation.vector.x - 4.0).abs() < 1e-6);
        assert!(cached_submaps(&at, "k2", &cfg, || Err(Error::invalid("rebuilt"))).is_err());
    }
}
