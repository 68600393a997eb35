//! Is yaw invariance what limits the learned global descriptor? Recall@1 of a trained model on
//! sim towns three ways: as is; with the query submap described at K yaws and the smallest
//! distance kept (test-time yaw search, like ScanContext's column shift); and, as an oracle that a
//! real query cannot use, with every submap and scan turned to the world's yaw.
//!
//! cargo run --release -p solvr-lab --example yaw_probe -- WEIGHTS K SPAN_DEG SEED...
//!
//! The K yaws are i · SPAN_DEG / K: a span of 360 searches the heading, a span of one grid cell
//! (the network works on a cylindrical grid) searches its phase.

use clap::Parser;
use nalgebra::{UnitQuaternion, Vector3};
use solvr_core::{Iso3, PointCloud, se3};
use solvr_net::{Branch, Model};
use solvr_train::PosedCloud;
use solvr_train::recall::{l2_sq, recall_at_1, recall_of};
use solvr_train::sources::default_sim_set;
use solvr_train::validation::{globals, set_globals};

fn yaw(rad: f64) -> Iso3 {
    Iso3::from_parts(
        Default::default(),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), rad),
    )
}

#[derive(Parser)]
#[command(
    about = "Recall@1 of a trained model as is, with test-time yaw search and at the world's yaw"
)]
struct Args {
    /// The trained weights (.safetensors).
    weights: std::path::PathBuf,
    /// Yaws the query submap is described at.
    k: usize,
    /// The span the K yaws divide, degrees.
    span_deg: f64,
    /// Seeds of the simulated towns.
    #[arg(required = true)]
    seeds: Vec<u64>,
}

fn main() -> anyhow::Result<()> {
    solvr_core::alloc::retain_freed_memory();
    let Args {
        weights,
        k,
        span_deg,
        seeds,
    } = Args::parse();
    let model = Model::load(&weights)?;
    for seed in seeds {
        let set = default_sim_set(seed)?;
        let (qp, dp) = set.positions();
        let world_yawed = |ps: &[PosedCloud]| -> Vec<PointCloud> {
            ps.iter()
                .map(|p| p.cloud.transformed(&yaw(se3::yaw(&p.world_from_frame))))
                .collect()
        };
        let (q0, dd) = set_globals(&model, &set, 8, false)?;
        let r = |qd: &[Vec<f32>], dd: &[Vec<f32>]| {
            (
                recall_at_1(qd, &qp, dd, &dp, 5.0),
                recall_at_1(qd, &qp, dd, &dp, 20.0),
            )
        };
        println!("seed {seed} as is: {:?}", r(&q0, &dd));
        let mut per_yaw = Vec::new();
        for i in 0..k {
            let a = (i as f64 * span_deg / k as f64).to_radians();
            let c: Vec<PointCloud> = set
                .submaps
                .iter()
                .map(|p| p.cloud.transformed(&yaw(a)))
                .collect();
            per_yaw.push(globals(&model, &c, Branch::Submap, 8, false)?);
        }
        let retrieved: Vec<Option<usize>> = (0..set.submaps.len())
            .map(|qi| {
                (0..dd.len())
                    .map(|j| {
                        let d = per_yaw
                            .iter()
                            .map(|q| l2_sq(&q[qi], &dd[j]))
                            .fold(f32::INFINITY, f32::min);
                        (j, d)
                    })
                    .min_by(|a, b| a.1.total_cmp(&b.1))
                    .map(|b| b.0)
            })
            .collect();
        let h = |radius| recall_of(&retrieved, &qp, &dp, radius).unwrap_or(0.0);
        println!(
            "seed {seed} yaw search K={k}: ({:.3}, {:.3})",
            h(5.0),
            h(20.0)
        );
        let qo = globals(&model, &world_yawed(&set.submaps), Branch::Submap, 8, false)?;
        let d_o = globals(&model, &world_yawed(&set.scans), Branch::Lidar, 8, false)?;
        println!("seed {seed} oracle world yaw: {:?}", r(&qo, &d_o));
    }
    Ok(())
}
