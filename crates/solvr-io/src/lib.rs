//! Dataset readers (KITTI odometry, KITTI-360, KITTI raw) behind one [`Sequence`], and writers
//! (PLY, PCD, KITTI `.bin`, KITTI/TUM trajectories, PNG). Frames are read lazily: [`open`]
//! reads the calibration, the timestamps, the poses and the folder listings, never the images
//! or scans themselves.

pub mod bin;
pub mod kitti;
pub mod kitti360;
mod lzf;
pub mod map;
pub mod output;
pub mod pcd;
pub mod ply;
pub mod png;
mod points;
pub mod posed;
pub mod raster;
pub mod raw;
mod scalar;
mod seq;
pub mod summary;
#[cfg(test)]
mod testutil;
mod text;
pub mod trajectory;

use solvr_core::{Calibration, Error, Gray8, Iso3, PointCloud, Result};
use std::fmt;
use std::path::{Path, PathBuf};

pub use map::lidar_map;
pub use points::{MAX_COORD_M, is_sane_point};
pub use summary::{Summary, summarize};

#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Format {
    #[serde(rename = "kitti")]
    KittiOdometry,
    #[serde(rename = "kitti360")]
    Kitti360,
    #[serde(rename = "kitti-raw")]
    KittiRaw,
}

impl fmt::Display for Format {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Format::KittiOdometry => "kitti",
            Format::Kitti360 => "kitti360",
            Format::KittiRaw => "kitti-raw",
        })
    }
}

impl std::str::FromStr for Format {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        Ok(match s.to_ascii_lowercase().replace('_', "-").as_str() {
            "kitti" | "kitti-odometry" | "odometry" => Format::KittiOdometry,
            "kitti360" | "kitti-360" => Format::Kitti360,
            "kitti-raw" | "raw" => Format::KittiRaw,
            _ => {
                return Err(Error::invalid(format!(
                    "unknown dataset format `{s}` (kitti, kitti360, kitti-raw)"
                )));
            }
        })
    }
}

/// A sequence of frames: calibration, per-frame timestamp and pose, stereo pair and LiDAR scan.
/// Indices run over the frames that have a pose; [`Sequence::frame_id`] gives the file number.
pub trait Sequence: Send + Sync {
    /// e.g. "kitti/06", "kitti-raw/2011_09_26_drive_0005_sync".
    fn name(&self) -> &str;
    /// Frames exposed (frames without a pose are skipped, and said in `notes()`).
    fn len(&self) -> usize;
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    fn calib(&self) -> &Calibration;
    /// Seconds (from the sequence's first frame for KITTI raw / KITTI-360).
    fn timestamp(&self, i: usize) -> f64;
    /// Pose of the rectified left camera.
    fn world_from_cam(&self, i: usize) -> Iso3;
    fn world_from_velo(&self, i: usize) -> Iso3 {
        self.world_from_cam(i) * self.calib().cam_from_velo
    }
    fn has_lidar(&self, i: usize) -> bool;
    /// Rectified left and right images, read now.
    fn stereo(&self, i: usize) -> Result<(Gray8, Gray8)>;
    /// The scan in the LiDAR frame (intensity = reflectance); `None` when the frame has none.
    fn lidar(&self, i: usize) -> Result<Option<PointCloud>>;
    /// What the reader wants said once (missing scans, default calibration, skipped frames).
    fn notes(&self) -> &[String];

    fn format(&self) -> Format;
    /// The dataset's own frame number (file name) of frame `i`.
    fn frame_id(&self, i: usize) -> usize {
        i
    }
    /// Frames found on disk, with or without a pose (`len() / frames_found()` = pose coverage).
    fn frames_found(&self) -> usize {
        self.len()
    }
    /// Points in the scan of frame `i` without reading it, where the format allows.
    fn lidar_points(&self, i: usize) -> Result<Option<usize>> {
        Ok(self.lidar(i)?.map(|c| c.len()))
    }
    /// Pose of the sensor the dataset's poses are given for (KITTI raw: the OXTS unit;
    /// otherwise the camera). Path lengths are measured on it, as the dataset's tools do.
    fn world_from_pose_sensor(&self, i: usize) -> Iso3 {
        self.world_from_cam(i)
    }
    /// Files of the stereo pair, for messages and tools.
    fn image_paths(&self, _i: usize) -> Option<(PathBuf, PathBuf)> {
        None
    }
}

/// Frames of `frames` that have a scan, each at least `spacing_m` from the previously kept one
/// (EgoNN's rule for map scans).
pub fn spaced_lidar_frames(
    seq: &dyn Sequence,
    frames: impl IntoIterator<Item = usize>,
    spacing_m: f64,
) -> Vec<usize> {
    let mut out = Vec::new();
    let mut last: Option<nalgebra::Vector3<f64>> = None;
    for i in frames {
        if !seq.has_lidar(i) {
            continue;
        }
        let p = seq.world_from_velo(i).translation.vector;
        if last.is_some_and(|l| (l - p).norm() < spacing_m) {
            continue;
        }
        out.push(i);
        last = Some(p);
    }
    out
}

/// Opens a dataset folder. `format` overrides detection; `seq` picks the sequence (KITTI
/// odometry `06`) or drive (KITTI raw `0005` or its full folder name; KITTI-360 likewise).
pub fn open(path: &Path, seq: Option<&str>, format: Option<Format>) -> Result<Box<dyn Sequence>> {
    if !path.exists() {
        return Err(Error::file(path, "no such folder"));
    }
    if !path.is_dir() {
        return Err(Error::file(path, "not a folder (a dataset is a folder)"));
    }
    let format = match format {
        Some(f) => f,
        None => detect(path)?,
    };
    Ok(match format {
        Format::KittiOdometry => Box::new(kitti::open_odometry(path, seq)?),
        Format::KittiRaw => Box::new(raw::open_raw(path, seq)?),
        Format::Kitti360 => Box::new(kitti360::open_kitti360(path, seq)?),
    })
}

