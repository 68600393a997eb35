//! Where the time of one spectral registration goes, on one core.
//!
//! RAYON_NUM_THREADS=1 cargo run --release -p solvr-lab --example spectral_bench -- [--reps 200] [--n 1000]
//!
//! For n × outlier ratio, the median over `--reps` runs of: the exact matrix with its row sums
//! (`max_iters` = 1), the eigenvector
//! (`inlier_likelihood`: matrix + power iteration), the kept weights (`inlier_weights`, which is
//! the subset approximation above `max_matrix_size`) and the whole `spectral` call (weights,
//! weighted Kabsch and the refit), with the power-iteration count.

use clap::Parser;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use solvr_reg::SpectralConfig;
use solvr_reg::spectral::{inlier_likelihood, inlier_weights, spectral};
use solvr_reg::synth::synth_pairs;
use std::time::Instant;

#[derive(Parser)]
#[command(about = "Where the time of one spectral registration goes")]
struct Args {
    /// Timed runs per cell (a tenth above 1,000 correspondences).
    #[arg(long, default_value_t = 200)]
    reps: usize,
    /// Only this many correspondences (256, 1000 or 5000).
    #[arg(long)]
    n: Option<usize>,
}

fn median_ms(reps: usize, mut f: impl FnMut()) -> f64 {
    let mut t: Vec<f64> = (0..reps)
        .map(|_| {
            let t0 = Instant::now();
            f();
            t0.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}

fn main() {
    // As the solvr binary does: freed multi-MB matrices stay mapped between registrations.
    solvr_core::alloc::retain_freed_memory();
    let Args { reps, n: only } = Args::parse();
    let cfg = SpectralConfig::default();
    println!(
        "| n | outliers | matrix + M·1 ms | eigenvector ms | weights ms | spectral ms | iterations |"
    );
    println!("|---:|---:|---:|---:|---:|---:|---:|");
    for n in [256usize, 1000, 5000] {
        if only.is_some_and(|o| o != n) {
            continue;
        }
        for ratio in [0.1, 0.5, 0.9, 0.95] {
            let mut rng = ChaCha8Rng::seed_from_u64(7);
            let s = synth_pairs(&mut rng, n, ratio, 0.05);
            let iters = inlier_likelihood(&s.src, &s.dst, &cfg).map_or(0, |r| r.1);
            let reps = if n > 1000 { reps / 10 } else { reps }.max(1);
            let eig = median_ms(reps, || {
                let _ = inlier_likelihood(&s.src, &s.dst, &cfg);
            });
            let one = SpectralConfig {
                max_iters: 1,
                ..cfg.clone()
            };
            let matrix = median_ms(reps, || {
                let _ = inlier_likelihood(&s.src, &s.dst, &one);
            });
            let w = median_ms(reps, || {
                let _ = inlier_weights(&s.src, &s.dst, &cfg);
            });
            let all = median_ms(reps, || {
                let _ = spectral(&s.src, &s.dst, &cfg);
            });
            println!(
                "| {n} | {:.0} % | {matrix:.3} | {eig:.3} | {w:.3} | {all:.3} | {iters} |",
                ratio * 100.0
            );
        }
    }
}
