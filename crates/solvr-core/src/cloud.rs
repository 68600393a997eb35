//! Point clouds: xyz in `f32` (sensor precision) with an optional per-point intensity.

use crate::Iso3;
use nalgebra::Point3;
use rayon::prelude::*;

#[derive(Clone, Debug, Default, PartialEq)]
pub struct PointCloud {
    pub points: Vec<[f32; 3]>,
    /// Reflectance / grey value per point, when the source has one.
    pub intensity: Option<Vec<f32>>,
}

impl PointCloud {
    pub fn new(points: Vec<[f32; 3]>) -> Self {
        Self {
            points,
            intensity: None,
        }
    }

    pub fn with_intensity(points: Vec<[f32; 3]>, intensity: Vec<f32>) -> Self {
        assert_eq!(points.len(), intensity.len(), "one intensity per point");
        Self {
            points,
            intensity: Some(intensity),
        }
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The cloud moved by `to_from_self` (so the result is expressed in frame `to`).
    pub fn transformed(&self, to_from_self: &Iso3) -> PointCloud {
        let m = to_from_self.to_homogeneous().cast::<f32>();
        let points = self
            .points
            .par_iter()
            .map(|p| {
                let q = m.transform_point(&Point3::new(p[0], p[1], p[2]));
                [q.x, q.y, q.z]
            })
            .collect();
        PointCloud {
            points,
            intensity: self.intensity.clone(),
        }
    }

    /// Keeps the points for which `keep(point)` holds (and their intensities).
    pub fn filtered(&self, keep: impl Fn(&[f32; 3]) -> bool + Sync) -> PointCloud {
        let mask: Vec<bool> = self.points.par_iter().map(&keep).collect();
        let points = self
            .points
            .iter()
            .zip(&mask)
            .filter(|(_, k)| **k)
            .map(|(p, _)| *p)
            .collect();
        let intensity = self.intensity.as_ref().map(|v| {
            v.iter()
                .zip(&mask)
                .filter(|(_, k)| **k)
                .map(|(i, _)| *i)
                .collect()
        });
        PointCloud { points, intensity }
    }

    /// Points within `radius` of the origin in the xy plane (how LiDAR-like clouds are cropped).
    pub fn cropped_xy(&self, radius: f32) -> PointCloud {
        let r2 = radius * radius;
        self.filtered(|p| p[0] * p[0] + p[1] * p[1] <= r2)
    }

    /// Drops non-finite points and points at exactly the origin (how scanners mark no return).
    pub fn finite(&self) -> PointCloud {
        self.filtered(|p| p.iter().all(|v| v.is_finite()) && *p != [0.0, 0.0, 0.0])
    }

    /// Appends another cloud; intensities are kept only when both have them.
    pub fn extend(&mut self, other: &PointCloud) {
        match (&mut self.intensity, &other.intensity) {
            (Some(a), Some(b)) => a.extend_from_slice(b),
            (Some(_), None) => self.intensity = None,
            (None, _) if self.points.is_empty() => self.intensity = other.intensity.clone(),
            _ => {}
        }
        self.points.extend_from_slice(&other.points);
    }

    /// Axis-aligned bounds `(min, max)`, or `None` for an empty cloud.
    pub fn bounds(&self) -> Option<([f32; 3], [f32; 3])> {
        let first = *self.points.first()?;
        Some(
            self.points
                .iter()
                .fold((first, first), |(mut lo, mut hi), p| {
                    for k in 0..3 {
                        lo[k] = lo[k].min(p[k]);
                        hi[k] = hi[k].max(p[k]);
                    }
                    (lo, hi)
                }),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn transform_and_filter() {
        let c = PointCloud::with_intensity(vec![[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]], vec![0.5, 0.1]);
        let t = Iso3::translation(0.0, 2.0, 0.0);
        let m = c.transformed(&t);
        assert_eq!(m.points[0], [1.0, 2.0, 0.0]);
        let f = c.finite();
        assert_eq!(f.len(), 1);
        assert_eq!(f.intensity.unwrap(), vec![0.5]);
        let r = Iso3::rotation(Vector3::new(0.0, 0.0, std::f64::consts::FRAC_PI_2));
        let q = c.transformed(&r).points[0];
        assert!((q[0]).abs() < 1e-6 && (q[1] - 1.0).abs() < 1e-6);
    }
}
