//! Full-model figures on a real KITTI scan: inference time and peak memory, and one training
//! step (both branches, a batch of 8 pairs, forward + backward + Adam). Run one configuration
//! per process so that the peak memory (VmHWM) belongs to it alone.
//!
//! cargo run --release -p solvr-lab --example bench_model -- paper|small forward|train [SCAN.bin] [RUNS] [--data DIR]

use candle_core::Tensor;
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use clap::{Parser, ValueEnum};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use solvr_core::{Iso3, PointCloud};
use solvr_net::{Branch, Model, ModelConfig};
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Clone, Copy, PartialEq, ValueEnum)]
enum Size {
    Paper,
    Small,
}

#[derive(Clone, Copy, PartialEq, ValueEnum)]
enum Mode {
    /// Inference time and peak memory.
    Forward,
    /// Training steps.
    Train,
}

#[derive(Parser)]
#[command(about = "Full-model inference and training-step figures on a real KITTI scan")]
struct Args {
    /// The model's named size.
    #[arg(value_enum, default_value_t = Size::Paper)]
    size: Size,
    /// What is measured.
    #[arg(value_enum, default_value_t = Mode::Forward)]
    mode: Mode,
    /// A KITTI `.bin` scan [default: the data folder's raw drive 0005, frame 0].
    scan: Option<PathBuf>,
    /// Timed runs (median).
    #[arg(default_value_t = 5)]
    runs: usize,
    /// The data folder (KITTI raw), for the default scan.
    #[arg(long, env = "SOLVR_DATA")]
    data: Option<PathBuf>,
}

fn read_bin(path: &Path) -> PointCloud {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let n = bytes.len() / 16;
    let mut floats = vec![0f32; n * 4];
    bytemuck::cast_slice_mut::<f32, u8>(&mut floats).copy_from_slice(&bytes[..n * 16]);
    PointCloud::new(floats.chunks_exact(4).map(|r| [r[0], r[1], r[2]]).collect())
}

fn peak_rss_mb() -> f64 {
    let s = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    s.lines()
        .find(|l| l.starts_with("VmHWM:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|v| v.parse::<f64>().ok())
        .map(|kb| kb / 1024.0)
        .unwrap_or(f64::NAN)
}

/// A randomly yawed, shifted and jittered copy: stands in for another scan of the same place.
fn augmented(cloud: &PointCloud, rng: &mut ChaCha8Rng) -> PointCloud {
    let yaw = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
    let t = nalgebra::Vector3::new(
        rng.random_range(-0.5..0.5),
        rng.random_range(-0.5..0.5),
        0.0,
    );
    let iso = Iso3::new(t, nalgebra::Vector3::z() * yaw);
    let mut c = cloud.transformed(&iso);
    for p in &mut c.points {
        for v in p.iter_mut() {
            *v += rng.random_range(-0.05f32..0.05);
        }
    }
    c
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    // As the `solvr` binary does: keep freed tensors' pages (see solvr_core::alloc).
    solvr_core::alloc::retain_freed_memory();
    let args = Args::parse();
    let config = match args.size {
        Size::Small => ModelConfig::small(),
        Size::Paper => ModelConfig::paper(),
    };
    let (mode, runs) = (args.mode, args.runs);
    let scan = args
        .scan
        .or_else(|| args.data.as_deref().map(solvr_lab::raw_scan0))
        .expect("give a scan, --data or SOLVR_DATA");
    let cloud = read_bin(&scan);
    let name = config.name.clone();
    let model = Model::new(config, 0).unwrap();
    let threads = rayon::current_num_threads();
    let rss0 = peak_rss_mb();
    if mode == Mode::Forward {
        let d = model.describe(&cloud, Branch::Lidar).unwrap();
        let out = model
            .forward(std::slice::from_ref(&cloud), Branch::Lidar, false)
            .unwrap();
        let voxels = out.inputs[0].len();
        let cells = out.keypoints[0].dims()[0];
        drop(out);
        let times: Vec<f64> = (0..runs)
            .map(|_| {
                let s = Instant::now();
                model.describe(&cloud, Branch::Lidar).unwrap();
                s.elapsed().as_secs_f64() * 1e3
            })
            .collect();
        println!(
            "{name}: {} params, {} points → {voxels} voxels → {cells} stride-8 cells ({} kept); describe median {:.1} ms over {runs}; peak RSS {:.0} MB (model + data before: {:.0} MB); {threads} threads",
            model.num_params(),
            cloud.len(),
            d.keypoints.len(),
            median(times),
            peak_rss_mb(),
            rss0
        );
    } else {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut opt = AdamW::new(
            model.trainable_vars(),
            ParamsAdamW {
                lr: 1e-3,
                weight_decay: 1e-4,
                ..Default::default()
            },
        )
        .unwrap();
        let mut times = Vec::new();
        for _ in 0..runs {
            let subs: Vec<PointCloud> = (0..8).map(|_| augmented(&cloud, &mut rng)).collect();
            let scans: Vec<PointCloud> = (0..8).map(|_| augmented(&cloud, &mut rng)).collect();
            let s = Instant::now();
            let a = model.forward(&subs, Branch::Submap, true).unwrap();
            let p = model.forward(&scans, Branch::Lidar, true).unwrap();
            // A stand-in loss that reaches every output (the real losses live in solvr-train).
            let mut loss = ((&a.global - &p.global)
                .unwrap()
                .sqr()
                .unwrap()
                .mean_all()
                .unwrap())
            .clone();
            for out in [&a, &p] {
                for b in 0..8 {
                    let t = (out.descriptors[b].mean_all().unwrap()
                        + out.sigma[b].mean_all().unwrap()
                        + out.keypoints[b].abs().unwrap().mean_all().unwrap())
                    .unwrap();
                    loss = (loss + t).unwrap();
                }
            }
            let fwd_ms = s.elapsed().as_secs_f64() * 1e3;
            opt.backward_step(&loss).unwrap();
            let step_ms = s.elapsed().as_secs_f64() * 1e3;
            let _: &Tensor = &loss;
            println!("  step: forward (16 clouds) {fwd_ms:.0} ms, total {step_ms:.0} ms");
            times.push(step_ms);
        }
        println!(
            "{name}: training step (8 pairs, both branches, fwd + bwd + Adam) median {:.0} ms over {runs}; peak RSS {:.0} MB; {threads} threads",
            median(times),
            peak_rss_mb()
        );
    }
}
