//! verify: does a registered pose hold? A registration always returns *a* transform — spectral
//! matching and RANSAC from whatever correspondences survive, csm from the best cell overlap it
//! can find at any place — so a wrong place registers with as many "inliers" as a right one.
//! The evidence here looks only at the two clouds and the pose, never at the solver that made
//! it, so one threshold serves every registration method.
//!
//! The fit is the share of the source's structure points (non-ground, one per coarse cell) that
//! land within `radius_m` of a target structure point, counted over the source points the
//! target's sensor could have seen (a stereo submap reaches further and higher than the scan it
//! is registered to, and what the scan cannot see says nothing either way).

use serde::{Deserialize, Serialize};
use solvr_core::Iso3;
use solvr_core::kdtree::KdTree3;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct VerifyConfig {
    /// A source point fits when a target point lies this close (m) after the registration.
    pub radius_m: f32,
    /// A result is accepted (`localized`) when its fit reaches this share. 0.45 keeps 27 of the
    /// 28 correct top-1 results of simulated towns 101, 102, 201 and 202 (docs/DESIGN.md,
    /// verification); fit alone lets wrong places through at any threshold that keeps most of the
    /// correct ones, so the localiser also asks for agreement along the run.
    pub min_fit: f64,
    /// Fewer source points inside the target's footprint than this: nothing to judge, fit 0.
    pub min_points: usize,
}

/// The fit a LiDAR query's result must reach (`solvr eval --query-source lidar`) unless the
/// settings give `min_fit`. A scan sees what the map's sensor sees, so a right result fits far
/// better than a stereo submap's does (median 0.95): on the selection towns the lowest fit of
/// the 278 correct LiDAR-query results was 0.571, and at the stereo threshold results a
/// reverse lane off (fits 0.46) agreed with each other along the run (docs/DESIGN.md,
/// verification).
pub const LIDAR_QUERY_MIN_FIT: f64 = 0.55;

impl Default for VerifyConfig {
    fn default() -> Self {
        Self {
            radius_m: 1.0,
            min_fit: 0.45,
            min_points: 30,
        }
    }
}

/// What verification says of one registered pose.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Verdict {
    /// The fit, 0..1.
    pub confidence: f64,
    pub localized: bool,
}

/// What the target's sensor covers: its reach in the ground plane and its band of elevation
/// angles (2nd–98th percentile of its points', so a few stray points do not widen it). A camera
/// sees facades up to the roof where the LiDAR that made the map stops a few degrees above the
/// horizon.
struct View {
    reach: f32,
    elevation: [f32; 2],
}

impl View {
    fn of(target: &[[f32; 3]]) -> View {
        let mut angles: Vec<f32> = target.iter().map(elevation).collect();
        angles.sort_by(f32::total_cmp);
        let at = |q: f32| {
            angles
                .get(((angles.len() as f32 - 1.0) * q).round() as usize)
                .copied()
                .unwrap_or(0.0)
        };
        View {
            reach: target.iter().map(|p| p[0].hypot(p[1])).fold(0.0, f32::max),
            elevation: [at(0.02), at(0.98)],
        }
    }

    fn sees(&self, p: &[f32; 3]) -> bool {
        let e = elevation(p);
        p[0].hypot(p[1]) <= self.reach && e >= self.elevation[0] && e <= self.elevation[1]
    }
}

fn elevation(p: &[f32; 3]) -> f32 {
    p[2].atan2(p[0].hypot(p[1]))
}

/// The fit of `source` (in its own frame) moved by `target_from_source` onto `target`.
pub fn fit(
    source: &[[f32; 3]],
    target: &[[f32; 3]],
    target_from_source: &Iso3,
    cfg: &VerifyConfig,
) -> f64 {
    FitTarget::new(target, cfg).fit(source, target_from_source)
}

/// A target prepared once for the fit of many poses (its view and search tree).
pub struct FitTarget {
    view: View,
    tree: Option<KdTree3>,
    radius_m: f32,
    min_points: usize,
}

impl FitTarget {
    pub fn new(target: &[[f32; 3]], cfg: &VerifyConfig) -> Self {
        Self {
            view: View::of(target),
            tree: (!target.is_empty()).then(|| KdTree3::new(target)),
            radius_m: cfg.radius_m,
            min_points: cfg.min_points,
        }
    }

