//! Times `open` + `summarize` and one lazy frame read on the real data:
//! `SOLVR_DATA=/work/shared/data cargo run --release -p solvr-io --example open_timing`.

use std::path::PathBuf;
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let d = PathBuf::from(std::env::var("SOLVR_DATA").map_err(|_| "set SOLVR_DATA")?);
    for (p, s) in [("kitti-odometry", Some("06")), ("kitti-raw/2011_09_26", Some("0005"))] {
        let t = Instant::now();
        let seq = solvr_io::open(&d.join(p), s, None)?;
        let open_ms = t.elapsed().as_secs_f64() * 1e3;
        let t = Instant::now();
        let sum = solvr_io::summarize(seq.as_ref())?;
        let sum_ms = t.elapsed().as_secs_f64() * 1e3;
        let t = Instant::now();
        seq.stereo(0)?;
        let stereo_ms = t.elapsed().as_secs_f64() * 1e3;
        let t = Instant::now();
        let n = seq.lidar(0)?.map_or(0, |c| c.len());
        let lidar_ms = t.elapsed().as_secs_f64() * 1e3;
        println!(
            "{:<40} open {open_ms:7.2} ms  summarize {sum_ms:6.2} ms  stereo(0) {stereo_ms:6.2} ms  lidar(0) {lidar_ms:6.2} ms ({n} pts, {} frames)",
            sum.name, sum.frames
        );
    }
    Ok(())
}
