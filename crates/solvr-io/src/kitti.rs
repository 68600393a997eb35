//! KITTI odometry layout: `ROOT/sequences/XX/{calib.txt,times.txt,image_0,image_1,velodyne}`
//! and `ROOT/poses/XX.txt` (docs/DESIGN.md, Frames). Also the writers the simulator uses to produce it.

use crate::Format;
use crate::seq::{FrameSeq, lidar_files};
use crate::text::{KeyFile, exact_numbers, list_names};
use crate::trajectory::write_text;
use solvr_core::calib::kitti_cam_from_velo;
use solvr_core::se3::{iso_from_3x4, iso_to_3x4};
use solvr_core::{Calibration, Error, Iso3, Result};
use std::collections::HashSet;
use std::path::{Path, PathBuf};

/// Writes `calib.txt` with `P0:`..`P3:` and `Tr:`. P2/P3 repeat P0/P1 (the project has no colour
/// cameras); `Tr` is `cam_from_velo`. Numbers are written to round-trip exactly.
pub fn write_calib(path: &Path, calib: &Calibration) -> Result<()> {
    calib
        .validate()
        .map_err(|e| Error::invalid(format!("{}: {e}", path.display())))?;
    let p0 = projection(calib, 0.0);
    let p1 = projection(calib, -calib.fx * calib.baseline);
    let line = |k: &str, v: &[f64]| format!("{k}: {}\n", exact_numbers(v));
    let text = [
        line("P0", &p0),
        line("P1", &p1),
        line("P2", &p0),
        line("P3", &p1),
        line("Tr", &iso_to_3x4(&calib.cam_from_velo)),
    ]
    .concat();
    write_text(path, &text)
}

/// The row-major 3×4 projection of a rectified camera of `calib` shifted by `tx` (= −fx·x, x
/// the camera's offset along the baseline), as KITTI writes `P0`..`P3`.
pub(crate) fn projection(calib: &Calibration, tx: f64) -> [f64; 12] {
    [
        calib.fx, 0.0, calib.cx, tx, 0.0, calib.fy, calib.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
    ]
}

/// The calibration of a rectified pair from its projections: intrinsics from `p0`, the
/// baseline from the two cameras' shifts (`P[3] = −fx·x` for a camera at x along the baseline).
pub(crate) fn stereo_calibration(
    p0: &[f64],
    p1: &[f64],
    (width, height): (usize, usize),
    cam_from_velo: Iso3,
    cam_from_velo_is_default: bool,
) -> Calibration {
    Calibration {
        fx: p0[0],
        fy: p0[5],
        cx: p0[2],
        cy: p0[6],
        baseline: (p0[3] - p1[3]) / p1[0],
        width,
        height,
        cam_from_velo,
        cam_from_velo_is_default,
    }
}

/// [`stereo_calibration`] with the image size of `S_rect_00` (KITTI raw and KITTI-360 give it as
/// two reals), checked; a bad value is an error naming `kf`'s file.
pub(crate) fn rectified_calibration(
    kf: &KeyFile,
    p0: &[f64],
    p1: &[f64],
    size: &[f64],
    cam_from_velo: Iso3,
    is_default: bool,
) -> Result<Calibration> {
    let size = (
        size[0].round().max(0.0) as usize,
        size[1].round().max(0.0) as usize,
    );
    let calib = stereo_calibration(p0, p1, size, cam_from_velo, is_default);
    calib
        .validate()
        .map_err(|e| Error::file(&kf.path, e.to_string()))?;
    Ok(calib)
}

/// Writes `times.txt`, one timestamp (s) a line.
pub fn write_times(path: &Path, times: &[f64]) -> Result<()> {
    let mut out = String::with_capacity(times.len() * 16);
    for t in times {
        if !t.is_finite() {
            return Err(Error::invalid(format!(
                "{}: non-finite timestamp {t}",
                path.display()
            )));
        }
        out.push_str(&format!("{t:e}\n"));
    }
    write_text(path, &out)
}

