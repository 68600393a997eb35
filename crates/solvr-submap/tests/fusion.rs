//! Occupancy fusion on synthetic depth images with known geometry.

use nalgebra::{Point3, Translation3, UnitQuaternion, Vector3};
use solvr_core::{DepthImage, Iso3};
use solvr_submap::synthetic::{Patch, Scene, small_calib};
use solvr_submap::{Mode, OccupancyMap, SensorModel, SubmapConfig};

fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
}

#[test]
fn noisy_plane_fuses_to_a_thin_layer() {
    let n = Vector3::new(0.15, 0.1, 1.0).normalize();
    let offset = 8.0;
    let scene = Scene {
        patches: vec![Patch::new([n.x, n.y, n.z], offset, [-60.0; 3], [60.0; 3])],
    };
    let signed =
        |p: &[f32; 3]| n.dot(&Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)) - offset;
    // KITTI's focal length and baseline on a small crop of the image.
    let calib = solvr_core::Calibration {
        cx: 200.0,
        cy: 60.0,
        width: 400,
        height: 120,
        ..small_calib(1242, 375)
    };
    let model = SensorModel::default();
    let mut map = OccupancyMap::new(0.1);
    let mut one_frame = Vec::new();
    let mut naive = Vec::new();
    let mut true_keys = std::collections::HashSet::new();
    for i in 0..10 {
        let (x, y) = ((i % 5) as f64 * 0.5 - 1.0, (i / 5) as f64 * 0.6 - 0.3);
        let pose = Iso3::from_parts(
            Translation3::new(x, y, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 0.03 * (i as f64 - 4.5), 0.0),
        );
        // 0.5 px disparity noise: σ_z ≈ 0.08 m at 8 m.
        let depth = scene.depth_image(&pose, &calib, 40.0, Some((0.5, 100 + i)));
        let exact = scene.depth_image(&pose, &calib, 40.0, None);
        for p in exact.project(&calib, None).cloud.transformed(&pose).points {
            true_keys.insert(solvr_core::voxel::voxel_key(&p, 0.1));
        }
        let cloud = depth.project(&calib, None).cloud.transformed(&pose);
        let d: Vec<f64> = cloud.points.iter().map(signed).collect();
        if i == 0 {
            one_frame = d.clone();
        }
        naive.extend(d);
        map.integrate(&depth, &pose, &calib, &model).unwrap();
    }
    let noise = rms(&one_frame);
    let surface = map.surface_centres();
    let d: Vec<f64> = surface.iter().map(signed).collect();
    let thickness = rms(&d);
    let bias = d.iter().sum::<f64>() / d.len() as f64;
    eprintln!(
        "one frame rms {noise:.3} m, naive rms {:.3} m, fused surface rms {thickness:.3} m \
         (bias {bias:+.3} m) over {} voxels; all occupied {}",
        rms(&naive),
        surface.len(),
        map.occupied_centres().len()
    );
    assert!(noise > 0.06, "the test needs real noise ({noise:.3})");
    assert!(
        thickness < noise,
        "fused layer {thickness:.3} m vs one frame {noise:.3} m"
    );
    // Centres sit on average half a voxel behind the zero crossing.
    assert!(bias.abs() < 0.06, "surface biased by {bias:.3} m");
    // One layer: about as many voxels as the noise-free views touch.
    let n_true = true_keys.len() as f64;
    let n = surface.len() as f64;
    assert!(
        n > 0.7 * n_true && n < 1.5 * n_true,
        "{n} surface voxels, {n_true} true plane voxels"
    );
}

fn wall(z: f64) -> Patch {
    Patch::new([0.0, 0.0, 1.0], z, [-50.0, -50.0, z], [50.0, 50.0, z])
}

#[test]
fn later_frame_carves_a_spurious_voxel() {
    let scene = Scene {
        patches: vec![wall(6.0)],
    };
    let calib = small_calib(310, 94);
    let model = SensorModel::default();
    let pose = Iso3::translation(0.2, 0.0, 0.0);
    let clean = scene.depth_image(&pose, &calib, 40.0, None);
    let mut spurious = clean.clone();
    let (u0, v0) = (150usize, 40usize);
    for v in v0 - 2..=v0 + 2 {
        for u in u0 - 2..=u0 + 2 {
            spurious.depth[v * calib.width + u] = 3.0;
        }
    }
    let p_cam = [
        (u0 as f64 - calib.cx) * 3.0 / calib.fx,
        (v0 as f64 - calib.cy) * 3.0 / calib.fy,
        3.0,
    ];
    let p = pose * Point3::from(p_cam);
    let near_blob = |m: &OccupancyMap| {
        m.occupied_centres()
            .iter()
            .filter(|c| (Point3::new(c[0] as f64, c[1] as f64, c[2] as f64) - p).norm() < 0.3)
            .count()
    };
    let mut map = OccupancyMap::new(0.1);
    map.integrate(&spurious, &pose, &calib, &model).unwrap();
    assert!(
        near_blob(&map) > 0,
        "the spurious measurement should make occupied voxels"
    );
    let wall_before = map.surface_centres().len();
    // A later frame from another pose sees through it to the wall.
    let later = Iso3::translation(-0.1, 0.05, 0.3);
    map.integrate(
        &scene.depth_image(&later, &calib, 40.0, None),
        &later,
        &calib,
        &model,
    )
    .unwrap();
    assert_eq!(
        near_blob(&map),
        0,
        "free space seen later must carve the spurious voxels"
    );
    assert!(
        map.surface_centres().len() >= wall_before / 2,
        "the wall itself stays"
    );
}

