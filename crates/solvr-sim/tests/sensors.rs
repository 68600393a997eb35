//! The sensors agree with each other and with the town: LiDAR vs. true depth, the two runs'
//! maps overlay, revisits exist at the distances place recognition is tested at.

use solvr_core::{KdTree3, PointCloud};
use solvr_sim::*;

fn median(mut v: Vec<f64>) -> f64 {
    assert!(!v.is_empty());
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Inverse depth is affine in the image on a plane, so bilinear interpolation of 1/z is exact
/// inside one planar surface; pixels straddling an edge are skipped.
fn depth_at(d: &solvr_core::DepthImage, u: f64, v: f64) -> Option<f64> {
    let (u0, v0) = (u.floor() as isize, v.floor() as isize);
    if u0 < 0 || v0 < 0 || u0 + 1 >= d.width as isize || v0 + 1 >= d.height as isize {
        return None;
    }
    let z =
        |du: isize, dv: isize| d.depth[(v0 + dv) as usize * d.width + (u0 + du) as usize] as f64;
    let zs = [z(0, 0), z(1, 0), z(0, 1), z(1, 1)];
    if zs.iter().any(|z| !z.is_finite()) {
        return None;
    }
    let (lo, hi) = zs
        .iter()
        .fold((f64::INFINITY, 0.0f64), |m, &z| (m.0.min(z), m.1.max(z)));
    if hi / lo > 1.02 {
        return None;
    }
    let (fu, fv) = (u - u0 as f64, v - v0 as f64);
    let iz = (1.0 - fu) * (1.0 - fv) / zs[0]
        + fu * (1.0 - fv) / zs[1]
        + (1.0 - fu) * fv / zs[2]
        + fu * fv / zs[3];
    Some(1.0 / iz)
}

fn lidar_depth_errors(
    sim: &Simulation,
    scan: &PointCloud,
    depth: &solvr_core::DepthImage,
) -> Vec<f64> {
    let c = &sim.calib;
    let cam = scan.transformed(&c.cam_from_velo);
    cam.points
        .iter()
        .filter_map(|p| {
            let (x, y, z) = (p[0] as f64, p[1] as f64, p[2] as f64);
            if z < 1.0 {
                return None;
            }
            let (u, v) = c.project(&[x, y, z])?;
            depth_at(depth, u, v).map(|zd| (zd - z).abs())
        })
        .collect()
}

#[test]
fn lidar_agrees_with_true_depth() {
    let mut cfg = SimConfig::small(3, 12);
    cfg.lidar.noise = false;
    let sim = Simulation::new(&cfg).unwrap();
    let i = 8;
    let scan = sim.lidar(RunId::Mapping, i);
    let st = sim.stereo(RunId::Mapping, i);
    let err = lidar_depth_errors(&sim, &scan, &st.depth);
    assert!(
        err.len() > 5000,
        "only {} LiDAR points project into the image",
        err.len()
    );
    let m = median(err.clone());
    println!(
        "noise-free LiDAR vs true depth: {} points, median |Δz| {:.4} m",
        err.len(),
        m
    );
    assert!(m < 0.01, "median error {m} m");
    // With the sensor noise on, the error is the noise (σ = 2 cm, median |N| ≈ 1.35 cm).
    let noisy = sim.town.render_lidar(
        &sim.runs.mapping.town_from_velo[i],
        &LidarConfig::default(),
        9,
    );
    let m2 = median(lidar_depth_errors(&sim, &noisy, &st.depth));
    println!("noisy LiDAR vs true depth: median |Δz| {m2:.4} m");
    assert!(m2 > 0.005 && m2 < 0.03, "median error with noise {m2} m");
}

#[test]
fn the_two_runs_lidar_maps_overlay() {
    let sim = Simulation::new(&SimConfig::small(5, 120)).unwrap();
    let rev = revisit_distances(&sim.runs);
    let q = rev
        .iter()
        .enumerate()
        .filter(|(_, (d, _))| *d < 3.0)
        .map(|(i, _)| i)
        .nth(5)
        .expect("a close revisit");
    let qpos = sim.world_from_velo(RunId::Query, q).translation.vector;
    let near = (0..sim.runs.mapping.len())
        .min_by(|&a, &b| {
            let d = |k: usize| {
                (sim.world_from_velo(RunId::Mapping, k).translation.vector - qpos).norm()
            };
            d(a).total_cmp(&d(b))
        })
        .unwrap();
    let mut map = PointCloud::default();
    for k in near.saturating_sub(12)..(near + 12).min(sim.runs.mapping.len()) {
        map.extend(
            &sim.lidar(RunId::Mapping, k)
                .transformed(&sim.world_from_velo(RunId::Mapping, k)),
        );
    }
    let scan = sim.lidar(RunId::Query, q);
    let close = scan.filtered(|p| p[0] * p[0] + p[1] * p[1] < 20.0 * 20.0);
    let world = close.transformed(&sim.world_from_velo(RunId::Query, q));
    let tree = KdTree3::new(&map.points);
    let d: Vec<f64> = tree
        .nearest_distances(&world.points)
        .into_iter()
        .map(|x| x as f64)
        .collect();
    let m = median(d);
    println!("query frame {q} vs mapping frames around {near}: median NN {m:.4} m");
    assert!(m < 0.05, "median nearest-neighbour distance {m} m");
}

#[test]
fn query_run_revisits_at_all_distances_and_in_reverse() {
    for seed in [7, 11, 23] {
        let town = Town::generate(seed, &TownConfig::default());
        let cfg = RunConfig {
            frames_mapping: 300,
            frames_query: 300,
            ..RunConfig::default()
        };
        let runs = plan_runs(&town, &cfg, &kitti_calibration().cam_from_velo).unwrap();
        let rev = revisit_distances(&runs);
        let near = rev.iter().filter(|(d, _)| *d <= 5.0).count();
        let mid = rev.iter().filter(|(d, _)| *d > 5.0 && *d <= 20.0).count();
        let reverse = rev
            .iter()
            .filter(|(d, h)| *d <= 20.0 && *h > 135f64.to_radians())
            .count();
        println!("seed {seed}: {near} within 5 m, {mid} at 5–20 m, {reverse} reverse");
        assert!(
            near >= 30 && mid >= 10 && reverse >= 30,
            "seed {seed}: {near} / {mid} / {reverse}"
        );
        // The car keeps moving (the route is long enough for every frame).
        for run in [&runs.mapping, &runs.query] {
            for w in run.town_from_velo.windows(2) {
                let step = (w[1].translation.vector - w[0].translation.vector).norm();
                assert!(step > 0.6 && step < 1.4, "step {step} m");
            }
        }
        // The car stays on the road: the LiDAR is 1.73 m above the ground below it.
        for p in runs
            .query
            .town_from_velo
            .iter()
            .chain(&runs.mapping.town_from_velo)
        {
            let t = p.translation.vector;
            let ground = town.ground_height(t.x, t.y);
            assert!((t.z - ground - 1.73).abs() < 0.01);
        }
    }
}

#[test]
fn lidar_looks_like_kitti() {
    let sim = Simulation::new(&SimConfig::small(7, 20)).unwrap();
    let s = scan_stats(&sim.lidar(RunId::Mapping, 10));
    println!("{s:?}");
    assert!(s.points > 80_000 && s.points < 130_000);
    assert!(s.range_p50 > 5.0 && s.range_p50 < 25.0);
    assert!(s.ground > 0.3 && s.ground < 0.8);
    assert!(s.elevation_p005_deg > -25.5 && s.elevation_p995_deg < 2.5);
    assert!(s.range_max <= 80.5);
    assert!(s.mean_reflectance > 0.15 && s.mean_reflectance < 0.4);
}
