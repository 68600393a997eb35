//! The small model learns to tell two synthetic scenes apart: a batch-hard triplet loss on the
//! global descriptors (submap anchors, LiDAR positives and negatives) falls to zero.

use candle_core::Tensor;
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use solvr_core::PointCloud;
use solvr_net::{Branch, Model, ModelConfig};

fn scene(seed: u64) -> Vec<[f32; 3]> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut pts = Vec::new();
    for _ in 0..10 {
        let c = [
            rng.random_range(-20.0f32..20.0),
            rng.random_range(-20.0f32..20.0),
        ];
        let d = [
            rng.random_range(-4.0f32..4.0),
            rng.random_range(-4.0f32..4.0),
        ];
        let h = rng.random_range(0.5f32..3.0);
        for _ in 0..200 {
            let t: f32 = rng.random_range(0.0..1.0);
            pts.push([c[0] + t * d[0], c[1] + t * d[1], rng.random_range(-1.4..h)]);
        }
    }
    pts
}

/// A fresh noisy view: jitter and random dropout of points.
fn view(base: &[[f32; 3]], rng: &mut ChaCha8Rng) -> PointCloud {
    PointCloud::new(
        base.iter()
            .filter_map(|p| {
                let keep = rng.random_range(0.0..1.0) > 0.1;
                let j = [rng.random_range(-0.05..0.05), rng.random_range(-0.05..0.05)];
                keep.then_some([p[0] + j[0], p[1] + j[1], p[2]])
            })
            .collect(),
    )
}

fn triplet(anchor: &Tensor, lidar: &Tensor, margin: f64) -> candle_core::Result<Tensor> {
    // Anchor i's positive is lidar i, its negative lidar 1 − i.
    let pos = (anchor - lidar)?.sqr()?.sum(1)?.sqrt()?;
    let swapped = Tensor::cat(
        &[lidar.get(1)?.unsqueeze(0)?, lidar.get(0)?.unsqueeze(0)?],
        0,
    )?;
    let neg = (anchor - swapped)?.sqr()?.sum(1)?.sqrt()?;
    ((pos - neg)? + margin)?.relu()?.mean(0)
}

#[test]
fn small_model_separates_two_scenes() {
    let model = Model::new(ModelConfig::small(), 11).unwrap();
    let scenes = [scene(100), scene(200)];
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let params = ParamsAdamW {
        lr: 1e-3,
        weight_decay: 0.0,
        ..Default::default()
    };
    let mut opt = AdamW::new(model.trainable_vars(), params).unwrap();
    let mut zero_run = 0;
    let mut history = Vec::new();
    for step in 0..150 {
        let sub: Vec<PointCloud> = scenes.iter().map(|s| view(s, &mut rng)).collect();
        let lid: Vec<PointCloud> = scenes.iter().map(|s| view(s, &mut rng)).collect();
        let a = model.forward(&sub, Branch::Submap, true).unwrap();
        let p = model.forward(&lid, Branch::Lidar, true).unwrap();
        let loss = triplet(&a.global, &p.global, 0.2).unwrap();
        let value: f32 = loss.to_scalar().unwrap();
        history.push(value);
        if value == 0.0 {
            zero_run += 1;
            if zero_run == 5 {
                println!("triplet loss 0 for 5 steps at step {step}; history {history:?}");
                return;
            }
            continue;
        }
        zero_run = 0;
        opt.backward_step(&loss).unwrap();
    }
    panic!("triplet loss did not reach 0 in 150 steps: {history:?}");
}
