//! Recall@1 of a trained model on training towns and validation towns, with batch-norm in
//! evaluation mode (running statistics) and in training mode (batch statistics): a large gap
//! between the two points at the running statistics, a gap between train and val at overfitting.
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