/// Frames 0–24 look at wall A (+z), frames 25–44 turn around to wall B (−z).
fn two_wall_sequence() -> (Vec<DepthImage>, Vec<Iso3>, solvr_core::Calibration) {
    let scene = Scene {
        patches: vec![wall(6.0), wall(-6.0)],
    };
    let calib = small_calib(155, 47);
    let mut depths = Vec::new();
    let mut poses = Vec::new();
    for i in 0..45 {
        let turn = if i < 25 { 0.0 } else { std::f64::consts::PI };
        let pose = Iso3::from_parts(
            Translation3::new(0.02 * i as f64, 0.0, 0.0),
            UnitQuaternion::from_euler_angles(0.0, turn, 0.0),
        );
        depths.push(scene.depth_image(&pose, &calib, 40.0, None));
        poses.push(pose);
    }
    (depths, poses, calib)
}

#[test]
fn partials_follow_the_20_percent_10_frame_rule() {
    let (depths, poses, calib) = two_wall_sequence();
    let config = SubmapConfig {
        window: 3,
        ..Default::default()
    };
    let report = solvr_submap::build_submaps_report(
        &mut |i| Ok(depths[i].clone()),
        depths.len(),
        &poses,
        &calib,
        &config,
        &|_| {},
    )
    .unwrap();
    let ranges: Vec<_> = report.partials.iter().map(|p| p.frames.clone()).collect();
    assert_eq!(ranges, vec![0..10, 10..25, 25..35, 35..45]);
    // Replay the rule on the measured intersections: every frame's decision must follow it.
    let mut start = 0;
    for i in 1..depths.len() {
        let starts_new = ranges.iter().any(|r| r.start == i);
        let inter = report.intersections[i];
        let joins = i - start < 10 || inter.is_some_and(|f| f > 0.2);
        assert_eq!(!joins, starts_new, "frame {i}: intersection {inter:?}");
        if starts_new {
            start = i;
        }
    }
    assert!(
        report.intersections[20].unwrap() > 0.5,
        "same wall: {:?}",
        report.intersections[20]
    );
    assert!(report.intersections[25].unwrap() < 0.05);
    assert_eq!(report.partials[1].ref_frame, 17);
    assert_eq!(report.submaps.len(), 2);
    assert_eq!(report.submaps[0].frames, 0..35);
    assert_eq!(report.submaps[0].ref_frame, 17);
    assert_eq!(report.submaps[1].frames, 10..45);
}

#[test]
fn bad_input_gives_clear_errors() {
    let (depths, poses, calib) = two_wall_sequence();
    let run = |depths: &[DepthImage], poses: &[Iso3], window: usize| {
        let config = SubmapConfig {
            window,
            mode: Mode::Bayes,
            ..Default::default()
        };
        solvr_submap::build_submaps(
            &mut |i| Ok(depths[i].clone()),
            depths.len(),
            poses,
            &calib,
            &config,
            &|_| {},
        )
        .map(|s| s.len())
        .map_err(|e| e.to_string())
    };
    let mut bad_poses = poses.clone();
    bad_poses[3].rotation =
        UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(2.0, 0.0, 0.0, 0.0));
    let e = run(&depths, &bad_poses, 1).unwrap_err();
    assert!(e.contains("frame 3: pose is not a rotation"), "{e}");

    let mut bad_depths = depths.clone();
    bad_depths[2].depth.fill(f32::NAN);
    let e = run(&bad_depths, &poses, 1).unwrap_err();
    assert!(e.contains("frame 2: depth image has no valid pixel"), "{e}");
    bad_depths[2] = depths[2].clone();
    bad_depths[2].depth[5] = f32::INFINITY;
    let e = run(&bad_depths, &poses, 1).unwrap_err();
    assert!(e.contains("frame 2: pixel (5, 0)"), "{e}");

    let e = run(&depths[..25], &poses[..25], 7).unwrap_err();
    assert!(
        e.contains("window 7 is longer than the sequence allows")
            && e.contains("largest window is 3"),
        "{e}"
    );
    // 45 frames could give 5 partials, but this sequence gives 4.
    let e = run(&depths, &poses, 5).unwrap_err();
    assert!(
        e.contains("it gave 4 partial submaps") && e.contains("largest window is 3"),
        "{e}"
    );
    let e = run(&depths, &poses, 2).unwrap_err();
    assert!(e.contains("odd"), "{e}");
    assert_eq!(run(&depths, &poses, 3), Ok(2));
}
