//! Can the local losses teach repeatable keypoints at all? LiDAR scans against rigidly moved
//! copies of themselves (the truth exact, so every keypoint has a true partner up to
//! quantisation). Trains the given weights on the training scans, each step one scan against a
//! copy turned by up to ±`--train-yaw-deg` and shifted up to ±`--train-shift` m, with the
//! descriptor loss plus `--chamfer` / `--p2p` times USIP's chamfer and point-to-point losses, and
//! every 10 steps prints, on the test scan moved by (`--yaw-deg`, `--shift-x`): the descriptor
//! loss against chance (ln of the partner's keypoint count), the repeatability (keypoints with a
//! partner within `--match-dist`) and the fraction of those whose most similar descriptor is
//! the partner. With no training scans the test scan is trained on itself (memorisation).
//!
//! cargo run --release -p solvr-lab --example desc_probe -- WEIGHTS TEST.bin [TRAIN.bin...]
//!     [--yaw-deg A] [--shift-x X] [--steps N] [--lr LR] [--head-only] [--chamfer W] [--p2p W]
//!     [--fresh-local-levels L,H]

use candle_core::{D, Tensor};
use clap::Parser;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use solvr_core::{Iso3, KdTree3};
use solvr_net::{Branch, Model};
use solvr_train::adam::{Adam, AdamParams};
use solvr_train::losses::{chamfer_loss, descriptor_loss, point_to_point_loss, transform_points};
use std::path::PathBuf;

#[derive(Parser)]
struct Args {
    weights: PathBuf,
    scan: PathBuf,
    train_scans: Vec<PathBuf>,
    #[arg(long, default_value_t = 0.0)]
    chamfer: f64,
    #[arg(long, default_value_t = 0.0)]
    p2p: f64,
    #[arg(long, default_value_t = 30.0)]
    train_yaw_deg: f64,
    #[arg(long, default_value_t = 2.0)]
    train_shift: f64,
    #[arg(long, default_value_t = 20.0)]
    yaw_deg: f64,
    #[arg(long, default_value_t = 1.0)]
    shift_x: f64,
    #[arg(long, default_value_t = 60)]
    steps: usize,
    #[arg(long, default_value_t = 1e-3)]
    lr: f64,
    #[arg(long, default_value_t = 0.5)]
    match_dist: f32,
    #[arg(long, default_value_t = 4.0)]
    beta: f64,
    /// Start from fresh weights of the given weights' architecture with the local head on these
    /// two backbone levels (keypoints at stride 2^first), e.g. `2,3`.
    #[arg(long, value_delimiter = ',')]
    fresh_local_levels: Option<Vec<usize>>,
    /// Keep the given weights' backbone and global head, with a fresh keypoint head on these two
    /// backbone levels (with `--head-only`: a local phase on a finer keypoint grid).
    #[arg(long, value_delimiter = ',')]
    local_levels: Option<Vec<usize>>,
    /// Train only the keypoint head (the backbone in deployed mode).
    #[arg(long)]
    head_only: bool,
}

/// Among the moved anchor keypoints with a partner keypoint within `match_dist`: how many, and
/// the fraction whose most similar partner descriptor is that partner.
fn top1(
    kp_a: &Tensor,
    d_a: &Tensor,
    kp_b: &Tensor,
    d_b: &Tensor,
    b_from_a: &Iso3,
    match_dist: f32,
) -> anyhow::Result<(usize, f64)> {
    let points = |t: &Tensor| -> anyhow::Result<Vec<[f32; 3]>> {
        Ok(t.to_vec2::<f32>()?
            .iter()
            .map(|r| [r[0], r[1], r[2]])
            .collect())
    };
    let moved = points(&transform_points(kp_a, b_from_a)?)?;
    let tree = KdTree3::new(&points(kp_b)?);
    let best: Vec<u32> = d_a.matmul(&d_b.t()?)?.argmax(D::Minus1)?.to_vec1()?;
    let (mut n, mut hit) = (0, 0);
    for (i, p) in moved.iter().enumerate() {
        if let Some((j, d)) = tree.nearest(p)
            && d <= match_dist
        {
            n += 1;
            hit += usize::from(best[i] as usize == j);
        }
    }
    Ok((n, hit as f64 / n.max(1) as f64))
}

fn motion(shift_x: f64, shift_y: f64, yaw_deg: f64) -> Iso3 {
    Iso3::new(
        nalgebra::Vector3::new(shift_x, shift_y, 0.0),
        nalgebra::Vector3::new(0.0, 0.0, yaw_deg.to_radians()),
    )
}

/// The loss of one scan against its moved copy, its descriptor term, and both outputs.
struct PairLoss {
    total: Tensor,
    descriptor: Tensor,
    a: solvr_net::BatchOutput,
    b: solvr_net::BatchOutput,
}

