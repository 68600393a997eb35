//! Pre-processing and cylindrical quantisation (docs/DESIGN.md, stage 3).

use rustc_hash::FxHashMap;
use serde::{Deserialize, Serialize};
use solvr_core::PointCloud;

/// How a cloud becomes voxels.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Quantisation {
    /// Keep points with z above this (m, the (virtual) LiDAR frame): removes the ground.
    pub ground_z: f32,
    /// Keep points with √(x² + y²) ≤ this (m).
    pub radius: f32,
    /// Cylindrical steps (θ in degrees, r in m, z in m).
    pub steps: [f32; 3],
    /// Submaps keep only the points the map's LiDAR could see from the virtual LiDAR origin:
    /// elevation atan2(z, r) within [lo, hi] degrees (HDL-64E: −24.8° to +2°). On simulated
    /// towns 65–71 % of a submap's cells lie above +2°, which no scan holds. `None`: no crop.
    pub submap_elevation_deg: Option<[f32; 2]>,
}

use solvr_core::elevation::ElevationWindow;
pub use solvr_core::elevation::HDL64_ELEVATION_DEG;

impl Default for Quantisation {
    fn default() -> Self {
        Quantisation {
            ground_z: -1.5,
            // 94 % of a KITTI scan's points lie within 40 m (docs/DESIGN.md, stage 7), and stereo depth is useful
            // to 30–50 m: the same crop for both branches keeps them comparable.
            radius: 40.0,
            steps: [1.0, 0.3, 0.2],
            submap_elevation_deg: Some(HDL64_ELEVATION_DEG),
        }
    }
}

impl Quantisation {
    /// [`Quantisation::preprocess`] for one branch: a submap is also cropped to the map
    /// LiDAR's vertical field of view (`submap_elevation_deg`).
    pub fn preprocess_for(&self, cloud: &PointCloud, branch: crate::Branch) -> Vec<[f32; 3]> {
        let mut pts = self.preprocess(cloud);
        if branch == crate::Branch::Submap
            && let Some(fov) = self.submap_elevation_deg.map(ElevationWindow::from_deg)
        {
            pts.retain(|p| fov.contains(p));
        }
        pts
    }

    /// Drops (0, 0, 0) and non-finite points, the ground and everything beyond the radius.
    pub fn preprocess(&self, cloud: &PointCloud) -> Vec<[f32; 3]> {
        let r2 = self.radius * self.radius;
        cloud
            .points
            .iter()
            .filter(|p| {
                p.iter().all(|v| v.is_finite())
                    && *p != &[0.0, 0.0, 0.0]
                    && p[2] > self.ground_z
                    && p[0] * p[0] + p[1] * p[1] <= r2
            })
            .copied()
            .collect()
    }

    /// The cylindrical cell of a point: (⌊θ/Δθ⌋, ⌊r/Δr⌋, ⌊z/Δz⌋), θ = 180 + atan2(y, x) in degrees.
    pub fn cell(&self, p: &[f32; 3]) -> [i32; 3] {
        let theta = 180.0 + p[1].atan2(p[0]).to_degrees();
        let r = (p[0] * p[0] + p[1] * p[1]).sqrt();
        [
            (theta / self.steps[0]).floor() as i32,
            (r / self.steps[1]).floor() as i32,
            (p[2] / self.steps[2]).floor() as i32,
        ]
    }

    /// One point per cell (the first one met): the cells and the points kept.
    pub fn quantise(&self, points: &[[f32; 3]]) -> (Vec<[i32; 3]>, Vec<[f32; 3]>) {
        let mut seen: FxHashMap<[i32; 3], ()> = FxHashMap::default();
        let mut cells = Vec::new();
        let mut kept = Vec::new();
        for p in points {
            let c = self.cell(p);
            if seen.insert(c, ()).is_none() {
                cells.push(c);
                kept.push(*p);
            }
        }
        (cells, kept)
    }

    /// A position in cylindrical base-voxel units (fractional) back to Cartesian metres.
    pub fn to_cartesian(&self, c: [f64; 3]) -> [f64; 3] {
        let theta_deg = c[0] * self.steps[0] as f64;
        let r = c[1] * self.steps[1] as f64;
        let z = c[2] * self.steps[2] as f64;
        let t = (theta_deg - 180.0).to_radians();
        [r * t.cos(), r * t.sin(), z]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn preprocess_drops_ground_origin_far_and_nan() {
        let q = Quantisation::default();
        let c = PointCloud::new(vec![
            [0.0, 0.0, 0.0],
            [5.0, 0.0, -1.6],
            [5.0, 0.0, -1.4],
            [50.0, 0.0, 0.0],
            [f32::NAN, 0.0, 0.0],
        ]);
        assert_eq!(q.preprocess(&c), vec![[5.0, 0.0, -1.4]]);
    }

    #[test]
    fn submaps_are_cropped_to_the_lidar_field_of_view_and_scans_are_not() {
        let q = Quantisation::default();
        // 10 m ahead: +1° is visible, a roof edge at +20° and the road at −30° are not.
        let up = 10.0 * 20f32.to_radians().tan();
        let down = -10.0 * 30f32.to_radians().tan();
        let c = PointCloud::new(vec![[10.0, 0.0, 0.17], [10.0, 0.0, up], [3.0, 0.0, down]]);
        assert_eq!(
            q.preprocess_for(&c, crate::Branch::Submap),
            vec![[10.0, 0.0, 0.17]]
        );
        assert_eq!(q.preprocess_for(&c, crate::Branch::Lidar).len(), 2);
        let open = Quantisation {
            submap_elevation_deg: None,
            ..q
        };
        assert_eq!(open.preprocess_for(&c, crate::Branch::Submap).len(), 2);
    }

    #[test]
    fn cell_centre_round_trips() {
        let q = Quantisation::default();
        for p in [[5.0f32, 3.0, 0.5], [-7.0, -2.0, -1.0], [0.3, -20.0, 2.0]] {
            let c = q.cell(&p);
            let centre = q.to_cartesian([c[0] as f64 + 0.5, c[1] as f64 + 0.5, c[2] as f64 + 0.5]);
            let r = (p[0] as f64).hypot(p[1] as f64);
            // Within one cell: half a degree of arc, half a radial and vertical step.
            let d = ((centre[0] - p[0] as f64).powi(2) + (centre[1] - p[1] as f64).powi(2)).sqrt();
            assert!(
                d < 0.15 + r * 0.5f64.to_radians() + 1e-6,
                "{p:?} → {centre:?}"
            );
            assert!((centre[2] - p[2] as f64).abs() <= 0.1 + 1e-6);
        }
        let (cells, kept) = q.quantise(&[[5.0, 0.0, 0.0], [5.01, 0.0, 0.01], [9.0, 0.0, 0.0]]);
        assert_eq!(cells.len(), 2);
        assert_eq!(kept[1], [9.0, 0.0, 0.0]);
    }
}
