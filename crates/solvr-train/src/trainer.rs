//! The trainer (docs/DESIGN.md, learning): both branches together, Adam + L2 decay with a rate drop, seeded
//! augmentation, batch-hard triplets plus the three local losses, a validation Recall@1 each
//! epoch, and an atomic checkpoint each epoch from which `resume` continues bit-identically.
//!
//! Determinism: all randomness of epoch e comes from `ChaCha8Rng::seed_from_u64(mix(seed, e))`,
//! so a resumed run needs no RNG state beyond the epoch number. Losses are reduced by candle's
//! sequential CPU sums; solvr-net's kernels group work by output row. Runs are bit-identical for
//! the same binary and the same RAYON_NUM_THREADS (the gemm partition depends on the thread count,
//! which may change the last bits of a float sum).

use crate::adam::{Adam, AdamParams};
use crate::augment::{augment, pair_motion};
use crate::checkpoint::{self, State};
use crate::config::GlobalLoss;
use crate::config::TrainConfig;
use crate::dataset::{PosedCloud, TrainSet};
use crate::inlier::cached_table;
use crate::lidar_pairs;
use crate::losses::{
    chamfer_loss, descriptor_loss, info_nce_loss, point_to_point_loss, triplet_loss,
};
use crate::recall::{hits_at_1, nearest_l2_among};
use crate::tuples::{Relation, Tuple, mine};
use candle_core::{Tensor, Var};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use solvr_core::{Error, Iso3, PointCloud, Result};
use solvr_net::{BatchOutput, Branch, Model, ModelConfig};
use std::time::Instant;

fn ce(e: candle_core::Error) -> Error {
    Error::invalid(format!("training: {e}"))
}

/// Loss values of one batch (or an epoch's mean).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Losses {
    pub total: f64,
    /// The global loss (InfoNCE or triplet, `global_loss`).
    #[serde(alias = "triplet")]
    pub global: f64,
    pub descriptor: f64,
    pub chamfer: f64,
    pub point_to_point: f64,
    /// The optional scan-to-scan descriptor loss (`loss_weights.lidar_pair`); 0 when off.
    #[serde(default)]
    pub lidar_pair: f64,
}

