//! Success of FPFH + spectral vs FPFH + RANSAC against the distance between two LiDAR scans of
//! the simulated town (solvr-sim), binned by 2 m from 2 to 30 m.
//!
//! RAYON_NUM_THREADS=1 cargo run --release -p solvr-lab --example sim_distance -- \
//!     [--seed 7] [--frames 400] [--pairs-per-bin 10]
//!
//! Scans are rendered along the simulated mapping run (HDL-64E-like LiDAR, noise on) at its
//! ground-truth poses `town_from_velo`; a pair (i, j), i < j, is registered source i → target j
//! with ground truth `velo_j_from_velo_i`. For each bin the pairs are the first `--pairs-per-bin`
//! found scanning i in steps of 7 frames (so they spread over the drive), each i used once per
//! bin. The source is not moved: FPFH (normals oriented up), the consistency matrix and RANSAC's
//! checks depend only on relative geometry, so a rigid move of the source changes nothing. Each
//! scan's FPFH is computed once and shared by both solvers; ms is the solver time only (of the
//! runs that returned a transform; an error value counts as a failure).

use clap::Parser;
use rustc_hash::FxHashMap;
use solvr_core::{Iso3, PointCloud};
use solvr_reg::fpfh::{FpfhConfig, fpfh_keypoints};
use solvr_reg::metrics::{rre_deg, rte, success};
use solvr_reg::{
    Keypoints, RansacConfig, SpectralConfig, correspondences, paired_points, ransac, spectral,
};
use solvr_sim::{LidarConfig, RunConfig, Town, TownConfig, kitti_calibration, plan_runs};

#[derive(Parser)]
#[command(about = "FPFH + spectral vs FPFH + RANSAC against the distance between simulated scans")]
struct Args {
    /// Seed of the simulated town.
    #[arg(long, default_value_t = 7)]
    seed: u64,
    /// Frames of the mapping run (1 m apart).
    #[arg(long, default_value_t = 400)]
    frames: usize,
    /// Pairs per 2 m distance bin.
    #[arg(long, default_value_t = 10)]
    pairs_per_bin: usize,
}

#[derive(Default)]
struct Cell {
    ok: usize,
    runs: usize,
    rre: Vec<f64>,
    rte: Vec<f64>,
    ms: Vec<f64>,
}

impl Cell {
    fn add(&mut self, est: Option<(Iso3, f64)>, gt: &Iso3) {
        self.runs += 1;
        if let Some((t, ms)) = est {
            self.ms.push(ms);
            if success(&t, gt) {
                self.ok += 1;
                self.rre.push(rre_deg(&t, gt));
                self.rte.push(rte(&t, gt));
            }
        }
    }

    fn row(&self) -> String {
        let mean = |v: &[f64]| {
            if v.is_empty() {
                "–".to_string()
            } else {
                format!("{:.2}", v.iter().sum::<f64>() / v.len() as f64)
            }
        };
        let mut ms = self.ms.clone();
        ms.sort_by(f64::total_cmp);
        let med = ms
            .get(ms.len() / 2)
            .map_or("–".into(), |m| format!("{m:.1}"));
        format!(
            "{}/{} | {} | {} | {med}",
            self.ok,
            self.runs,
            mean(&self.rre),
            mean(&self.rte)
        )
    }
}

fn main() -> anyhow::Result<()> {
    solvr_core::alloc::retain_freed_memory();
    let Args {
        seed,
        frames,
        pairs_per_bin: per_bin,
    } = Args::parse();
    let town = Town::generate(seed, &TownConfig::default());
    let calib = kitti_calibration();
    let runs = plan_runs(
        &town,
        &RunConfig {
            frames_mapping: frames,
            frames_query: 10,
            ..RunConfig::default()
        },
        &calib.cam_from_velo,
    )?;
    let poses = &runs.mapping.town_from_velo;
    let dist =
        |i: usize, j: usize| (poses[i].translation.vector - poses[j].translation.vector).norm();
    let bins: Vec<(f64, f64)> = (1..15)
        .map(|b| (2.0 * b as f64, 2.0 * b as f64 + 2.0))
        .collect();
    let mut pairs: Vec<Vec<(usize, usize)>> = vec![Vec::new(); bins.len()];
    for (b, &(lo, hi)) in bins.iter().enumerate() {
        let mut i = 0;
        while i < poses.len() && pairs[b].len() < per_bin {
            if let Some(j) = (i + 1..poses.len()).find(|&j| (lo..hi).contains(&dist(i, j))) {
                pairs[b].push((i, j));
            }
            i += 7;
        }
    }
    let lidar = LidarConfig::default();
    let fcfg = FpfhConfig::default();
    let mut cache: FxHashMap<usize, Keypoints> = FxHashMap::default();
    let mut features = |i: usize| -> Keypoints {
        cache
            .entry(i)
            .or_insert_with(|| {
                let scan: PointCloud =
                    town.render_lidar(&poses[i], &lidar, 31 * seed + (i as u64) * 256);
                fpfh_keypoints(&scan, &fcfg)
            })
            .clone()
    };
    let (sc, rc) = (SpectralConfig::default(), RansacConfig::default());
    println!(
        "town seed {seed}, {frames} frames at 1 m; {per_bin} pairs per bin; FPFH voxel 0.3 m, normals 1.0 m, FPFH 1.5 m, uniform 1 m keypoints, mutual NN\n"
    );
    println!(
        "| distance | pairs | correspondences (median) | spectral success | spectral RRE ° | spectral RTE m | spectral ms | RANSAC success | RANSAC RRE ° | RANSAC RTE m | RANSAC ms |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    let (mut tot_s, mut tot_r) = (Cell::default(), Cell::default());
    for (b, &(lo, hi)) in bins.iter().enumerate() {
        let (mut cs, mut cr, mut ncorr) = (Cell::default(), Cell::default(), Vec::new());
        for &(i, j) in &pairs[b] {
            let (ks, kt) = (features(i), features(j));
            let gt = poses[j].inverse() * poses[i];
            let corr = correspondences(&ks, &kt, true);
            ncorr.push(corr.len());
            let (a, t) = paired_points(&ks, &kt, &corr);
            let show = |r: &solvr_core::Result<solvr_reg::RegResult>| match r {
                Ok(x) => format!(
                    "{:.2}° {:.2} m",
                    rre_deg(&x.target_from_source, &gt),
                    rte(&x.target_from_source, &gt)
                ),
                Err(e) => format!("error ({e})"),
            };
            let (rs, rr) = (spectral(&a, &t, &sc), ransac(&a, &t, &rc, i as u64));
            eprintln!(
                "{i}->{j} {:.1} m: {} corr, spectral {}, ransac {}",
                dist(i, j),
                corr.len(),
                show(&rs),
                show(&rr)
            );
            let s = rs.ok().map(|r| (r.target_from_source, r.ms));
            let r = rr.ok().map(|r| (r.target_from_source, r.ms));
            for (cell, tot, est) in [(&mut cs, &mut tot_s, s), (&mut cr, &mut tot_r, r)] {
                cell.add(est, &gt);
                tot.add(est, &gt);
            }
        }
        ncorr.sort_unstable();
        println!(
            "| {lo:.0}–{hi:.0} m | {} | {} | {} | {} |",
            pairs[b].len(),
            ncorr.get(ncorr.len() / 2).copied().unwrap_or(0),
            cs.row(),
            cr.row()
        );
    }
    println!(
        "| all | {} | – | {} | {} |",
        tot_s.runs,
        tot_s.row(),
        tot_r.row()
    );
    Ok(())
}
