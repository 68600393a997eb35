//! The trainer (docs/DESIGN.md, learning): both branches together, Adam + L2 decay with a rate
//! drop, one [`step`](crate::step) per batch, a validation Recall@1 each epoch, and an atomic checkpoint each epoch from which `resume` continues bit-identically.
//!
//! Determinism: all randomness of epoch e comes from `ChaCha8Rng::seed_from_u64(mix(seed, e))`,
//! so a resumed run needs no RNG state beyond the epoch number. Losses are reduced by candle's
//! sequential CPU sums; solvr-net's kernels group work by output row. Runs are bit-identical for
//! the same binary and the same RAYON_NUM_THREADS (the gemm partition depends on the thread count,
//! which may change the last bits of a float sum).

use crate::adam::{Adam, AdamParams};
use crate::checkpoint::{self, State};
use crate::config::GlobalLoss;
use crate::config::{TrainConfig, Trainable};
use crate::dataset::TrainSet;
use crate::inlier::cached_table;
use crate::step::{Memory, train_batch};
use crate::tuples::{Tuple, mine};
use crate::validation::{mined_anchor_recall, validate_config};
use candle_core::Var;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use solvr_core::{Error, Iso3, Result};
use solvr_net::{Model, ModelConfig};
use std::path::PathBuf;
use std::time::Instant;

pub(crate) fn ce(e: candle_core::Error) -> Error {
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
/// random initialisation. Weights of a network that differs from the config's only in the
/// keypoint head give their backbone and global head; the keypoint head starts seeded.
pub fn initial_model(cfg: &TrainConfig) -> Result<Model> {
    let wanted = recorded_model_config(cfg);
    let Some(path) = &cfg.init else {
        return Model::new(wanted, cfg.seed);
    };
    let mut model = Model::load(path)?;
    let mut theirs = model.config().clone();
    theirs.recipe = wanted.recipe.clone();
    if theirs != wanted && theirs.with_local_head_of(&wanted) == wanted {
        // Another keypoint head on the given backbone: the head starts fresh.
        let fresh = Model::new(wanted, cfg.seed)?;
        fresh
            .copy_backbone_from(&model)
            .map_err(|e| Error::file(path, format!("init: {e}")))?;
        return Ok(fresh);
    }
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

pub(crate) struct Mined {
    pub(crate) set: TrainSet,
    pub(crate) tuples: Vec<Tuple>,
    /// Ground-plane positions of the set's submaps and scans.
    pub(crate) sub_xy: Vec<[f64; 3]>,
    pub(crate) scan_xy: Vec<[f64; 3]>,
}

pub(crate) fn mine_sets(
    cfg: &TrainConfig,
    sets: Vec<TrainSet>,
) -> Result<(Vec<Mined>, Vec<TupleStats>)> {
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

fn named_trainable(model: &Model, cfg: &TrainConfig) -> Vec<(String, Var)> {
    match cfg.trainable {
        Trainable::All => model.trainable_named_vars(),
        Trainable::LocalHead => model.local_head_named_vars(),
    }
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

/// Where a run starts.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub enum Resume {
    /// From `init` or a random initialisation.
    #[default]
    Fresh,
    /// From `out`'s latest checkpoint, or fresh when it has none.
    Latest,
    /// From this checkpoint folder (`ckpt-NNNN`), e.g. one committed between runs; the run
    /// continues in `out`.
    From(PathBuf),
}

/// Trains from `cfg` on `train` (validating on `val`), starting where `resume` says. Writes
/// `out/model.safetensors` (+ `.json`) and `out/summary.json`; returns the summary.
pub fn train(
    cfg: &TrainConfig,
    train: Vec<TrainSet>,
    val: Vec<TrainSet>,
    resume: Resume,
    progress: &mut dyn FnMut(Event),
) -> Result<Summary> {
    cfg.validate()?;
    std::fs::create_dir_all(&cfg.out).map_err(|e| Error::io(&cfg.out, e))?;
    let (sets, tuple_stats) = mine_sets(cfg, train)?;
    let anchors = trained_anchors(cfg, &sets)?;
    let (model, mut opt, mut state) = start(cfg, &val, &resume)?;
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

/// The model, optimiser and run state to start from: the checkpoint `resume` names, else
/// [`initial_model`] with its validation before any step.
fn start(cfg: &TrainConfig, val: &[TrainSet], resume: &Resume) -> Result<(Model, Adam, State)> {
    let params = AdamParams {
        lr: cfg.lr,
        weight_decay: cfg.weight_decay,
        ..Default::default()
    };
    let dir = match resume {
        Resume::Fresh => None,
        Resume::Latest => checkpoint::latest(&cfg.out),
        Resume::From(dir) => Some(dir.clone()),
    };
    if let Some(dir) = dir {
        let (model, moments, state) = checkpoint::read(&dir, cfg)?;
        let mut opt = Adam::new(named_trainable(&model, cfg), params).map_err(ce)?;
        opt.load_state(&moments, state.step_t)
            .map_err(|e| Error::file(&dir, e.to_string()))?;
        return Ok((model, opt, state));
    }
    let model = initial_model(cfg)?;
    let opt = Adam::new(named_trainable(&model, cfg), params).map_err(ce)?;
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
