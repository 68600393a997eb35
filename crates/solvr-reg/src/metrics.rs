//! Registration metrics of docs/DESIGN.md, stage 5, shared by the benchmarks, the evaluation and the CLI.

use solvr_core::Iso3;

/// Largest rotation error of a successful registration, degrees.
pub const SUCCESS_RRE_DEG: f64 = 5.0;
/// Largest translation error of a successful registration, metres.
pub const SUCCESS_RTE: f64 = 2.0;

/// Relative rotation error in degrees: arccos(clamp((tr(R_gtᵀ R) − 1)/2)), never NaN.
pub fn rre_deg(est: &Iso3, gt: &Iso3) -> f64 {
    solvr_core::se3::rre_deg(
        est.rotation.to_rotation_matrix().matrix(),
        gt.rotation.to_rotation_matrix().matrix(),
    )
}

/// Relative translation error ‖t − t_gt‖ in metres.
pub fn rte(est: &Iso3, gt: &Iso3) -> f64 {
    solvr_core::se3::rte(&est.translation.vector, &gt.translation.vector)
}

/// RRE ≤ 5° and RTE ≤ 2 m.
pub fn success(est: &Iso3, gt: &Iso3) -> bool {
    rre_deg(est, gt) <= SUCCESS_RRE_DEG && rte(est, gt) <= SUCCESS_RTE
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::Vector3;

    #[test]
    fn known_cases() {
        let gt = Iso3::new(Vector3::new(1.0, 2.0, 3.0), Vector3::new(0.0, 0.0, 0.3));
        assert!(rre_deg(&gt, &gt) < 1e-5);
        assert_eq!(rte(&gt, &gt), 0.0);
        // 4° more yaw and 1.5 m off along x: still a success; 6° is not.
        let off = Iso3::new(
            Vector3::new(2.5, 2.0, 3.0),
            Vector3::new(0.0, 0.0, 0.3 + 4f64.to_radians()),
        );
        assert_relative_eq!(rre_deg(&off, &gt), 4.0, epsilon = 1e-9);
        assert_relative_eq!(rte(&off, &gt), 1.5, epsilon = 1e-12);
        assert!(success(&off, &gt));
        let bad = Iso3::new(
            Vector3::new(1.0, 2.0, 3.0),
            Vector3::new(6f64.to_radians(), 0.0, 0.3),
        );
        assert!(!success(&bad, &gt));
        let far = Iso3::new(Vector3::new(1.0, 4.1, 3.0), Vector3::new(0.0, 0.0, 0.3));
        assert!(!success(&far, &gt));
        // A half turn is 180°, not NaN, even with round-off beyond the arccos domain.
        let flip = Iso3::new(
            Vector3::zeros(),
            Vector3::new(0.0, 0.0, std::f64::consts::PI),
        );
        assert_relative_eq!(rre_deg(&flip, &Iso3::identity()), 180.0, epsilon = 1e-6);
    }
}
