//! What opening a map database costs, and how much of it is the checksum: builds a learned
//! database of N scans (256-d global, K keypoints with 128-d descriptors and saliency, 500
//! structure points each), writes it, then opens it R times and CRCs its bytes R times, and
//! prints the medians.
//!
//! cargo run --release -p solvr-lab --example db_open -- [N=100000] [K=128] [R=5] [DIR=target]

use clap::Parser;
use solvr_core::Iso3;
use solvr_place::db::{Keypoints, MapDb, MapEntry};
use solvr_place::{DescriptorKind, scancontext::ScanContextConfig};
use std::time::Instant;

#[derive(Parser)]
#[command(about = "What opening a map database costs, and how much of it is the checksum")]
struct Args {
    /// Scans in the database.
    #[arg(default_value_t = 100_000)]
    n: usize,
    /// Keypoints per scan.
    #[arg(default_value_t = 128)]
    k: usize,
    /// Opens and checksums timed (median).
    #[arg(default_value_t = 5, value_parser = clap::value_parser!(u32).range(1..))]
    reps: u32,
    /// Folder the database is written to (and removed from).
    #[arg(default_value = "target")]
    dir: std::path::PathBuf,
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let Args { n, k, reps, dir } = Args::parse();
    let path = dir.join(format!("db_open-{n}-{k}.safetensors"));
    {
        let mut db = MapDb::new(
            DescriptorKind::Learned,
            "bench",
            &ScanContextConfig::default(),
        );
        for i in 0..n {
            let f = i as f32;
            db.push(MapEntry {
                frame: i,
                timestamp: i as f64 * 0.1,
                world_from_velo: Iso3::translation(i as f64, 0.0, 0.0),
                global: (0..256).map(|j| ((j as f32 + f) * 0.37).sin()).collect(),
                scancontext: None,
                keypoints: Keypoints {
                    xyz: (0..k).map(|j| [j as f32, f * 1e-3, 1.0]).collect(),
                    desc: (0..k * 128)
                        .map(|j| ((j as f32 + f) * 0.11).cos())
                        .collect(),
                    dim: 128,
                    sigma: Some(vec![0.5; k]),
                },
                structure: (0..500).map(|j| [j as f32 * 0.1, f * 1e-3, 0.5]).collect(),
            })?;
        }
        db.save(&path)?;
    }
    let bytes = std::fs::metadata(&path)?.len();
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let mut open_s = Vec::new();
    let mut crc_s = Vec::new();
    for _ in 0..reps {
        let t = Instant::now();
        let db = MapDb::load(&path)?;
        open_s.push(t.elapsed().as_secs_f64());
        assert_eq!(db.len(), n);
        drop(db);
        let f = std::fs::File::open(&path)?;
        // SAFETY: read-only map of a file this process wrote and nobody else changes.
        let mmap = unsafe { memmap2::Mmap::map(&f)? };
        let t = Instant::now();
        let c = crc32fast::hash(&mmap);
        crc_s.push(t.elapsed().as_secs_f64());
        std::hint::black_box(c);
    }
    let (open, crc) = (median(open_s), median(crc_s));
    println!(
        "{n} scans, {k} keypoints each: {:.2} GB; open (checksum + value checks + copy) median {:.2} s, \
         CRC-32 of the bytes alone {:.2} s ({:.1} GB/s, {:.0} % of the open), {reps} runs",
        bytes as f64 / 1e9,
        open,
        crc,
        bytes as f64 / 1e9 / crc,
        100.0 * crc / open
    );
    std::fs::remove_file(&path)?;
    Ok(())
}
