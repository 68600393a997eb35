//! Weighted Kabsch: the rigid transform minimising Σ wᵢ ‖R pᵢ + t − qᵢ‖², by SVD of the weighted
//! cross-covariance with the reflection guard (det R = +1).

use nalgebra::{Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use solvr_core::{Error, Iso3, Result};

/// λ₂/λ₁ of the source scatter below this is a line: the rotation about it is undetermined.
/// f32 round-off on exactly collinear input stays near 1e-14, real thin structures far above.
const COLLINEAR_RATIO: f64 = 1e-10;
/// Largest scatter eigenvalue (m²) below this means all points coincide.
const IDENTICAL_M2: f64 = 1e-12;

/// `target_from_source` from paired points. `weights` (one per pair, ≥ 0) defaults to all ones;
/// pairs with zero weight do not count. Errors (never NaN) on unequal lengths, fewer than three
/// weighted pairs, non-finite input, or collinear / coincident points.
pub fn weighted_kabsch(
    src: &[[f32; 3]],
    dst: &[[f32; 3]],
    weights: Option<&[f64]>,
) -> Result<Iso3> {
    if src.len() != dst.len() || weights.is_some_and(|w| w.len() != src.len()) {
        return Err(Error::invalid(format!(
            "kabsch: {} source points, {} target points and {} weights (they must be equal)",
            src.len(),
            dst.len(),
            weights.map_or(src.len(), |w| w.len())
        )));
    }
    let w = |i: usize| weights.map_or(1.0, |w| w[i]);
    solve((0..src.len()).map(|i| (src[i], dst[i], w(i))), true)
}

/// The same fit over the pairs `idx` of `src`/`dst` (RANSAC's inlier refits).
pub fn kabsch_indexed(src: &[[f32; 3]], dst: &[[f32; 3]], idx: &[usize]) -> Result<Iso3> {
    solve(idx.iter().map(|&i| (src[i], dst[i], 1.0)), true)
}

/// RANSAC's minimal-sample fit: the caller has already refused collinear samples, so the
/// scatter eigen-decompositions (most of the cost of a 3-point solve) are skipped.
pub(crate) fn kabsch_sample(src: &[[f32; 3]], dst: &[[f32; 3]], idx: &[usize]) -> Result<Iso3> {
    solve(idx.iter().map(|&i| (src[i], dst[i], 1.0)), false)
}

fn v(p: &[f32; 3]) -> Vector3<f64> {
    Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)
}