/// The loss of one scan against its moved copy, and the outputs for the report.
fn pair_loss(
    model: &Model,
    a: &Args,
    scan: &solvr_core::PointCloud,
    b_from_a: &Iso3,
    train: bool,
) -> anyhow::Result<PairLoss> {
    let moved = scan.transformed(b_from_a);
    let oa = model.forward(std::slice::from_ref(scan), Branch::Lidar, train)?;
    let ob = model.forward(std::slice::from_ref(&moved), Branch::Lidar, train)?;
    let (descriptor, _) = descriptor_loss(
        &oa.keypoints[0],
        &oa.descriptors[0],
        &ob.keypoints[0],
        &ob.descriptors[0],
        b_from_a,
        a.match_dist,
        a.beta,
    )?;
    let mut loss = descriptor.clone();
    if a.chamfer > 0.0 {
        let (sa, sb) = (oa.sigma[0].flatten_all()?, ob.sigma[0].flatten_all()?);
        let c = chamfer_loss(&oa.keypoints[0], &sa, &ob.keypoints[0], &sb, b_from_a)?;
        loss = (loss + c.affine(a.chamfer, 0.0)?)?;
    }
    if a.p2p > 0.0 {
        let pa = point_to_point_loss(&oa.keypoints[0], &oa.inputs[0])?;
        let pb = point_to_point_loss(&ob.keypoints[0], &ob.inputs[0])?;
        loss = (loss + ((pa + pb)? * (0.5 * a.p2p))?)?;
    }
    Ok(PairLoss {
        total: loss,
        descriptor,
        a: oa,
        b: ob,
    })
}

/// The `k` rows of smallest σ (what `describe` keeps) of keypoints and descriptors.
fn most_salient(
    kp: &Tensor,
    desc: &Tensor,
    sigma: &Tensor,
    k: usize,
) -> anyhow::Result<(Tensor, Tensor)> {
    let s: Vec<f32> = sigma.flatten_all()?.to_vec1()?;
    let mut order: Vec<u32> = (0..s.len() as u32).collect();
    order.sort_by(|&i, &j| s[i as usize].total_cmp(&s[j as usize]));
    order.truncate(k);
    let n = order.len();
    let idx = Tensor::from_vec(order, n, kp.device())?;
    Ok((kp.index_select(&idx, 0)?, desc.index_select(&idx, 0)?))
}

fn main() -> anyhow::Result<()> {
    let a = Args::parse();
    let mut model = Model::load(&a.weights)?;
    if let Some(l) = &a.fresh_local_levels {
        let mut config = model.config().clone();
        config.local_levels = [l[0], l[1]];
        model = Model::new(config, 1)?;
    }
    if let Some(l) = &a.local_levels {
        let mut config = model.config().clone();
        config.local_levels = [l[0], l[1]];
        let fresh = Model::new(config, 1)?;
        fresh.copy_backbone_from(&model)?;
        model = fresh;
    }
    let scan = solvr_io::bin::read_bin(&a.scan)?;
    let train_scans: Vec<_> = a
        .train_scans
        .iter()
        .map(|p| solvr_io::bin::read_bin(p))
        .collect::<Result<_, _>>()?;
    let test_motion = motion(a.shift_x, 0.0, a.yaw_deg);
    let vars = if a.head_only {
        model.local_head_named_vars()
    } else {
        model.trainable_named_vars()
    };
    let params = AdamParams {
        lr: a.lr,
        ..AdamParams::default()
    };
    let mut opt = Adam::new(vars, params)?;
    let train = !a.head_only;
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for step in 0..=a.steps {
        if step % 10 == 0 {
            let PairLoss {
                total: loss,
                descriptor: d,
                a: oa,
                b: ob,
            } = pair_loss(&model, &a, &scan, &test_motion, false)?;
            let (ka, da, kb, db) = (
                &oa.keypoints[0],
                &oa.descriptors[0],
                &ob.keypoints[0],
                &ob.descriptors[0],
            );
            let (nm, frac) = top1(ka, da, kb, db, &test_motion, a.match_dist)?;
            let k = ob.keypoints[0].dim(0)?;
            let n = model.config().num_keypoints;
            let (ka, da) = most_salient(&oa.keypoints[0], &oa.descriptors[0], &oa.sigma[0], n)?;
            let (kb, db) = most_salient(&ob.keypoints[0], &ob.descriptors[0], &ob.sigma[0], n)?;
            let (nk, fk) = top1(&ka, &da, &kb, &db, &test_motion, a.match_dist)?;
            println!(
                "step {step:4}  loss {:.3}  descriptor {:.3}  chance {:.3}  repeatable {nm} of {}  \
                 top-1 {:.1} %  kept {n}: repeatable {nk}, top-1 {:.1} %",
                loss.to_scalar::<f32>()?,
                d.to_scalar::<f32>()?,
                (k as f64).ln(),
                oa.keypoints[0].dim(0)?,
                100.0 * frac,
                100.0 * fk
            );
        }
        if step == a.steps {
            break;
        }
        let (cloud, b_from_a) = if train_scans.is_empty() {
            (&scan, test_motion)
        } else {
            let u = |r: &mut ChaCha8Rng, h: f64| r.random_range(-h..=h);
            let m = motion(
                u(&mut rng, a.train_shift),
                u(&mut rng, a.train_shift),
                u(&mut rng, a.train_yaw_deg),
            );
            (&train_scans[step % train_scans.len()], m)
        };
        let loss = pair_loss(&model, &a, cloud, &b_from_a, train)?.total;
        opt.step(&loss.backward()?)?;
    }
    Ok(())
}