/// Reads `times.txt`: one number per line, increasing.
pub fn read_times(path: &Path) -> Result<Vec<f64>> {
    let text = crate::text::read_to_string(path)?;
    let mut out = Vec::new();
    let mut lines = Vec::new();
    for (i, l) in text.lines().enumerate() {
        if l.trim().is_empty() {
            continue;
        }
        let v = crate::text::numbers(path, i + 1, l)?;
        if v.len() != 1 || !v[0].is_finite() {
            return Err(Error::parse(
                path,
                i + 1,
                format!("expected one timestamp, got `{}`", l.trim()),
            ));
        }
        out.push(v[0]);
        lines.push(i + 1);
    }
    crate::text::check_increasing(path, lines.into_iter().zip(out.iter().copied()))?;
    Ok(out)
}

/// Reads a KITTI odometry `calib.txt`. The image size is not in the file; the caller fills it.
/// Returns the calibration and whether `Tr` was present.
pub fn read_calib(path: &Path) -> Result<(Calibration, bool)> {
    let kf = KeyFile::read(path)?;
    kf.all_numeric()?;
    let p0 = kf.get("P0", 12)?;
    let p1 = kf.get("P1", 12)?;
    let tr_key = ["Tr", "Tr_velo_to_cam"].into_iter().find(|k| kf.has(k));
    let (cam_from_velo, has_tr) = match tr_key {
        Some(k) => (
            iso_from_3x4(&kf.get(k, 12)?).map_err(|e| kf.at(k, e))?,
            true,
        ),
        None => (kitti_cam_from_velo(), false),
    };
    let calib = stereo_calibration(&p0, &p1, (0, 0), cam_from_velo, !has_tr);
    if !(calib.fx > 0.0 && calib.fy > 0.0) {
        return Err(Error::parse(
            path,
            kf.line_of("P0"),
            format!(
                "focal lengths fx {}, fy {} are not positive",
                calib.fx, calib.fy
            ),
        ));
    }
    if !(calib.baseline > 0.0 && calib.baseline.is_finite()) {
        return Err(Error::parse(
            path,
            kf.line_of("P1"),
            format!(
                "stereo baseline −P1[0,3]/P1[0,0] = {} is not positive",
                calib.baseline
            ),
        ));
    }
    Ok((calib, has_tr))
}

/// Finds the sequence folder, its name and the poses file for `path` (a root with
/// `sequences/`, or a sequence folder itself) and `seq`.
fn resolve(path: &Path, seq: Option<&str>) -> Result<(PathBuf, String, Vec<PathBuf>)> {
    let seqs_dir = path.join("sequences");
    if seqs_dir.is_dir() {
        let mut names: Vec<String> = list_names(&seqs_dir)?
            .into_iter()
            .filter(|n| seqs_dir.join(n).is_dir())
            .collect();
        names.sort();
        let name = match seq {
            Some(s) => {
                let padded = s.parse::<u32>().ok().map(|v| format!("{v:02}"));
                names
                    .iter()
                    .find(|n| *n == s || Some(*n) == padded.as_ref())
                    .cloned()
                    .ok_or_else(|| {
                        Error::file(
                            &seqs_dir,
                            format!("no sequence `{s}` (found: {})", names.join(", ")),
                        )
                    })?
            }
            None if names.len() == 1 => names[0].clone(),
            None if names.is_empty() => return Err(Error::file(&seqs_dir, "no sequence folders")),
            None => {
                return Err(Error::file(
                    &seqs_dir,
                    format!(
                        "several sequences ({}): choose one with --seq",
                        names.join(", ")
                    ),
                ));
            }
        };
        let dir = seqs_dir.join(&name);
        let poses = vec![
            path.join("poses").join(format!("{name}.txt")),
            dir.join("poses.txt"),
        ];
        return Ok((dir, name, poses));
    }
    // The path is a sequence folder; its poses live in ../../poses/XX.txt.
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "seq".into());
    if let Some(s) = seq
        && s != name
        && s.parse::<u32>().ok() != name.parse::<u32>().ok()
    {
        return Err(Error::file(
            path,
            format!("is sequence `{name}`, but --seq asks for `{s}`"),
        ));
    }
    let mut poses = vec![path.join("poses.txt")];
    if let Some(root) = path.parent().and_then(Path::parent) {
        poses.insert(0, root.join("poses").join(format!("{name}.txt")));
    }
    Ok((path.to_path_buf(), name, poses))
}

