//! One optimisation step: a batch's (submap, scan) pairs drawn and augmented, the global loss
//! (InfoNCE with the epoch's scan memory, or the triplet baseline), the local losses on the pairs
//! that can correspond, and the Adam update.

use crate::adam::Adam;
use crate::augment::{augment, pair_motion};
use crate::config::{GlobalLoss, TrainConfig, Trainable};
use crate::lidar_pairs;
use crate::losses::{
    chamfer_loss, descriptor_loss, info_nce_loss, point_to_point_loss, triplet_loss,
};
use crate::trainer::{Losses, Mined, ce};
use crate::tuples::{Relation, Tuple};
use candle_core::Tensor;
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use solvr_core::{Error, Iso3, PointCloud, Result};
use solvr_net::{BatchOutput, Branch, Model};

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
        let raw = &m.set.submaps[a].cloud;
        let noisy = crate::submap_noise::apply(raw, &cfg.submap_noise, rng);
        let (sub, sub_aug) = augment(noisy.as_ref().unwrap_or(raw), &cfg.augment, rng);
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
pub(crate) struct Memory {
    by_set: Vec<std::collections::BTreeMap<usize, Vec<f32>>>,
}

impl Memory {
    pub(crate) fn new(n_sets: usize) -> Self {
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
    let out_q = model.forward(&clouds, Branch::Lidar, bn_training(cfg))?;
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

/// Whether the batch norms normalise by the batch (and update their running statistics): not
/// when only the keypoint head trains, whose backbone must stay the deployed one.
fn bn_training(cfg: &TrainConfig) -> bool {
    cfg.trainable == Trainable::All
}

/// One optimisation step on a batch of (set, anchor) pairs; returns its losses.
pub(crate) fn train_batch(
    cfg: &TrainConfig,
    model: &Model,
    opt: &mut Adam,
    sets: &[Mined],
    batch: &[(usize, usize)],
    memory: &mut Memory,
    rng: &mut ChaCha8Rng,
) -> Result<Losses> {
    let pairs = draw_pairs(cfg, sets, batch, rng);
    let bn = bn_training(cfg);
    let out_a = model.forward(&pairs.sub_clouds, Branch::Submap, bn)?;
    let out_p = model.forward(&pairs.scan_clouds, Branch::Lidar, bn)?;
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
        Some((model.forward(&clouds, Branch::Lidar, bn)?, truth))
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
