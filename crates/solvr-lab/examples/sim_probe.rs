//! Inlier ratios of a simulated town's training set: for each submap, the nearest scan, its
//! distance and ratio, and the median distance from submap points to that scan's points:
//! `cargo run --release -p solvr-lab --example sim_probe -- [SEED] [CACHE]`.

use clap::Parser;
use solvr_core::KdTree3;
use solvr_train::inlier::{InlierConfig, inlier_ratio};
use solvr_train::sources::{SourceConfig, sim_set};

#[derive(Parser)]
#[command(about = "Inlier ratios of a simulated town's training set")]
struct Args {
    /// Seed of the simulated town.
    #[arg(default_value_t = 101)]
    seed: u64,
    /// The training-set cache folder.
    #[arg(default_value = "target/train-cache")]
    cache: std::path::PathBuf,
}

fn main() {
    let Args { seed, cache } = Args::parse();
    let set = sim_set(seed, &SourceConfig::default(), &cache, &|_, _, _| {}).unwrap();
    let cfg = InlierConfig::default();
    for (k, s) in set.submaps.iter().enumerate() {
        let (j, d) =
            solvr_train::dataset::nearest(&set.scans, &s.world_from_frame.translation.vector)
                .unwrap();
        let scan = &set.scans[j];
        let t = scan.world_from_frame.inverse() * s.world_from_frame;
        let r = inlier_ratio(&s.cloud, &scan.cloud, &t, &cfg);
        let moved = s.cloud.transformed(&t);
        let tree = KdTree3::new(&scan.cloud.points);
        let mut nn: Vec<f32> = moved
            .points
            .iter()
            .step_by(50)
            .map(|p| tree.nearest(p).map_or(f32::INFINITY, |n| n.1))
            .collect();
        nn.sort_by(f32::total_cmp);
        let fov: Vec<[f32; 3]> = moved
            .points
            .iter()
            .filter(|p| {
                let r = (p[0] * p[0] + p[1] * p[1]).sqrt();
                let el = p[2].atan2(r).to_degrees();
                r < 30.0 && el < 2.0 && el > -24.8 && p[2] > -1.5
            })
            .copied()
            .step_by(20)
            .collect();
        let mut nf: Vec<f32> = fov
            .iter()
            .map(|p| tree.nearest(p).map_or(f32::INFINITY, |n| n.1))
            .collect();
        nf.sort_by(f32::total_cmp);
        let in_fov = nf.iter().filter(|d| **d < 0.5).count() as f32 / nf.len().max(1) as f32;
        let z: Vec<f32> = s.cloud.points.iter().map(|p| p[2]).collect();
        let zmin = z.iter().copied().fold(f32::INFINITY, f32::min);
        let above = z.iter().filter(|v| **v > -1.5).count() as f32 / z.len() as f32;
        println!(
            "submap {k:3}: {} pts (above ground {:.0} %, zmin {zmin:.1}), scan {j} at {d:.1} m: ratio {r:.3}, NN median {:.2} m p25 {:.2}; in LiDAR FOV <30 m: {} pts, median {:.2}, <0.5 m {:.0} %",
            s.cloud.len(),
            100.0 * above,
            nn[nn.len() / 2],
            nn[nn.len() / 4],
            nf.len() * 20,
            nf.get(nf.len() / 2).copied().unwrap_or(f32::NAN),
            100.0 * in_fov
        );
    }
}
