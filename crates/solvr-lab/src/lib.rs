//! Experiments on the solvr crates, kept out of the product: the probes and benchmark programs
//! (`examples/`, run with `cargo run --release -p solvr-lab --example NAME -- --help`) and the
//! Python peers they are measured against (`bench/<stage>/`). Nothing depends on this crate.

use std::path::{Path, PathBuf};

/// The KITTI raw date folder the benchmarks read, under the data folder (`$SOLVR_DATA`).
pub const RAW_DATE: &str = "kitti-raw/2011_09_26";

/// The KITTI raw drive the benchmarks read (2011_09_26, drive 0005) under the data folder.
pub fn raw_drive(data: &Path) -> PathBuf {
    data.join(RAW_DATE).join("2011_09_26_drive_0005_sync")
}

/// The drive's first LiDAR scan, the default input of the network benchmarks.
pub fn raw_scan0(data: &Path) -> PathBuf {
    raw_drive(data).join("velodyne_points/data/0000000000.bin")
}
