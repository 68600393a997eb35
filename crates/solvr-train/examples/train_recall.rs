//! Recall@1 of a trained model on training towns and validation towns, with batch-norm in
//! evaluation mode (running statistics) and in training mode (batch statistics): a large gap
//! between the two points at the running statistics, a gap between train and val at overfitting.
//!
//! ScanContext (brute force over the scans, column-shift search) on the same submaps and scans
//! is printed beside it as the classical baseline.
//!
//! cargo run --release -p solvr-train --example train_recall -- WEIGHTS SEED...

use solvr_net::{Branch, Model};
use solvr_train::recall::recall_at_1;
use solvr_train::sources::{SourceConfig, sim_set};

fn main() -> anyhow::Result<()> {
    solvr_core::alloc::retain_freed_memory();
    let mut args = std::env::args().skip(1);
    let weights = args.next().expect("WEIGHTS");
    let model = Model::load(weights.as_ref())?;
    for seed in args {
        let seed: u64 = seed.parse()?;
        let set = sim_set(
            seed,
            &SourceConfig::default(),
            "target/train-cache".as_ref(),
            &|_, _, _| {},
        )?;
        let qp: Vec<[f64; 3]> = set
            .submaps
            .iter()
            .map(solvr_train::Place::position)
            .collect();
        let dp: Vec<[f64; 3]> = set.scans.iter().map(solvr_train::Place::position).collect();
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
            // recall_at_1 ranks by L2: a one-hot "descriptor" of the ScanContext-nearest scan
            // gives the same Recall@1 definition as the learned row.
            let nearest: Vec<Vec<f32>> = qs
                .par_iter()
                .map(|q| {
                    let best = ds
                        .iter()
                        .enumerate()
                        .map(|(i, d)| (i, q.distance(d).0))
                        .min_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)))
                        .map_or(0, |b| b.0);
                    (0..ds.len()).map(|i| (i == best) as u8 as f32).collect()
                })
                .collect();
            let eye: Vec<Vec<f32>> = (0..ds.len())
                .map(|i| (0..ds.len()).map(|j| (i == j) as u8 as f32).collect())
                .collect();
            println!(
                "seed {seed} scancontext: R@1 5 m {:?}, 20 m {:?}",
                recall_at_1(&nearest, &qp, &eye, &dp, 5.0),
                recall_at_1(&nearest, &qp, &eye, &dp, 20.0)
            );
        }
        for train in [false, true] {
            let g =
                |clouds: Vec<solvr_core::PointCloud>, b: Branch| -> anyhow::Result<Vec<Vec<f32>>> {
                    let mut out = Vec::new();
                    for c in clouds.chunks(8) {
                        let o = model.forward(c, b, train)?;
                        out.extend(o.global.detach().to_vec2::<f32>()?);
                    }
                    Ok(out)
                };
            let qd = g(
                set.submaps.iter().map(|p| p.cloud.clone()).collect(),
                Branch::Submap,
            )?;
            let dd = g(
                set.scans.iter().map(|p| p.cloud.clone()).collect(),
                Branch::Lidar,
            )?;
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
