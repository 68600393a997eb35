//! A submap's virtual LiDAR frame and the ground-truth transform to a LiDAR scan agree.

use nalgebra::Translation3;
use solvr_core::{Iso3, KdTree3};
use solvr_submap::synthetic::{Scene, small_calib};
use solvr_submap::{Mode, SubmapConfig, metrics};

fn median(mut v: Vec<f32>) -> f32 {
    v.sort_by(f32::total_cmp);
    v[v.len() / 2]
}

#[test]
fn submap_overlays_a_scan_at_the_true_pose() {
    // World = camera frame of frame 0 (y down); the road is 1.65 m below the camera.
    let scene = Scene::street(80.0, 7.0, 1.65);
    let calib = small_calib(310, 94);
    let poses: Vec<Iso3> = (0..30)
        .map(|i| Iso3::translation(0.0, 0.0, 0.8 * i as f64))
        .collect();
    let depths: Vec<_> = poses
        .iter()
        .map(|p| scene.depth_image(p, &calib, 40.0, None))
        .collect();
    for mode in [Mode::Single, Mode::Naive, Mode::Bayes] {
        let config = SubmapConfig {
            window: 1,
            mode,
            ..Default::default()
        };
        let submaps = solvr_submap::build_submaps(
            &mut |i| Ok(depths[i].clone()),
            poses.len(),
            &poses,
            &calib,
            &config,
            &|_| {},
        )
        .unwrap();
        assert!(!submaps.is_empty());
        let s = &submaps[0];
        assert_eq!(s.mode, mode);
        assert!(s.frames.contains(&s.ref_frame));
        // Virtual LiDAR axes: x ahead, z up, the road ≈ 1.73 m below (KITTI's mounting).
        let ground: Vec<f32> = s
            .cloud
            .points
            .iter()
            .filter(|p| p[2] < -1.0)
            .map(|p| p[2])
            .collect();
        let ground_z = median(ground);
        assert!(
            (ground_z + 1.723).abs() < 0.1,
            "{mode}: ground at z = {ground_z}"
        );
        assert!(
            median(s.cloud.points.iter().map(|p| p[0]).collect()) > 3.0,
            "{mode}: points ahead"
        );
        // A scan from another frame, in its own velo frame; its points inside the reference
        // camera's view must land on the submap when the submap is moved by the GT transform.
        let j = s.ref_frame + 3;
        let world_from_velo_j = poses[j] * calib.cam_from_velo;
        let scan = scene.lidar_scan(&world_from_velo_j, 64, 2000, 80.0);
        let seen = metrics::in_camera_view(
            &scan.transformed(&world_from_velo_j).points,
            &poses[s.ref_frame..=s.ref_frame],
            &calib,
            1.0,
            30.0,
        );
        let scan_seen: Vec<[f32; 3]> = scan
            .points
            .iter()
            .zip(&seen)
            .filter(|(_, k)| **k)
            .map(|(p, _)| *p)
            .collect();
        assert!(
            scan_seen.len() > 1000,
            "{} scan points in view",
            scan_seen.len()
        );
        let velo_j_from_vvelo = world_from_velo_j.inverse() * s.world_from_vvelo;
        let overlay = |t: &Iso3| {
            let tree = KdTree3::new(&s.cloud.transformed(t).points);
            median(tree.nearest_distances(&scan_seen))
        };
        let at_truth = overlay(&velo_j_from_vvelo);
        let shifted = overlay(&(Translation3::new(0.5, 0.5, 0.5) * velo_j_from_vvelo));
        eprintln!(
            "{mode}: median NN distance {at_truth:.3} m at the true pose, {shifted:.3} m 0.87 m off"
        );
        // Voxel centres sit up to one voxel (0.1 m) behind the zero crossing.
        assert!(at_truth < 0.125, "{mode}: {at_truth}");
        assert!(
            shifted > 3.0 * at_truth.max(0.05),
            "{mode}: the check must be able to fail"
        );
    }
}
