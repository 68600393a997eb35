//! The one in-memory form every reader produces: per-frame paths and poses, read lazily.

use crate::text::list_names;
use crate::{Format, Sequence};
use solvr_core::{Calibration, Error, Gray8, Iso3, PointCloud, Result};
use std::collections::HashSet;
use std::path::{Path, PathBuf};

pub(crate) struct FrameSeq {
    pub format: Format,
    pub name: String,
    pub calib: Calibration,
    /// File number of each exposed frame (equals the index unless frames were skipped).
    pub ids: Vec<usize>,
    pub times: Vec<f64>,
    pub world_from_cam: Vec<Iso3>,
    /// The sensor the dataset's poses describe (the OXTS unit for KITTI raw), seen from the camera.
    pub cam_from_pose_sensor: Iso3,
    pub left: Vec<PathBuf>,
    pub right: Vec<PathBuf>,
    pub lidar: Vec<Option<PathBuf>>,
    pub frames_found: usize,
    pub notes: Vec<String>,
}

impl FrameSeq {
    /// Checks that the per-frame vectors agree (a reader bug otherwise, not bad input).
    pub fn finish(self) -> Result<Self> {
        let n = self.ids.len();
        debug_assert!(
            [
                self.times.len(),
                self.world_from_cam.len(),
                self.left.len(),
                self.right.len(),
                self.lidar.len()
            ]
            .iter()
            .all(|&l| l == n)
        );
        self.calib.validate()?;
        Ok(self)
    }

    fn check(&self, i: usize) -> Result<()> {
        if i >= self.ids.len() {
            return Err(Error::invalid(format!(
                "{}: frame {i} out of range ({} frames)",
                self.name,
                self.ids.len()
            )));
        }
        Ok(())
    }

    fn read_image(&self, p: &std::path::Path) -> Result<Gray8> {
        let img = crate::png::read_gray8(p)?;
        if img.width != self.calib.width || img.height != self.calib.height {
            return Err(Error::file(
                p,
                format!(
                    "image is {}x{}, the sequence's calibration says {}x{}",
                    img.width, img.height, self.calib.width, self.calib.height
                ),
            ));
        }
        Ok(img)
    }
}

impl Sequence for FrameSeq {
    fn name(&self) -> &str {
        &self.name
    }
    fn len(&self) -> usize {
        self.ids.len()
    }
    fn calib(&self) -> &Calibration {
        &self.calib
    }
    fn timestamp(&self, i: usize) -> f64 {
        self.times[i]
    }
    fn world_from_cam(&self, i: usize) -> Iso3 {
        self.world_from_cam[i]
    }
    fn has_lidar(&self, i: usize) -> bool {
        self.lidar.get(i).is_some_and(Option::is_some)
    }
    fn stereo(&self, i: usize) -> Result<(Gray8, Gray8)> {
        self.check(i)?;
        Ok((
            self.read_image(&self.left[i])?,
            self.read_image(&self.right[i])?,
        ))
    }
    fn lidar(&self, i: usize) -> Result<Option<PointCloud>> {
        self.check(i)?;
        match &self.lidar[i] {
            None => Ok(None),
            Some(p) => crate::bin::read_bin(p).map(Some),
        }
    }
    fn notes(&self) -> &[String] {
        &self.notes
    }
    fn format(&self) -> Format {
        self.format
    }
    fn frame_id(&self, i: usize) -> usize {
        self.ids[i]
    }
    fn frames_found(&self) -> usize {
        self.frames_found
    }
    fn lidar_points(&self, i: usize) -> Result<Option<usize>> {
        self.check(i)?;
        match &self.lidar[i] {
            None => Ok(None),
            Some(p) => crate::bin::bin_point_count(p).map(Some),
        }
    }
    fn world_from_pose_sensor(&self, i: usize) -> Iso3 {
        self.world_from_cam[i] * self.cam_from_pose_sensor
    }
    fn image_paths(&self, i: usize) -> Option<(PathBuf, PathBuf)> {
        Some((self.left.get(i)?.clone(), self.right.get(i)?.clone()))
    }
}

