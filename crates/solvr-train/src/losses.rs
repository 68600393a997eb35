//! The training losses of docs/DESIGN.md, learning as candle functions (differentiable in every tensor input).
//!
//! Selections (hardest triplets, nearest keypoints) are made on the values and carry no gradient,
//! as in EgoNN / USIP. Distances that are differentiated use `sqrt(|Δ|² + EPS)` so that the
//! gradient stays finite when two points coincide (EPS = 1e-12 m², i.e. 1 µm: below any effect).
//! Every function works in the dtype of its inputs (f32 in training, f64 in the gradient tests).

use crate::tuples::Relation;
use candle_core::{D, DType, Result, Tensor};
use solvr_core::{Iso3, KdTree3};

pub const EPS: f64 = 1e-12;

fn vals2(t: &Tensor) -> Result<Vec<Vec<f32>>> {
    t.to_dtype(DType::F32)?.to_vec2::<f32>()
}

fn vals1(t: &Tensor) -> Result<Vec<f32>> {
    t.to_dtype(DType::F32)?.to_vec1::<f32>()
}

fn idx(v: &[usize], like: &Tensor) -> Result<Tensor> {
    let v: Vec<u32> = v.iter().map(|&i| i as u32).collect();
    Tensor::from_vec(v.clone(), v.len(), like.device())
}

/// A zero that keeps `like` in the graph (so `backward` works when a loss has no terms).
fn zero(like: &Tensor) -> Result<Tensor> {
    like.sum_all()?.affine(0.0, 0.0)
}

/// Row-wise Euclidean distance between two equally shaped N×D tensors, N.
fn row_dist(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    (a - b)?.sqr()?.sum(1)?.affine(1.0, EPS)?.sqrt()
}

/// Statistics next to a loss, for the progress bar and the summary.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TripletStats {
    pub triplets: usize,
    pub nonzero: usize,
}

/// Batch-hard triplet loss: for each anchor (row of `anchors`, A×D) with at least one positive
/// and one negative among `candidates` (C×D), the farthest positive and the nearest negative;
/// `max(0, d(a,p) − d(a,n) + margin)` with Euclidean distances on the raw (unnormalised)
/// descriptors, averaged over the non-zero triplets (0 when all are zero).
pub fn triplet_loss(
    anchors: &Tensor,
    candidates: &Tensor,
    relation: &dyn Fn(usize, usize) -> Relation,
    margin: f64,
) -> Result<(Tensor, TripletStats)> {
    let a = vals2(anchors)?;
    let c = vals2(candidates)?;
    let dist = |x: &[f32], y: &[f32]| -> f32 {
        x.iter()
            .zip(y)
            .map(|(p, q)| (p - q) * (p - q))
            .sum::<f32>()
            .sqrt()
    };
    let (mut ia, mut ip, mut inn) = (Vec::new(), Vec::new(), Vec::new());
    for (i, ai) in a.iter().enumerate() {
        let mut pos: Option<(usize, f32)> = None;
        let mut neg: Option<(usize, f32)> = None;
        for (j, cj) in c.iter().enumerate() {
            let d = dist(ai, cj);
            match relation(i, j) {
                Relation::Positive if pos.is_none_or(|(_, b)| d > b) => pos = Some((j, d)),
                Relation::Negative if neg.is_none_or(|(_, b)| d < b) => neg = Some((j, d)),
                _ => {}
            }
        }
        if let (Some((p, _)), Some((n, _))) = (pos, neg) {
            ia.push(i);
            ip.push(p);
            inn.push(n);
        }
    }
    if ia.is_empty() {
        return Ok((zero(anchors)?, TripletStats::default()));
    }
    let sel_a = anchors.index_select(&idx(&ia, anchors)?, 0)?;
    let d_ap = row_dist(&sel_a, &candidates.index_select(&idx(&ip, anchors)?, 0)?)?;
    let d_an = row_dist(&sel_a, &candidates.index_select(&idx(&inn, anchors)?, 0)?)?;
    let per = (d_ap - d_an)?.affine(1.0, margin)?.relu()?;
    let nonzero = vals1(&per)?.iter().filter(|v| **v > 0.0).count();
    let stats = TripletStats {
        triplets: ia.len(),
        nonzero,
    };
    let loss = (per.sum_all()? / nonzero.max(1) as f64)?;
    Ok((loss, stats))
}

