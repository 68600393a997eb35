//! ICP refinement of a registration against the full clouds: point-to-point (closed form per
//! iteration) or point-to-plane (Gauss–Newton on the linearised plane distance).

use crate::fpfh::{NormalOrientation, estimate_normals};
use crate::kabsch::weighted_kabsch;
use nalgebra::{Matrix6, Point3, Translation3, UnitQuaternion, Vector3, Vector6};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use solvr_core::voxel::voxel_downsample;
use solvr_core::{Error, Iso3, KdTree3, PointCloud, Result};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum IcpMethod {
    PointToPoint,
    PointToPlane,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct IcpConfig {
    pub method: IcpMethod,
    /// Pairs farther apart than this (m) are ignored.
    pub max_corr_dist: f32,
    pub max_iters: usize,
    /// Stop when an iteration moves the estimate by less than this (m and rad).
    pub tol: f64,
    /// Both clouds are downsampled first (m); ≤ 0 uses them as they are.
    pub voxel: f32,
    /// Target-normal neighbourhood for point-to-plane.
    pub normal_radius: f32,
}

impl Default for IcpConfig {
    fn default() -> Self {
        Self {
            method: IcpMethod::PointToPlane,
            max_corr_dist: 1.0,
            max_iters: 30,
            tol: 1e-6,
            voxel: 0.3,
            normal_radius: 1.0,
        }
    }
}

#[derive(Clone, Debug)]
pub struct IcpResult {
    pub target_from_source: Iso3,
    /// Fraction of source points with a target point within `max_corr_dist`.
    pub fitness: f64,
    /// RMS distance of those pairs (m).
    pub rmse: f64,
    pub iters: usize,
}

fn p3(p: &[f32; 3]) -> Point3<f64> {
    Point3::new(p[0] as f64, p[1] as f64, p[2] as f64)
}

/// Refines `init` (`target_from_source`) by ICP of `source` onto `target`.
pub fn icp(
    source: &PointCloud,
    target: &PointCloud,
    init: &Iso3,
    cfg: &IcpConfig,
) -> Result<IcpResult> {
    let (src, dst) = (prepared(source, cfg), prepared(target, cfg));
    if src.len() < 3 || dst.len() < 3 {
        return Err(Error::invalid(format!(
            "icp: {} source and {} target points, at least 3 each are needed",
            src.len(),
            dst.len()
        )));
    }
    let tree = KdTree3::new(&dst);
    let normals = target_normals(&dst, &tree, cfg);
    let mut t = *init;
    let mut iters = 0;
    let (mut fitness, mut rmse) = (0.0, 0.0);
    for it in 0..cfg.max_iters.max(1) {
        iters = it + 1;
        let pairs = nearest_pairs(&src, &tree, &t, cfg.max_corr_dist);
        (fitness, rmse) = pair_fit(&pairs, src.len());
        let step = match solve(cfg.method, &src, &dst, &normals, &pairs, &t) {
            Ok(s) => s,
            Err(e) if it == 0 => return Err(Error::invalid(format!("icp: {e}"))),
            Err(_) => break,
        };
        let prev = t;
        t = match cfg.method {
            IcpMethod::PointToPoint => step,
            IcpMethod::PointToPlane => step * t,
        };
        // Composed unit quaternions drift off the unit sphere; the drift compounds without this.
        t.rotation.renormalize();
        let delta = t * prev.inverse();
        if delta.translation.vector.norm() < cfg.tol && delta.rotation.angle() < cfg.tol {
            break;
        }
    }
    Ok(IcpResult {
        target_from_source: t,
        fitness,
        rmse,
        iters,
    })
}

/// The finite points of `c`, downsampled at `cfg.voxel` when it is positive.
fn prepared(c: &PointCloud, cfg: &IcpConfig) -> Vec<[f32; 3]> {
    let f = c.finite();
    if cfg.voxel > 0.0 {
        voxel_downsample(&f, cfg.voxel).points
    } else {
        f.points
    }
}

/// The target's normals for point-to-plane (none for point-to-point).
fn target_normals(dst: &[[f32; 3]], tree: &KdTree3, cfg: &IcpConfig) -> Vec<[f32; 3]> {
    match cfg.method {
        IcpMethod::PointToPlane => {
            estimate_normals(
                dst,
                tree,
                cfg.normal_radius,
                30,
                &NormalOrientation::Arbitrary,
            )
            .0
        }
        IcpMethod::PointToPoint => Vec::new(),
    }
}

/// (source index, nearest target index, distance) of every source point moved by `t` whose
/// nearest target point is within `max_dist`.
fn nearest_pairs(
    src: &[[f32; 3]],
    tree: &KdTree3,
    t: &Iso3,
    max_dist: f32,
) -> Vec<(usize, usize, f32)> {
    let tf = t.to_homogeneous().cast::<f32>();
    src.par_iter()
        .enumerate()
        .filter_map(|(i, p)| {
            let q = tf.transform_point(&Point3::from(*p));
            let (j, d) = tree.nearest(&[q.x, q.y, q.z])?;
            (d <= max_dist).then_some((i, j, d))
        })
        .collect()
}

/// (fitness, RMSE) of `pairs` among `n_src` source points.
fn pair_fit(pairs: &[(usize, usize, f32)], n_src: usize) -> (f64, f64) {
    let fitness = pairs.len() as f64 / n_src as f64;
    let rmse = (pairs.iter().map(|p| (p.2 as f64).powi(2)).sum::<f64>()
        / pairs.len().max(1) as f64)
        .sqrt();
    (fitness, rmse)
}

/// One iteration's solve on `pairs`: point-to-point's is the new estimate itself (solved from
/// the original source points), point-to-plane's a step to compose with `t`.
fn solve(
    method: IcpMethod,
    src: &[[f32; 3]],
    dst: &[[f32; 3]],
    normals: &[[f32; 3]],
    pairs: &[(usize, usize, f32)],
    t: &Iso3,
) -> Result<Iso3> {
    match method {
        IcpMethod::PointToPoint => {
            let a: Vec<[f32; 3]> = pairs.iter().map(|&(i, _, _)| src[i]).collect();
            let b: Vec<[f32; 3]> = pairs.iter().map(|&(_, j, _)| dst[j]).collect();
            weighted_kabsch(&a, &b, None)
        }
        IcpMethod::PointToPlane => point_to_plane_step(src, dst, normals, pairs, t),
    }
}

/// One Gauss–Newton step of Σ ((R p + t − q)·n)² about the current estimate.
fn point_to_plane_step(
    src: &[[f32; 3]],
    dst: &[[f32; 3]],
    normals: &[[f32; 3]],
    pairs: &[(usize, usize, f32)],
    t: &Iso3,
) -> Result<Iso3> {
    let (mut h, mut g, mut used) = (Matrix6::<f64>::zeros(), Vector6::<f64>::zeros(), 0usize);
    for &(i, j, _) in pairs {
        let n = Vector3::new(
            normals[j][0] as f64,
            normals[j][1] as f64,
            normals[j][2] as f64,
        );
        if n.norm_squared() == 0.0 {
            continue;
        }
        let p = t * p3(&src[i]);
        let r = (p - p3(&dst[j])).dot(&n);
        let c = p.coords.cross(&n);
        let jac = Vector6::new(c.x, c.y, c.z, n.x, n.y, n.z);
        h += jac * jac.transpose();
        g += jac * r;
        used += 1;
    }
    if used < 6 {
        return Err(Error::invalid(format!(
            "{used} point-to-plane pairs, at least 6 are needed"
        )));
    }
    let x = h
        .cholesky()
        .ok_or_else(|| Error::invalid("point-to-plane system is degenerate"))?
        .solve(&(-g));
    if !x.iter().all(|v| v.is_finite()) {
        return Err(Error::invalid("point-to-plane step is not finite"));
    }
    let rot = UnitQuaternion::from_scaled_axis(Vector3::new(x[0], x[1], x[2]));
    Ok(Iso3::from_parts(Translation3::new(x[3], x[4], x[5]), rot))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::{rre_deg, rte};

    /// Floor, three walls and a bump, sampled randomly so source and target never share points.
    fn scene(seed: u64, n: usize) -> PointCloud {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut pts = Vec::new();
        for _ in 0..n {
            let (u, v) = (
                rng.random_range(-6.0f32..6.0),
                rng.random_range(-6.0f32..6.0),
            );
            let h = rng.random_range(0.0f32..4.0);
            pts.push([u, v, 0.3 * (-(u * u + v * v) / 4.0).exp()]);
            pts.push([u, -6.0, h]);
            pts.push([-6.0, u, h]);
            pts.push([u, 6.0 + 0.2 * (u * 1.5).sin(), h]);
        }
        PointCloud::new(pts)
    }

    #[test]
    fn both_variants_recover_a_small_offset() {
        let target = scene(1, 20_000);
        let gt = Iso3::new(Vector3::new(0.3, -0.2, 0.1), Vector3::new(0.0, 0.02, 0.05));
        let source = scene(2, 3_000).transformed(&gt.inverse());
        for method in [IcpMethod::PointToPoint, IcpMethod::PointToPlane] {
            let cfg = IcpConfig {
                method,
                voxel: 0.0,
                max_iters: 100,
                ..Default::default()
            };
            let r = icp(&source, &target, &Iso3::identity(), &cfg).unwrap();
            let (rre, rte) = (
                rre_deg(&r.target_from_source, &gt),
                rte(&r.target_from_source, &gt),
            );
            // Point-to-point keeps a sampling bias (nearest points are not the true ones).
            let (max_rre, max_rte) = if method == IcpMethod::PointToPlane {
                (0.05, 0.01)
            } else {
                (0.3, 0.05)
            };
            assert!(
                rre < max_rre && rte < max_rte,
                "{method:?}: {rre}° {rte} m after {} iterations",
                r.iters
            );
            assert!(r.fitness > 0.9);
        }
        assert!(
            icp(
                &PointCloud::default(),
                &target,
                &Iso3::identity(),
                &IcpConfig::default()
            )
            .is_err()
        );
    }
}
