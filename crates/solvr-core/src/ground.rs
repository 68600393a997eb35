//! Distances in the ground plane: place recognition's "within 5 m" ignores height (docs/DESIGN.md, stage 6), in
//! the evaluation and in the trainer's validation alike, so both call this one definition.

use crate::Iso3;
use nalgebra::Vector3;

/// Positions of queries and map scans, with the world's vertical for ground-plane distances.
///
/// The world frame differs by dataset (KITTI odometry: cam0 of frame 0, y down; KITTI raw and the
/// simulator: z up), so the vertical is taken as the mean LiDAR z axis of the map poses: the LiDAR
/// is mounted level, whatever the world convention.
#[derive(Clone, Debug)]
pub struct Geometry {
    pub up: Vector3<f64>,
    pub query_xyz: Vec<Vector3<f64>>,
    pub db_xyz: Vec<Vector3<f64>>,
}

impl Geometry {
    pub fn new(world_from_query: &[Iso3], world_from_db: &[Iso3]) -> Self {
        let sum: Vector3<f64> = world_from_db
            .iter()
            .map(|p| p.rotation * Vector3::z())
            .sum();
        let up = if sum.norm() > 1e-9 {
            sum.normalize()
        } else {
            Vector3::z()
        };
        Self {
            up,
            query_xyz: world_from_query
                .iter()
                .map(|p| p.translation.vector)
                .collect(),
            db_xyz: world_from_db.iter().map(|p| p.translation.vector).collect(),
        }
    }

    /// Distance in the ground plane between query `q` and map scan `j`.
    pub fn distance(&self, q: usize, j: usize) -> f64 {
        let d = self.query_xyz[q] - self.db_xyz[j];
        (d - self.up * d.dot(&self.up)).norm()
    }

    /// Ground-plane coordinates of a world point (for top views): two axes orthogonal to `up`.
    pub fn ground_xy(&self, p: &Vector3<f64>) -> [f64; 2] {
        let seed = if self.up.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        };
        let e1 = (seed - self.up * seed.dot(&self.up)).normalize();
        let e2 = self.up.cross(&e1);
        [p.dot(&e1), p.dot(&e2)]
    }

    /// Map scans within `radius_m` of query `q`.
    pub fn within(&self, q: usize, radius_m: f64) -> Vec<usize> {
        (0..self.db_xyz.len())
            .filter(|&j| self.distance(q, j) <= radius_m)
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn height_does_not_count_and_the_vertical_follows_the_lidar() {
        // A z-up world (the simulator, KITTI raw): 3 m apart on the ground, 10 m in height.
        let g = Geometry::new(
            &[Iso3::translation(0.0, 0.0, 10.0)],
            &[Iso3::translation(3.0, 0.0, 0.0)],
        );
        assert!((g.distance(0, 0) - 3.0).abs() < 1e-12);
        // KITTI odometry's camera world (y down): a level LiDAR's z axis is the world's −y.
        let r = nalgebra::UnitQuaternion::from_axis_angle(
            &Vector3::x_axis(),
            std::f64::consts::FRAC_PI_2,
        );
        let db = Iso3::from_parts(Vector3::new(3.0, 0.0, 0.0).into(), r);
        let g = Geometry::new(&[Iso3::translation(0.0, 7.0, 0.0)], &[db]);
        assert!(
            (g.distance(0, 0) - 3.0).abs() < 1e-9,
            "{}",
            g.distance(0, 0)
        );
        assert_eq!(g.within(0, 3.5), vec![0]);
    }
}