/// Logits of masked columns: far below any cosine / τ, so exp() of it is 0 in f32.
const MASKED: f64 = -1e4;

/// Cross-entropy of rows of `logits` (R×K) against `target` (one column per row), with the
/// columns where `keep(row, column)` is false left out of the softmax (the target never is).
fn masked_ce(
    logits: &Tensor,
    target: &[usize],
    keep: &dyn Fn(usize, usize) -> bool,
) -> Result<Tensor> {
    let (r, k) = logits.dims2()?;
    let mask: Vec<f32> = (0..r)
        .flat_map(|i| {
            (0..k).map(move |j| {
                if j == target[i] || keep(i, j) {
                    0.0
                } else {
                    MASKED as f32
                }
            })
        })
        .collect();
    let mask = Tensor::from_vec(mask, (r, k), logits.device())?.to_dtype(logits.dtype())?;
    let logp = candle_nn::ops::log_softmax(&(logits + mask)?, D::Minus1)?;
    let t = Tensor::from_vec(
        target.iter().map(|&j| j as u32).collect::<Vec<_>>(),
        (r, 1),
        logits.device(),
    )?;
    logp.gather(&t, 1)?.sum_all()? / -(r as f64)
}

/// Symmetric InfoNCE on unit global descriptors: each submap anchor (row of `anchors`, A×D) is
/// classified among the batch's scans (`candidates`, C×D) and the scans of a descriptor
/// `memory` (M×D, no gradient: hard negatives from earlier batches without big batches), its
/// target `target[i]`; and each anchor's target scan among the anchors. Logits are cosine / τ.
/// `negative(i, j)` says whether column j (batch scans first, then memory) may serve as a
/// negative for anchor i: other positives and scans at ambiguous distances are left out.
/// Learns where the batch-hard triplet stalls (its loss reaches 0 on batches of 8 while recall
/// over the database is far from done).
pub fn info_nce_loss(
    anchors: &Tensor,
    candidates: &Tensor,
    memory: Option<&Tensor>,
    target: &[usize],
    negative: &dyn Fn(usize, usize) -> bool,
    temperature: f64,
) -> Result<Tensor> {
    let cols = match memory {
        Some(m) => Tensor::cat(&[candidates, &m.detach()], 0)?,
        None => candidates.clone(),
    };
    let logits = anchors.matmul(&cols.t()?)?.affine(1.0 / temperature, 0.0)?;
    let forward = masked_ce(&logits, target, negative)?;
    // Scan → submap: row k is anchor k's target scan, its columns the anchors; anchor i is a
    // negative of it when anchor k's target scan is one for anchor i.
    let rows = idx(target, anchors)?;
    let back = candidates
        .index_select(&rows, 0)?
        .matmul(&anchors.t()?)?
        .affine(1.0 / temperature, 0.0)?;
    let own: Vec<usize> = (0..target.len()).collect();
    let backward = masked_ce(&back, &own, &|k, i| negative(i, target[k]))?;
    (forward + backward)? * 0.5
}

/// Keypoints `kp` (K×3) moved by `to_from_kp`, as a tensor in the graph.
pub fn transform_points(kp: &Tensor, to_from_kp: &Iso3) -> Result<Tensor> {
    let r = to_from_kp.rotation.to_rotation_matrix();
    let m = r.matrix();
    // Row vectors: p' = p·Rᵀ + t.
    let rt: Vec<f64> = (0..3)
        .flat_map(|i| (0..3).map(move |j| m[(j, i)]))
        .collect();
    let rt = Tensor::from_vec(rt, (3, 3), kp.device())?.to_dtype(kp.dtype())?;
    let t = to_from_kp.translation.vector;
    let t = Tensor::from_vec(vec![t.x, t.y, t.z], (1, 3), kp.device())?.to_dtype(kp.dtype())?;
    kp.matmul(&rt)?.broadcast_add(&t)
}

fn as_points(rows: &[Vec<f32>]) -> Vec<[f32; 3]> {
    rows.iter().map(|r| [r[0], r[1], r[2]]).collect()
}

/// For each point of `from`, the index and distance of its nearest point in `to`.
fn nearest_all(from: &[[f32; 3]], to: &[[f32; 3]]) -> Vec<Option<(usize, f32)>> {
    let tree = KdTree3::new(to);
    from.iter().map(|p| tree.nearest(p)).collect()
}

