//! Renders one frame of a simulated town and writes the images, for eyeballing.
//! `cargo run --release -p solvr-lab --example preview -- [SEED] [FRAME] [OUT_DIR]`
use clap::Parser;
use solvr_sim::*;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Parser)]
#[command(about = "Renders one frame of a simulated town and writes the images")]
struct Args {
    /// Seed of the simulated town.
    #[arg(default_value_t = 7)]
    seed: u64,
    /// Frame of the mapping run.
    #[arg(default_value_t = 10)]
    frame: usize,
    /// Folder of the PNGs.
    #[arg(default_value = "/tmp/sim-preview")]
    out: PathBuf,
}

/// Process CPU time (s): wall time is meaningless on a machine shared with other builds.
fn cpu_s() -> f64 {
    let s = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let f: Vec<&str> = s
        .rsplit(')')
        .next()
        .unwrap_or("")
        .split_whitespace()
        .collect();
    let t = |i: usize| f.get(i).and_then(|x| x.parse::<f64>().ok()).unwrap_or(0.0);
    (t(11) + t(12)) / 100.0
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let Args { seed, frame, out } = Args::parse();
    std::fs::create_dir_all(&out)?;
    let t = Instant::now();
    let town = Town::generate(seed, &TownConfig::default());
    println!(
        "town: {:?} in {:.0} ms",
        town.stats,
        t.elapsed().as_secs_f64() * 1e3
    );
    let calib = kitti_calibration();
    let runs = plan_runs(&town, &RunConfig::default(), &calib.cam_from_velo)?;
    let c = cpu_s();
    let t = Instant::now();
    let scan = town.render_lidar(
        &runs.mapping.town_from_velo[frame],
        &LidarConfig::default(),
        1,
    );
    println!(
        "lidar: {} points in {:.0} ms (cpu {:.0} ms)",
        scan.len(),
        t.elapsed().as_secs_f64() * 1e3,
        (cpu_s() - c) * 1e3
    );
    let c = cpu_s();
    let t = Instant::now();
    let st = town.render_stereo(
        &runs.mapping.town_from_cam[frame],
        &calib,
        &CameraConfig::default(),
        1,
    );
    println!(
        "stereo: {:.0} ms (cpu {:.0} ms), depth valid {}",
        t.elapsed().as_secs_f64() * 1e3,
        (cpu_s() - c) * 1e3,
        st.depth.valid_count()
    );
    let c = cpu_s();
    let d = town.depth_only(&runs.mapping.town_from_cam[frame], &calib);
    println!(
        "depth-only traversal: cpu {:.0} ms ({} valid)",
        (cpu_s() - c) * 1e3,
        d
    );
    solvr_io::png::write_gray8(&out.join("left.png"), &st.left)?;
    solvr_io::png::write_gray8(&out.join("right.png"), &st.right)?;
    let d: Vec<u8> = st
        .depth
        .depth
        .iter()
        .map(|z| {
            if z.is_finite() {
                (255.0 * (1.0 - (z / 60.0).min(1.0))) as u8
            } else {
                0
            }
        })
        .collect();
    solvr_io::png::write_gray8(
        &out.join("depth.png"),
        &solvr_core::Gray8::new(st.depth.width, st.depth.height, d),
    )?;
    // Bird's-eye view of the scan, 0.2 m per pixel.
    let (w, h) = (800usize, 800usize);
    let mut img = vec![0u8; w * h];
    for (p, r) in scan.points.iter().zip(scan.intensity.as_ref().unwrap()) {
        let (u, v) = (
            (p[1] * -5.0 + 400.0) as isize,
            (p[0] * -5.0 + 400.0) as isize,
        );
        if u >= 0 && v >= 0 && (u as usize) < w && (v as usize) < h {
            img[v as usize * w + u as usize] = (80.0 + 175.0 * r.min(1.0)) as u8;
        }
    }
    solvr_io::png::write_gray8(
        &out.join("lidar_top.png"),
        &solvr_core::Gray8::new(w, h, img),
    )?;
    Ok(())
}