pub(crate) fn open_odometry(path: &Path, seq: Option<&str>) -> Result<FrameSeq> {
    let (dir, name, pose_candidates) = resolve(path, seq)?;
    let mut notes = Vec::new();
    let (mut calib, _) = read_calib(&dir.join("calib.txt"))?;
    if calib.cam_from_velo_is_default {
        notes
            .push("calib.txt has no Tr: using KITTI's cam_from_velo (sequences 04–12)".to_string());
    }
    let img0 = dir.join("image_0");
    let img1 = dir.join("image_1");
    crate::text::require_stereo_dirs([&img0, &img1])?;
    let names0 = list_names(&img0)?;
    let names1 = list_names(&img1)?;
    let times = sequence_times(&dir.join("times.txt"), &names0, &mut notes)?;
    let n = times.len();
    let (left, right) = stereo_images([(&img0, &names0), (&img1, &names1)], n)?;
    let (w, h) = crate::png::image_size(&left[0])?;
    calib.width = w;
    calib.height = h;
    let poses = sequence_poses(&pose_candidates, n, &mut notes)?;
    let lidar = lidar_files(&dir.join("velodyne"), 0..n, 6, "velodyne/", &mut notes)?;
    FrameSeq {
        format: Format::KittiOdometry,
        name: format!("kitti/{name}"),
        calib,
        ids: (0..n).collect(),
        times,
        world_from_cam: poses,
        cam_from_pose_sensor: Iso3::identity(),
        left,
        right,
        lidar,
        frames_found: n,
        notes,
    }
    .finish()
}

/// The sequence's timestamps from `times.txt`, or 0.1 s apart over the left images when it is
/// missing (said in `notes`); no frame at all is an error.
fn sequence_times(
    times_path: &Path,
    left_names: &HashSet<String>,
    notes: &mut Vec<String>,
) -> Result<Vec<f64>> {
    let times = if times_path.is_file() {
        read_times(times_path)?
    } else {
        let n = left_names.iter().filter(|n| n.ends_with(".png")).count();
        notes.push(format!(
            "no times.txt: timestamps assumed 0.1 s apart for {n} frames"
        ));
        (0..n).map(|i| i as f64 * 0.1).collect()
    };
    if times.is_empty() {
        return Err(Error::file(times_path, "no frames"));
    }
    Ok(times)
}

/// The left and right images of frames 0..n, each (folder, names in it); the first missing one,
/// frame by frame and left before right, is the error.
fn stereo_images(
    cams: [(&Path, &HashSet<String>); 2],
    n: usize,
) -> Result<(Vec<PathBuf>, Vec<PathBuf>)> {
    let mut left = Vec::with_capacity(n);
    let mut right = Vec::with_capacity(n);
    for i in 0..n {
        let f = format!("{i:06}.png");
        for ((d, names), out) in cams.into_iter().zip([&mut left, &mut right]) {
            if !names.contains(&f) {
                return Err(Error::file(
                    d.join(&f),
                    format!("missing image (frame {i} of {n})"),
                ));
            }
            out.push(d.join(&f));
        }
    }
    Ok((left, right))
}

/// The poses in the first of `candidates` that exists, one for each of the `n` frames: fewer is
/// an error, more are dropped (and said in `notes`).
fn sequence_poses(candidates: &[PathBuf], n: usize, notes: &mut Vec<String>) -> Result<Vec<Iso3>> {
    let pose_path = candidates.iter().find(|p| p.is_file()).ok_or_else(|| {
        Error::file(
            &candidates[0],
            "no poses file (also looked for sequence/poses.txt)",
        )
    })?;
    let mut poses = read_kitti_poses(pose_path)?;
    if poses.len() < n {
        return Err(Error::parse(
            pose_path,
            poses.len() + 1,
            format!(
                "file ends after {} poses, the sequence has {n} frames",
                poses.len()
            ),
        ));
    }
    if poses.len() > n {
        notes.push(format!(
            "{}: {} poses for {n} frames, the rest ignored",
            pose_path.display(),
            poses.len()
        ));
        poses.truncate(n);
    }
    Ok(poses)
}

fn read_kitti_poses(path: &Path) -> Result<Vec<Iso3>> {
    let traj = crate::trajectory::read_trajectory(path)?;
    if traj.first().is_some_and(|p| p.0.is_some()) {
        return Err(Error::file(
            path,
            "TUM-format poses; KITTI odometry needs 12 numbers a line",
        ));
    }
    Ok(traj.into_iter().map(|p| p.1).collect())
}
