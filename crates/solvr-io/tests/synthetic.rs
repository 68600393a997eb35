//! Round trips through the writers and readers, and the refusal of bad input, on small trees
//! written by the crate itself.

mod common;
use common::*;
use nalgebra::Vector3;
use solvr_core::Iso3;
use solvr_io::kitti360::{Kitti360Frame, write_kitti360};
use solvr_io::{Format, Sequence, open};
use std::path::Path;

fn err_of(r: solvr_core::Result<Box<dyn Sequence>>) -> String {
    match r {
        Ok(s) => panic!("expected an error, opened {}", s.name()),
        Err(e) => e.to_string(),
    }
}

fn one_line(e: &str, must: &[&str]) {
    assert_eq!(e.lines().count(), 1, "not one line: {e}");
    for m in must {
        assert!(e.contains(m), "`{e}` lacks `{m}`");
    }
}

#[test]
fn odometry_tree_round_trip() {
    let root = tmpdir("odo");
    let s = write_odometry(&root, 6, Some(3));
    assert_eq!(solvr_io::detect(&root).unwrap(), Format::KittiOdometry);
    for (path, q) in [
        (&root, Some("07")),
        (&root, None),
        (&root, Some("7")),
        (&s, None),
    ] {
        let seq = open(path, q, None).unwrap();
        assert_eq!(seq.name(), "kitti/07");
        assert_eq!(seq.len(), 6);
        let c = seq.calib();
        let w = calib();
        assert_eq!(
            (c.fx, c.fy, c.cx, c.cy, c.width, c.height),
            (w.fx, w.fy, w.cx, w.cy, w.width, w.height)
        );
        assert!((c.baseline - w.baseline).abs() < 1e-12);
        assert!(close(&c.cam_from_velo, &w.cam_from_velo, 1e-12));
        for i in 0..6 {
            assert!(close(&seq.world_from_cam(i), &pose(i), 1e-12));
            assert_eq!(seq.timestamp(i), i as f64 * 0.1037);
            assert_eq!(seq.has_lidar(i), i != 3);
            let (l, r) = seq.stereo(i).unwrap();
            assert_eq!((l, r), (image(i, false), image(i, true)));
        }
        assert_eq!(seq.lidar(2).unwrap().unwrap(), scan(2));
        assert!(seq.lidar(3).unwrap().is_none());
        assert!(
            seq.notes()
                .iter()
                .any(|n| n.contains("5 of 6") && n.contains("frames 3")),
            "{:?}",
            seq.notes()
        );
    }
    let seq = open(&root, None, Some(Format::KittiOdometry)).unwrap();
    let (map, used) = solvr_io::lidar_map(seq.as_ref(), 0..6, None, &|_| {}).unwrap();
    assert_eq!(used, 5);
    assert_eq!(map.len(), 250);
    let expect = scan(5).transformed(&(pose(5) * calib().cam_from_velo));
    assert_eq!(&map.points[200..], &expect.points[..]);
    let sum = solvr_io::summarize(seq.as_ref()).unwrap();
    assert_eq!((sum.frames, sum.frames_with_lidar), (6, 5));
    assert_eq!(sum.mean_lidar_points, Some(50.0));
    let path: f64 = (1..6)
        .map(|i| (pose(i).translation.vector - pose(i - 1).translation.vector).norm())
        .sum();
    assert!((sum.path_length_m - path).abs() < 1e-9);
}

