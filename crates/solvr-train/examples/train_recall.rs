//! Recall@1 of a trained model on training towns and validation towns, with batch-norm in
//! evaluation mode (running statistics) and in training mode (batch statistics): a large gap
//! between the two points at the running statistics, a gap between train and val at overfitting.
//!
//! ScanContext (brute force over the scans, column-shift search) on the same submaps and scans
//! is printed beside it as the classical baseline.
//!
//! cargo run --release -p solvr-train --example train_recall -- WEIGHTS SEED...

use solvr_net::Model;
use solvr_train::recall::{hits_at_1, recall_at_1};
use solvr_train::sources::default_sim_set;
use solvr_train::trainer::set_globals;

fn main() -> anyhow::Result<()> {
    solvr_core::alloc::retain_freed_memory();
    let mut args = std::env::args().skip(1);
    let weights = args.next().expect("WEIGHTS");
    let model = Model::load(weights.as_ref())?;
    for seed in args {
        let seed: u64 = seed.parse()?;
        let set = default_sim_set(seed)?;
        let (qp, dp) = set.positions();
        {
            use rayon::prelude::*;
            use solvr_place::scancontext::{ScanContext, ScanContextConfig};
            let sc_cfg = ScanContextConfig::default();
            let sc = |ps: &[solvr_train::Place]| -> Vec<ScanContext> {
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
                let (mut hits, mut n) = ([0; 2], [0; 2]);
                for (q, d) in solvr_train::trainer::validation_splits(&set, cross) {
                    let r = retrieve(&q, &d);
                    let qpos: Vec<_> = q.iter().map(|&i| qp[i]).collect();
                    let dpos: Vec<_> = d.iter().map(|&i| dp[i]).collect();
                    for (k, radius) in [5.0, 20.0].into_iter().enumerate() {
                        let (h, e) = hits_at_1(&r, &qpos, &dpos, radius);
                        hits[k] += h;
                        n[k] += e;
                    }
                }
                let f = |k: usize| (n[k] > 0).then(|| hits[k] as f64 / n[k] as f64);
                println!(
                    "seed {seed} scancontext{}: R@1 5 m {:?}, 20 m {:?}",
                    if cross { ", cross-drive" } else { "" },
                    f(0),
                    f(1)
                );
            }
        }
        let cross =
            solvr_train::trainer::validate_with(&model, std::slice::from_ref(&set), 5.0, 8, true)?;
        let cross20 =
            solvr_train::trainer::validate_with(&model, std::slice::from_ref(&set), 20.0, 8, true)?;
        println!(
            "seed {seed} bn-running, cross-drive (each run's submaps against the other run's scans): R@1 5 m {cross:?}, 20 m {cross20:?}"
        );
        for train in [false, true] {
            let (qd, dd) = set_globals(&model, &set, 8, train)?;
            let r5 = recall_at_1(&qd, &qp, &dd, &dp, 5.0);
            let r20 = recall_at_1(&qd, &qp, &dd, &dp, 20.0);
            println!(
                "seed {seed} bn-{}: R@1 5 m {r5:?}, 20 m {r20:?} ({} queries, {} scans)",
                if train { "batch" } else { "running" },
                qd.len(),
                dd.len()
            );
        }
    }
    Ok(())
}
