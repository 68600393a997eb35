//! Many simulated towns in one evaluation: each town built as `solvr simulate --seed S` builds
//! it (map = drive 00's LiDAR, queries = drive 01), evaluated alone with one [`Setup`], then
//! pooled per registration method with a per-town breakdown.

use crate::plan::{Observer, Plan, Setup, run};
use crate::pooled::{self, Pooled, TownRow};
use solvr_core::Result;
use solvr_io::Sequence;

/// Which towns, and how their query submaps are made.
pub struct SimTowns<'a> {
    pub seeds: &'a [u64],
    /// Frames of each simulated run.
    pub frames: usize,
    /// Fuse the query submaps from the simulator's exact depth instead of stereo.
    pub true_depth: bool,
}

/// Every town's report per registration method (in the setup's order), and their pooling.
pub struct TownsEvaluated {
    pub rows: Vec<Vec<TownRow>>,
    pub pooled: Vec<Pooled>,
}

/// Evaluates each town with `setup` (its first submap mode), then pools them.
pub fn run_towns(towns: &SimTowns, setup: &Setup, obs: &dyn Observer) -> Result<TownsEvaluated> {
    if towns.frames < 20 {
        solvr_core::invalid!(
            "simulated runs need at least 20 frames, got {}",
            towns.frames
        );
    }
    let Some(first_mode) = setup.modes.first() else {
        solvr_core::invalid!("no submap mode to evaluate");
    };
    let mut rows: Vec<Vec<TownRow>> = vec![Vec::new(); setup.registrations.len()];
    for &seed in towns.seeds {
        let (_, mapping, query) =
            solvr_sim::simulated_runs(seed, &solvr_sim::TownConfig::default(), towns.frames)?;
        obs.say(&format!(
            "town {seed}: {} + {} frames",
            mapping.len(),
            query.len()
        ));
        let plan = Plan {
            map: &mapping,
            query: &query,
            same: false,
            true_depth: towns.true_depth.then_some(&query),
            setup: Setup {
                modes: std::slice::from_ref(first_mode),
                ..setup.clone()
            },
        };
        for (k, e) in run(&plan, obs)?.into_iter().enumerate() {
            rows[k].push(TownRow {
                seed,
                report: e.report,
                hits: e.hits,
            });
        }
    }
    let source = setup.query_source.to_string();
    let pooled = rows
        .iter()
        .map(|r| pooled::pool(r, &source))
        .collect::<Result<_>>()?;
    Ok(TownsEvaluated { rows, pooled })
}
