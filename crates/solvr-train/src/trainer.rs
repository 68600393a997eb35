//! The trainer (SPEC §4): both branches together, Adam + L2 decay with a rate drop, seeded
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
use crate::config::TrainConfig;
use crate::dataset::{Place, TrainSet};
use crate::inlier::cached_table;
use crate::lidar_pairs;
use crate::losses::{chamfer_loss, descriptor_loss, point_to_point_loss, triplet_loss};
use crate::recall::{hits_at_1, nearest_l2_among};
use crate::tuples::{Relation, Tuple, mine};
use candle_core::{Tensor, Var};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use solvr_core::{Error, Iso3, PointCloud, Result};
use solvr_net::{Branch, Model, ModelConfig};
use std::time::Instant;

fn ce(e: candle_core::Error) -> Error {
    Error::invalid(format!("training: {e}"))
}

/// Loss values of one batch (or an epoch's mean).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Losses {
    pub total: f64,
    pub triplet: f64,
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
        self.triplet += o.triplet;
        self.descriptor += o.descriptor;
        self.chamfer += o.chamfer;
        self.point_to_point += o.point_to_point;
        self.lidar_pair += o.lidar_pair;
    }
    fn scaled(&self, s: f64) -> Losses {
        Losses {
            total: self.total * s,
            triplet: self.triplet * s,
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
    pub weights: std::path::PathBuf,
}

pub fn model_config(name: &str) -> Result<ModelConfig> {
    match name {
        "small" => Ok(ModelConfig::small()),
        "paper" => Ok(ModelConfig::paper()),
        "small-shared" => Ok(ModelConfig {
            name: name.into(),
            shared_branches: true,
            ..ModelConfig::small()
        }),
        "small-shared-k3" => Ok(ModelConfig {
            name: name.into(),
            shared_branches: true,
            down_kernel: 3,
            ..ModelConfig::small()
        }),
        _ => Err(Error::invalid(format!(
            "unknown model {name:?} (small, small-shared, small-shared-k3 or paper)"
        ))),
    }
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
        out.push(Mined { set, tuples });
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
    let clouds = |ps: &[Place]| ps.iter().map(|p| p.cloud.clone()).collect::<Vec<_>>();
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
    let (qp, dp) = set.positions();
    let mut out = [(0, 0); R];
    for (q, d) in validation_splits(set, cross_drive) {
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

/// One optimisation step on a batch of (set, anchor) pairs; returns its losses.
fn train_batch(
    cfg: &TrainConfig,
    model: &Model,
    opt: &mut Adam,
    sets: &[Mined],
    batch: &[(usize, usize)],
    rng: &mut ChaCha8Rng,
) -> Result<Losses> {
    let mut sub_clouds = Vec::new();
    let mut scan_clouds = Vec::new();
    let mut scan_ids = Vec::new();
    let mut scan_from_sub = Vec::new();
    let mut input_from_scan = Vec::new();
    for &(si, a) in batch {
        let m = &sets[si];
        let t = &m.tuples[a];
        // Half the pairs from the place-recognition positives (when the anchor has any): drawn
        // from the registration positives alone, the batch would rarely hold a triplet positive
        // (α_reg admits ~50 scans per anchor on simulated towns, α_pr ~1–3).
        let s = if !t.pr_positives.is_empty() && rng.random_bool(0.5) {
            t.pr_positives[rng.random_range(0..t.pr_positives.len())]
        } else {
            t.reg_positives[rng.random_range(0..t.reg_positives.len())]
        };
        let (sub, sub_aug) = augment(&m.set.submaps[a].cloud, &cfg.augment, rng);
        let (scan, scan_aug) = augment(&m.set.scans[s].cloud, &cfg.augment, rng);
        let motion = pair_motion(&cfg.augment, rng);
        let scan = scan.transformed(&motion);
        let gt = m.set.scans[s].world_from_frame.inverse() * m.set.submaps[a].world_from_frame;
        scan_from_sub.push(motion * scan_aug * gt * sub_aug.inverse());
        input_from_scan.push(motion * scan_aug);
        sub_clouds.push(sub);
        scan_clouds.push(scan);
        scan_ids.push((si, s));
    }
    let out_a = model.forward(&sub_clouds, Branch::Submap, true)?;
    let out_p = model.forward(&scan_clouds, Branch::Lidar, true)?;
    // Drawn after the pairs, so that with the loss off the run is the one it always was.
    let (partners, partner_clouds) = if cfg.loss_weights.lidar_pair > 0.0 {
        let seen: Vec<_> = (scan_ids.iter().zip(&input_from_scan))
            .map(|(&(si, s), p_from_s)| (&sets[si].set, s, *p_from_s))
            .collect();
        lidar_pairs::draw(&seen, cfg.lidar_pair_max_dist, &cfg.augment, rng)
    } else {
        (Vec::new(), Vec::new())
    };
    let out_q = if partner_clouds.is_empty() {
        None
    } else {
        Some(model.forward(&partner_clouds, Branch::Lidar, true)?)
    };
    let relation = |i: usize, j: usize| {
        let (si, a) = batch[i];
        let (sj, s) = scan_ids[j];
        if si != sj {
            Relation::Negative
        } else {
            sets[si].tuples[a].relation(s)
        }
    };
    let f = || -> candle_core::Result<(Tensor, Losses)> {
        let (trip, _) = triplet_loss(&out_a.global, &out_p.global, &relation, cfg.margin)?;
        let (mut desc, mut pc, mut p2p) = (Vec::new(), Vec::new(), Vec::new());
        for i in 0..batch.len() {
            let sig_a = out_a.sigma[i].flatten_all()?;
            let sig_p = out_p.sigma[i].flatten_all()?;
            let (d, n) = descriptor_loss(
                &out_a.keypoints[i],
                &out_a.descriptors[i],
                &out_p.keypoints[i],
                &out_p.descriptors[i],
                &scan_from_sub[i],
                cfg.match_dist,
                cfg.beta,
            )?;
            if n > 0 {
                desc.push(d);
            }
            pc.push(chamfer_loss(
                &out_a.keypoints[i],
                &sig_a,
                &out_p.keypoints[i],
                &sig_p,
                &scan_from_sub[i],
            )?);
            let la = point_to_point_loss(&out_a.keypoints[i], &out_a.inputs[i])?;
            let lp = point_to_point_loss(&out_p.keypoints[i], &out_p.inputs[i])?;
            p2p.push(((la + lp)? * 0.5)?);
        }
        let mean = |v: Vec<Tensor>| -> candle_core::Result<Tensor> {
            if v.is_empty() {
                return out_a.global.sum_all()?.affine(0.0, 0.0);
            }
            let n = v.len() as f64;
            Tensor::stack(&v, 0)?.sum_all()? / n
        };
        let mut pair = Vec::new();
        if let Some(out_q) = &out_q {
            for (k, (i, q_from_p)) in partners.iter().enumerate() {
                let (d, n) = descriptor_loss(
                    &out_p.keypoints[*i],
                    &out_p.descriptors[*i],
                    &out_q.keypoints[k],
                    &out_q.descriptors[k],
                    q_from_p,
                    cfg.match_dist,
                    cfg.beta,
                )?;
                if n > 0 {
                    pair.push(d);
                }
            }
        }
        let (desc, pc, p2p, pair) = (mean(desc)?, mean(pc)?, mean(p2p)?, mean(pair)?);
        let w = &cfg.loss_weights;
        let mut total = (((trip.affine(w.triplet, 0.0)? + desc.affine(w.descriptor, 0.0)?)?
            + pc.affine(w.chamfer, 0.0)?)?
            + p2p.affine(w.point_to_point, 0.0)?)?;
        if w.lidar_pair > 0.0 {
            total = (total + pair.affine(w.lidar_pair, 0.0)?)?;
        }
        let v = |t: &Tensor| -> candle_core::Result<f64> { Ok(t.to_scalar::<f32>()? as f64) };
        let l = Losses {
            total: v(&total)?,
            triplet: v(&trip)?,
            descriptor: v(&desc)?,
            chamfer: v(&pc)?,
            point_to_point: v(&p2p)?,
            lidar_pair: v(&pair)?,
        };
        Ok((total, l))
    };
    let (total, losses) = f().map_err(ce)?;
    if !losses.total.is_finite() {
        return Err(Error::invalid(format!(
            "training: non-finite loss {losses:?}"
        )));
    }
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
    let anchors: Vec<(usize, usize)> = sets
        .iter()
        .enumerate()
        .flat_map(|(si, m)| {
            m.tuples
                .iter()
                .filter(|t| !t.reg_positives.is_empty())
                .map(move |t| (si, t.anchor))
        })
        .collect();
    if anchors.len() < cfg.batch_size {
        return Err(Error::invalid(format!(
            "training: only {} anchors have a registration positive (batch_size {})",
            anchors.len(),
            cfg.batch_size
        )));
    }
    let params = AdamParams {
        lr: cfg.lr,
        weight_decay: cfg.weight_decay,
        ..Default::default()
    };
    let (model, mut opt, mut state) = match resume.then(|| checkpoint::latest(&cfg.out)).flatten() {
        Some(dir) => {
            let (model, moments, state) = checkpoint::read(&dir, cfg)?;
            let mut opt = Adam::new(named_trainable(&model), params).map_err(ce)?;
            opt.load_state(&moments, state.step_t)
                .map_err(|e| Error::file(&dir, e.to_string()))?;
            (model, opt, state)
        }
        None => {
            let model = Model::new(model_config(&cfg.model)?, cfg.seed)?;
            let opt = Adam::new(named_trainable(&model), params).map_err(ce)?;
            let untrained = validate_config(&model, &val, cfg)?;
            let state = State {
                config: cfg.clone(),
                epochs_done: 0,
                step_t: 0,
                untrained_recall_at_1: untrained,
                history: Vec::new(),
            };
            (model, opt, state)
        }
    };
    let mut per_epoch = if cfg.batch_per_set {
        let n_sets = anchors.iter().map(|a| a.0 + 1).max().unwrap_or(0);
        (0..n_sets)
            .map(|set| anchors.iter().filter(|a| a.0 == set).count() / cfg.batch_size)
            .sum()
    } else {
        anchors.len() / cfg.batch_size
    };
    if cfg.max_batches_per_epoch > 0 {
        per_epoch = per_epoch.min(cfg.max_batches_per_epoch);
    }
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
        for (b, batch) in batches.iter().take(per_epoch).enumerate() {
            let l = train_batch(cfg, &model, &mut opt, &sets, batch, &mut rng)?;
            sum.add(&l);
            progress(Event::Batch {
                epoch,
                batch: b,
                losses: &l,
            });
        }
        let recall = validate_config(&model, &val, cfg)?;
        let rec = EpochRecord {
            epoch,
            lr,
            batches: per_epoch,
            losses: sum.scaled(1.0 / per_epoch.max(1) as f64),
            recall_at_1: recall,
            seconds: t0.elapsed().as_secs_f64(),
        };
        state.history.push(rec.clone());
        state.epochs_done = epoch + 1;
        state.step_t = opt.step_t;
        checkpoint::write(&cfg.out, &model, &opt, &state)?;
        progress(Event::Epoch(&rec));
    }
    let weights = cfg.out.join("model.safetensors");
    model.save(&weights)?;
    let summary = Summary {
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