/// Descriptor loss on one (submap, scan) pair. Anchor keypoints `kp_a` (Ka×3, submap frame) are
/// moved by `scan_from_submap`; those whose nearest scan keypoint lies within `match_dist` get a
/// cross-entropy over the logits `e^β · (l^a_i · l^p_j)` for all scan keypoints j, target the
/// nearest one. Mean over those anchors; returns (loss, number of matched anchors).
pub fn descriptor_loss(
    kp_a: &Tensor,
    desc_a: &Tensor,
    kp_p: &Tensor,
    desc_p: &Tensor,
    scan_from_submap: &Iso3,
    match_dist: f32,
    beta: f64,
) -> Result<(Tensor, usize)> {
    let moved = as_points(&vals2(&transform_points(kp_a, scan_from_submap)?)?);
    let scan = as_points(&vals2(kp_p)?);
    let (mut rows, mut targets) = (Vec::new(), Vec::new());
    for (i, n) in nearest_all(&moved, &scan).into_iter().enumerate() {
        if let Some((j, d)) = n
            && d <= match_dist
        {
            rows.push(i);
            targets.push(j as u32);
        }
    }
    if rows.is_empty() {
        return Ok((zero(desc_a)?, 0));
    }
    let la = desc_a.index_select(&idx(&rows, desc_a)?, 0)?;
    let logits = la.matmul(&desc_p.t()?)?.affine(beta.exp(), 0.0)?;
    let target = Tensor::from_vec(targets, rows.len(), desc_a.device())?;
    let logp = candle_nn::ops::log_softmax(&logits, D::Minus1)?;
    let picked = logp.gather(&target.unsqueeze(1)?, 1)?;
    let loss = (picked.sum_all()? / -(rows.len() as f64))?;
    Ok((loss, rows.len()))
}

/// One direction of the probabilistic chamfer loss: mean over `from` of
/// `ln σ̄ + d/σ̄`, d the distance to the nearest `to` point, σ̄ the mean of both σ (floored at 1e-6).
fn chamfer_one_way(
    from: &Tensor,
    sig_from: &Tensor,
    to: &Tensor,
    sig_to: &Tensor,
) -> Result<Tensor> {
    let f = as_points(&vals2(from)?);
    let t = as_points(&vals2(to)?);
    let nn: Vec<usize> = nearest_all(&f, &t)
        .into_iter()
        .map(|n| n.map_or(0, |(j, _)| j))
        .collect();
    let nn = idx(&nn, from)?;
    let d = row_dist(from, &to.index_select(&nn, 0)?)?;
    let sig = ((sig_from + sig_to.index_select(&nn, 0)?)? * 0.5)?.clamp(1e-6, f64::MAX)?;
    (sig.log()? + (d / &sig)?)?.mean_all()
}

/// USIP's probabilistic chamfer loss on one pair, both directions averaged. The submap's
/// keypoints are moved into the scan frame by `scan_from_submap` (differentiably).
pub fn chamfer_loss(
    kp_a: &Tensor,
    sig_a: &Tensor,
    kp_p: &Tensor,
    sig_p: &Tensor,
    scan_from_submap: &Iso3,
) -> Result<Tensor> {
    if kp_a.dim(0)? == 0 || kp_p.dim(0)? == 0 {
        return zero(kp_a);
    }
    let moved = transform_points(kp_a, scan_from_submap)?;
    let l1 = chamfer_one_way(&moved, sig_a, kp_p, sig_p)?;
    let l2 = chamfer_one_way(kp_p, sig_p, &moved, sig_a)?;
    (l1 + l2)? * 0.5
}

/// Mean distance of each keypoint (K×3) to the nearest point of its own cloud's input points.
pub fn point_to_point_loss(kp: &Tensor, inputs: &[[f32; 3]]) -> Result<Tensor> {
    if kp.dim(0)? == 0 || inputs.is_empty() {
        return zero(kp);
    }
    let k = as_points(&vals2(kp)?);
    let nn: Vec<f64> = nearest_all(&k, inputs)
        .into_iter()
        .flat_map(|n| {
            let p = inputs[n.map_or(0, |(j, _)| j)];
            [p[0] as f64, p[1] as f64, p[2] as f64]
        })
        .collect();
    let target = Tensor::from_vec(nn, (k.len(), 3), kp.device())?.to_dtype(kp.dtype())?;
    row_dist(kp, &target)?.mean_all()
}

#[cfg(test)]
#[path = "losses_tests.rs"]
mod tests;
