//! KITTI-360 (docs/DESIGN.md, Frames): `calibration/`, `data_2d_raw/<drive>/image_0{0,1}/data_rect/`,
//! `data_3d_raw/<drive>/velodyne_points/data/`, `data_poses/<drive>/{cam0_to_world,poses}.txt`.
//! Only some frames have poses; the others are skipped and said, never interpolated.
//! Also a writer for a small tree in this layout (no real sample is available to test on).

use crate::Format;
use crate::kitti::{projection, rectified_calibration};
use crate::seq::{
    FrameSeq, image_paths, lidar_files, ranges, require_right_images, stereo_frame_ids,
};
use crate::text::{KeyFile, exact_numbers, list_names, numbers, read_increasing_stamps};
use crate::trajectory::write_text;
use nalgebra::{Matrix3, Vector3};
use solvr_core::calib::kitti_cam_from_velo;
use solvr_core::se3::{iso_from_3x4, iso_from_4x4, iso_from_rt, iso_to_3x4, iso_to_4x4};
use solvr_core::{Calibration, Error, Gray8, Iso3, PointCloud, Result};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

fn resolve(root: &Path, seq: Option<&str>) -> Result<String> {
    let raw = root.join("data_2d_raw");
    let mut drives: Vec<String> = list_names(&raw)?
        .into_iter()
        .filter(|n| raw.join(n).is_dir())
        .collect();
    drives.sort();
    let all = drives.join(", ");
    match seq {
        Some(s) => {
            let num = s.parse::<u32>().ok();
            drives
                .into_iter()
                .find(|n| {
                    n == s
                        || (num.is_some()
                            && n.split("_drive_")
                                .nth(1)
                                .and_then(|r| r.split('_').next()?.parse().ok())
                                == num)
                })
                .ok_or_else(|| Error::file(&raw, format!("no drive `{s}` (found: {all})")))
        }
        None if drives.len() == 1 => Ok(drives.remove(0)),
        None if drives.is_empty() => Err(Error::file(&raw, "no drive folders")),
        None => Err(Error::file(
            &raw,
            format!("several drives ({all}): choose one with --seq"),
        )),
    }
}

/// `frame n…` lines: frame number then `n` numbers.
fn read_indexed(path: &Path, n: usize) -> Result<BTreeMap<usize, (usize, Vec<f64>)>> {
    let text = crate::text::read_to_string(path)?;
    let mut out = BTreeMap::new();
    for (i, l) in text.lines().enumerate() {
        if l.trim().is_empty() {
            continue;
        }
        let v = numbers(path, i + 1, l)?;
        if v.len() != n + 1 || v[0] < 0.0 || v[0].fract() != 0.0 {
            return Err(Error::parse(
                path,
                i + 1,
                format!(
                    "expected a frame number and {n} numbers, got {} values",
                    v.len()
                ),
            ));
        }
        out.insert(v[0] as usize, (i + 1, v[1..].to_vec()));
    }
    Ok(out)
}

struct Calib360 {
    calib: Calibration,
    rect_from_cam0: Iso3,
    imu_from_cam0: Option<Iso3>,
}

fn read_calib(root: &Path, notes: &mut Vec<String>) -> Result<Calib360> {
    let dir = root.join("calibration");
    let kf = KeyFile::read(&dir.join("perspective.txt"))?;
    let p0 = kf.get("P_rect_00", 12)?;
    let p1 = kf.get("P_rect_01", 12)?;
    let size = kf.get("S_rect_00", 2)?;
    let r = kf.get("R_rect_00", 9)?;
    let rect_from_cam0 = iso_from_rt(&Matrix3::from_row_slice(&r), &Vector3::zeros())
        .map_err(|e| kf.at("R_rect_00", e))?;
    let c2v = dir.join("calib_cam_to_velo.txt");
    let (cam_from_velo, default) = if c2v.is_file() {
        let text = crate::text::read_to_string(&c2v)?;
        let v = numbers(&c2v, 1, &text.replace('\n', " "))?;
        let velo_from_cam0 = iso_from_3x4(&v).map_err(|e| Error::parse(&c2v, 1, e.to_string()))?;
        (rect_from_cam0 * velo_from_cam0.inverse(), false)
    } else {
        notes.push(
            "no calibration/calib_cam_to_velo.txt: using KITTI odometry's cam_from_velo".into(),
        );
        (kitti_cam_from_velo(), true)
    };
    let c2p = dir.join("calib_cam_to_pose.txt");
    let imu_from_cam0 = if c2p.is_file() {
        let kf = KeyFile::read(&c2p)?;
        Some(iso_from_3x4(&kf.get("image_00", 12)?).map_err(|e| kf.at("image_00", e))?)
    } else {
        None
    };
    let calib = rectified_calibration(&kf, &p0, &p1, &size, cam_from_velo, default)?;
    Ok(Calib360 {
        calib,
        rect_from_cam0,
        imu_from_cam0,
    })
}

