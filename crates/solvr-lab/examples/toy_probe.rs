//! Prints the size of a toy world, its tuple statistics and the time of one forward + backward
//! batch of the small model: `cargo run --release -p solvr-lab --example toy_probe -- [SEED]`.

use clap::Parser;
use solvr_net::{Branch, Model, ModelConfig};
use solvr_train::inlier::{InlierConfig, compute_table};
use solvr_train::synthetic::{ToyConfig, toy_town};
use solvr_train::tuples::{Thresholds, mine};
use std::time::Instant;

#[derive(Parser)]
#[command(about = "A toy world's size, tuple statistics and one training batch's time")]
struct Args {
    /// Seed of the toy world.
    #[arg(default_value_t = 1)]
    seed: u64,
}

fn main() {
    let Args { seed } = Args::parse();
    let t = Instant::now();
    let set = toy_town(seed, &ToyConfig::default());
    let pts = |v: &[solvr_train::PosedCloud]| {
        v.iter().map(|p| p.cloud.len()).sum::<usize>() / v.len().max(1)
    };
    println!(
        "toy/{seed}: {} submaps (mean {} pts), {} scans (mean {} pts), built in {:.2} s",
        set.submaps.len(),
        pts(&set.submaps),
        set.scans.len(),
        pts(&set.scans),
        t.elapsed().as_secs_f64()
    );
    let cfg = InlierConfig::default();
    let t = Instant::now();
    let a = solvr_train::inlier::prepare(&set.submaps[0].cloud, &cfg);
    let b = solvr_train::inlier::prepare(&set.scans[0].cloud, &cfg);
    println!(
        "prepare two clouds: {:.3} s ({} / {} pts)",
        t.elapsed().as_secs_f64(),
        a.points.len(),
        b.points.len()
    );
    let t = Instant::now();
    let gt = set.scans[0].world_from_frame.inverse() * set.submaps[0].world_from_frame;
    let r = solvr_train::inlier::ratio_prepared(&a, &b, &gt, &cfg);
    println!(
        "one pair: ratio {r:.3} in {:.4} s",
        t.elapsed().as_secs_f64()
    );
    let t = Instant::now();
    let table = compute_table(
        &set.submap_pairs(),
        &set.scan_pairs(),
        &InlierConfig::default(),
    );
    println!(
        "inlier table: {} pairs > 0 in {:.2} s",
        table.pairs.len(),
        t.elapsed().as_secs_f64()
    );
    let subs: Vec<_> = set.submaps.iter().map(|p| p.world_from_frame).collect();
    let scans: Vec<_> = set.scans.iter().map(|p| p.world_from_frame).collect();
    for th in [
        Thresholds::default(),
        Thresholds::single(0.1),
        Thresholds::single(0.3),
    ] {
        let tu = mine(&table, &subs, &scans, &th);
        let n = tu.len() as f64;
        println!(
            "α_pr {:.2} α_reg {:.2}: mean pr positives {:.1}, reg positives {:.1}, negatives {:.1}",
            th.alpha_pr,
            th.alpha_reg,
            tu.iter().map(|t| t.pr_positives.len()).sum::<usize>() as f64 / n,
            tu.iter().map(|t| t.reg_positives.len()).sum::<usize>() as f64 / n,
            tu.iter().map(|t| t.negatives.len()).sum::<usize>() as f64 / n,
        );
    }
    let model = Model::new(ModelConfig::small(), 1).unwrap();
    let clouds: Vec<_> = set
        .submaps
        .iter()
        .take(8)
        .map(|p| p.cloud.clone())
        .collect();
    let scans_c: Vec<_> = set.scans.iter().take(8).map(|p| p.cloud.clone()).collect();
    for _ in 0..2 {
        let t = Instant::now();
        let a = model.forward(&clouds, Branch::Submap, true).unwrap();
        let b = model.forward(&scans_c, Branch::Lidar, true).unwrap();
        let tf = t.elapsed().as_secs_f64();
        let loss = (a.global.sum_all().unwrap() + b.global.sum_all().unwrap()).unwrap();
        let t = Instant::now();
        loss.backward().unwrap();
        println!(
            "batch 8+8: forward {:.2} s, backward {:.2} s; keypoints {} / {}",
            tf,
            t.elapsed().as_secs_f64(),
            a.keypoints[0].dims()[0],
            b.keypoints[0].dims()[0]
        );
    }
}
