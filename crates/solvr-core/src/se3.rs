//! Rigid transforms. `Iso3` is nalgebra's `Isometry3<f64>`; this module adds the checked
//! constructors that file readers need (docs/DESIGN.md, Frames: a matrix read from a file must be a rotation).

use nalgebra::{Isometry3, Matrix3, Matrix4, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::{Error, Result};

pub type Iso3 = Isometry3<f64>;

/// Tolerance on |RᵀR − I| (max abs entry) for a matrix read from a file to count as a rotation.
pub const ROTATION_TOLERANCE: f64 = 1e-3;

/// Builds a transform from a 3×4 row-major `[R | t]`, refusing a non-rotation and
/// re-orthonormalising a near-rotation (files store 6–10 significant digits).
pub fn iso_from_3x4(m: &[f64]) -> Result<Iso3> {
    if m.len() != 12 {
        return Err(Error::invalid(format!(
            "expected 12 numbers, got {}",
            m.len()
        )));
    }
    if m.iter().any(|v| !v.is_finite()) {
        return Err(Error::invalid("non-finite number in transform"));
    }
    let r = Matrix3::new(m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10]);
    let t = Vector3::new(m[3], m[7], m[11]);
    iso_from_rt(&r, &t)
}

/// Builds a transform from a 4×4 row-major matrix whose last row must be (0, 0, 0, 1).
pub fn iso_from_4x4(m: &[f64]) -> Result<Iso3> {
    if m.len() != 16 {
        return Err(Error::invalid(format!(
            "expected 16 numbers, got {}",
            m.len()
        )));
    }
    let last = [m[12], m[13], m[14], m[15]];
    if (last[0].abs() + last[1].abs() + last[2].abs() + (last[3] - 1.0).abs()) > 1e-6 {
        return Err(Error::invalid(format!(
            "last row {last:?} is not (0, 0, 0, 1)"
        )));
    }
    iso_from_3x4(&m[..12])
}

/// Checks that `r` is a rotation (|RᵀR − I| < 1e-3, det > 0) and re-orthonormalises it.
pub fn iso_from_rt(r: &Matrix3<f64>, t: &Vector3<f64>) -> Result<Iso3> {
    let rot = checked_rotation(r)?;
    Ok(Isometry3::from_parts(
        Translation3::from(*t),
        UnitQuaternion::from_rotation_matrix(&rot),
    ))
}

/// The nearest rotation to `r` (by SVD), after checking `r` is one to within the tolerance.
pub fn checked_rotation(r: &Matrix3<f64>) -> Result<Rotation3<f64>> {
    if r.iter().any(|v| !v.is_finite()) {
        return Err(Error::invalid("non-finite number in rotation"));
    }
    let err = (r.transpose() * r - Matrix3::identity()).abs().max();
    let det = r.determinant();
    if err >= ROTATION_TOLERANCE || det <= 0.0 {
        return Err(Error::invalid(format!(
            "matrix is not a rotation (|RᵀR − I| = {err:.2e}, det = {det:.4})"
        )));
    }
    // The polar factor U·Vᵀ is the nearest rotation in the Frobenius norm.
    let svd = r.svd(true, true);
    let (u, v_t) = (svd.u.expect("u requested"), svd.v_t.expect("v_t requested"));
    Ok(Rotation3::from_matrix_unchecked(u * v_t))
}

/// The 3×4 row-major `[R | t]` of a transform, as KITTI pose files store it.
pub fn iso_to_3x4(iso: &Iso3) -> [f64; 12] {
    let m = iso.to_homogeneous();
    let mut out = [0.0; 12];
    for r in 0..3 {
        for c in 0..4 {
            out[r * 4 + c] = m[(r, c)];
        }
    }
    out
}

/// The 4×4 row-major homogeneous matrix of a transform.
pub fn iso_to_4x4(iso: &Iso3) -> [f64; 16] {
    let m: Matrix4<f64> = iso.to_homogeneous();
    let mut out = [0.0; 16];
    for r in 0..4 {
        for c in 0..4 {
            out[r * 4 + c] = m[(r, c)];
        }
    }
    out
}

/// Relative rotation error in degrees, clamped so that round-off never gives NaN (docs/DESIGN.md, stage 5).
pub fn rre_deg(r_est: &Matrix3<f64>, r_gt: &Matrix3<f64>) -> f64 {
    let c = (((r_gt.transpose() * r_est).trace() - 1.0) / 2.0).clamp(-1.0, 1.0);
    c.acos().to_degrees()
}

/// Relative translation error in metres.
pub fn rte(t_est: &Vector3<f64>, t_gt: &Vector3<f64>) -> f64 {
    (t_est - t_gt).norm()
}

/// RRE (degrees) and RTE (m) of an estimated pose against another (the ground truth, or a
/// second estimate of the same pose).
pub fn pose_error(est: &Iso3, gt: &Iso3) -> (f64, f64) {
    let rre = rre_deg(
        est.rotation.to_rotation_matrix().matrix(),
        gt.rotation.to_rotation_matrix().matrix(),
    );
    (rre, rte(&est.translation.vector, &gt.translation.vector))
}

/// Yaw (rotation about z) of an isometry, in radians.
pub fn yaw(iso: &Iso3) -> f64 {
    let r = iso.rotation.to_rotation_matrix();
    r[(1, 0)].atan2(r[(0, 0)])
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn round_trip_3x4() {
        let iso = Iso3::new(Vector3::new(1.0, -2.0, 3.0), Vector3::new(0.1, 0.2, -0.3));
        let back = iso_from_3x4(&iso_to_3x4(&iso)).unwrap();
        assert_relative_eq!(iso.to_homogeneous(), back.to_homogeneous(), epsilon = 1e-12);
    }

    #[test]
    fn refuses_non_rotation() {
        let mut m = iso_to_3x4(&Iso3::identity());
        m[0] = 1.1;
        let e = iso_from_3x4(&m).unwrap_err().to_string();
        assert!(e.contains("not a rotation"), "{e}");
        // A reflection is orthogonal but has det −1.
        let refl = [-1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0];
        assert!(iso_from_3x4(&refl).is_err());
    }

    #[test]
    fn reorthonormalises_near_rotation() {
        let mut m = iso_to_3x4(&Iso3::rotation(Vector3::new(0.0, 0.0, 0.5)));
        m[0] += 2e-4;
        let iso = iso_from_3x4(&m).unwrap();
        let r = iso.rotation.to_rotation_matrix().into_inner();
        assert!((r.transpose() * r - Matrix3::identity()).abs().max() < 1e-12);
    }

    #[test]
    fn rre_is_nan_free() {
        let r = Matrix3::identity();
        assert_eq!(rre_deg(&r, &r), 0.0);
        let r90 = Rotation3::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2);
        assert_relative_eq!(rre_deg(r90.matrix(), &r), 90.0, epsilon = 1e-9);
        assert_relative_eq!(rte(&Vector3::new(3.0, 4.0, 0.0), &Vector3::zeros()), 5.0);
    }
}
