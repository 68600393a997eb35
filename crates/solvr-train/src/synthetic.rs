//! A toy world for tests and smoke training: a closed road through random walls, boxes and poles,
//! sampled as point surfaces (no occlusion, no rendering). It is *not* the simulator (solvr-sim):
//! it exists so that the trainer can be tested in seconds without stereo or ray casting. Scans are
//! 360° crops around poses of run A; submaps are camera-like forward sectors accumulated over a
//! window of poses of run B (laterally offset), expressed in the virtual LiDAR frame of the
//! window's middle pose — the geometry the real pipeline produces, not its noise.

use crate::augment::normal;
use crate::dataset::{PosedCloud, TrainSet};
use nalgebra::{Translation3, UnitQuaternion, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use solvr_core::voxel::voxel_downsample;
use solvr_core::{Iso3, KdTree3, PointCloud};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ToyConfig {
    /// Half-sizes (m) of the rounded-rectangle loop the road follows.
    pub loop_half_x: f64,
    pub loop_half_y: f64,
    pub scan_step_m: f64,
    pub submap_step_m: f64,
    /// Lateral offset (m) of run B (the submaps) from run A (the scans).
    pub lateral_m: f64,
    pub objects: usize,
    pub radius: f32,
    pub sensor_height: f64,
    /// Points are voxel-downsampled at this size (m) before they are returned.
    pub voxel: f32,
}

impl Default for ToyConfig {
    fn default() -> Self {
        Self {
            loop_half_x: 60.0,
            loop_half_y: 35.0,
            scan_step_m: 3.0,
            submap_step_m: 6.0,
            lateral_m: 1.0,
            objects: 160,
            radius: 30.0,
            sensor_height: 1.73,
            voxel: 0.3,
        }
    }
}

/// Position and heading on the loop at arc length `s` (wraps), `offset` to the left.
fn on_loop(cfg: &ToyConfig, s: f64, offset: f64) -> ([f64; 2], f64) {
    thread_local! {
        static CACHE: std::cell::RefCell<Option<((u64, u64), Vec<[f64; 2]>, f64)>> =
            const { std::cell::RefCell::new(None) };
    }
    let key = (cfg.loop_half_x.to_bits(), cfg.loop_half_y.to_bits());
    CACHE.with(|c| {
        let mut c = c.borrow_mut();
        if c.as_ref().is_none_or(|(k, _, _)| *k != key) {
            let pts = loop_polyline(cfg);
            let len = pts.windows(2).map(|w| dist2(w[0], w[1])).sum();
            *c = Some((key, pts, len));
        }
        let (_, pts, len) = c.as_ref().expect("filled above");
        point_on(pts, *len, s, offset)
    })
}

fn point_on(pts: &[[f64; 2]], len: f64, s: f64, offset: f64) -> ([f64; 2], f64) {
    let mut s = s.rem_euclid(len);
    for w in pts.windows(2) {
        let d = dist2(w[0], w[1]);
        if s <= d {
            let f = s / d;
            let p = [
                w[0][0] + f * (w[1][0] - w[0][0]),
                w[0][1] + f * (w[1][1] - w[0][1]),
            ];
            let yaw = (w[1][1] - w[0][1]).atan2(w[1][0] - w[0][0]);
            return ([p[0] - yaw.sin() * offset, p[1] + yaw.cos() * offset], yaw);
        }
        s -= d;
    }
    (pts[0], 0.0)
}

fn loop_polyline(cfg: &ToyConfig) -> Vec<[f64; 2]> {
    // A superellipse gives bends of several curvatures.
    let n = 600;
    let pts: Vec<[f64; 2]> = (0..=n)
        .map(|k| {
            let t = k as f64 / n as f64 * std::f64::consts::TAU;
            let (c, si) = (t.cos(), t.sin());
            let e = 0.5;
            [
                cfg.loop_half_x * c.signum() * c.abs().powf(e),
                cfg.loop_half_y * si.signum() * si.abs().powf(e),
            ]
        })
        .collect();
    pts
}

fn dist2(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

fn loop_length(cfg: &ToyConfig) -> f64 {
    loop_polyline(cfg)
        .windows(2)
        .map(|w| dist2(w[0], w[1]))
        .sum()
}

fn pose(xy: [f64; 2], yaw: f64, z: f64) -> Iso3 {
    Iso3::from_parts(
        Translation3::new(xy[0], xy[1], z),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
    )
}

/// The world surfaces as points (world frame, ground at z = 0).
fn world_points(cfg: &ToyConfig, rng: &mut ChaCha8Rng, total: f64) -> Vec<[f32; 3]> {
    let mut pts = Vec::new();
    let step = 0.35;
    // Ground: a band along the road.
    let mut s = 0.0;
    while s < total {
        for k in -24..=24 {
            let (p, _) = on_loop(cfg, s, k as f64 * step);
            pts.push([p[0] as f32, p[1] as f32, 0.0]);
        }
        s += step;
    }
    for _ in 0..cfg.objects {
        let s = rng.random_range(0.0..total);
        let side = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
        let off = side * rng.random_range(4.0..11.0);
        let (c, yaw) = on_loop(cfg, s, off);
        let kind = rng.random_range(0..3u32);
        let (len, depth, height) = match kind {
            0 => (rng.random_range(4.0..16.0), 0.3, rng.random_range(3.0..9.0)), // wall
            1 => (
                rng.random_range(2.0..5.0),
                rng.random_range(1.5..3.0),
                rng.random_range(1.2..2.5),
            ), // box
            _ => (0.3, 0.3, rng.random_range(3.0..8.0)),                         // pole
        };
        let rot = yaw + rng.random_range(-0.4..0.4);
        let (cs, sn) = (rot.cos(), rot.sin());
        let mut add = |u: f64, v: f64, z: f64| {
            pts.push([
                (c[0] + cs * u - sn * v) as f32,
                (c[1] + sn * u + cs * v) as f32,
                z as f32,
            ]);
        };
        let nu = (len / step).ceil() as usize + 1;
        let nv = (depth / step).ceil() as usize + 1;
        let nz = (height / step).ceil() as usize + 1;
        for iz in 0..nz {
            let z = iz as f64 * step;
            for iu in 0..nu {
                let u = -len / 2.0 + iu as f64 * len / (nu - 1).max(1) as f64;
                add(u, -depth / 2.0, z);
                add(u, depth / 2.0, z);
            }
            for iv in 0..nv {
                let v = -depth / 2.0 + iv as f64 * depth / (nv - 1).max(1) as f64;
                add(-len / 2.0, v, z);
                add(len / 2.0, v, z);
            }
        }
    }
    pts
}

fn sample(
    world: &[[f32; 3]],
    tree: &KdTree3,
    world_from_frame: &Iso3,
    radius: f32,
    sector_deg: Option<f64>,
    noise: f64,
    rng: &mut ChaCha8Rng,
) -> Vec<[f32; 3]> {
    let frame_from_world = world_from_frame.inverse().to_homogeneous().cast::<f32>();
    let r2 = radius * radius;
    let half = sector_deg.map(|d| d.to_radians() / 2.0);
    let mut out = Vec::new();
    // Objects are at most 9 m tall, so a sphere of radius + 10 m holds every candidate.
    let t = world_from_frame.translation.vector;
    let mut near: Vec<usize> = tree
        .within(&[t.x as f32, t.y as f32, t.z as f32], radius + 10.0)
        .into_iter()
        .map(|(i, _)| i)
        .collect();
    // kiddo returns them unordered: sort for a deterministic noise sequence.
    near.sort_unstable();
    for p in near.iter().map(|&i| &world[i]) {
        let q = frame_from_world.transform_point(&nalgebra::Point3::new(p[0], p[1], p[2]));
        if q.x * q.x + q.y * q.y > r2 {
            continue;
        }
        if let Some(h) = half
            && ((q.y as f64).atan2(q.x as f64).abs() > h || q.x < 1.0)
        {
            continue;
        }
        let mut n = || (normal(rng) * noise) as f32;
        out.push([q.x + n(), q.y + n(), q.z + n()]);
    }
    out
}

/// A toy training set from `seed`: scans of run A and submaps of run B around the same loop.
pub fn toy_town(seed: u64, cfg: &ToyConfig) -> TrainSet {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x7079_746f_776e);
    let total = loop_length(cfg);
    let world = world_points(cfg, &mut rng, total);
    let tree = KdTree3::new(&world);
    let h = cfg.sensor_height;
    let mut scans = Vec::new();
    let mut s = 0.0;
    while s < total - 0.5 * cfg.scan_step_m {
        let (p, yaw) = on_loop(cfg, s, 0.0);
        let world_from_velo = pose(p, yaw, h);
        let pts = sample(
            &world,
            &tree,
            &world_from_velo,
            cfg.radius,
            None,
            0.02,
            &mut rng,
        );
        let cloud = voxel_downsample(&PointCloud::new(pts), cfg.voxel);
        scans.push(PosedCloud {
            cloud,
            world_from_frame: world_from_velo,
        });
        s += cfg.scan_step_m;
    }
    let mut submaps = Vec::new();
    let mut s = 0.37 * cfg.submap_step_m;
    while s < total - 0.5 * cfg.submap_step_m {
        let (p, yaw) = on_loop(cfg, s, cfg.lateral_m);
        let world_from_vvelo = pose(p, yaw, h);
        let mut pts = Vec::new();
        // Seven camera frames 1.5 m apart, as a complete submap's window.
        for k in -3i32..=3 {
            let (pk, yk) = on_loop(cfg, s + k as f64 * 1.5, cfg.lateral_m);
            let world_from_cam = pose(pk, yk, h);
            let cam_pts = sample(
                &world,
                &tree,
                &world_from_cam,
                25.0,
                Some(90.0),
                0.05,
                &mut rng,
            );
            let vvelo_from_cam = world_from_vvelo.inverse() * world_from_cam;
            pts.extend(PointCloud::new(cam_pts).transformed(&vvelo_from_cam).points);
        }
        let cloud = voxel_downsample(&PointCloud::new(pts).cropped_xy(cfg.radius), cfg.voxel);
        submaps.push(PosedCloud {
            cloud,
            world_from_frame: world_from_vvelo,
        });
        s += cfg.submap_step_m;
    }
    TrainSet::new(format!("toy/{seed}"), submaps, scans)
}
