//! Where does training start? Recall@1 of untrained models on simulated towns (submaps against
//! scans): independent branch initialisations vs the submap branch started as a copy of the
//! LiDAR branch, each with batch-norm in batch-statistics mode (running statistics are not yet
//! meaningful at initialisation).
//!
//! cargo run --release -p solvr-lab --example init_probe -- SEED...

use clap::Parser;
use solvr_net::{Model, ModelConfig};
use solvr_train::recall::recall_at_1;
use solvr_train::sources::default_sim_set;
use solvr_train::validation::set_globals;

fn copy_lidar_into_submap(model: &Model) -> anyhow::Result<()> {
    let vars = model.varmap().data().lock().expect("varmap").clone();
    for (name, v) in &vars {
        if let Some(rest) = name.strip_prefix("submap.") {
            v.set(vars[&format!("lidar.{rest}")].as_tensor())?;
        }
    }
    Ok(())
}

#[derive(Parser)]
#[command(about = "Recall@1 of untrained models on simulated towns, two branch initialisations")]
struct Args {
    /// Seeds of the simulated towns.
    #[arg(required = true)]
    seeds: Vec<u64>,
}

fn main() -> anyhow::Result<()> {
    solvr_core::alloc::retain_freed_memory();
    let args = Args::parse();
    for seed in args.seeds {
        let set = default_sim_set(seed)?;
        let (qp, dp) = set.positions();
        for shared in [false, true] {
            let model = Model::new(ModelConfig::small(), 1)?;
            if shared {
                copy_lidar_into_submap(&model)?;
            }
            // Batch statistics, as in training: an untrained model's running ones are the init.
            let (qd, dd) = set_globals(&model, &set, 8, true)?;
            println!(
                "seed {seed} {}: R@1 5 m {:?}, 20 m {:?} ({} queries, {} scans)",
                if shared {
                    "shared init"
                } else {
                    "independent init"
                },
                recall_at_1(&qd, &qp, &dd, &dp, 5.0),
                recall_at_1(&qd, &qp, &dd, &dp, 20.0),
                qd.len(),
                dd.len()
            );
        }
    }
    Ok(())
}
