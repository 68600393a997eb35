//! KITTI raw, synced + rectified (`ROOT/<date>/` with the calibration files and
//! `<date>_drive_NNNN_sync/`). Poses come from OXTS by the devkit's rule (docs/DESIGN.md, Frames).

use crate::Format;
use crate::kitti::rectified_calibration;
use crate::seq::{
    FrameSeq, image_paths, lidar_files, ranges, require_right_images, stereo_frame_ids,
};
use crate::text::{KeyFile, list_names, read_increasing_stamps};
use nalgebra::{Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use solvr_core::calib::kitti_cam_from_velo;
use solvr_core::se3::iso_from_rt;
use solvr_core::{Calibration, Error, Iso3, Result};
use std::path::{Path, PathBuf};

/// WGS84 equatorial radius, as the devkit uses.
const EARTH_RADIUS_M: f64 = 6378137.0;

fn is_drive(p: &Path) -> bool {
    p.join("image_00").is_dir() || p.join("oxts").is_dir()
}

fn drive_number(name: &str) -> Option<u32> {
    let rest = name.split("_drive_").nth(1)?;
    rest.split('_').next()?.parse().ok()
}

/// (date folder with the calibration files, drive folder).
fn resolve(path: &Path, seq: Option<&str>) -> Result<(PathBuf, PathBuf)> {
    if is_drive(path) {
        let date = path
            .parent()
            .filter(|p| p.join("calib_cam_to_cam.txt").is_file());
        let date = match date {
            Some(d) => d.to_path_buf(),
            None if path.join("calib_cam_to_cam.txt").is_file() => path.to_path_buf(),
            None => {
                return Err(Error::file(
                    path.parent().unwrap_or(path).join("calib_cam_to_cam.txt"),
                    "missing (KITTI raw keeps the calibration beside the drive folders)",
                ));
            }
        };
        return Ok((date, path.to_path_buf()));
    }
    // A root holding date folders: search each.
    let dates: Vec<PathBuf> = if path.join("calib_cam_to_cam.txt").is_file() {
        vec![path.to_path_buf()]
    } else {
        let mut v: Vec<PathBuf> = list_names(path)?
            .into_iter()
            .map(|n| path.join(n))
            .filter(|p| p.join("calib_cam_to_cam.txt").is_file())
            .collect();
        v.sort();
        v
    };
    let mut drives: Vec<(PathBuf, PathBuf)> = Vec::new();
    for d in &dates {
        let mut names: Vec<String> = list_names(d)?
            .into_iter()
            .filter(|n| is_drive(&d.join(n)))
            .collect();
        names.sort();
        drives.extend(names.into_iter().map(|n| (d.clone(), d.join(n))));
    }
    let name_of = |p: &Path| {
        p.file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default()
    };
    let all = || {
        drives
            .iter()
            .map(|d| name_of(&d.1))
            .collect::<Vec<_>>()
            .join(", ")
    };
    match seq {
        Some(s) => {
            let num = s.parse::<u32>().ok();
            drives
                .iter()
                .find(|(_, d)| {
                    let n = name_of(d);
                    n == s || (num.is_some() && drive_number(&n) == num)
                })
                .cloned()
                .ok_or_else(|| Error::file(path, format!("no drive `{s}` (found: {})", all())))
        }
        None if drives.len() == 1 => Ok(drives[0].clone()),
        None if drives.is_empty() => Err(Error::file(
            path,
            "no KITTI raw drive folder (…_drive_NNNN_sync)",
        )),
        None => Err(Error::file(
            path,
            format!("several drives ({}): choose one with --seq", all()),
        )),
    }
}

/// Reads `R:` (9) and `T:` (3) of `calib_velo_to_cam.txt` / `calib_imu_to_velo.txt`.
fn read_rt(path: &Path) -> Result<Iso3> {
    let kf = KeyFile::read(path)?;
    let r = kf.get("R", 9)?;
    let t = kf.get("T", 3)?;
    iso_from_rt(&Matrix3::from_row_slice(&r), &Vector3::from_row_slice(&t))
        .map_err(|e| kf.at("R", e))
}

/// Calibration of the rectified cam0 and `velo_from_imu`.
pub(crate) fn read_raw_calib(date: &Path, notes: &mut Vec<String>) -> Result<(Calibration, Iso3)> {
    let c2c = KeyFile::read(&date.join("calib_cam_to_cam.txt"))?;
    let p0 = c2c.get("P_rect_00", 12)?;
    let p1 = c2c.get("P_rect_01", 12)?;
    let r_rect = c2c.get("R_rect_00", 9)?;
    let size = c2c.get("S_rect_00", 2)?;
    let rect_from_cam0 = iso_from_rt(&Matrix3::from_row_slice(&r_rect), &Vector3::zeros())
        .map_err(|e| c2c.at("R_rect_00", e))?;
    let v2c = date.join("calib_velo_to_cam.txt");
    let (cam_from_velo, default) = if v2c.is_file() {
        (rect_from_cam0 * read_rt(&v2c)?, false)
    } else {
        notes.push("no calib_velo_to_cam.txt: using KITTI odometry's cam_from_velo".into());
        (kitti_cam_from_velo(), true)
    };
    let velo_from_imu = read_rt(&date.join("calib_imu_to_velo.txt"))?;
    let calib = rectified_calibration(&c2c, &p0, &p1, &size, cam_from_velo, default)?;
    Ok((calib, velo_from_imu))
}

/// The OXTS packet's pose by the devkit's rule, before making it relative to the first frame.
pub fn oxts_pose(
    lat: f64,
    lon: f64,
    alt: f64,
    roll: f64,
    pitch: f64,
    yaw: f64,
    scale: f64,
) -> Iso3 {
    let tx = scale * EARTH_RADIUS_M * lon.to_radians();
    let ty = scale * EARTH_RADIUS_M * (std::f64::consts::PI * (90.0 + lat) / 360.0).tan().ln();
    // nalgebra's Euler angles compose as Rz(yaw)·Ry(pitch)·Rx(roll), the devkit's order.
    let r = Rotation3::from_euler_angles(roll, pitch, yaw);
    Iso3::from_parts(
        Translation3::new(tx, ty, alt),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

fn read_oxts(path: &Path) -> Result<[f64; 6]> {
    let text = crate::text::read_to_string(path)?;
    let line = text.lines().next().unwrap_or("");
    let v = crate::text::numbers(path, 1, line)?;
    if v.len() < 6 {
        return Err(Error::parse(
            path,
            1,
            format!("{} fields, an OXTS packet has 30", v.len()),
        ));
    }
    if v[..6].iter().any(|x| !x.is_finite()) || v[0].abs() >= 90.0 {
        return Err(Error::parse(
            path,
            1,
            "latitude/longitude/attitude not finite or out of range",
        ));
    }
    Ok([v[0], v[1], v[2], v[3], v[4], v[5]])
}

pub(crate) fn open_raw(path: &Path, seq: Option<&str>) -> Result<FrameSeq> {
    let (date, drive) = resolve(path, seq)?;
    let drive_name = drive
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let mut notes = Vec::new();
    let (calib, velo_from_imu) = read_raw_calib(&date, &mut notes)?;
    let img0 = drive.join("image_00/data");
    let img1 = drive.join("image_01/data");
    let (names1, found) = stereo_frame_ids(&img0, &img1)?;
    require_right_images(&img1, &names1, &found)?;
    let ts_path = drive.join("image_00/timestamps.txt");
    let stamps = read_increasing_stamps(&ts_path, &found, &mut notes)?;
    let t0 = stamps[found[0]];
    let (with_pose, packets) = read_oxts_packets(&drive.join("oxts/data"), &found, &mut notes)?;
    let world_from_cam = oxts_trajectory(&packets, &calib.cam_from_velo, &velo_from_imu);
    let calib_cam_from_imu = calib.cam_from_velo * velo_from_imu;
    let lidar = lidar_files(
        &drive.join("velodyne_points/data"),
        with_pose.iter().copied(),
        10,
        "velodyne_points/data/",
        &mut notes,
    )?;
    FrameSeq {
        format: Format::KittiRaw,
        name: format!("kitti-raw/{drive_name}"),
        calib,
        times: with_pose.iter().map(|&id| stamps[id] - t0).collect(),
        left: image_paths(&img0, &with_pose),
        right: image_paths(&img1, &with_pose),
        ids: with_pose,
        world_from_cam,
        cam_from_pose_sensor: calib_cam_from_imu,
        lidar,
        frames_found: found.len(),
        notes,
    }
    .finish()
}

/// The frames of `frames` with a packet in `dir`, and their packets; the others are said in
/// `notes`, and none at all is an error.
fn read_oxts_packets(
    dir: &Path,
    frames: &[usize],
    notes: &mut Vec<String>,
) -> Result<(Vec<usize>, Vec<[f64; 6]>)> {
    let names = list_names(dir)?;
    let mut with_pose = Vec::new();
    let mut without = Vec::new();
    let mut packets = Vec::new();
    for &id in frames {
        let f = format!("{id:010}.txt");
        if names.contains(&f) {
            packets.push(read_oxts(&dir.join(f))?);
            with_pose.push(id);
        } else {
            without.push(id);
        }
    }
    if with_pose.is_empty() {
        return Err(Error::file(dir, "no OXTS packet for any frame: no poses"));
    }
    if !without.is_empty() {
        notes.push(format!(
            "no OXTS pose for frames {}: skipped",
            ranges(&without)
        ));
    }
    Ok((with_pose, packets))
}

/// The camera's poses of (non-empty) `packets` relative to the first packet's, which also sets
/// the Mercator scale (the devkit's rule).
fn oxts_trajectory(packets: &[[f64; 6]], cam_from_velo: &Iso3, velo_from_imu: &Iso3) -> Vec<Iso3> {
    let scale = packets[0][0].to_radians().cos();
    let raw: Vec<Iso3> = packets
        .iter()
        .map(|p| oxts_pose(p[0], p[1], p[2], p[3], p[4], p[5], scale))
        .collect();
    let first_inv = raw[0].inverse();
    let velo_from_cam = cam_from_velo.inverse();
    let imu_from_velo = velo_from_imu.inverse();
    raw.iter()
        .map(|w| first_inv * w * imu_from_velo * velo_from_cam)
        .collect()
}
