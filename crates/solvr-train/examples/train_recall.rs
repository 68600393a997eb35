//! Recall@1 of a trained model on training towns and validation towns, with batch-norm in
//! evaluation mode (running statistics) and in training mode (batch statistics): a large gap
//! between the two points at the running statistics, a gap between train and val at overfitting.
//!
//! ScanContext (brute force over the scans, column-shift search) on the same submaps and scans
//! is printed beside it as the classical baseline.
//!
//! cargo run --release -p solvr-train --example train_recall -- WEIGHTS SEED...

use solvr_net::Model;
use solvr_train::recall::{recall_at_1, recall_of};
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
            let retrieved: Vec<Option<usize>> = qs
                .par_iter()
                .map(|q| {
                    ds.iter()
                        .enumerate()
                        .map(|(i, d)| (i, q.distance(d).0))
                        .min_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)))
                        .map(|b| b.0)
                })
                .collect();
            println!(
                "seed {seed} scancontext: R@1 5 m {:?}, 20 m {:?}",
                recall_of(&retrieved, &qp, &dp, 5.0),
                recall_of(&retrieved, &qp, &dp, 20.0)
            );
        }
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