#[test]
fn odometry_bad_input() {
    let root = tmpdir("odo-bad");
    let s = write_odometry(&root, 5, None);

    // A scan whose size is not a multiple of 16, and an empty one: errors on reading that frame.
    std::fs::write(s.join("velodyne/000001.bin"), vec![0u8; 16 * 3 + 5]).unwrap();
    std::fs::write(s.join("velodyne/000002.bin"), []).unwrap();
    let seq = open(&root, None, None).unwrap();
    one_line(
        &seq.lidar(1).unwrap_err().to_string(),
        &["000001.bin", "byte 48", "multiple of 16"],
    );
    one_line(
        &seq.lidar(2).unwrap_err().to_string(),
        &["000002.bin", "empty scan"],
    );
    assert!(solvr_io::summarize(seq.as_ref()).is_err());

    // A pose that is not a rotation.
    let poses = std::fs::read_to_string(root.join("poses/07.txt")).unwrap();
    let mut lines: Vec<String> = poses.lines().map(String::from).collect();
    lines[2] = "2 0 0 0 0 1 0 0 0 0 1 0".into();
    std::fs::write(root.join("poses/07.txt"), lines.join("\n")).unwrap();
    one_line(
        &err_of(open(&root, None, None)),
        &["poses/07.txt:3:", "not a rotation"],
    );

    // Fewer poses than frames.
    std::fs::write(
        root.join("poses/07.txt"),
        poses.lines().take(3).collect::<Vec<_>>().join("\n"),
    )
    .unwrap();
    one_line(
        &err_of(open(&root, None, None)),
        &["poses/07.txt:4:", "3 poses", "5 frames"],
    );
    std::fs::write(root.join("poses/07.txt"), &poses).unwrap();
    assert!(open(&root, None, None).is_ok());

    // Times that stand still or run back: the line that does not increase is named.
    let times = std::fs::read_to_string(s.join("times.txt")).unwrap();
    for bad in ["1.037e-1", "0.05"] {
        let mut lines: Vec<String> = times.lines().map(String::from).collect();
        lines[2] = bad.into();
        std::fs::write(s.join("times.txt"), lines.join("\n")).unwrap();
        one_line(
            &err_of(open(&root, None, None)),
            &["times.txt:3:", "not after line 2", "must increase"],
        );
    }
    std::fs::write(s.join("times.txt"), &times).unwrap();

    // A malformed calib.txt line.
    let calib_txt = std::fs::read_to_string(s.join("calib.txt")).unwrap();
    std::fs::write(
        s.join("calib.txt"),
        calib_txt.replacen("P1: ", "P1: 7.0x ", 1),
    )
    .unwrap();
    one_line(
        &err_of(open(&root, None, None)),
        &["calib.txt:2:", "`7.0x` is not a number"],
    );
    std::fs::write(s.join("calib.txt"), calib_txt.replacen("P1:", "P1", 1)).unwrap();
    one_line(
        &err_of(open(&root, None, None)),
        &["calib.txt:2:", "KEY: values"],
    );
    let short: String = calib_txt
        .lines()
        .map(|l| {
            if l.starts_with("P0") {
                "P0: 1 2 3\n".to_string()
            } else {
                format!("{l}\n")
            }
        })
        .collect();
    std::fs::write(s.join("calib.txt"), short).unwrap();
    one_line(
        &err_of(open(&root, None, None)),
        &["calib.txt:1:", "needs 12 numbers"],
    );
    std::fs::write(s.join("calib.txt"), &calib_txt).unwrap();

    // A missing image: refused at open, naming the file.
    std::fs::remove_file(s.join("image_1/000003.png")).unwrap();
    one_line(
        &err_of(open(&root, None, None)),
        &["image_1/000003.png", "missing image"],
    );
    // An image that goes missing after open: refused when the frame is read.
    solvr_io::png::write_gray8(&s.join("image_1/000003.png"), &image(3, true)).unwrap();
    let seq = open(&root, None, None).unwrap();
    std::fs::remove_file(s.join("image_0/000004.png")).unwrap();
    one_line(
        &seq.stereo(4).unwrap_err().to_string(),
        &["image_0/000004.png"],
    );
    // A corrupt image.
    std::fs::write(s.join("image_0/000004.png"), b"\x89PNG garbage").unwrap();
    one_line(
        &seq.stereo(4).unwrap_err().to_string(),
        &["image_0/000004.png", "decode"],
    );

    // A folder that does not exist, and one that is no dataset.
    let nowhere = root.join("nowhere");
    one_line(
        &err_of(open(&nowhere, None, None)),
        &["nowhere", "no such folder"],
    );
    one_line(
        &err_of(open(&root.join("poses"), None, None)),
        &["poses", "--format"],
    );
    one_line(
        &err_of(open(&root, Some("09"), None)),
        &["no sequence `09`", "07"],
    );
}

