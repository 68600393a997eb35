//! Scoring a model the way the evaluation scores it: global descriptors in the deployed mode,
//! Recall@1 in the ground plane, cross-drive splits, and memorisation of the training anchors.

use crate::config::TrainConfig;
use crate::dataset::{PosedCloud, TrainSet};
use crate::recall::{hits_at_1, nearest_l2_among};
use crate::trainer::{Mined, ce, mine_sets};
use solvr_core::{PointCloud, Result};
use solvr_net::{Branch, Model};

/// The model's global descriptors of many clouds, in chunks, without gradients; `train` selects
/// batch norm's batch statistics instead of the running ones (for diagnosis; the model's running
/// statistics are left as they were).
pub fn globals(
    model: &Model,
    clouds: &[PointCloud],
    branch: Branch,
    chunk: usize,
    train: bool,
) -> Result<Vec<Vec<f32>>> {
    let mut out = Vec::new();
    for c in clouds.chunks(chunk.max(1)) {
        let b = if train {
            model.forward_batch_statistics(c, branch)?
        } else {
            model.forward(c, branch, false)?
        };
        out.extend(b.global.detach().to_vec2::<f32>().map_err(ce)?);
    }
    Ok(out)
}

/// The global descriptors of a set's submaps (submap branch) and scans (LiDAR branch).
pub fn set_globals(
    model: &Model,
    set: &TrainSet,
    chunk: usize,
    train: bool,
) -> Result<(Vec<Vec<f32>>, Vec<Vec<f32>>)> {
    let clouds = |ps: &[PosedCloud]| ps.iter().map(|p| p.cloud.clone()).collect::<Vec<_>>();
    Ok((
        globals(model, &clouds(&set.submaps), Branch::Submap, chunk, train)?,
        globals(model, &clouds(&set.scans), Branch::Lidar, chunk, train)?,
    ))
}

/// Validation Recall@1 over sets: queries = submaps, database = scans of the same set.
pub fn validate(
    model: &Model,
    sets: &[TrainSet],
    radius: f64,
    chunk: usize,
) -> Result<Option<f64>> {
    validate_with(model, sets, radius, chunk, false)
}

/// [`validate`]; with `cross_drive`, a set with drive labels is scored as `solvr demo` scores a
/// town: each drive's submaps against the other drives' scans only, so a query cannot find the
/// scan its own run took on the spot. Sets of one drive are scored within the set.
pub fn validate_with(
    model: &Model,
    sets: &[TrainSet],
    radius: f64,
    chunk: usize,
    cross_drive: bool,
) -> Result<Option<f64>> {
    let (mut hits, mut n) = (0usize, 0usize);
    for s in sets {
        let (qd, dd) = set_globals(model, s, chunk, false)?;
        let [(h, e)] = split_hits(s, cross_drive, &[radius], |q, d| {
            nearest_l2_among(&qd, &dd, q, d)
        });
        hits += h;
        n += e;
    }
    Ok((n > 0).then(|| hits as f64 / n as f64))
}

/// (hits, evaluated) of Recall@1 at each radius, pooled over [`validation_splits`] of `set`;
/// `retrieve(queries, db)` gives, per query, the position in `db` of the retrieved scan.
pub fn split_hits<const R: usize>(
    set: &TrainSet,
    cross_drive: bool,
    radii: &[f64; R],
    retrieve: impl Fn(&[usize], &[usize]) -> Vec<Option<usize>>,
) -> [(usize, usize); R] {
    hits_over(set, validation_splits(set, cross_drive), radii, retrieve)
}

/// (hits, evaluated) of Recall@1 at each radius, pooled over the given (queries, database)
/// splits of `set`; ground-plane distances.
fn hits_over<const R: usize>(
    set: &TrainSet,
    splits: Vec<(Vec<usize>, Vec<usize>)>,
    radii: &[f64; R],
    retrieve: impl Fn(&[usize], &[usize]) -> Vec<Option<usize>>,
) -> [(usize, usize); R] {
    let (qp, dp) = set.positions();
    let mut out = [(0, 0); R];
    for (q, d) in splits {
        let r = retrieve(&q, &d);
        let qpos: Vec<_> = q.iter().map(|&i| qp[i]).collect();
        let dpos: Vec<_> = d.iter().map(|&i| dp[i]).collect();
        for (o, &radius) in out.iter_mut().zip(radii) {
            let (h, e) = hits_at_1(&r, &qpos, &dpos, radius);
            *o = (o.0 + h, o.1 + e);
        }
    }
    out
}

/// Memorisation: (hits, anchors) of Recall@1 at `cfg.val_radius` over the training anchors of
/// `sets` (the submaps with a place-recognition positive), each against every scan of its set,
/// in the deployed mode. The first rung of the measures: a recipe that cannot retrieve its own
/// anchors' scans will not retrieve unseen ones.
pub fn anchor_recall(
    model: &Model,
    cfg: &TrainConfig,
    sets: Vec<TrainSet>,
) -> Result<(usize, usize)> {
    let (mined, _) = mine_sets(cfg, sets)?;
    mined_anchor_recall(model, cfg, &mined)
}

pub(crate) fn mined_anchor_recall(
    model: &Model,
    cfg: &TrainConfig,
    mined: &[Mined],
) -> Result<(usize, usize)> {
    let (mut hits, mut n) = (0, 0);
    for m in mined {
        let (qd, dd) = set_globals(model, &m.set, cfg.batch_size, false)?;
        let anchors: Vec<usize> = (m.tuples.iter())
            .filter(|t| !t.pr_positives.is_empty())
            .map(|t| t.anchor)
            .collect();
        let split = vec![(anchors, (0..dd.len()).collect())];
        let [(h, e)] = hits_over(&m.set, split, &[cfg.val_radius], |q, d| {
            nearest_l2_among(&qd, &dd, q, d)
        });
        hits += h;
        n += e;
    }
    Ok((hits, n))
}

/// The per-epoch validation as `cfg` asks for it.
pub(crate) fn validate_config(
    model: &Model,
    val: &[TrainSet],
    cfg: &TrainConfig,
) -> Result<Option<f64>> {
    validate_with(
        model,
        val,
        cfg.val_radius,
        cfg.batch_size,
        cfg.val_cross_drive,
    )
}

/// The (query submaps, database scans) index lists [`validate_with`] scores a set on.
pub fn validation_splits(set: &TrainSet, cross_drive: bool) -> Vec<(Vec<usize>, Vec<usize>)> {
    match (&set.drives, cross_drive) {
        (Some(drives), true) => {
            let mut ids = drives.submaps.clone();
            ids.sort_unstable();
            ids.dedup();
            ids.into_iter()
                .map(|id| {
                    let of = |v: &[u8], same: bool| -> Vec<usize> {
                        (0..v.len()).filter(|&i| (v[i] == id) == same).collect()
                    };
                    (of(&drives.submaps, true), of(&drives.scans, false))
                })
                .collect()
        }
        _ => vec![(
            (0..set.submaps.len()).collect(),
            (0..set.scans.len()).collect(),
        )],
    }
}
