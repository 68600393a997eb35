//! Feasibility of correlative scan matching for submap → scan: over yaw and an xy grid, the
//! fraction of the submap's (downsampled) points that land in an occupied voxel of the scan.
//! Does the best hypothesis sit at the ground truth?
//!
//! cargo run --release -p solvr-lab --example csm_probe -- [SEED] [MAX_SUBMAPS] [OFFSET_M] [CELL_M] [ZMIN_M] [--ds M]

use clap::Parser;
use nalgebra::{Translation3, UnitQuaternion, Vector3};
use rustc_hash::FxHashSet;
use solvr_core::Iso3;
use solvr_reg::metrics::{rre_deg, rte};
use solvr_train::sources::default_sim_set;

#[derive(Parser)]
#[command(about = "Correlative scan matching of simulated submaps against their nearest scans")]
struct Args {
    /// Seed of the simulated town.
    #[arg(default_value_t = 201)]
    seed: u64,
    /// At most this many submaps, spread over the set.
    #[arg(default_value_t = 20)]
    max_submaps: usize,
    /// Match the scan nearest to a point this far ahead of the submap (a retrieval error), m.
    #[arg(default_value_t = 0.0, allow_negative_numbers = true)]
    offset: f64,
    /// Occupancy voxel of the scan, m.
    #[arg(default_value_t = 0.5)]
    cell: f32,
    /// Points at or below this height are dropped, m.
    #[arg(default_value_t = -1.3, allow_negative_numbers = true)]
    zmin: f32,
    /// Voxel both clouds are downsampled with first, m.
    #[arg(long, default_value_t = 0.5)]
    ds: f32,
}

fn main() -> anyhow::Result<()> {
    let Args {
        seed,
        max_submaps: max,
        offset,
        cell,
        zmin,
        ds,
    } = Args::parse();
    let set = default_sim_set(seed)?;
    let (mut ok, mut n) = (0, 0);
    for (k, s) in set
        .submaps
        .iter()
        .enumerate()
        .step_by((set.submaps.len() / max).max(1))
    {
        // The scan nearest to a point `offset` m ahead of the submap (a retrieval error).
        let target = s.world_from_frame * nalgebra::Point3::new(offset, 0.0, 0.0);
        let (j, d) = solvr_train::dataset::nearest(&set.scans, &target.coords).unwrap();
        let scan = &set.scans[j];
        let gt = scan.world_from_frame.inverse() * s.world_from_frame;
        let tgt = solvr_core::voxel::voxel_downsample(&scan.cloud, ds);
        let occ: FxHashSet<[i32; 3]> = tgt
            .points
            .iter()
            .filter(|p| p[2] > zmin)
            .map(|p| solvr_core::voxel::voxel_key(p, cell))
            .collect();
        let src: Vec<[f32; 3]> = solvr_core::voxel::voxel_downsample(&s.cloud, ds)
            .points
            .into_iter()
            .filter(|p| p[2] > zmin)
            .collect();
        let t0 = std::time::Instant::now();
        let mut best = (0usize, Iso3::identity());
        for yaw in (0..72).map(|i| (i as f64 * 5.0).to_radians()) {
            let r = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw);
            let rot: Vec<[f32; 3]> = src
                .iter()
                .map(|p| {
                    let q = r * nalgebra::Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
                    [q.x as f32, q.y as f32, q.z as f32]
                })
                .collect();
            for ix in -20..=20 {
                for iy in -20..=20 {
                    let (tx, ty) = (ix as f32, iy as f32);
                    let score = rot
                        .iter()
                        .filter(|p| {
                            occ.contains(&solvr_core::voxel::voxel_key(
                                &[p[0] + tx, p[1] + ty, p[2]],
                                cell,
                            ))
                        })
                        .count();
                    if score > best.0 {
                        best = (
                            score,
                            Iso3::from_parts(Translation3::new(tx as f64, ty as f64, 0.0), r),
                        );
                    }
                }
            }
        }
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        let gt_score = src
            .iter()
            .filter(|p| {
                let q = gt * nalgebra::Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
                occ.contains(&solvr_core::voxel::voxel_key(
                    &[q.x as f32, q.y as f32, q.z as f32],
                    cell,
                ))
            })
            .count();
        let (e_r, e_t) = (rre_deg(&best.1, &gt), rte(&best.1, &gt));
        let good = e_r < 5.0 + 2.5 && e_t < 2.0 + 0.8;
        ok += good as usize;
        n += 1;
        println!(
            "sub {k:3} scan {j:4} dist {d:5.1} src {:4} best {:4} gt {gt_score:4}  err {e_r:6.1}° {e_t:5.1} m  {ms:.0} ms {}",
            src.len(),
            best.0,
            if good { "ok" } else { "" }
        );
    }
    println!("coarse hypothesis within (5°+2.5°, 2 m+0.8 m) of the truth: {ok}/{n}");
    Ok(())
}
