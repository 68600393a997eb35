//! Robustness and speed of spectral matching vs RANSAC on synthetic correspondences.
//!
//! cargo run --release -p solvr-lab --example synthetic -- [--trials 100] [--large-trials 100]
//!     [--instances 5] [--out DIR]
//!
//! Robustness: 1,000 correspondences, σ = 0.05 m Gaussian noise on inliers, outlier ratios
//! 10–97 %, `--trials` draws each: success (5°, 2 m) of spectral and RANSAC (confidence 0.999).
//! Large inputs: 5,000 correspondences at 50 / 90 / 95 / 97 % outliers, `--large-trials` draws
//! each: the default spectral (above `max_matrix_size` the subset approximation) against the
//! exact matrix and RANSAC.
//! Speed: 128 / 256 / 1,000 / 5,000 correspondences at 50 / 90 / 95 % outliers, `--instances`
//! draws each; every instance is written to DIR/pairs_N_R_K.bin (u32 n, n × 6 f32 src|dst,
//! 16 f64 gt row-major) so that bench/reg/open3d_ransac.py times Open3D on identical input, and the
//! timings go to DIR/solvr_speed.json. Run single-threaded (RAYON_NUM_THREADS=1) for per-core figures.

use clap::Parser;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use solvr_reg::metrics::success;
use solvr_reg::synth::synth_pairs;
use solvr_reg::{RansacConfig, SpectralConfig, ransac, spectral};
use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Parser)]
#[command(
    about = "Robustness and speed of spectral matching vs RANSAC on synthetic correspondences"
)]
struct Args {
    /// Draws per outlier ratio at 1,000 correspondences.
    #[arg(long, default_value_t = 100)]
    trials: usize,
    /// Draws per outlier ratio at 5,000 correspondences.
    #[arg(long, default_value_t = 100)]
    large_trials: usize,
    /// Instances per speed cell, each written for the Open3D peer.
    #[arg(long, default_value_t = 5)]
    instances: usize,
    /// Folder of the written instances and `solvr_speed.json`.
    #[arg(long, default_value = "target/reg-bench")]
    out: PathBuf,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        f64::NAN
    } else {
        v[v.len() / 2]
    }
}

