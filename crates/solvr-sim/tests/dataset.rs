//! The dataset on disk: reads back through the KITTI reader, is byte-identical for a seed,
//! refuses bad output folders.

use solvr_sim::*;
use std::path::{Path, PathBuf};

fn tmp(name: &str) -> PathBuf {
    let p = std::env::temp_dir().join(format!("solvr-sim-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&p);
    p
}

fn tiny(seed: u64) -> SimConfig {
    let mut c = SimConfig::small(seed, 4);
    c.runs.frames_query = 3;
    c.surface_radius = 10.0;
    c.surface_spacing = 0.5;
    c
}

fn files(root: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push(p.strip_prefix(root).unwrap().to_path_buf());
            }
        }
    }
    out.sort();
    out
}

#[test]
fn reads_back_through_the_kitti_reader() {
    let out = tmp("readback");
    let cfg = tiny(3);
    let report = write_dataset(&out, &cfg, false, &|_| {}).unwrap();
    assert_eq!((report.frames_mapping, report.frames_query), (4, 3));
    let sim = Simulation::new(&cfg).unwrap();
    for (id, n) in [(RunId::Mapping, 4), (RunId::Query, 3)] {
        let seq = solvr_io::open(&out, Some(id.sequence()), None).unwrap();
        assert_eq!(seq.len(), n);
        let c = seq.calib();
        assert!((c.fx - sim.calib.fx).abs() < 1e-9 && (c.cx - sim.calib.cx).abs() < 1e-9);
        assert!((c.baseline - 0.54).abs() < 1e-9);
        assert_eq!((c.width, c.height), (1226, 370));
        let dt = (c.cam_from_velo.inverse() * sim.calib.cam_from_velo).to_homogeneous();
        assert!((dt - nalgebra::Matrix4::identity()).abs().max() < 1e-9);
        for i in 0..n {
            let d = (seq.world_from_cam(i).inverse() * sim.world_from_cam(id, i)).to_homogeneous();
            assert!(
                (d - nalgebra::Matrix4::identity()).abs().max() < 1e-9,
                "pose {i}"
            );
            let scan = seq.lidar(i).unwrap().unwrap();
            assert_eq!(scan, sim.lidar(id, i));
            let (l, r) = seq.stereo(i).unwrap();
            let st = sim.stereo(id, i);
            assert_eq!((l, r), (st.left, st.right));
            let depth = read_depth_png(
                &out.join(format!("sequences/{}/depth_0/{i:06}.png", id.sequence())),
            )
            .unwrap();
            let same = depth.depth.iter().zip(&st.depth.depth).all(|(a, b)| {
                (a.is_nan() && (b.is_nan() || *b > 65.5)) || (a - b).abs() <= 0.000_51
            });
            assert!(same, "depth PNG of frame {i}");
        }
        assert!((seq.timestamp(1) - 0.1).abs() < 1e-12);
    }
    // The world frame is the mapping run's first camera.
    let first = solvr_io::open(&out, Some("00"), None)
        .unwrap()
        .world_from_cam(0);
    assert!(
        (first.to_homogeneous() - nalgebra::Matrix4::identity())
            .abs()
            .max()
            < 1e-9
    );
    let surface = solvr_io::read_cloud(&out.join("gt_surface.ply")).unwrap();
    assert_eq!(surface.len(), report.surface_points);
    assert!(surface.len() > 1000);
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn same_seed_same_bytes_other_seed_other_town() {
    let (a, b, c) = (tmp("det-a"), tmp("det-b"), tmp("det-c"));
    let mut cfg = tiny(9);
    cfg.runs.frames_mapping = 2;
    cfg.runs.frames_query = 1;
    write_dataset(&a, &cfg, false, &|_| {}).unwrap();
    write_dataset(&b, &cfg, false, &|_| {}).unwrap();
    let fa = files(&a);
    assert_eq!(fa, files(&b));
    assert!(fa.len() >= 15, "{fa:?}");
    for f in &fa {
        if f.file_name().unwrap() == "sim.json" {
            continue; // holds timings
        }
        assert!(
            std::fs::read(a.join(f)).unwrap() == std::fs::read(b.join(f)).unwrap(),
            "{} differs",
            f.display()
        );
    }
    cfg.seed = 10;
    write_dataset(&c, &cfg, false, &|_| {}).unwrap();
    for f in [
        "poses/00.txt",
        "sequences/00/velodyne/000000.bin",
        "sequences/00/image_0/000000.png",
    ] {
        assert!(
            std::fs::read(a.join(f)).unwrap() != std::fs::read(c.join(f)).unwrap(),
            "{f} equal across seeds"
        );
    }
    let (t9, t10) = (Town::generate(9, &cfg.town), Town::generate(10, &cfg.town));
    assert_ne!(t9.layout.nodes, t10.layout.nodes);
    for d in [a, b, c] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

#[test]
fn bad_output_is_refused_with_one_line_errors() {
    let out = tmp("bad");
    let mut cfg = tiny(1);
    cfg.runs.frames_mapping = 0;
    let e = write_dataset(&out, &cfg, false, &|_| {})
        .unwrap_err()
        .to_string();
    assert!(e.contains("at least 1"), "{e}");
    // Not empty.
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("keep.txt"), "mine").unwrap();
    let e = prepare_output(&out, false).unwrap_err().to_string();
    assert!(
        e.contains("not empty") && e.contains("--force") && !e.contains('\n'),
        "{e}"
    );
    prepare_output(&out, true).unwrap();
    assert!(
        out.join("keep.txt").exists(),
        "--force leaves unrelated files alone"
    );
    // Unwritable: a folder below a regular file.
    let e = prepare_output(&out.join("keep.txt").join("sub"), false)
        .unwrap_err()
        .to_string();
    assert!(e.contains("keep.txt") && !e.contains('\n'), "{e}");
    std::fs::remove_dir_all(&out).unwrap();
}