fn solve(
    pairs: impl Iterator<Item = ([f32; 3], [f32; 3], f64)> + Clone,
    checks: bool,
) -> Result<Iso3> {
    let (mut wsum, mut n) = (0.0, 0usize);
    let (mut cp, mut cq) = (Vector3::zeros(), Vector3::zeros());
    for (p, q, w) in pairs.clone() {
        if !(w.is_finite() && w >= 0.0 && p.iter().chain(&q).all(|x| x.is_finite())) {
            return Err(Error::invalid(
                "kabsch: non-finite point or negative weight",
            ));
        }
        if w > 0.0 {
            wsum += w;
            n += 1;
            cp += w * v(&p);
            cq += w * v(&q);
        }
    }
    if n < 3 {
        return Err(Error::invalid(format!(
            "kabsch: {n} correspondences with positive weight, at least 3 are needed"
        )));
    }
    cp /= wsum;
    cq /= wsum;
    let (mut h, mut spp, mut sqq) = (Matrix3::zeros(), Matrix3::zeros(), Matrix3::zeros());
    for (p, q, w) in pairs {
        if w > 0.0 {
            let (a, b) = (v(&p) - cp, v(&q) - cq);
            h += w * a * b.transpose();
            spp += w * a * a.transpose();
            sqq += w * b * b.transpose();
        }
    }
    for (scatter, which) in [(spp, "source"), (sqq, "target")]
        .into_iter()
        .filter(|_| checks)
    {
        let mut ev = scatter.symmetric_eigenvalues();
        ev.as_mut_slice().sort_by(|a, b| b.total_cmp(a));
        if ev[0] / wsum <= IDENTICAL_M2 {
            return Err(Error::invalid(format!(
                "kabsch: all {which} points coincide"
            )));
        }
        if ev[1] <= COLLINEAR_RATIO * ev[0] {
            return Err(Error::invalid(format!(
                "kabsch: the {which} points are collinear"
            )));
        }
    }
    let svd = h.svd(true, true);
    let (u, v_t) = match (svd.u, svd.v_t) {
        (Some(u), Some(v_t)) => (u, v_t),
        _ => return Err(Error::invalid("kabsch: SVD failed")),
    };
    // Reflection guard: flip the axis of the smallest singular value if V·Uᵀ is a reflection.
    let d = (v_t.transpose() * u.transpose()).determinant().signum();
    let r = v_t.transpose() * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * u.transpose();
    let t = cq - r * cp;
    if !r.iter().chain(t.iter()).all(|x| x.is_finite()) {
        return Err(Error::invalid("kabsch: non-finite solution"));
    }
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    Ok(Iso3::from_parts(Translation3::from(t), rot))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix4, Point3};
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn apply(t: &Iso3, p: &[f32; 3]) -> [f32; 3] {
        let q = t * Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
        [q.x as f32, q.y as f32, q.z as f32]
    }

    fn cost(t: &Iso3, src: &[[f32; 3]], dst: &[[f32; 3]], w: &[f64]) -> f64 {
        src.iter()
            .zip(dst)
            .zip(w)
            .map(|((p, q), w)| w * (v(&apply(t, p)) - v(q)).norm_squared())
            .sum()
    }

    /// Horn's closed form (unit quaternion = leading eigenvector of a 4×4 matrix): an independent
    /// reference for the SVD route.
    fn horn(src: &[[f32; 3]], dst: &[[f32; 3]], w: &[f64]) -> Iso3 {
        let ws: f64 = w.iter().sum();
        let cp = src
            .iter()
            .zip(w)
            .map(|(p, w)| *w * v(p))
            .sum::<Vector3<f64>>()
            / ws;
        let cq = dst
            .iter()
            .zip(w)
            .map(|(q, w)| *w * v(q))
            .sum::<Vector3<f64>>()
            / ws;
        let mut s = Matrix3::zeros();
        for ((p, q), w) in src.iter().zip(dst).zip(w) {
            s += *w * (v(p) - cp) * (v(q) - cq).transpose();
        }
        let n = Matrix4::new(
            s[(0, 0)] + s[(1, 1)] + s[(2, 2)],
            s[(1, 2)] - s[(2, 1)],
            s[(2, 0)] - s[(0, 2)],
            s[(0, 1)] - s[(1, 0)],
            s[(1, 2)] - s[(2, 1)],
            s[(0, 0)] - s[(1, 1)] - s[(2, 2)],
            s[(0, 1)] + s[(1, 0)],
            s[(2, 0)] + s[(0, 2)],
            s[(2, 0)] - s[(0, 2)],
            s[(0, 1)] + s[(1, 0)],
            -s[(0, 0)] + s[(1, 1)] - s[(2, 2)],
            s[(1, 2)] + s[(2, 1)],
            s[(0, 1)] - s[(1, 0)],
            s[(2, 0)] + s[(0, 2)],
            s[(1, 2)] + s[(2, 1)],
            -s[(0, 0)] - s[(1, 1)] + s[(2, 2)],
        );
        let eig = n.symmetric_eigen();
        let k = eig.eigenvalues.imax();
        let e = eig.eigenvectors.column(k);
        let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(e[0], e[1], e[2], e[3]));
        Iso3::from_parts(Translation3::from(cq - q * cp), q)
    }

    #[test]
    fn matches_horn_and_is_a_minimum() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for trial in 0..20 {
            let gt = Iso3::new(
                Vector3::from_fn(|_, _| rng.random_range(-20.0..20.0)),
                Vector3::from_fn(|_, _| rng.random_range(-3.0..3.0)),
            );
            let n = 5 + trial * 3;
            let src: Vec<[f32; 3]> = (0..n)
                .map(|_| std::array::from_fn(|_| rng.random_range(-10.0f32..10.0)))
                .collect();
            let dst: Vec<[f32; 3]> = src
                .iter()
                .map(|p| {
                    let q = apply(&gt, p);
                    std::array::from_fn(|k| q[k] + rng.random_range(-0.3f32..0.3))
                })
                .collect();
            let w: Vec<f64> = (0..n).map(|_| rng.random_range(0.1..2.0)).collect();
            let est = weighted_kabsch(&src, &dst, Some(&w)).unwrap();
            let reference = horn(&src, &dst, &w);
            assert!(
                crate::metrics::rre_deg(&est, &reference) < 1e-5,
                "trial {trial}"
            );
            assert!(
                crate::metrics::rte(&est, &reference) < 1e-5,
                "trial {trial}"
            );
            // Brute force: no nearby transform has a lower weighted cost.
            let c0 = cost(&est, &src, &dst, &w);
            for _ in 0..200 {
                let d = Iso3::new(
                    Vector3::from_fn(|_, _| rng.random_range(-0.01..0.01)),
                    Vector3::from_fn(|_, _| rng.random_range(-0.002..0.002)),
                );
                assert!(cost(&(d * est), &src, &dst, &w) >= c0 - 1e-6 * c0.max(1.0));
            }
        }
    }

    #[test]
    fn reflection_guard() {
        // Planar points mirrored in z: the unguarded solution is a reflection, the guarded one a rotation.
        let src = [
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 2.0, 0.0],
            [1.0, 1.0, 0.1],
        ];
        let dst: Vec<[f32; 3]> = src.iter().map(|p| [p[0], p[1], -p[2]]).collect();
        let est = weighted_kabsch(&src, &dst, None).unwrap();
        let r = est.rotation.to_rotation_matrix().into_inner();
        assert!((r.determinant() - 1.0).abs() < 1e-9);
    }

    #[test]
    fn degenerate_input_is_an_error() {
        let line = [
            [0.0, 0.0, 0.0],
            [1.0, 1.0, 1.0],
            [2.0, 2.0, 2.0],
            [3.5, 3.5, 3.5],
        ];
        let e = weighted_kabsch(&line, &line, None).unwrap_err().to_string();
        assert!(e.contains("collinear"), "{e}");
        let same = [[1.0, 2.0, 3.0]; 5];
        assert!(
            weighted_kabsch(&same, &same, None)
                .unwrap_err()
                .to_string()
                .contains("coincide")
        );
        let two = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]];
        assert!(weighted_kabsch(&two, &two, None).is_err());
        let tri = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        assert!(weighted_kabsch(&tri, &tri[..2], None).is_err());
        let nan = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, f32::NAN, 0.0]];
        assert!(weighted_kabsch(&nan, &tri, None).is_err());
        assert!(weighted_kabsch(&tri, &tri, Some(&[1.0, 1.0, 0.0])).is_err());
        assert!(weighted_kabsch(&tri, &tri, Some(&[1.0, f64::NAN, 1.0])).is_err());
        assert!(weighted_kabsch(&tri, &tri, None).is_ok());
    }
}