#[test]
fn kitti360_tree_round_trip() {
    let root = tmpdir("k360");
    let drive = "2013_05_28_drive_0003_sync";
    let rect_from_cam0 = Iso3::rotation(Vector3::new(0.004, -0.007, 0.002));
    let imu_from_cam0 = Iso3::new(Vector3::new(1.5, -0.3, 0.9), Vector3::new(1.2, -1.1, 1.3));
    let imgs: Vec<_> = (0..7).map(|i| (image(i, false), image(i, true))).collect();
    let scans: Vec<_> = (0..7).map(scan).collect();
    // Frames 10..16; frame 12 has no pose, 15 no scan, 14 is not written at all.
    let frames: Vec<Kitti360Frame> = (0..7)
        .filter(|&k| k != 4)
        .map(|k| Kitti360Frame {
            frame: 10 + k,
            time: 30.0 + 0.1 * k as f64,
            world_from_cam: (k != 2).then(|| pose(k)),
            left: &imgs[k].0,
            right: &imgs[k].1,
            lidar: (k != 5).then(|| &scans[k]),
        })
        .collect();
    write_kitti360(
        &root,
        drive,
        &calib(),
        &rect_from_cam0,
        &imu_from_cam0,
        &frames,
    )
    .unwrap();
    assert_eq!(solvr_io::detect(&root).unwrap(), Format::Kitti360);
    let check = |seq: &dyn Sequence, tol: f64| {
        assert_eq!(seq.name(), format!("kitti360/{drive}"));
        assert_eq!(seq.len(), 5);
        assert_eq!(seq.frames_found(), 6);
        let ks = [0usize, 1, 3, 5, 6];
        for (i, &k) in ks.iter().enumerate() {
            assert_eq!(seq.frame_id(i), 10 + k);
            assert!(close(&seq.world_from_cam(i), &pose(k), tol), "frame {k}");
            assert!((seq.timestamp(i) - 0.1 * k as f64).abs() < 1e-6);
            assert_eq!(seq.stereo(i).unwrap(), imgs[k]);
            assert_eq!(seq.lidar(i).unwrap().as_ref(), (k != 5).then(|| &scans[k]));
        }
        let c = seq.calib();
        let w = calib();
        assert_eq!(
            (c.fx, c.fy, c.cx, c.cy, c.width, c.height),
            (w.fx, w.fy, w.cx, w.cy, w.width, w.height)
        );
        assert!((c.baseline - w.baseline).abs() < 1e-12);
        assert!(close(&c.cam_from_velo, &w.cam_from_velo, 1e-12));
        assert!(
            seq.notes()
                .iter()
                .any(|n| n.contains("no pose") && n.contains("12")),
            "{:?}",
            seq.notes()
        );
    };
    check(open(&root, None, None).unwrap().as_ref(), 1e-12);
    check(
        open(&root, Some("3"), Some(Format::Kitti360))
            .unwrap()
            .as_ref(),
        1e-12,
    );
    // Without cam0_to_world.txt the reader goes through poses.txt (world_from_imu) and the mounting.
    std::fs::remove_file(
        root.join("data_poses")
            .join(drive)
            .join("cam0_to_world.txt"),
    )
    .unwrap();
    check(open(&root, Some(drive), None).unwrap().as_ref(), 1e-9);
}

#[test]
fn cloud_files_round_trip_by_extension() {
    let dir = tmpdir("clouds");
    let c = scan(3);
    for ext in ["bin", "ply", "pcd"] {
        let p = dir.join(format!("c.{ext}"));
        match ext {
            "bin" => solvr_io::bin::write_bin(&p, &c).unwrap(),
            "ply" => solvr_io::ply::write_ply(&p, &c, &[]).unwrap(),
            _ => solvr_io::pcd::write_pcd(&p, &c).unwrap(),
        }
        assert_eq!(solvr_io::read_cloud(&p).unwrap(), c, "{ext}");
    }
    assert!(
        solvr_io::read_cloud(Path::new("x.xyz"))
            .unwrap_err()
            .to_string()
            .contains("x.xyz")
    );
    for f in ["kitti", "kitti360", "kitti-raw"] {
        assert_eq!(f.parse::<Format>().unwrap().to_string(), f);
    }
    assert!("velodyne".parse::<Format>().is_err());
}