    /// [`fit`] of `source` under `target_from_source`.
    pub fn fit(&self, source: &[[f32; 3]], target_from_source: &Iso3) -> f64 {
        let m = target_from_source.to_homogeneous().cast::<f32>();
        let moved: Vec<[f32; 3]> = source
            .iter()
            .filter(|p| p.iter().all(|v| v.is_finite()))
            .map(|p| {
                let q = m.transform_point(&nalgebra::Point3::new(p[0], p[1], p[2]));
                [q.x, q.y, q.z]
            })
            .filter(|q| self.view.sees(q))
            .collect();
        let Some(tree) = &self.tree else {
            return 0.0;
        };
        if moved.len() < self.min_points.max(1) {
            return 0.0;
        }
        let fitting = tree
            .nearest_distances(&moved)
            .iter()
            .filter(|&&d| d <= self.radius_m)
            .count();
        fitting as f64 / moved.len() as f64
    }
}

/// The verdict on a registered pose.
pub fn verify(
    source: &[[f32; 3]],
    target: &[[f32; 3]],
    target_from_source: &Iso3,
    cfg: &VerifyConfig,
) -> Verdict {
    let confidence = fit(source, target, target_from_source, cfg);
    Verdict {
        confidence,
        localized: confidence >= cfg.min_fit,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};
    use solvr_core::PointCloud;

    /// A street: two facades and a few posts, 1 m apart, as structure points are.
    fn street() -> Vec<[f32; 3]> {
        let mut pts = Vec::new();
        for x in -30..30 {
            for z in 0..4 {
                pts.push([x as f32, 8.0, z as f32]);
                pts.push([x as f32, -6.0, z as f32]);
            }
            if x % 7 == 0 {
                pts.push([x as f32, 3.0, 0.0]);
            }
        }
        pts
    }

    #[test]
    fn the_true_pose_fits_and_a_wrong_one_does_not() {
        let target = street();
        let motion = Iso3::from_parts(
            Translation3::new(4.0, 1.0, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 0.3),
        );
        // The source is the target seen from `motion`: target_from_source = motion.
        let source = PointCloud::new(target.clone())
            .transformed(&motion.inverse())
            .points;
        let cfg = VerifyConfig::default();
        let right = verify(&source, &target, &motion, &cfg);
        assert!(right.confidence > 0.99 && right.localized, "{right:?}");
        // 3 m across the street: the facades miss by 3 m.
        let off = Iso3::translation(0.0, 3.0, 0.0) * motion;
        let wrong = verify(&source, &target, &off, &cfg);
        assert!(wrong.confidence < 0.2 && !wrong.localized, "{wrong:?}");
    }

    /// The fit of the target on itself with `extra` points added to the source.
    fn fit_with(extra: impl Iterator<Item = [f32; 3]>) -> f64 {
        let target = street();
        let source: Vec<[f32; 3]> = target.iter().copied().chain(extra).collect();
        fit(
            &source,
            &target,
            &Iso3::identity(),
            &VerifyConfig::default(),
        )
    }

    #[test]
    fn what_the_target_could_not_see_does_not_count() {
        // Far beyond the scan's reach: neither evidence for nor against.
        let far = fit_with((0..500).map(|k| [200.0 + k as f32, 0.0, 1.0]));
        assert!(far > 0.99, "{far}");
        // A tower above the scan's sensor's view (its points stop 3 m up).
        let high = fit_with((0..300).map(|k| [10.0, 8.0, 10.0 + 0.1 * k as f32]));
        assert!(high > 0.99, "{high}");
    }

    #[test]
    fn too_little_overlap_is_no_evidence() {
        let target = street();
        let source = vec![[0.0, 8.0, 0.0]; 5];
        let v = verify(
            &source,
            &target,
            &Iso3::identity(),
            &VerifyConfig::default(),
        );
        assert_eq!(v.confidence, 0.0);
        assert!(!v.localized);
        assert_eq!(
            fit(&source, &[], &Iso3::identity(), &VerifyConfig::default()),
            0.0
        );
    }
}
