//! Checks on the real data of `SOLVR_DATA` (KITTI odometry 06, KITTI raw 2011_09_26 drive 0005).

use solvr_core::{KdTree3, PointCloud};
use solvr_io::{Format, Sequence, open, summarize};
use std::path::PathBuf;

fn data() -> PathBuf {
    std::env::var_os("SOLVR_DATA").map(PathBuf::from).expect("needs SOLVR_DATA, the shared data folder: cargo test -- --include-ignored runs the data tests only with it set")
}

#[test]
#[ignore = "needs SOLVR_DATA"]
fn odometry_06() {
    let d = data();
    let root = d.join("kitti-odometry");
    for seq in [
        open(&root, Some("06"), None).unwrap(),
        open(&root.join("sequences/06"), None, None).unwrap(),
        open(&root, None, Some(Format::KittiOdometry)).unwrap(),
    ] {
        let s = summarize(seq.as_ref()).unwrap();
        println!(
            "{}: frames {} path {:.3} m baseline {:.5} m",
            s.name, s.frames, s.path_length_m, s.stereo_baseline_m
        );
        assert_eq!(s.name, "kitti/06");
        assert_eq!(s.frames, 51);
        assert!(
            (s.path_length_m - 59.86).abs() < 0.05,
            "{}",
            s.path_length_m
        );
        assert!((s.stereo_baseline_m - 0.5372).abs() < 5e-4);
        assert!((s.duration_s - 5.195994).abs() < 1e-6);
        assert_eq!(s.frames_with_lidar, 0);
        assert_eq!(s.mean_lidar_points, None);
        assert_eq!(s.pose_coverage, 1.0);
        assert!(
            s.notes.iter().any(|n| n.contains("no LiDAR")),
            "{:?}",
            s.notes
        );
        assert_eq!((s.image_width, s.image_height), (1226, 370));
    }
    let seq = open(&root, Some("06"), None).unwrap();
    let (l, r) = seq.stereo(50).unwrap();
    assert_eq!(
        (l.width, l.height, r.width, r.height),
        (1226, 370, 1226, 370)
    );
    assert!(seq.lidar(0).unwrap().is_none());
}

fn raw() -> Box<dyn Sequence> {
    open(&data().join("kitti-raw/2011_09_26"), None, None).unwrap()
}

#[test]
#[ignore = "needs SOLVR_DATA"]
fn raw_0005_summary() {
    let d = data();
    let date = d.join("kitti-raw/2011_09_26");
    for seq in [
        open(&date, None, None).unwrap(),
        open(&date, Some("0005"), None).unwrap(),
        open(
            &date,
            Some("2011_09_26_drive_0005_sync"),
            Some(Format::KittiRaw),
        )
        .unwrap(),
        open(&date.join("2011_09_26_drive_0005_sync"), None, None).unwrap(),
        open(&d.join("kitti-raw"), Some("5"), None).unwrap(),
    ] {
        let s = summarize(seq.as_ref()).unwrap();
        println!(
            "{}: frames {} lidar {} path {:.3} m (camera {:.3} m) baseline {:.5} m",
            s.name,
            s.frames,
            s.frames_with_lidar,
            s.path_length_m,
            s.camera_path_length_m,
            s.stereo_baseline_m
        );
        assert_eq!(s.name, "kitti-raw/2011_09_26_drive_0005_sync");
        assert_eq!(s.frames, 91);
        assert_eq!(s.frames_with_lidar, 5);
        assert!(
            (s.path_length_m - 33.49).abs() < 0.05,
            "{}",
            s.path_length_m
        );
        assert!((s.stereo_baseline_m - 0.5372).abs() < 5e-4);
        assert_eq!((s.image_width, s.image_height), (1242, 375));
        let mean = s.mean_lidar_points.unwrap();
        assert!((mean - (123397 + 123683 + 123783 + 123699 + 123586) as f64 / 5.0).abs() < 1e-9);
        assert!(
            s.notes
                .iter()
                .any(|n| n.contains("5 of 91") && n.contains("5–90")),
            "{:?}",
            s.notes
        );
    }
    assert!(open(&date, Some("0006"), None).is_err());
    let seq = raw();
    // Frame 0 is the origin; the first 5 frames cover 1.313 m (README).
    assert!(seq.world_from_pose_sensor(0).translation.vector.norm() < 1e-9);
    let p5: f64 = (1..5)
        .map(|i| {
            (seq.world_from_pose_sensor(i).translation.vector
                - seq.world_from_pose_sensor(i - 1).translation.vector)
                .norm()
        })
        .sum();
    assert!((p5 - 1.313).abs() < 0.005, "{p5}");
    assert!(seq.lidar(5).unwrap().is_none());
    let (l, _) = seq.stereo(0).unwrap();
    assert_eq!((l.width, l.height), (1242, 375));
}

fn median(mut v: Vec<f32>) -> f32 {
    v.sort_by(f32::total_cmp);
    v[v.len() / 2]
}

/// Median distance from `a`'s points to their nearest neighbour in `b`.
fn median_nn(a: &PointCloud, b: &PointCloud) -> f32 {
    median(KdTree3::new(&b.points).nearest_distances(&a.points))
}

#[test]
#[ignore = "needs SOLVR_DATA"]
fn raw_scans_overlay_in_the_world() {
    let seq = raw();
    let scans: Vec<PointCloud> = (0..5)
        .map(|i| seq.lidar(i).unwrap().unwrap().finite())
        .collect();
    let world: Vec<PointCloud> = (0..5)
        .map(|i| scans[i].transformed(&seq.world_from_velo(i)))
        .collect();
    // Scan 0's points within 30 m of the sensor.
    let near: Vec<usize> = (0..scans[0].len())
        .filter(|&k| {
            let p = scans[0].points[k];
            (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() < 30.0
        })
        .collect();
    let q_world = PointCloud::new(near.iter().map(|&k| world[0].points[k]).collect());
    let q_velo = PointCloud::new(near.iter().map(|&k| scans[0].points[k]).collect());
    let mut with = Vec::new();
    for j in 1..5 {
        let m = median_nn(&q_world, &world[j]);
        println!(
            "median NN scan 0 (≤30 m, {} pts) → scan {j}, with poses: {:.3} m",
            q_world.len(),
            m
        );
        assert!(m < 0.10, "scan {j}: {m}");
        with.push(m);
    }
    let without = median_nn(&q_velo, &scans[4]);
    println!("median NN scan 0 → scan 4 without poses: {without:.3} m");
    assert!(
        without > 0.15 && without > 1.5 * with[3],
        "without {without}, with {}",
        with[3]
    );
}

#[test]
#[ignore = "needs SOLVR_DATA"]
fn raw_scan_projects_into_image_00() {
    let seq = raw();
    let c = seq.calib().clone();
    let scan = seq.lidar(0).unwrap().unwrap().finite();
    let cam = scan.transformed(&c.cam_from_velo);
    let count = |min_z: f32| {
        cam.points
            .iter()
            .filter(|p| p[2] > min_z)
            .filter_map(|p| c.project(&[p[0] as f64, p[1] as f64, p[2] as f64]))
            .filter(|&(u, v)| u >= 0.0 && v >= 0.0 && u < c.width as f64 && v < c.height as f64)
            .count()
    };
    let (all, cut) = (count(0.0), count(1.0));
    println!("scan 0 in image_00: {all} points with z > 0, {cut} with z > 1 m");
    assert!((18_000..=21_000).contains(&cut), "{cut}");
    assert!(all >= cut);
}