/// Where one drive's files are in a KITTI-360 tree.
struct DriveDirs {
    calibration: PathBuf,
    left: PathBuf,
    right: PathBuf,
    timestamps: PathBuf,
    velo: PathBuf,
    poses: PathBuf,
}

impl DriveDirs {
    fn new(root: &Path, drive: &str) -> Self {
        let images = root.join("data_2d_raw").join(drive);
        Self {
            calibration: root.join("calibration"),
            left: images.join("image_00/data_rect"),
            right: images.join("image_01/data_rect"),
            timestamps: images.join("image_00/timestamps.txt"),
            velo: root
                .join("data_3d_raw")
                .join(drive)
                .join("velodyne_points/data"),
            poses: root.join("data_poses").join(drive),
        }
    }
}

pub(crate) fn open_kitti360(root: &Path, seq: Option<&str>) -> Result<FrameSeq> {
    let drive = resolve(root, seq)?;
    let mut notes = Vec::new();
    let c = read_calib(root, &mut notes)?;
    let dirs = DriveDirs::new(root, &drive);
    let (names1, found) = stereo_frame_ids(&dirs.left, &dirs.right)?;
    let poses = read_poses(&dirs, &c)?;
    let ids = posed_frames(&found, &poses, &dirs.poses, &mut notes)?;
    require_right_images(&dirs.right, &names1, &ids)?;
    let stamps = read_increasing_stamps(&dirs.timestamps, &ids, &mut notes)?;
    let t0 = stamps[ids[0]];
    let lidar = lidar_files(
        &dirs.velo,
        ids.iter().copied(),
        10,
        "velodyne_points/data/",
        &mut notes,
    )?;
    FrameSeq {
        format: Format::Kitti360,
        name: format!("kitti360/{drive}"),
        calib: c.calib,
        times: ids.iter().map(|&id| stamps[id] - t0).collect(),
        world_from_cam: ids.iter().map(|id| poses[id]).collect(),
        cam_from_pose_sensor: Iso3::identity(),
        left: image_paths(&dirs.left, &ids),
        right: image_paths(&dirs.right, &ids),
        ids,
        lidar,
        frames_found: found.len(),
        notes,
    }
    .finish()
}

/// `world_from_cam` by frame number: from `cam0_to_world.txt`, else from `poses.txt`
/// (world_from_imu) and the camera's mounting.
fn read_poses(dirs: &DriveDirs, c: &Calib360) -> Result<BTreeMap<usize, Iso3>> {
    let c2w = dirs.poses.join("cam0_to_world.txt");
    let imu = dirs.poses.join("poses.txt");
    if c2w.is_file() {
        read_indexed(&c2w, 16)?
            .into_iter()
            .map(|(f, (line, v))| {
                Ok((
                    f,
                    iso_from_4x4(&v).map_err(|e| Error::parse(&c2w, line, e.to_string()))?,
                ))
            })
            .collect()
    } else if imu.is_file() {
        let imu_from_cam0 = c.imu_from_cam0.ok_or_else(|| {
            Error::file(
                dirs.calibration.join("calib_cam_to_pose.txt"),
                "missing (needed to use poses.txt)",
            )
        })?;
        let imu_from_rect = imu_from_cam0 * c.rect_from_cam0.inverse();
        read_indexed(&imu, 12)?
            .into_iter()
            .map(|(f, (line, v))| {
                let w = iso_from_3x4(&v).map_err(|e| Error::parse(&imu, line, e.to_string()))?;
                Ok((f, w * imu_from_rect))
            })
            .collect()
    } else {
        Err(Error::file(
            &c2w,
            "no poses (neither cam0_to_world.txt nor poses.txt)",
        ))
    }
}

/// The frames of `found` that have a pose; the others are said in `notes`, and none at all is
/// an error.
fn posed_frames(
    found: &[usize],
    poses: &BTreeMap<usize, Iso3>,
    pose_dir: &Path,
    notes: &mut Vec<String>,
) -> Result<Vec<usize>> {
    let (ids, without): (Vec<usize>, Vec<usize>) =
        found.iter().partition(|id| poses.contains_key(id));
    if ids.is_empty() {
        return Err(Error::file(pose_dir, "no frame with an image has a pose"));
    }
    if !without.is_empty() {
        notes.push(format!(
            "{} of {} frames have no pose and are skipped: {}",
            without.len(),
            found.len(),
            ranges(&without)
        ));
    }
    Ok(ids)
}

/// One frame of a KITTI-360 tree to write.
pub struct Kitti360Frame<'a> {
    pub frame: usize,
    /// Seconds since the drive's start (written as a time of day on a fixed date).
    pub time: f64,
    /// `None` writes the images but no pose (as the real dataset has such frames).
    pub world_from_cam: Option<Iso3>,
    pub left: &'a Gray8,
    pub right: &'a Gray8,
    pub lidar: Option<&'a PointCloud>,
}

