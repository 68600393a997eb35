//! Speed of occupancy integration on real KITTI stereo depth, against OctoMap in the same run.
//!
//! cargo run --release -p solvr-lab --example bench_integrate -- \
//!     [--data DIR (default $SOLVR_DATA)] [--voxels 0.1,0.2] [--frames 10] [--repeats 5] [--octomap-frames 3]
//!
//! Frame 0 of the raw drive (2011_09_26 drive 0005, 1242×375) is matched with solvr-stereo's
//! SGM; its depth is integrated into an empty map (median of `repeats`) on 1 and on 2 threads,
//! then `frames` consecutive frames into one map. The same points (the depth projection,
//! ≤ max depth, in the world with the camera centre as origin) go to OctoMap's
//! `insertPointCloud` at the same resolution and max range through
//! `crates/solvr-lab/bench/submap/octomap_peer.py` in the venv `target/venv-octomap`
//! (created by `crates/solvr-lab/bench/submap/setup_octomap.sh`).

use clap::Parser;
use solvr_core::{DepthImage, Iso3};
use solvr_stereo::{DepthEstimator, Sgm, SgmConfig};
use solvr_submap::{OccupancyMap, SensorModel};
use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

#[derive(Parser)]
#[command(about = "Speed of occupancy integration on KITTI stereo depth, against OctoMap")]
struct Args {
    /// The data folder (its KITTI raw drive 0005).
    #[arg(long, env = "SOLVR_DATA")]
    data: PathBuf,
    /// Voxel sizes, m.
    #[arg(long, value_delimiter = ',', default_value = "0.1,0.2")]
    voxels: Vec<f32>,
    /// Consecutive frames integrated into one map.
    #[arg(long, default_value_t = 10)]
    frames: usize,
    /// Timed single-frame integrations (median).
    #[arg(long, default_value_t = 5)]
    repeats: usize,
    /// Frames OctoMap inserts into one tree.
    #[arg(long = "octomap-frames", default_value_t = 3)]
    om_frames: usize,
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let Args {
        data,
        voxels,
        frames,
        repeats,
        om_frames,
    } = Args::parse();
    let seq = solvr_io::open(&data.join("kitti-raw/2011_09_26"), Some("0005"), None)?;
    let calib = seq.calib().clone();
    let model = SensorModel::default();
    let sgm = Sgm::new(SgmConfig {
        max_depth: model.max_depth,
        ..SgmConfig::default()
    });
    let n = frames.max(om_frames).min(seq.len());
    let mut depths: Vec<(DepthImage, Iso3)> = Vec::new();
    for i in 0..n {
        let (l, r) = seq.stereo(i)?;
        depths.push((sgm.estimate(&l, &r, &calib)?, seq.world_from_cam(i)));
    }
    let valid = depths[0].0.valid_count();
    println!(
        "{}: frame 0 {}x{}, {valid} valid depth pixels; machine: {} threads visible, other jobs running (noisy)",
        seq.name(),
        calib.width,
        calib.height,
        std::thread::available_parallelism().map_or(0, |n| n.get())
    );

    // The OctoMap input: every frame's depth projection in the world with its camera centre.
    let pts_path = std::env::temp_dir().join(format!("solvr-octomap-{}.bin", std::process::id()));
    {
        let mut f = std::io::BufWriter::new(std::fs::File::create(&pts_path)?);
        for (d, pose) in depths.iter().take(om_frames) {
            let o = pose.translation.vector.cast::<f32>();
            let cloud = d
                .project(&calib, None)
                .cloud
                .filtered(|p| p[2] >= model.near && p[2] <= model.max_depth);
            for p in cloud.transformed(pose).points {
                for v in [p[0], p[1], p[2], o.x, o.y, o.z] {
                    f.write_all(&v.to_le_bytes())?;
                }
            }
        }
    }
    let python =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../target/venv-octomap/bin/python");
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("bench/submap/octomap_peer.py");

    println!(
        "| voxel (m) | solvr 1 thread (ms) | solvr 2 threads (ms) | blocks | map MB | {n} frames, 2 thr (ms) | map MB after | OctoMap 1 frame (ms) | OctoMap {om_frames} frames (ms) | ratio 1 thr | ratio 2 thr |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    for &voxel in &voxels {
        let time_on = |threads: usize| -> Result<(f64, usize, usize), Box<dyn std::error::Error>> {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()?;
            let mut ms = Vec::new();
            let mut last = (0, 0);
            let mut phases: Vec<(f64, f64, usize)> = Vec::new();
            for _ in 0..repeats {
                let mut map = OccupancyMap::new(voxel);
                let t = Instant::now();
                let st =
                    pool.install(|| map.integrate(&depths[0].0, &depths[0].1, &calib, &model))?;
                ms.push(t.elapsed().as_secs_f64() * 1e3);
                phases.push((st.alloc_ms, st.update_ms, st.voxels_updated));
                last = (map.block_count(), map.memory_bytes());
            }
            let (a, u, n) = phases[phases.len() / 2];
            eprintln!(
                "voxel {voxel}, {threads} thread(s): allocation {a:.1} ms, update {u:.1} ms, {n} voxel updates"
            );
            Ok((median(ms), last.0, last.1))
        };
        let (ms1, blocks, bytes) = time_on(1)?;
        let (ms2, _, _) = time_on(2)?;
        let mut map = OccupancyMap::new(voxel);
        let t = Instant::now();
        for (d, pose) in depths.iter().take(frames) {
            map.integrate(d, pose, &calib, &model)?;
        }
        let seq_ms = t.elapsed().as_secs_f64() * 1e3;

        let peer = std::process::Command::new(&python)
            .arg(&script)
            .arg(&pts_path)
            .arg(voxel.to_string())
            .arg(model.max_depth.to_string())
            .arg("3")
            .output();
        let (om1, om_all) = match peer {
            Ok(out) if out.status.success() => {
                let v: serde_json::Value = serde_json::from_slice(&out.stdout)?;
                (
                    v["ms_single_median"].as_f64().unwrap_or(f64::NAN),
                    v["ms_all_frames"].as_f64().unwrap_or(f64::NAN),
                )
            }
            Ok(out) => {
                eprintln!(
                    "octomap peer failed: {}",
                    String::from_utf8_lossy(&out.stderr)
                );
                (f64::NAN, f64::NAN)
            }
            Err(e) => {
                eprintln!(
                    "octomap peer not run ({}: {e}); run crates/solvr-lab/bench/submap/setup_octomap.sh",
                    python.display()
                );
                (f64::NAN, f64::NAN)
            }
        };
        println!(
            "| {voxel} | {ms1:.1} | {ms2:.1} | {blocks} | {:.1} | {seq_ms:.0} | {:.1} | {om1:.0} | {om_all:.0} | {:.0}× | {:.0}× |",
            bytes as f64 / 1e6,
            map.memory_bytes() as f64 / 1e6,
            om1 / ms1,
            om1 / ms2
        );
    }
    let _ = std::fs::remove_file(&pts_path);
    Ok(())
}
