//! Can the trainer learn the easiest possible retrieval? Toy towns whose "submaps" are their own
//! LiDAR scans (so a positive is the same cloud, augmented independently, through the other
//! branch). If validation Recall@1 does not rise here, the fault is in the training pipeline,
//! not in the cross-modal gap.
//!
//! cargo run --release -p solvr-train --example same_modality -- [epochs] [augment: 0|1] [positive_max_dist] [negative_dist]
//! SAME_MODALITY_EVAL=WEIGHTS cargo run --release -p solvr-train --example same_modality

use solvr_train::synthetic::{ToyConfig, toy_town};
use solvr_train::{Event, TrainConfig, train};

/// A toy town whose "submaps" are its own scans.
fn same(seed: u64) -> solvr_train::TrainSet {
    let mut t = toy_town(seed, &ToyConfig::default());
    t.submaps = t.scans.clone();
    t
}

fn main() -> anyhow::Result<()> {
    solvr_core::alloc::retain_freed_memory();
    let mut args = std::env::args().skip(1);
    // SAME_MODALITY_EVAL=WEIGHTS: Recall@1 at 5 and 20 m of saved weights on the training and
    // validation towns, beside an untrained model; no training.
    if let Some(w) = std::env::var_os("SAME_MODALITY_EVAL") {
        let model = solvr_net::Model::load(w.as_ref())?;
        let untrained = solvr_net::Model::new(solvr_net::ModelConfig::small(), 1)?;
        for (name, sets) in [
            ("train", vec![same(1), same(2), same(3)]),
            ("val", vec![same(1001)]),
        ] {
            for r in [5.0, 20.0] {
                let t = solvr_train::trainer::validate(&model, &sets, r, 8)?;
                let u = solvr_train::trainer::validate(&untrained, &sets, r, 8)?;
                println!("{name} R@1 {r} m: trained {t:?}, untrained {u:?}");
            }
        }
        return Ok(());
    }
    let epochs: usize = args.next().and_then(|s| s.parse().ok()).unwrap_or(8);
    let aug = args.next().is_some_and(|s| s == "1");
    let mut cfg = TrainConfig {
        epochs,
        lr_drop_epoch: epochs,
        out: std::env::temp_dir().join("solvr-same-modality"),
        cache: std::env::temp_dir().join("solvr-same-modality-cache"),
        ..TrainConfig::default()
    };
    cfg.augment.enabled = aug;
    if let Some(b) = std::env::var("SM_BATCH").ok().and_then(|s| s.parse().ok()) {
        cfg.batch_size = b;
    }
    cfg.batch_per_set = std::env::var("SM_PER_SET").is_ok();
    if let Some(p) = args.next().and_then(|s| s.parse().ok()) {
        cfg.thresholds.positive_max_dist = p;
    }
    if let Some(n) = args.next().and_then(|s| s.parse().ok()) {
        cfg.thresholds.negative_dist = n;
    }
    cfg.loss_weights.descriptor = 0.0;
    cfg.loss_weights.chamfer = 0.0;
    cfg.loss_weights.point_to_point = 0.0;
    let _ = std::fs::remove_dir_all(&cfg.out);
    let tr = vec![same(1), same(2), same(3)];
    let val = vec![same(1001)];
    let tr_copy = tr.clone();
    let s = train(&cfg, tr, val, false, &mut |e| {
        if let Event::Epoch(r) = e {
            println!(
                "epoch {} triplet {:.4} R@1 {:?} {:.1} s",
                r.epoch, r.losses.triplet, r.recall_at_1, r.seconds
            );
        }
    })?;
    println!("untrained R@1 {:?}", s.untrained_recall_at_1);
    let model = solvr_net::Model::load(&s.weights)?;
    let r = solvr_train::trainer::validate(&model, &tr_copy, cfg.val_radius, 8)?;
    println!("training towns R@1 {r:?}");
    Ok(())
}
