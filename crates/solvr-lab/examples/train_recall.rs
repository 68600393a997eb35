//! Recall@1 of a trained model on training towns and validation towns, with batch-norm in
//! evaluation mode (running statistics) and in training mode (batch statistics): a large gap
//! between the two points at the running statistics, a gap between train and val at overfitting.
//!
//! ScanContext (brute force over the scans, column-shift search) on the same submaps and scans
//! is printed beside it as the classical baseline.
//!
//! cargo run --release -p solvr-lab --example train_recall -- WEIGHTS SEED...

use clap::Parser;
use solvr_net::Model;
use solvr_train::recall::{nearest_l2_among, recall_at_1};
use solvr_train::sources::default_sim_set;
use solvr_train::validation::set_globals;

#[derive(Parser)]
#[command(about = "Recall@1 of a trained model on simulated towns, beside ScanContext")]
struct Args {
    /// The trained weights (.safetensors).
    weights: std::path::PathBuf,
    /// Seeds of the simulated towns.
    #[arg(required = true)]
    seeds: Vec<u64>,
}

fn main() -> anyhow::Result<()> {
    solvr_core::alloc::retain_freed_memory();
    let args = Args::parse();
    let model = Model::load(&args.weights)?;
    for seed in args.seeds {
        let set = default_sim_set(seed)?;
        let (qp, dp) = set.positions();
        {
            use rayon::prelude::*;
            use solvr_place::scancontext::{ScanContext, ScanContextConfig};
            let sc_cfg = ScanContextConfig::default();
            let sc = |ps: &[solvr_train::PosedCloud]| -> Vec<ScanContext> {
                ps.par_iter()
                    .map(|p| ScanContext::new(&p.cloud, &sc_cfg))
                    .collect()
            };
            let (qs, ds) = (sc(&set.submaps), sc(&set.scans));
            // For each query of `queries`, the position in `db` (set indices) of its best scan.
            let retrieve = |queries: &[usize], db: &[usize]| -> Vec<Option<usize>> {
                queries
                    .par_iter()
                    .map(|&q| {
                        db.iter()
                            .enumerate()
                            .map(|(k, &i)| (k, qs[q].distance(&ds[i]).0))
                            .min_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)))
                            .map(|b| b.0)
                    })
                    .collect()
            };
            for cross in [false, true] {
                let [r5, r20] = split_recall(&set, cross, retrieve);
                let name = if cross { ", cross-drive" } else { "" };
                println!("seed {seed} scancontext{name}: R@1 5 m {r5:?}, 20 m {r20:?}");
            }
        }
        for train in [false, true] {
            let (qd, dd) = set_globals(&model, &set, 8, train)?;
            let r5 = recall_at_1(&qd, &qp, &dd, &dp, 5.0);
            let r20 = recall_at_1(&qd, &qp, &dd, &dp, 20.0);
            let bn = if train { "batch" } else { "running" };
            println!(
                "seed {seed} bn-{bn}: R@1 5 m {r5:?}, 20 m {r20:?} ({} queries, {} scans)",
                qd.len(),
                dd.len()
            );
            if !train {
                let [c5, c20] = split_recall(&set, true, |q, d| nearest_l2_among(&qd, &dd, q, d));
                println!(
                    "seed {seed} bn-running, cross-drive (each run's submaps against the other run's scans): R@1 5 m {c5:?}, 20 m {c20:?}"
                );
            }
        }
    }
    Ok(())
}

/// R@1 at 5 m and 20 m over `validation::validation_splits` (see `validation::split_hits`).
fn split_recall(
    set: &solvr_train::TrainSet,
    cross_drive: bool,
    retrieve: impl Fn(&[usize], &[usize]) -> Vec<Option<usize>>,
) -> [Option<f64>; 2] {
    solvr_train::validation::split_hits(set, cross_drive, &[5.0, 20.0], retrieve)
        .map(|(h, n)| (n > 0).then(|| h as f64 / n as f64))
}