/// "frames 5–90" style list of frame numbers, compressed into ranges.
pub(crate) fn ranges(ids: &[usize]) -> String {
    let mut out: Vec<String> = Vec::new();
    let mut i = 0;
    while i < ids.len() {
        let mut j = i;
        while j + 1 < ids.len() && ids[j + 1] == ids[j] + 1 {
            j += 1;
        }
        out.push(if i == j {
            ids[i].to_string()
        } else {
            format!("{}–{}", ids[i], ids[j])
        });
        i = j + 1;
    }
    out.join(", ")
}

/// The frame numbers of the left camera's images (`NNNNNNNNNN.png`, as KITTI raw and KITTI-360
/// name them), sorted, and the names in the right camera's folder; no left image is an error.
pub(crate) fn stereo_frame_ids(left: &Path, right: &Path) -> Result<(HashSet<String>, Vec<usize>)> {
    crate::text::require_stereo_dirs([left, right])?;
    let right_names = list_names(right)?;
    let mut found: Vec<usize> = list_names(left)?
        .iter()
        .filter_map(|n| n.strip_suffix(".png")?.parse().ok())
        .collect();
    found.sort_unstable();
    if found.is_empty() {
        return Err(Error::file(left, "no images"));
    }
    Ok((right_names, found))
}

/// Refuses the first frame of `ids` without an image among `right_names` (the names in `right`).
pub(crate) fn require_right_images(
    right: &Path,
    right_names: &HashSet<String>,
    ids: &[usize],
) -> Result<()> {
    for &id in ids {
        let f = format!("{id:010}.png");
        if !right_names.contains(&f) {
            return Err(Error::file(
                right.join(f),
                format!("missing image (frame {id})"),
            ));
        }
    }
    Ok(())
}

/// The image file of each frame of `ids` in `dir`, named as [`stereo_frame_ids`] reads them.
pub(crate) fn image_paths(dir: &Path, ids: &[usize]) -> Vec<PathBuf> {
    ids.iter()
        .map(|id| dir.join(format!("{id:010}.png")))
        .collect()
}

/// The scan of each frame of `ids` in `dir` (`<id>.bin`, zero-padded to `digits`), `None` for a
/// frame without one; what is missing is said in `notes`, `what` naming the folder.
pub(crate) fn lidar_files(
    dir: &Path,
    ids: impl IntoIterator<Item = usize>,
    digits: usize,
    what: &str,
    notes: &mut Vec<String>,
) -> Result<Vec<Option<PathBuf>>> {
    let names = list_names(dir)?;
    let lidar: Vec<Option<PathBuf>> = ids
        .into_iter()
        .map(|id| {
            let f = format!("{id:0digits$}.bin");
            names.contains(&f).then(|| dir.join(f))
        })
        .collect();
    lidar_notes(notes, &lidar, dir.is_dir(), what);
    Ok(lidar)
}

/// Says in `notes` that there is no LiDAR folder, no scan at all, or which frames lack one.
fn lidar_notes(notes: &mut Vec<String>, lidar: &[Option<PathBuf>], dir_exists: bool, what: &str) {
    let missing: Vec<usize> = (0..lidar.len()).filter(|&i| lidar[i].is_none()).collect();
    if !dir_exists {
        notes.push(format!("no LiDAR (no {what} folder)"));
    } else if missing.len() == lidar.len() {
        notes.push(format!(
            "no LiDAR (the {what} folder has no scan for any frame)"
        ));
    } else if !missing.is_empty() {
        notes.push(format!(
            "LiDAR scans for {} of {} frames; none for frames {}",
            lidar.len() - missing.len(),
            lidar.len(),
            ranges(&missing)
        ));
    }
}
