//! Cleanliness of a submap against a reference: precision (fraction of submap points within a
//! threshold of the reference) and completeness (fraction of reference points within the
//! threshold of the submap), each counted only where both sensors could see.

use rayon::prelude::*;
use serde::Serialize;
use solvr_core::{Calibration, Iso3, KdTree3, PointCloud};

#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct Cleanliness {
    pub precision: f64,
    pub completeness: f64,
    /// Submap points (all of them).
    pub points: usize,
    /// Submap points inside the reference's view (the precision's denominator).
    pub points_compared: usize,
    /// Reference points inside the camera's view and the submap's extent (completeness's
    /// denominator).
    pub reference_compared: usize,
}

/// Precision and completeness at `threshold` of `submap` (all of it counted in `points`,
/// `submap_mask` selects those compared) against `reference` (`reference_mask` likewise).
pub fn cleanliness(
    submap: &[[f32; 3]],
    submap_mask: &[bool],
    reference: &[[f32; 3]],
    reference_mask: &[bool],
    threshold: f32,
) -> Cleanliness {
    let sub: Vec<[f32; 3]> = pick(submap, submap_mask);
    let reference_in: Vec<[f32; 3]> = pick(reference, reference_mask);
    let ref_tree = KdTree3::new(reference);
    let sub_tree = KdTree3::new(submap);
    let near = |d: &Vec<f32>| d.iter().filter(|d| **d <= threshold).count();
    let precise = near(&ref_tree.nearest_distances(&sub));
    let covered = near(&sub_tree.nearest_distances(&reference_in));
    let ratio = |a: usize, b: usize| if b == 0 { 0.0 } else { a as f64 / b as f64 };
    Cleanliness {
        precision: ratio(precise, sub.len()),
        completeness: ratio(covered, reference_in.len()),
        points: submap.len(),
        points_compared: sub.len(),
        reference_compared: reference_in.len(),
    }
}

fn pick(points: &[[f32; 3]], mask: &[bool]) -> Vec<[f32; 3]> {
    points
        .iter()
        .zip(mask)
        .filter(|(_, k)| **k)
        .map(|(p, _)| *p)
        .collect()
}

/// For each world point: does it project into the image of at least one of the cameras, at a
/// depth in `[near, max_depth]`?
pub fn in_camera_view(
    points_world: &[[f32; 3]],
    world_from_cams: &[Iso3],
    calib: &Calibration,
    near: f32,
    max_depth: f32,
) -> Vec<bool> {
    let cams: Vec<nalgebra::Matrix4<f32>> = world_from_cams
        .iter()
        .map(|p| p.inverse().to_homogeneous().cast::<f32>())
        .collect();
    let (w, h) = (calib.width as f32 - 0.5, calib.height as f32 - 0.5);
    let (fx, fy, cx, cy) = (
        calib.fx as f32,
        calib.fy as f32,
        calib.cx as f32,
        calib.cy as f32,
    );
    points_world
        .par_iter()
        .map(|p| {
            let q = nalgebra::Point3::new(p[0], p[1], p[2]);
            cams.iter().any(|m| {
                let c = m.transform_point(&q);
                if c.z < near || c.z > max_depth {
                    return false;
                }
                let (u, v) = (fx * c.x / c.z + cx, fy * c.y / c.z + cy);
                u >= -0.5 && u < w && v >= -0.5 && v < h
            })
        })
        .collect()
}

/// For each world point: is it inside the view of at least one LiDAR (range ≤ `max_range`,
/// elevation within `[elev_min_deg, elev_max_deg]` in the velo frame)?
pub fn in_lidar_view(
    points_world: &[[f32; 3]],
    world_from_velos: &[Iso3],
    max_range: f32,
    elev_min_deg: f32,
    elev_max_deg: f32,
) -> Vec<bool> {
    let velos: Vec<nalgebra::Matrix4<f32>> = world_from_velos
        .iter()
        .map(|p| p.inverse().to_homogeneous().cast::<f32>())
        .collect();
    let (lo, hi) = (elev_min_deg.to_radians(), elev_max_deg.to_radians());
    points_world
        .par_iter()
        .map(|p| {
            let q = nalgebra::Point3::new(p[0], p[1], p[2]);
            velos.iter().any(|m| {
                let c = m.transform_point(&q);
                let r = c.coords.norm();
                let el = c.z.atan2((c.x * c.x + c.y * c.y).sqrt());
                r <= max_range && el >= lo && el <= hi
            })
        })
        .collect()
}

/// The LiDAR's view as KITTI's HDL-64E has it: 80 m, −24.9° … +2.0°.
pub const LIDAR_MAX_RANGE: f32 = 80.0;
pub const LIDAR_ELEV_MIN_DEG: f32 = -24.9;
pub const LIDAR_ELEV_MAX_DEG: f32 = 2.0;

/// Cleanliness of a submap against LiDAR scans: the scans (velo frame, with `world_from_velo`)
/// move into the world; precision counts the submap points inside some scan's view;
/// completeness counts the scan points inside the view of some camera of `world_from_cams`
/// (the submap's frames) and within `radius` (xy) of the submap's origin.
pub fn against_scans(
    cloud_vvelo: &PointCloud,
    world_from_vvelo: &Iso3,
    scans: &[(Iso3, PointCloud)],
    world_from_cams: &[Iso3],
    calib: &Calibration,
    near: f32,
    max_depth: f32,
    radius: f32,
    threshold: f32,
) -> Cleanliness {
    let sub_world = cloud_vvelo.transformed(world_from_vvelo).points;
    let mut reference = PointCloud::default();
    for (world_from_velo, scan) in scans {
        reference.extend(&scan.finite().transformed(world_from_velo));
    }
    let velos: Vec<Iso3> = scans.iter().map(|s| s.0).collect();
    let sub_mask = in_lidar_view(
        &sub_world,
        &velos,
        LIDAR_MAX_RANGE,
        LIDAR_ELEV_MIN_DEG,
        LIDAR_ELEV_MAX_DEG,
    );
    let vvelo_from_world = world_from_vvelo.inverse().to_homogeneous().cast::<f32>();
    let r2 = radius * radius;
    let cam_mask = in_camera_view(&reference.points, world_from_cams, calib, near, max_depth);
    let ref_mask: Vec<bool> = reference
        .points
        .iter()
        .zip(cam_mask)
        .map(|(p, in_cam)| {
            let q = vvelo_from_world.transform_point(&nalgebra::Point3::new(p[0], p[1], p[2]));
            in_cam && q.x * q.x + q.y * q.y <= r2
        })
        .collect();
    cleanliness(
        &sub_world,
        &sub_mask,
        &reference.points,
        &ref_mask,
        threshold,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn precision_and_completeness_count_what_they_should() {
        let reference: Vec<[f32; 3]> = (0..10).map(|i| [i as f32, 0.0, 0.0]).collect();
        // Half the submap is on the reference, half 1 m off; it covers the first 5 points.
        let sub: Vec<[f32; 3]> = (0..5)
            .map(|i| [i as f32, 0.1, 0.0])
            .chain((0..5).map(|i| [i as f32, 1.0, 0.0]))
            .collect();
        let c = cleanliness(&sub, &[true; 10], &reference, &[true; 10], 0.3);
        assert!((c.precision - 0.5).abs() < 1e-9);
        assert!((c.completeness - 0.5).abs() < 1e-9);
        // Reference points outside the mask are not asked to be covered.
        let mut mask = [false; 10];
        mask[..5].fill(true);
        let c = cleanliness(&sub, &[true; 10], &reference, &mask, 0.3);
        assert!((c.completeness - 1.0).abs() < 1e-9);
    }
}