impl Losses {
    fn add(&mut self, o: &Losses) {
        self.total += o.total;
        self.global += o.global;
        self.descriptor += o.descriptor;
        self.chamfer += o.chamfer;
        self.point_to_point += o.point_to_point;
        self.lidar_pair += o.lidar_pair;
    }
    fn scaled(&self, s: f64) -> Losses {
        Losses {
            total: self.total * s,
            global: self.global * s,
            descriptor: self.descriptor * s,
            chamfer: self.chamfer * s,
            point_to_point: self.point_to_point * s,
            lidar_pair: self.lidar_pair * s,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpochRecord {
    pub epoch: usize,
    pub lr: f64,
    pub batches: usize,
    pub losses: Losses,
    /// Validation Recall@1 at `val_radius` after this epoch (`None`: nothing to evaluate).
    pub recall_at_1: Option<f64>,
    pub seconds: f64,
}

/// What the caller hears about (the CLI turns it into a progress bar).
pub enum Event<'a> {
    Start {
        start_epoch: usize,
        epochs: usize,
        batches_per_epoch: usize,
        untrained_recall: Option<f64>,
    },
    Batch {
        epoch: usize,
        batch: usize,
        losses: &'a Losses,
    },
    Epoch(&'a EpochRecord),
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TupleStats {
    pub set: String,
    pub submaps: usize,
    pub scans: usize,
    pub anchors_with_reg_positive: usize,
    pub mean_pr_positives: f64,
    pub mean_reg_positives: f64,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Summary {
    pub config: TrainConfig,
    pub num_params: usize,
    pub tuples: Vec<TupleStats>,
    pub untrained_recall_at_1: Option<f64>,
    pub history: Vec<EpochRecord>,
    /// Memorisation: Recall@1 at `val_radius` of the final weights on the training anchors
    /// ([`anchor_recall`]), in the deployed mode.
    pub anchor_recall_at_1: Option<f64>,
    pub weights: std::path::PathBuf,
}

/// The model configuration a run trains: the preset, with the run's input recipe (how its
/// submaps and scans were made) recorded so that the weights carry it.
pub fn recorded_model_config(cfg: &TrainConfig) -> ModelConfig {
    ModelConfig {
        recipe: cfg.data.source.recipe(),
        ..cfg.model.config()
    }
}

/// The model a run starts from: `cfg.init`'s weights with the run's input recipe, or a seeded
/// random initialisation.
pub fn initial_model(cfg: &TrainConfig) -> Result<Model> {
    let wanted = recorded_model_config(cfg);
    let Some(path) = &cfg.init else {
        return Model::new(wanted, cfg.seed);
    };
    let mut model = Model::load(path)?;
    let mut theirs = model.config().clone();
    theirs.recipe = wanted.recipe.clone();
    if theirs != wanted {
        return Err(Error::file(
            path,
            format!(
                "init: these weights are the `{}` network, the config trains `{}`",
                theirs.name, wanted.name
            ),
        ));
    }
    model.set_recipe(wanted.recipe);
    Ok(model)
}

/// Mixes the seed and the epoch into the epoch's RNG seed (SplitMix64's finaliser).
pub fn epoch_seed(seed: u64, epoch: usize) -> u64 {
    let mut z = seed
        ^ (epoch as u64)
            .wrapping_add(1)
            .wrapping_mul(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

struct Mined {
    set: TrainSet,
    tuples: Vec<Tuple>,
    /// Ground-plane positions of the set's submaps and scans.
    sub_xy: Vec<[f64; 3]>,
    scan_xy: Vec<[f64; 3]>,
}

fn mine_sets(cfg: &TrainConfig, sets: Vec<TrainSet>) -> Result<(Vec<Mined>, Vec<TupleStats>)> {
    let mut out = Vec::new();
    let mut stats = Vec::new();
    for set in sets {
        let table = cached_table(
            &cfg.cache,
            &set.submap_pairs(),
            &set.scan_pairs(),
            &cfg.inlier,
        )?;
        let subs: Vec<Iso3> = set.submaps.iter().map(|p| p.world_from_frame).collect();
        let scans: Vec<Iso3> = set.scans.iter().map(|p| p.world_from_frame).collect();
        let tuples = mine(&table, &subs, &scans, &cfg.thresholds);
        let n = tuples.len().max(1) as f64;
        stats.push(TupleStats {
            set: set.name.clone(),
            submaps: set.submaps.len(),
            scans: set.scans.len(),
            anchors_with_reg_positive: tuples
                .iter()
                .filter(|t| !t.reg_positives.is_empty())
                .count(),
            mean_pr_positives: tuples.iter().map(|t| t.pr_positives.len()).sum::<usize>() as f64
                / n,
            mean_reg_positives: tuples.iter().map(|t| t.reg_positives.len()).sum::<usize>() as f64
                / n,
        });
        let (sub_xy, scan_xy) = set.positions();
        out.push(Mined {
            set,
            tuples,
            sub_xy,
            scan_xy,
        });
    }
    Ok((out, stats))
}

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

fn mined_anchor_recall(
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
fn validate_config(model: &Model, val: &[TrainSet], cfg: &TrainConfig) -> Result<Option<f64>> {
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

fn named_trainable(model: &Model) -> Vec<(String, Var)> {
    model.trainable_named_vars()
}

/// A batch's (submap, scan) pairs as the network sees them.
struct Pairs {
    sub_clouds: Vec<PointCloud>,
    scan_clouds: Vec<PointCloud>,
    /// (set, scan) of each pair's scan.
    scan_ids: Vec<(usize, usize)>,
    /// Scan input ← submap input: the ground truth composed with both augmentations.
    scan_from_sub: Vec<Iso3>,
    /// Scan input ← scan: the scan's augmentation.
    input_from_scan: Vec<Iso3>,
    /// Whether the pair can correspond (a registration positive within `local_max_dist`).
    local: Vec<bool>,
}

/// The positive scan of anchor `t` for this batch. InfoNCE takes a place-recognition positive
/// (within `positive_max_dist`); the triplet baseline draws as the paper's set-up did: half from
/// the place-recognition positives (when there are any), half from the registration positives.
/// With `cross_drive_positives`, an anchor with a positive of another drive takes one of those:
/// the evaluation retrieves across drives (lateral offsets, reverse and crossing revisits), and
/// a scan its own drive took on the spot is the easy case it never meets there.
fn draw_positive(cfg: &TrainConfig, m: &Mined, t: &Tuple, rng: &mut ChaCha8Rng) -> usize {
    let pick = |v: &[usize], rng: &mut ChaCha8Rng| v[rng.random_range(0..v.len())];
    let other: Vec<usize> = match (&m.set.drives, cfg.cross_drive_positives) {
        (Some(d), true) => (t.pr_positives.iter().copied())
            .filter(|&s| d.scans[s] != d.submaps[t.anchor])
            .collect(),
        _ => Vec::new(),
    };
    match cfg.global_loss {
        GlobalLoss::InfoNce if !other.is_empty() => pick(&other, rng),
        GlobalLoss::InfoNce => pick(&t.pr_positives, rng),
        GlobalLoss::Triplet if !t.pr_positives.is_empty() && rng.random_bool(0.5) => {
            pick(&t.pr_positives, rng)
        }
        GlobalLoss::Triplet => pick(&t.reg_positives, rng),
    }
}

fn draw_pairs(
    cfg: &TrainConfig,
    sets: &[Mined],
    batch: &[(usize, usize)],
    rng: &mut ChaCha8Rng,
) -> Pairs {
    let mut p = Pairs {
        sub_clouds: Vec::new(),
        scan_clouds: Vec::new(),
        scan_ids: Vec::new(),
        scan_from_sub: Vec::new(),
        input_from_scan: Vec::new(),
        local: Vec::new(),
    };
    for &(si, a) in batch {
        let m = &sets[si];
        let t = &m.tuples[a];
        let s = draw_positive(cfg, m, t, rng);
        let (sub, sub_aug) = augment(&m.set.submaps[a].cloud, &cfg.augment, rng);
        let (scan, scan_aug) = augment(&m.set.scans[s].cloud, &cfg.augment, rng);
        let gt = m.set.scans[s].world_from_frame.inverse() * m.set.submaps[a].world_from_frame;
        let (qa, ds) = (m.sub_xy[a], m.scan_xy[s]);
        let dist = ((qa[0] - ds[0]).powi(2) + (qa[1] - ds[1]).powi(2)).sqrt();
        p.local
            .push(dist <= cfg.local_max_dist && t.reg_positives.binary_search(&s).is_ok());
        p.scan_from_sub.push(scan_aug * gt * sub_aug.inverse());
        p.input_from_scan.push(scan_aug);
        p.sub_clouds.push(sub);
        p.scan_clouds.push(scan);
        p.scan_ids.push((si, s));
    }
    p
}

/// The scan descriptors computed earlier in the epoch, per set (no gradient): InfoNCE's
/// memory of hard negatives. Ordered maps, so that the columns, and so training, are
/// deterministic.
struct Memory {
    by_set: Vec<std::collections::BTreeMap<usize, Vec<f32>>>,
}

impl Memory {
    fn new(n_sets: usize) -> Self {
        Self {
            by_set: vec![Default::default(); n_sets],
        }
    }

    /// The entries of the batch's sets other than the batch's own scans: ((set, scan), rows).
    fn columns(&self, batch_scans: &[(usize, usize)]) -> (Vec<(usize, usize)>, Vec<f32>) {
        let mut sets: Vec<usize> = batch_scans.iter().map(|s| s.0).collect();
        sets.sort_unstable();
        sets.dedup();
        let (mut ids, mut rows) = (Vec::new(), Vec::new());
        for si in sets {
            for (&s, d) in &self.by_set[si] {
                if !batch_scans.contains(&(si, s)) {
                    ids.push((si, s));
                    rows.extend_from_slice(d);
                }
            }
        }
        (ids, rows)
    }

    fn update(&mut self, batch_scans: &[(usize, usize)], global: &Tensor) -> Result<()> {
        let rows = global.detach().to_vec2::<f32>().map_err(ce)?;
        for (&(si, s), r) in batch_scans.iter().zip(rows) {
            self.by_set[si].insert(s, r);
        }
        Ok(())
    }
}

/// The global loss of a batch: InfoNCE (with the memory) or the triplet baseline.
fn global_loss(
    cfg: &TrainConfig,
    sets: &[Mined],
    batch: &[(usize, usize)],
    pairs: &Pairs,
    memory: &Memory,
    anchors: &Tensor,
    candidates: &Tensor,
) -> candle_core::Result<Tensor> {
    let relation = |i: usize, (sj, s): (usize, usize)| {
        let (si, a) = batch[i];
        if si != sj {
            Relation::Negative
        } else {
            sets[si].tuples[a].relation(s)
        }
    };
    if cfg.global_loss == GlobalLoss::Triplet {
        let rel = |i: usize, j: usize| relation(i, pairs.scan_ids[j]);
        return Ok(triplet_loss(anchors, candidates, &rel, cfg.margin)?.0);
    }
    let (ids, rows) = if cfg.memory_negatives {
        memory.columns(&pairs.scan_ids)
    } else {
        (Vec::new(), Vec::new())
    };
    let mem = if ids.is_empty() {
        None
    } else {
        let d = rows.len() / ids.len();
        Some(Tensor::from_vec(rows, (ids.len(), d), anchors.device())?)
    };
    let b = pairs.scan_ids.len();
    let negative = |i: usize, j: usize| {
        let id = if j < b { pairs.scan_ids[j] } else { ids[j - b] };
        relation(i, id) == Relation::Negative
    };
    let target: Vec<usize> = (0..b).collect();
    info_nce_loss(
        anchors,
        candidates,
        mem.as_ref(),
        &target,
        &negative,
        cfg.temperature,
    )
}

/// The three local losses over the pairs that can correspond, each averaged over them.
fn local_losses(
    cfg: &TrainConfig,
    out_a: &BatchOutput,
    out_p: &BatchOutput,
    scan_from_sub: &[Iso3],
    local: &[bool],
) -> candle_core::Result<[Tensor; 3]> {
    let (mut desc, mut pc, mut p2p) = (Vec::new(), Vec::new(), Vec::new());
    let w = &cfg.loss_weights;
    let on = w.descriptor > 0.0 || w.chamfer > 0.0 || w.point_to_point > 0.0;
    for i in (0..local.len()).filter(|&i| on && local[i]) {
        let sig_a = out_a.sigma[i].flatten_all()?;
        let sig_p = out_p.sigma[i].flatten_all()?;
        let (kp_a, kp_p) = (&out_a.keypoints[i], &out_p.keypoints[i]);
        let (d, n) = descriptor_loss(
            kp_a,
            &out_a.descriptors[i],
            kp_p,
            &out_p.descriptors[i],
            &scan_from_sub[i],
            cfg.match_dist,
            cfg.beta,
        )?;
        if n > 0 {
            desc.push(d);
        }
        pc.push(chamfer_loss(kp_a, &sig_a, kp_p, &sig_p, &scan_from_sub[i])?);
        let la = point_to_point_loss(kp_a, &out_a.inputs[i])?;
        let lp = point_to_point_loss(kp_p, &out_p.inputs[i])?;
        p2p.push(((la + lp)? * 0.5)?);
    }
    let zero = out_a.global.sum_all()?.affine(0.0, 0.0)?;
    let mean = |v: Vec<Tensor>| -> candle_core::Result<Tensor> {
        if v.is_empty() {
            return Ok(zero.clone());
        }
        let n = v.len() as f64;
        Tensor::stack(&v, 0)?.sum_all()? / n
    };
    Ok([mean(desc)?, mean(pc)?, mean(p2p)?])
}

/// The optional scan-to-scan descriptor loss (`loss_weights.lidar_pair`): each positive scan
/// against a second scan of its place.
fn lidar_pair_loss(
    cfg: &TrainConfig,
    model: &Model,
    sets: &[Mined],
    pairs: &Pairs,
    out_p: &BatchOutput,
    rng: &mut ChaCha8Rng,
) -> Result<Option<Tensor>> {
    if cfg.loss_weights.lidar_pair <= 0.0 {
        return Ok(None);
    }
    let seen: Vec<_> = (pairs.scan_ids.iter().zip(&pairs.input_from_scan))
        .map(|(&(si, s), p_from_s)| (&sets[si].set, s, *p_from_s))
        .collect();
    let (partners, clouds) = lidar_pairs::draw(&seen, cfg.lidar_pair_max_dist, &cfg.augment, rng);
    if clouds.is_empty() {
        return Ok(None);
    }
    let out_q = model.forward(&clouds, Branch::Lidar, true)?;
    let mut terms = Vec::new();
    for (k, (i, q_from_p)) in partners.iter().enumerate() {
        let (d, n) = descriptor_loss(
            &out_p.keypoints[*i],
            &out_p.descriptors[*i],
            &out_q.keypoints[k],
            &out_q.descriptors[k],
            q_from_p,
            cfg.match_dist,
            cfg.beta,
        )
        .map_err(ce)?;
        if n > 0 {
            terms.push(d);
        }
    }
    if terms.is_empty() {
        return Ok(None);
    }
    let n = terms.len() as f64;
    Ok(Some(
        (Tensor::stack(&terms, 0)
            .and_then(|t| t.sum_all())
            .map_err(ce)?
            / n)
            .map_err(ce)?,
    ))
}

/// One optimisation step on a batch of (set, anchor) pairs; returns its losses.
fn train_batch(
    cfg: &TrainConfig,
    model: &Model,
    opt: &mut Adam,
    sets: &[Mined],
    batch: &[(usize, usize)],
    memory: &mut Memory,
    rng: &mut ChaCha8Rng,
) -> Result<Losses> {
    let pairs = draw_pairs(cfg, sets, batch, rng);
    let out_a = model.forward(&pairs.sub_clouds, Branch::Submap, true)?;
    let out_p = model.forward(&pairs.scan_clouds, Branch::Lidar, true)?;
    // The pair motion is drawn after the pairs, so that with it off the run is the one it was.
    let moved = if cfg.local_pair_motion {
        let motions: Vec<Iso3> = (0..batch.len())
            .map(|_| pair_motion(&cfg.augment, rng))
            .collect();
        let clouds: Vec<PointCloud> = (pairs.scan_clouds.iter().zip(&motions))
            .map(|(c, m)| c.transformed(m))
            .collect();
        let truth: Vec<Iso3> = (motions.iter().zip(&pairs.scan_from_sub))
            .map(|(m, t)| m * t)
            .collect();
        Some((model.forward(&clouds, Branch::Lidar, true)?, truth))
    } else {
        None
    };
    let (out_local, scan_from_sub) = match &moved {
        Some((o, t)) => (o, t.as_slice()),
        None => (&out_p, pairs.scan_from_sub.as_slice()),
    };
    let pair = lidar_pair_loss(cfg, model, sets, &pairs, &out_p, rng)?;
    let f = || -> candle_core::Result<(Tensor, Losses)> {
        let global = global_loss(
            cfg,
            sets,
            batch,
            &pairs,
            memory,
            &out_a.global,
            &out_p.global,
        )?;
        let [desc, pc, p2p] = local_losses(cfg, &out_a, out_local, scan_from_sub, &pairs.local)?;
        let w = &cfg.loss_weights;
        let mut total = (((global.affine(w.global, 0.0)? + desc.affine(w.descriptor, 0.0)?)?
            + pc.affine(w.chamfer, 0.0)?)?
            + p2p.affine(w.point_to_point, 0.0)?)?;
        if let Some(pair) = &pair {
            total = (total + pair.affine(w.lidar_pair, 0.0)?)?;
        }
        let v = |t: &Tensor| -> candle_core::Result<f64> { Ok(t.to_scalar::<f32>()? as f64) };
        let l = Losses {
            total: v(&total)?,
            global: v(&global)?,
            descriptor: v(&desc)?,
            chamfer: v(&pc)?,
            point_to_point: v(&p2p)?,
            lidar_pair: pair.as_ref().map_or(Ok(0.0), v)?,
        };
        Ok((total, l))
    };
    let (total, losses) = f().map_err(ce)?;
    if !losses.total.is_finite() {
        return Err(Error::invalid(format!(
            "training: non-finite loss {losses:?}"
        )));
    }
    memory.update(&pairs.scan_ids, &out_p.global)?;
    let grads = total.backward().map_err(ce)?;
    opt.step(&grads).map_err(ce)?;
    Ok(losses)
}

fn shuffle<T>(v: &mut [T], rng: &mut ChaCha8Rng) {
    for i in (1..v.len()).rev() {
        v.swap(i, rng.random_range(0..=i));
    }
}

/// One epoch's batches of (set, anchor). `per_set`: every batch from one set (town), so the
/// batch-hard negatives are other places of the same town (what validation must tell apart)
/// rather than mostly other towns; the batches of all sets are then shuffled together.
fn epoch_batches(
    anchors: &[(usize, usize)],
    batch_size: usize,
    per_set: bool,
    rng: &mut ChaCha8Rng,
) -> Vec<Vec<(usize, usize)>> {
    if !per_set {
        let mut order = anchors.to_vec();
        shuffle(&mut order, rng);
        return order.chunks_exact(batch_size).map(<[_]>::to_vec).collect();
    }
    let n_sets = anchors.iter().map(|a| a.0 + 1).max().unwrap_or(0);
    let mut batches = Vec::new();
    for set in 0..n_sets {
        let mut mine: Vec<(usize, usize)> =
            anchors.iter().copied().filter(|a| a.0 == set).collect();
        shuffle(&mut mine, rng);
        batches.extend(mine.chunks_exact(batch_size).map(<[_]>::to_vec));
    }
    shuffle(&mut batches, rng);
    batches
}

/// Trains from `cfg` on `train` (validating on `val`), resuming from `cfg.out`'s latest
/// checkpoint when `resume` is set. Writes `out/model.safetensors` (+ `.json`) and
/// `out/summary.json`; returns the summary.
pub fn train(
    cfg: &TrainConfig,
    train: Vec<TrainSet>,
    val: Vec<TrainSet>,
    resume: bool,
    progress: &mut dyn FnMut(Event),
) -> Result<Summary> {
    cfg.validate()?;
    std::fs::create_dir_all(&cfg.out).map_err(|e| Error::io(&cfg.out, e))?;
    let (sets, tuple_stats) = mine_sets(cfg, train)?;
    let anchors = trained_anchors(cfg, &sets)?;
    let (model, mut opt, mut state) = start(cfg, &val, resume)?;
    let per_epoch = batches_per_epoch(cfg, &anchors);
    progress(Event::Start {
        start_epoch: state.epochs_done,
        epochs: cfg.epochs,
        batches_per_epoch: per_epoch,
        untrained_recall: state.untrained_recall_at_1,
    });
    for epoch in state.epochs_done..cfg.epochs {
        let t0 = Instant::now();
        let lr = if epoch < cfg.lr_drop_epoch {
            cfg.lr
        } else {
            cfg.lr_after
        };
        opt.params.lr = lr;
        let mut rng = ChaCha8Rng::seed_from_u64(epoch_seed(cfg.seed, epoch));
        let batches = epoch_batches(&anchors, cfg.batch_size, cfg.batch_per_set, &mut rng);
        let mut sum = Losses::default();
        let mut memory = Memory::new(sets.len());
        for (b, batch) in batches.iter().take(per_epoch).enumerate() {
            let l = train_batch(cfg, &model, &mut opt, &sets, batch, &mut memory, &mut rng)?;
            sum.add(&l);
            progress(Event::Batch {
                epoch,
                batch: b,
                losses: &l,
            });
        }
        let rec = EpochRecord {
            epoch,
            lr,
            batches: per_epoch,
            losses: sum.scaled(1.0 / per_epoch.max(1) as f64),
            recall_at_1: validate_config(&model, &val, cfg)?,
            seconds: t0.elapsed().as_secs_f64(),
        };
        state.history.push(rec.clone());
        state.epochs_done = epoch + 1;
        state.step_t = opt.step_t;
        checkpoint::write(&cfg.out, &model, &opt, &state)?;
        progress(Event::Epoch(&rec));
    }
    finish(cfg, &model, &sets, tuple_stats, state)
}

/// The anchors the global loss can train on: those with a positive of the loss's kind, as
/// (set, anchor) pairs; refused when they do not fill one batch.
fn trained_anchors(cfg: &TrainConfig, sets: &[Mined]) -> Result<Vec<(usize, usize)>> {
    let anchors: Vec<(usize, usize)> = sets
        .iter()
        .enumerate()
        .flat_map(|(si, m)| {
            m.tuples
                .iter()
                .filter(|t| match cfg.global_loss {
                    GlobalLoss::InfoNce => !t.pr_positives.is_empty(),
                    GlobalLoss::Triplet => !t.reg_positives.is_empty(),
                })
                .map(move |t| (si, t.anchor))
        })
        .collect();
    if anchors.len() < cfg.batch_size {
        return Err(Error::invalid(format!(
            "training: only {} anchors have a positive (batch_size {})",
            anchors.len(),
            cfg.batch_size
        )));
    }
    Ok(anchors)
}

/// The model, optimiser and run state to start from: the latest checkpoint when resuming,
/// else [`initial_model`] with its validation before any step.
fn start(cfg: &TrainConfig, val: &[TrainSet], resume: bool) -> Result<(Model, Adam, State)> {
    let params = AdamParams {
        lr: cfg.lr,
        weight_decay: cfg.weight_decay,
        ..Default::default()
    };
    if let Some(dir) = resume.then(|| checkpoint::latest(&cfg.out)).flatten() {
        let (model, moments, state) = checkpoint::read(&dir, cfg)?;
        let mut opt = Adam::new(named_trainable(&model), params).map_err(ce)?;
        opt.load_state(&moments, state.step_t)
            .map_err(|e| Error::file(&dir, e.to_string()))?;
        return Ok((model, opt, state));
    }
    let model = initial_model(cfg)?;
    let opt = Adam::new(named_trainable(&model), params).map_err(ce)?;
    let state = State {
        config: cfg.clone(),
        epochs_done: 0,
        step_t: 0,
        untrained_recall_at_1: validate_config(&model, val, cfg)?,
        history: Vec::new(),
    };
    Ok((model, opt, state))
}

/// Full batches per epoch (per set when batches are drawn from one set), capped by
/// `max_batches_per_epoch`.
fn batches_per_epoch(cfg: &TrainConfig, anchors: &[(usize, usize)]) -> usize {
    let per_epoch = if cfg.batch_per_set {
        let n_sets = anchors.iter().map(|a| a.0 + 1).max().unwrap_or(0);
        (0..n_sets)
            .map(|set| anchors.iter().filter(|a| a.0 == set).count() / cfg.batch_size)
            .sum()
    } else {
        anchors.len() / cfg.batch_size
    };
    match cfg.max_batches_per_epoch {
        0 => per_epoch,
        cap => per_epoch.min(cap),
    }
}

/// Saves the final weights, scores memorisation and writes `summary.json`.
fn finish(
    cfg: &TrainConfig,
    model: &Model,
    sets: &[Mined],
    tuple_stats: Vec<TupleStats>,
    state: State,
) -> Result<Summary> {
    let weights = cfg.out.join("model.safetensors");
    model.save(&weights)?;
    let (hits, n) = mined_anchor_recall(model, cfg, sets)?;
    let summary = Summary {
        anchor_recall_at_1: (n > 0).then(|| hits as f64 / n as f64),
        config: cfg.clone(),
        num_params: model.num_params(),
        tuples: tuple_stats,
        untrained_recall_at_1: state.untrained_recall_at_1,
        history: state.history,
        weights,
    };
    let json = serde_json::to_vec_pretty(&summary).map_err(|e| Error::invalid(e.to_string()))?;
    solvr_core::atomic::write_atomic(cfg.out.join("summary.json"), &json)?;
    Ok(summary)
}