/// Writes a KITTI-360 tree under `root` for `drive`. `rect_from_cam0` is R_rect_00 (a pure
/// rotation) and `imu_from_cam0` the camera's mounting; both pose files are written, so either
/// reading path can be tested.
pub fn write_kitti360(
    root: &Path,
    drive: &str,
    calib: &Calibration,
    rect_from_cam0: &Iso3,
    imu_from_cam0: &Iso3,
    frames: &[Kitti360Frame],
) -> Result<()> {
    let dirs = DriveDirs::new(root, drive);
    for d in [
        &dirs.calibration,
        &dirs.left,
        &dirs.right,
        &dirs.velo,
        &dirs.poses,
    ] {
        std::fs::create_dir_all(d).map_err(|e| Error::io(d, e))?;
    }
    write_calibration(&dirs.calibration, calib, rect_from_cam0, imu_from_cam0)?;
    let imu_from_rect = imu_from_cam0 * rect_from_cam0.inverse();
    let (c2w, imu, ts) = write_frames(&dirs, frames, &imu_from_rect)?;
    write_text(&dirs.poses.join("cam0_to_world.txt"), &c2w)?;
    write_text(&dirs.poses.join("poses.txt"), &imu)?;
    write_text(&dirs.timestamps, &timestamps_text(&ts))
}

/// `perspective.txt`, `calib_cam_to_velo.txt` and `calib_cam_to_pose.txt` in `dir`.
fn write_calibration(
    dir: &Path,
    calib: &Calibration,
    rect_from_cam0: &Iso3,
    imu_from_cam0: &Iso3,
) -> Result<()> {
    let r = rect_from_cam0.rotation.to_rotation_matrix().into_inner();
    let r_row: Vec<f64> = (0..9).map(|k| r[(k / 3, k % 3)]).collect();
    write_text(
        &dir.join("perspective.txt"),
        &format!(
            "calib_time: written by solvr\nS_rect_00: {} {}\nR_rect_00: {}\nP_rect_00: {}\nS_rect_01: {} {}\nP_rect_01: {}\n",
            calib.width,
            calib.height,
            exact_numbers(&r_row),
            exact_numbers(&projection(calib, 0.0)),
            calib.width,
            calib.height,
            exact_numbers(&projection(calib, -calib.fx * calib.baseline)),
        ),
    )?;
    // cam_from_velo = R_rect · (velo_from_cam0)⁻¹, so velo_from_cam0 = (cam_from_velo)⁻¹ · R_rect.
    let velo_from_cam0 = calib.cam_from_velo.inverse() * rect_from_cam0;
    write_text(
        &dir.join("calib_cam_to_velo.txt"),
        &format!("{}\n", exact_numbers(&iso_to_3x4(&velo_from_cam0))),
    )?;
    write_text(
        &dir.join("calib_cam_to_pose.txt"),
        &format!("image_00: {}\n", exact_numbers(&iso_to_3x4(imu_from_cam0))),
    )
}

/// Writes each frame's images and scan; returns the text of `cam0_to_world.txt` and of
/// `poses.txt` (world_from_imu), and the frames' times.
fn write_frames(
    dirs: &DriveDirs,
    frames: &[Kitti360Frame],
    imu_from_rect: &Iso3,
) -> Result<(String, String, BTreeMap<usize, f64>)> {
    let (mut c2w, mut imu, mut ts) = (String::new(), String::new(), BTreeMap::new());
    for f in frames {
        let name = format!("{:010}", f.frame);
        crate::png::write_gray8(&dirs.left.join(format!("{name}.png")), f.left)?;
        crate::png::write_gray8(&dirs.right.join(format!("{name}.png")), f.right)?;
        if let Some(c) = f.lidar {
            crate::bin::write_bin(&dirs.velo.join(format!("{name}.bin")), c)?;
        }
        if let Some(w) = f.world_from_cam {
            c2w.push_str(&format!("{} {}\n", f.frame, exact_numbers(&iso_to_4x4(&w))));
            imu.push_str(&format!(
                "{} {}\n",
                f.frame,
                exact_numbers(&iso_to_3x4(&(w * imu_from_rect.inverse())))
            ));
        }
        if !(0.0..86000.0).contains(&f.time) {
            return Err(Error::invalid(format!(
                "frame {}: time {} s outside one day",
                f.frame, f.time
            )));
        }
        ts.insert(f.frame, f.time);
    }
    Ok((c2w, imu, ts))
}

/// `timestamps.txt`, one line per frame number: frames not written repeat the last time.
fn timestamps_text(ts: &BTreeMap<usize, f64>) -> String {
    let last = ts.keys().next_back().copied().unwrap_or(0);
    let mut text = String::new();
    let mut t = 0.0;
    for k in 0..=last {
        if let Some(v) = ts.get(&k) {
            t = *v;
        }
        let (h, rem) = ((t / 3600.0).floor(), t % 3600.0);
        let (m, s) = ((rem / 60.0).floor(), rem % 60.0);
        text.push_str(&format!(
            "2013-05-28 {:02}:{:02}:{:012.9}\n",
            h as u32, m as u32, s
        ));
    }
    text
}
