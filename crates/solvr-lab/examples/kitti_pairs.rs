//! FPFH registration of the real KITTI raw scans (drive 0005, frames 0–4): every ordered pair,
//! the source moved by a random yaw (±180°) and shift (±10 m) the method is not told.
//!
//! cargo run --release -p solvr-lab --example kitti_pairs -- \
//!     [--data DIR (default $SOLVR_DATA)] [--draws 10] [--out target/reg-bench/kitti] [--keypoint-voxel 1.0]
//!
//! Writes each moved source as DIR/src_I_J_D.bin and DIR/manifest.jsonl (source, target, gt) so
//! that bench/reg/open3d_fpfh.py runs Open3D's FPFH + RANSAC on identical input.

use clap::Parser;
use nalgebra::Vector3;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use solvr_core::Iso3;
use solvr_reg::metrics::{rre_deg, rte, success};
use solvr_reg::{Method, PipelineConfig, register_clouds};
use std::io::Write;
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    about = "FPFH registration of KITTI raw scan pairs, each source moved by a random yaw and shift"
)]
struct Args {
    /// The data folder (its `kitti-raw/2011_09_26`).
    #[arg(long, env = "SOLVR_DATA")]
    data: PathBuf,
    /// Random moves per ordered pair.
    #[arg(long, default_value_t = 10)]
    draws: usize,
    /// Folder of the moved sources and the manifest, for the Open3D peer.
    #[arg(long, default_value = "target/reg-bench/kitti")]
    out: PathBuf,
    /// Voxel of the uniform FPFH keypoints, m.
    #[arg(long, default_value_t = 1.0)]
    keypoint_voxel: f32,
}

#[derive(Default)]
struct Tally {
    ok: usize,
    runs: usize,
    rre: Vec<f64>,
    rte: Vec<f64>,
    ms: Vec<f64>,
    feat_ms: Vec<f64>,
    match_ms: Vec<f64>,
    solve_ms: Vec<f64>,
    corr: Vec<f64>,
}

fn median(v: &[f64]) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        f64::NAN
    } else {
        v[v.len() / 2]
    }
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

fn main() -> anyhow::Result<()> {
    // As the solvr binary does: freed multi-MB matrices stay mapped between registrations.
    solvr_core::alloc::retain_freed_memory();
    let Args {
        data,
        draws,
        out,
        keypoint_voxel,
    } = Args::parse();
    let data = data.join(solvr_lab::RAW_DATE);
    let mut base = PipelineConfig::default();
    base.fpfh.keypoints = solvr_reg::fpfh::KeypointMode::Uniform {
        voxel: keypoint_voxel,
    };
    std::fs::create_dir_all(&out)?;
    let seq = solvr_io::open(&data, None, None)?;
    let frames: Vec<usize> = (0..seq.len())
        .filter(|&i| seq.has_lidar(i))
        .take(5)
        .collect();
    let scans: Vec<_> = frames
        .iter()
        .map(|&i| seq.lidar(i).map(|s| s.expect("has_lidar")))
        .collect::<Result<_, _>>()?;
    let scan_path = |i: usize| {
        data.join(format!(
            "2011_09_26_drive_0005_sync/velodyne_points/data/{i:010}.bin"
        ))
    };
    let mut manifest = std::io::BufWriter::new(std::fs::File::create(out.join("manifest.jsonl"))?);
    let mut rng = ChaCha8Rng::seed_from_u64(2026);
    let mut tallies = [Tally::default(), Tally::default()];
    for (a, &fa) in frames.iter().enumerate() {
        for (b, &fb) in frames.iter().enumerate() {
            if a == b {
                continue;
            }
            let gt_raw = seq.world_from_velo(fb).inverse() * seq.world_from_velo(fa);
            for d in 0..draws {
                let mv = Iso3::new(
                    Vector3::new(
                        rng.random_range(-10.0..10.0),
                        rng.random_range(-10.0..10.0),
                        0.0,
                    ),
                    Vector3::new(
                        0.0,
                        0.0,
                        rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
                    ),
                );
                let source = scans[a].transformed(&mv);
                let gt = gt_raw * mv.inverse();
                let src_path = out.join(format!("src_{fa}_{fb}_{d}.bin"));
                solvr_io::bin::write_bin(&src_path, &source)?;
                writeln!(
                    manifest,
                    "{{\"source\":{:?},\"target\":{:?},\"gt\":{:?}}}",
                    src_path.display().to_string(),
                    scan_path(fb).display().to_string(),
                    solvr_core::se3::iso_to_4x4(&gt)
                )?;
                for (k, method) in [Method::Spectral, Method::Ransac].into_iter().enumerate() {
                    let mut cfg = base.clone();
                    cfg.solver.method = method;
                    cfg.solver.seed = d as u64;
                    let t = &mut tallies[k];
                    t.runs += 1;
                    match register_clouds(&source, &scans[b], &cfg) {
                        Ok((r, st)) => {
                            let (er, et) = (
                                rre_deg(&r.target_from_source, &gt),
                                rte(&r.target_from_source, &gt),
                            );
                            if success(&r.target_from_source, &gt) {
                                t.ok += 1;
                                t.rre.push(er);
                                t.rte.push(et);
                            }
                            t.ms.push(r.ms);
                            t.feat_ms.push(st.features_ms);
                            t.match_ms.push(st.matching_ms);
                            t.solve_ms.push(st.solve_ms);
                            t.corr.push(st.correspondences as f64);
                            eprintln!(
                                "{fa}->{fb} #{d} {method}: {er:.2}° {et:.2} m {:.0} ms",
                                r.ms
                            );
                        }
                        Err(e) => eprintln!("{fa}->{fb} #{d} {method}: error: {e}"),
                    }
                }
            }
        }
    }
    manifest.flush()?;
    println!(
        "| method | success | RRE ° (mean, successes) | RTE m (mean, successes) | ms end to end (median) | features ms (median, both clouds) | matching ms (median) | solve ms (median) | correspondences (median) |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|---:|");
    for (t, name) in tallies.iter().zip(["FPFH + spectral", "FPFH + RANSAC"]) {
        println!(
            "| {name} | {}/{} | {:.2} | {:.2} | {:.0} | {:.0} | {:.1} | {:.2} | {:.0} |",
            t.ok,
            t.runs,
            mean(&t.rre),
            mean(&t.rte),
            median(&t.ms),
            median(&t.feat_ms),
            median(&t.match_ms),
            median(&t.solve_ms),
            median(&t.corr)
        );
    }
    Ok(())
}