/// Tells the format from the folder's contents, as KISS-ICP's loaders do.
pub fn detect(path: &Path) -> Result<Format> {
    let has = |p: &str| path.join(p).exists();
    if has("sequences") || (has("calib.txt") && has("image_0")) {
        return Ok(Format::KittiOdometry);
    }
    if has("data_2d_raw") || has("calibration/perspective.txt") || has("data_poses") {
        return Ok(Format::Kitti360);
    }
    if has("calib_cam_to_cam.txt") || has("oxts") {
        return Ok(Format::KittiRaw);
    }
    // A folder holding one date folder of KITTI raw.
    if let Ok(rd) = std::fs::read_dir(path) {
        for e in rd.flatten() {
            if e.path().join("calib_cam_to_cam.txt").is_file() {
                return Ok(Format::KittiRaw);
            }
        }
    }
    Err(Error::file(
        path,
        "cannot tell the dataset format (expected sequences/ for KITTI odometry, calib_cam_to_cam.txt \
         for KITTI raw, data_2d_raw/ for KITTI-360); use --format",
    ))
}

/// The lower-cased extension of `path` ("" without one): what decides a file's format.
pub fn extension(path: &Path) -> String {
    path.extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default()
}

/// Reads a point cloud by extension: `.bin` (KITTI), `.ply`, `.pcd`. Every reader drops
/// points that fail [`is_sane_point`] and says how many on stderr.
pub fn read_cloud(path: &Path) -> Result<PointCloud> {
    match extension(path).as_str() {
        "bin" => bin::read_bin(path),
        "ply" => ply::read_ply(path),
        "pcd" => pcd::read_pcd(path),
        _ => Err(Error::file(
            path,
            "unknown point-cloud extension (.bin, .ply, .pcd)",
        )),
    }
}

/// The extensions [`write_cloud`] writes.
pub const CLOUD_FORMATS: &[&str] = &["ply", "pcd", "bin"];

/// Writes a point cloud in the format its extension names: `.ply` (binary little-endian
/// PLY), `.pcd` (binary PCD v0.7) or `.bin` (KITTI float32 x y z reflectance, 0 without
/// intensity). The file appears whole or not at all (written aside, then renamed).
pub fn write_cloud(path: &Path, cloud: &PointCloud) -> Result<()> {
    match extension(path).as_str() {
        "ply" => ply::write_ply(path, cloud, &[]),
        "pcd" => pcd::write_pcd(path, cloud),
        "bin" => bin::write_bin(path, cloud),
        "" => Err(Error::file(
            path,
            "no extension to tell the point-cloud format (.ply, .pcd, .bin)",
        )),
        e => Err(Error::file(
            path,
            format!("cannot write a point cloud as `.{e}` (.ply, .pcd, .bin)"),
        )),
    }
}

/// Which dataset a command reads: a folder, the sequence in it, and its format when detection
/// is not wanted. Every command names its datasets with it: the CLI's dataset arguments
/// (`FOLDER --seq S --format F`) and its `PATH[:SEQ]` options are two spellings of one value.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct DatasetSpec {
    pub path: PathBuf,
    /// Sequence or drive (`06`, `0005`); `None`: the only one present.
    pub seq: Option<String>,
    /// `None`: detected from the folder.
    pub format: Option<Format>,
}

impl DatasetSpec {
    pub fn new(path: impl Into<PathBuf>, seq: Option<String>, format: Option<Format>) -> Self {
        Self {
            path: path.into(),
            seq,
            format,
        }
    }

    pub fn open(&self) -> Result<Box<dyn Sequence>> {
        open(&self.path, self.seq.as_deref(), self.format)
    }
}

/// `PATH[:SEQ]`; a colon that is part of an existing path is not a separator.
impl std::str::FromStr for DatasetSpec {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        if s.is_empty() {
            return Err(Error::invalid("empty dataset path"));
        }
        if Path::new(s).exists() {
            return Ok(Self::new(s, None, None));
        }
        Ok(match s.rsplit_once(':') {
            Some((p, q)) if !q.contains('/') && !q.is_empty() => {
                Self::new(p, Some(q.to_string()), None)
            }
            _ => Self::new(s, None, None),
        })
    }
}

impl fmt::Display for DatasetSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.path.display())?;
        if let Some(s) = &self.seq {
            write!(f, ":{s}")?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dataset_specs_split_at_the_last_colon_unless_the_path_exists() {
        let s: DatasetSpec = "/data/kitti:06".parse().unwrap();
        assert_eq!(s, DatasetSpec::new("/data/kitti", Some("06".into()), None));
        assert_eq!(s.to_string(), "/data/kitti:06");
        let plain: DatasetSpec = "/data/kitti".parse().unwrap();
        assert_eq!(plain.seq, None);
        let dir = tempfile::tempdir().unwrap();
        let odd = dir.path().join("a:b");
        std::fs::create_dir(&odd).unwrap();
        let whole: DatasetSpec = odd.to_str().unwrap().parse().unwrap();
        assert_eq!((whole.path, whole.seq), (odd, None));
        assert!("".parse::<DatasetSpec>().is_err());
    }
}