fn main() -> std::io::Result<()> {
    // As the solvr binary does: freed multi-MB matrices stay mapped between registrations.
    solvr_core::alloc::retain_freed_memory();
    let Args {
        trials,
        large_trials: large,
        instances,
        out,
    } = Args::parse();
    std::fs::create_dir_all(&out)?;
    let sc = SpectralConfig::default();
    let rc = RansacConfig::default();
    let rc10k = RansacConfig {
        confidence: 1.0,
        ..Default::default()
    };

    println!("## Robustness: 1,000 correspondences, σ = 0.05 m, {trials} trials per ratio\n");
    println!(
        "| outliers | spectral success | RANSAC success | spectral ms (median) | RANSAC ms (median) |"
    );
    println!("|---:|---:|---:|---:|---:|");
    for ratio in [0.1, 0.3, 0.5, 0.7, 0.8, 0.9, 0.95, 0.97] {
        let mut rng = ChaCha8Rng::seed_from_u64((ratio * 1000.0) as u64);
        let (mut ok_s, mut ok_r, mut ms_s, mut ms_r) = (0, 0, Vec::new(), Vec::new());
        for t in 0..trials {
            let s = synth_pairs(&mut rng, 1000, ratio, 0.05);
            if let Ok(r) = spectral(&s.src, &s.dst, &sc) {
                ok_s += success(&r.target_from_source, &s.target_from_source) as usize;
                ms_s.push(r.ms);
            }
            if let Ok(r) = ransac(&s.src, &s.dst, &rc, t as u64) {
                ok_r += success(&r.target_from_source, &s.target_from_source) as usize;
                ms_r.push(r.ms);
            }
        }
        println!(
            "| {:.0} % | {ok_s}/{trials} | {ok_r}/{trials} | {:.3} | {:.2} |",
            ratio * 100.0,
            median(ms_s),
            median(ms_r)
        );
    }

    let exact = SpectralConfig {
        max_matrix_size: None,
        ..sc.clone()
    };
    println!(
        "\n## Robustness at 5,000 correspondences: the subset approximation (max_matrix_size {:?}) vs the exact matrix, {large} trials per ratio\n",
        sc.max_matrix_size
    );
    println!(
        "| outliers | capped success | exact success | RANSAC success | capped ms (median) | exact ms (median) | RANSAC ms (median) |"
    );
    println!("|---:|---:|---:|---:|---:|---:|---:|");
    for ratio in [0.5, 0.9, 0.95, 0.97] {
        let mut rng = ChaCha8Rng::seed_from_u64(5000 + (ratio * 1000.0) as u64);
        let mut ok = [0usize; 3];
        let mut ms: [Vec<f64>; 3] = Default::default();
        for t in 0..large {
            let s = synth_pairs(&mut rng, 5000, ratio, 0.05);
            let runs = [
                spectral(&s.src, &s.dst, &sc),
                spectral(&s.src, &s.dst, &exact),
                ransac(&s.src, &s.dst, &rc, t as u64),
            ];
            for (k, r) in runs.into_iter().enumerate() {
                if let Ok(r) = r {
                    ok[k] += success(&r.target_from_source, &s.target_from_source) as usize;
                    ms[k].push(r.ms);
                }
            }
        }
        let [m0, m1, m2] = ms.map(median);
        println!(
            "| {:.0} % | {}/{large} | {}/{large} | {}/{large} | {m0:.3} | {m1:.2} | {m2:.2} |",
            ratio * 100.0,
            ok[0],
            ok[1],
            ok[2]
        );
    }

    println!(
        "\n## Speed (ms, median over {instances} instances; spectral: median of 5 repeats each)\n"
    );
    println!(
        "| n | outliers | spectral | RANSAC-10k | RANSAC (0.999) | 10k / spectral | spectral ok | 10k ok | 0.999 ok |"
    );
    println!("|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    let mut json = Vec::new();
    for n in [128usize, 256, 1000, 5000] {
        for ratio in [0.5, 0.9, 0.95] {
            let mut rng = ChaCha8Rng::seed_from_u64(n as u64 * 100 + (ratio * 100.0) as u64);
            let (mut t_s, mut t_10k, mut t_r) = (Vec::new(), Vec::new(), Vec::new());
            let (mut ok_s, mut ok_10k, mut ok_r) = (0, 0, 0);
            for k in 0..instances {
                let s = synth_pairs(&mut rng, n, ratio, 0.05);
                write_pairs(
                    &out.join(format!("pairs_{n}_{:.0}_{k}.bin", ratio * 100.0)),
                    &s,
                )?;
                let mut reps = Vec::new();
                let mut res = None;
                for _ in 0..5 {
                    let t0 = Instant::now();
                    res = spectral(&s.src, &s.dst, &sc).ok();
                    reps.push(t0.elapsed().as_secs_f64() * 1e3);
                }
                t_s.push(median(reps));
                ok_s += res.is_some_and(|r| success(&r.target_from_source, &s.target_from_source))
                    as usize;
                let t0 = Instant::now();
                let r = ransac(&s.src, &s.dst, &rc10k, k as u64);
                t_10k.push(t0.elapsed().as_secs_f64() * 1e3);
                ok_10k +=
                    r.is_ok_and(|r| success(&r.target_from_source, &s.target_from_source)) as usize;
                let t0 = Instant::now();
                let r = ransac(&s.src, &s.dst, &rc, k as u64);
                t_r.push(t0.elapsed().as_secs_f64() * 1e3);
                ok_r +=
                    r.is_ok_and(|r| success(&r.target_from_source, &s.target_from_source)) as usize;
            }
            let (ms, m10k, mr) = (median(t_s), median(t_10k), median(t_r));
            println!(
                "| {n} | {:.0} % | {ms:.3} | {m10k:.2} | {mr:.2} | {:.0}× | {ok_s}/{instances} | {ok_10k}/{instances} | {ok_r}/{instances} |",
                ratio * 100.0,
                m10k / ms
            );
            json.push(format!(
                "{{\"n\":{n},\"outliers\":{:.0},\"spectral_ms\":{ms},\"ransac10k_ms\":{m10k},\"ransac_ms\":{mr},\"spectral_ok\":{ok_s},\"ransac10k_ok\":{ok_10k},\"ransac_ok\":{ok_r},\"instances\":{instances}}}",
                ratio * 100.0
            ));
        }
    }
    std::fs::write(
        out.join("solvr_speed.json"),
        format!("[{}]\n", json.join(",\n")),
    )?;
    Ok(())
}

fn write_pairs(path: &std::path::Path, s: &solvr_reg::synth::SynthPairs) -> std::io::Result<()> {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    f.write_all(&(s.src.len() as u32).to_le_bytes())?;
    for (p, q) in s.src.iter().zip(&s.dst) {
        for v in p.iter().chain(q) {
            f.write_all(&v.to_le_bytes())?;
        }
    }
    for v in solvr_core::se3::iso_to_4x4(&s.target_from_source) {
        f.write_all(&v.to_le_bytes())?;
    }
    f.flush()
}
