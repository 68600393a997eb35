//! The dataset every reading command takes: a folder, the sequence in it, and its format when
//! detection is not wanted — `solvr_io::DatasetSpec` as positional arguments (`eval`'s
//! `--map PATH:SEQ` is the same value in one word).

use solvr_io::{DatasetSpec, Format, Sequence};
use std::path::PathBuf;

#[derive(clap::Args, Clone, Debug)]
pub struct DatasetArgs {
    /// Dataset folder (KITTI odometry, KITTI raw, KITTI-360; the format is detected).
    pub dataset: PathBuf,
    /// Sequence (KITTI odometry `06`) or drive (KITTI raw `0005` or the full drive folder name).
    #[arg(long)]
    pub seq: Option<String>,
    /// Dataset format instead of detection: kitti, kitti360, kitti-raw.
    #[arg(long)]
    pub format: Option<Format>,
}

impl DatasetArgs {
    pub fn spec(&self) -> DatasetSpec {
        DatasetSpec::new(&self.dataset, self.seq.clone(), self.format)
    }

    pub fn open(&self) -> solvr_core::Result<Box<dyn Sequence>> {
        self.spec().open()
    }
}
