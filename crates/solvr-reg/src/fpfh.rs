//! Fast Point Feature Histograms (Rusu, Blodow & Beetz, ICRA 2009), computed as Open3D does:
//! PCA normals, the (α, φ, θ) pair features binned 11 ways each into an SPFH, and the FPFH as a
//! point's SPFH plus the 1/d²-weighted mean of its neighbours' SPFHs. Neighbourhoods are Open3D's
//! "hybrid" search: at most `max_nn` nearest points within the radius.
//!
//! SPFHs are computed for every downsampled point (the neighbours of keypoints need them: with
//! uniform 1 m keypoints and a 1.5 m radius that is nearly every point), the FPFH only for the
//! keypoints. Where the time went and what replaced it (a KITTI scan, ~22.6k points after the
//! 0.3 m voxel grid): one kd-tree query per point → one uniform-grid pass (`grid`); an iterative
//! 3×3 eigen-solver per normal → the closed form (`sym3_smallest`); libm atan2 and a scalar
//! loop per neighbour pair → one vectorised pass per point (`spfh`).

use crate::Keypoints;
use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;
use rustc_hash::FxHashMap;
use serde::{Deserialize, Serialize};
use solvr_core::voxel::{voxel_centre, voxel_downsample, voxel_key};
use solvr_core::{KdTree3, PointCloud};

pub const FPFH_DIM: usize = 33;

/// Which downsampled points get a descriptor.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum KeypointMode {
    /// Every downsampled point.
    All,
    /// The point nearest each occupied cell centre of a coarser grid (m).
    Uniform { voxel: f32 },
    /// Intrinsic Shape Signatures (Zhong 2009) on the normal-radius scatter: λ₂/λ₁ < γ₂₁,
    /// λ₃/λ₂ < γ₃₂, then non-maximum suppression of λ₃ within `nms_radius`.
    Iss {
        nms_radius: f32,
        gamma21: f32,
        gamma32: f32,
    },
}

/// How the sign of a PCA normal is chosen (FPFH is sign-sensitive).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NormalOrientation {
    /// Whatever the eigen-solver returns (Open3D's default when no viewpoint is given).
    Arbitrary,
    /// n_z ≥ 0: invariant to yaw and translation, consistent on ground and roofs.
    Up,
    /// Towards a viewpoint (the sensor origin of a scan in its own frame).
    Towards([f32; 3]),
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct FpfhConfig {
    /// Voxel downsampling before anything else (m); ≤ 0 keeps the cloud as it is.
    pub voxel: f32,
    pub normal_radius: f32,
    pub normal_max_nn: usize,
    pub feature_radius: f32,
    pub feature_max_nn: usize,
    pub keypoints: KeypointMode,
    pub orientation: NormalOrientation,
}

impl Default for FpfhConfig {
    fn default() -> Self {
        Self {
            voxel: 0.3,
            normal_radius: 1.0,
            normal_max_nn: 30,
            feature_radius: 1.5,
            feature_max_nn: 100,
            keypoints: KeypointMode::Uniform { voxel: 1.0 },
            orientation: NormalOrientation::Up,
        }
    }
}

/// Unit normals (zero where the neighbourhood is degenerate) and the descending scatter
/// eigenvalues of every point, from the `max_nn` nearest points within `radius`.
pub fn estimate_normals(
    points: &[[f32; 3]],
    tree: &KdTree3,
    radius: f32,
    max_nn: usize,
    orientation: &NormalOrientation,
) -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
    points
        .par_iter()
        .map(|p| {
            let mut nb = tree.within(p, radius);
            nearest_first(&mut nb, max_nn);
            let idx: Vec<usize> = nb.iter().map(|(i, _)| *i).collect();
            normal_of(points, p, &idx, orientation)
        })
        .unzip()
}

/// Keeps the `k` nearest of an unsorted (index, distance) list, in no particular order.
fn nearest_first(nb: &mut Vec<(usize, f32)>, k: usize) {
    if nb.len() > k {
        if k == 0 {
            nb.clear();
            return;
        }
        nb.select_nth_unstable_by(k - 1, |a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
        nb.truncate(k);
    }
}

/// Descending eigenvalues of a symmetric 3×3 matrix and the unit eigenvector of the smallest,
/// in closed form: the trigonometric solution of the characteristic cubic (Smith 1961), then
/// the largest cross product of two rows of A − λ₃I. An iterative solver per point was a tenth
/// of FPFH's time. `None` when the smallest eigenvalue is (nearly) repeated and that vector is
/// ill-conditioned; the caller then runs the iterative solver.
fn sym3_smallest(a: &Matrix3<f64>) -> Option<([f64; 3], [f64; 3])> {
    let p1 = a[(0, 1)].powi(2) + a[(0, 2)].powi(2) + a[(1, 2)].powi(2);
    let q = a.trace() / 3.0;
    let p2 = (a[(0, 0)] - q).powi(2) + (a[(1, 1)] - q).powi(2) + (a[(2, 2)] - q).powi(2) + 2.0 * p1;
    let p = (p2 / 6.0).sqrt();
    if !(p > 0.0 && p.is_finite()) {
        return None;
    }
    let b = (a - Matrix3::identity() * q) / p;
    let r = (b.determinant() / 2.0).clamp(-1.0, 1.0);
    let phi = r.acos() / 3.0;
    let e1 = q + 2.0 * p * phi.cos();
    let e3 = q + 2.0 * p * (phi + 2.0 * std::f64::consts::FRAC_PI_3).cos();
    let e2 = 3.0 * q - e1 - e3;
    let m = a - Matrix3::identity() * e3;
    let rows = [
        m.row(0).transpose(),
        m.row(1).transpose(),
        m.row(2).transpose(),
    ];
    let best = [
        rows[0].cross(&rows[1]),
        rows[0].cross(&rows[2]),
        rows[1].cross(&rows[2]),
    ]
    .into_iter()
    .max_by(|x, y| x.norm_squared().total_cmp(&y.norm_squared()))?;
    // |r_i × r_j| ~ (λ₁ − λ₃)(λ₂ − λ₃): small relative to (λ₁ − λ₃)² means λ₂ ≈ λ₃.
    let scale = (e1 - e3).powi(2);
    let norm = best.norm();
    if norm.is_nan() || norm <= 1e-6 * scale {
        return None;
    }
    let v = best.normalize();
    Some(([e1, e2, e3], [v.x, v.y, v.z]))
}

fn normal_of(
    points: &[[f32; 3]],
    p: &[f32; 3],
    nb: &[usize],
    orientation: &NormalOrientation,
) -> ([f32; 3], [f32; 3]) {
    if nb.len() < 3 {
        return ([0.0; 3], [0.0; 3]);
    }
    let mut c = Vector3::<f64>::zeros();
    for &i in nb {
        c += Vector3::new(
            points[i][0] as f64,
            points[i][1] as f64,
            points[i][2] as f64,
        );
    }
    c /= nb.len() as f64;
    let mut cov = Matrix3::<f64>::zeros();
    for &i in nb {
        let d = Vector3::new(
            points[i][0] as f64,
            points[i][1] as f64,
            points[i][2] as f64,
        ) - c;
        cov += d * d.transpose();
    }
    cov /= nb.len() as f64;
    let (ev, n) = sym3_smallest(&cov).unwrap_or_else(|| {
        let eig = cov.symmetric_eigen();
        let mut order = [0usize, 1, 2];
        order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
        let n = eig.eigenvectors.column(order[2]);
        (order.map(|k| eig.eigenvalues[k]), [n[0], n[1], n[2]])
    });
    let ev = ev.map(|v| v as f32);
    let mut n = n.map(|v| v as f32);
    let flip = match orientation {
        NormalOrientation::Arbitrary => false,
        NormalOrientation::Up => n[2] < 0.0,
        NormalOrientation::Towards(v) => {
            n[0] * (v[0] - p[0]) + n[1] * (v[1] - p[1]) + n[2] * (v[2] - p[2]) < 0.0
        }
    };
    if flip {
        n = [-n[0], -n[1], -n[2]];
    }
    (n, ev)
}

/// One fixed-radius search per point (`grid`) serves both neighbourhoods: the normal's (the `normal_max_nn`
/// nearest within `normal_radius`) and the feature's (the `feature_max_nn` nearest within
/// `feature_radius`, self excluded, with squared distances).
fn normals_and_neighbourhoods(
    points: &[[f32; 3]],
    cfg: &FpfhConfig,
) -> (Vec<[f32; 3]>, Vec<[f32; 3]>, Vec<Vec<(u32, f32)>>) {
    let outer = cfg.feature_radius.max(cfg.normal_radius);
    let (nr2, fr2) = (cfg.normal_radius.powi(2), cfg.feature_radius.powi(2));
    let per_point = crate::grid::for_each_neighbourhood(points, outer, |i, all| {
        // Squared distances order the neighbours as distances do.
        // Sized up front: collecting from a filter grows the vector several times per point.
        let mut nn: Vec<(usize, f32)> = Vec::with_capacity(all.len());
        nn.extend(
            all.iter()
                .filter(|(_, d2)| *d2 <= nr2)
                .map(|&(j, d2)| (j as usize, d2)),
        );
        nearest_first(&mut nn, cfg.normal_max_nn);
        let idx: Vec<usize> = nn.iter().map(|(j, _)| *j).collect();
        let normal = normal_of(points, &points[i], &idx, &cfg.orientation);
        let mut fb: Vec<(usize, f32)> = Vec::with_capacity(all.len());
        fb.extend(
            all.iter()
                .filter(|&&(j, d2)| j as usize != i && d2 <= fr2)
                .map(|&(j, d2)| (j as usize, d2)),
        );
        nearest_first(&mut fb, cfg.feature_max_nn);
        (
            normal,
            fb.into_iter()
                .map(|(j, d2)| (j as u32, d2))
                .collect::<Vec<_>>(),
        )
    });
    let (nev, nbrs): (Vec<_>, Vec<_>) = per_point.into_iter().unzip();
    let (normals, ev) = nev.into_iter().unzip();
    (normals, ev, nbrs)
}

fn uniform_keypoints(points: &[[f32; 3]], voxel: f32) -> Vec<usize> {
    let mut best: FxHashMap<[i32; 3], (usize, f32)> = FxHashMap::default();
    let mut order = Vec::new();
    for (i, p) in points.iter().enumerate() {
        let k = voxel_key(p, voxel);
        let c = voxel_centre(&k, voxel);
        let d = (p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2);
        best.entry(k)
            .and_modify(|e| {
                if d < e.1 {
                    *e = (i, d)
                }
            })
            .or_insert_with(|| {
                order.push(k);
                (i, d)
            });
    }
    order.iter().map(|k| best[k].0).collect()
}

fn iss_keypoints(
    points: &[[f32; 3]],
    tree: &KdTree3,
    ev: &[[f32; 3]],
    nms: f32,
    g21: f32,
    g32: f32,
) -> Vec<usize> {
    let cand: Vec<bool> = ev
        .iter()
        .map(|e| e[0] > 0.0 && e[1] > 0.0 && e[2] > 0.0 && e[1] / e[0] < g21 && e[2] / e[1] < g32)
        .collect();
    (0..points.len())
        .into_par_iter()
        .filter(|&i| {
            cand[i]
                && tree.within(&points[i], nms).iter().all(|&(j, _)| {
                    j == i || !cand[j] || ev[j][2] < ev[i][2] || (ev[j][2] == ev[i][2] && j > i)
                })
        })
        .collect()
}

/// FPFH keypoints of a cloud (downsampled, normals, features), in the cloud's own frame.
pub fn fpfh_keypoints(cloud: &PointCloud, cfg: &FpfhConfig) -> Keypoints {
    let finite = cloud.finite();
    let ds = if cfg.voxel > 0.0 {
        voxel_downsample(&finite, cfg.voxel)
    } else {
        finite
    };
    let points = ds.points;
    if points.is_empty() {
        return Keypoints {
            xyz: Vec::new(),
            desc: Vec::new(),
            dim: FPFH_DIM,
            sigma: None,
        };
    }
    let (normals, ev, nbrs) = normals_and_neighbourhoods(&points, cfg);
    let keys: Vec<usize> = match &cfg.keypoints {
        KeypointMode::All => (0..points.len()).collect(),
        KeypointMode::Uniform { voxel } => uniform_keypoints(&points, *voxel),
        KeypointMode::Iss {
            nms_radius,
            gamma21,
            gamma32,
        } => iss_keypoints(
            &points,
            &KdTree3::new(&points),
            &ev,
            *nms_radius,
            *gamma21,
            *gamma32,
        ),
    };
    // Points without a normal have no meaningful histogram: they are not keypoints.
    let keys: Vec<usize> = keys
        .into_iter()
        .filter(|&i| normals[i] != [0.0; 3] && !nbrs[i].is_empty())
        .collect();
    let sp = crate::spfh::spfh(&points, &normals, &nbrs);
    let desc: Vec<f32> = keys
        .par_iter()
        .flat_map_iter(|&i| {
            let mut f = [0.0f32; FPFH_DIM];
            let mut sum = [0.0f32; 3];
            for &(j, d2) in &nbrs[i] {
                if d2 == 0.0 {
                    continue;
                }
                // One division per neighbour, not per bin.
                let w = 1.0 / d2;
                let h = &sp[j as usize];
                for k in 0..FPFH_DIM {
                    f[k] += h[k] * w;
                }
            }
            for k in 0..FPFH_DIM {
                sum[k / 11] += f[k];
            }
            for k in 0..FPFH_DIM {
                let s = sum[k / 11];
                f[k] = if s != 0.0 { f[k] * 100.0 / s } else { f[k] } + sp[i][k];
            }
            f
        })
        .collect();
    Keypoints {
        xyz: keys.iter().map(|&i| points[i]).collect(),
        desc,
        dim: FPFH_DIM,
        sigma: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use solvr_core::Iso3;

    /// A box room with a pillar, randomly sampled (a grid would make neighbour ties).
    fn scene() -> PointCloud {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut pts = Vec::new();
        for _ in 0..10_000 {
            let (u, v) = (
                rng.random_range(-5.0f32..5.0),
                rng.random_range(-5.0f32..5.0),
            );
            let h = rng.random_range(0.0f32..4.0);
            pts.push([u, v, 0.0]);
            pts.push([u, -5.0, h * 0.5]);
            pts.push([-5.0, u, h * 0.5]);
            let t = u / 5.0 * std::f32::consts::PI;
            pts.push([1.0 + 0.5 * t.cos(), 1.0 + 0.5 * t.sin(), h * 0.75]);
        }
        PointCloud::new(pts)
    }

    #[test]
    fn descriptors_are_invariant_to_rigid_motion() {
        let t = Iso3::new(
            nalgebra::Vector3::new(3.0, -2.0, 0.5),
            nalgebra::Vector3::new(0.1, 0.0, 1.1),
        );
        let view = nalgebra::Point3::new(0.3f64, 0.2, 1.7);
        let moved = t * view;
        let cfg = |v: nalgebra::Point3<f64>| FpfhConfig {
            voxel: 0.0,
            keypoints: KeypointMode::All,
            orientation: NormalOrientation::Towards([v.x as f32, v.y as f32, v.z as f32]),
            ..Default::default()
        };
        let c = scene();
        let (a, b) = (
            fpfh_keypoints(&c, &cfg(view)),
            fpfh_keypoints(&c.transformed(&t), &cfg(moved)),
        );
        assert_eq!(a.len(), b.len());
        assert!(a.len() > 30_000);
        let mut changed = 0;
        for i in 0..a.len() {
            let s: f32 = a.desc[i * 33..(i + 1) * 33].iter().sum();
            // Three histograms, each summing to 100, plus the neighbour sum of the same size: ≤ 600.
            assert!(s > 0.0 && s <= 600.0 + 1e-2, "{s}");
            let d: f32 = (0..33)
                .map(|k| (a.desc[i * 33 + k] - b.desc[i * 33 + k]).abs())
                .sum();
            changed += (d / s > 0.01) as usize;
        }
        // Only round-off at the radius boundary may change a neighbourhood.
        assert!(
            changed * 100 < a.len(),
            "{changed} of {} descriptors changed",
            a.len()
        );
    }

    #[test]
    fn closed_form_eigen_matches_the_iterative_solver() {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(6);
        let mut solved = 0;
        for t in 0..500 {
            // Scatter of a random, mostly flat neighbourhood (as on walls and ground).
            let pts: Vec<Vector3<f64>> = (0..30)
                .map(|_| {
                    let flat = if t % 5 == 0 { 1.0 } else { 0.02 };
                    Vector3::new(
                        rng.random_range(-1.0..1.0),
                        rng.random_range(-0.6..0.6),
                        flat * rng.random_range(-1.0..1.0),
                    )
                })
                .collect();
            let rot = nalgebra::Rotation3::new(Vector3::new(
                rng.random_range(-3.0..3.0),
                rng.random_range(-3.0..3.0),
                rng.random_range(-3.0..3.0),
            ));
            let c = pts
                .iter()
                .map(|p| rot * p)
                .fold(Matrix3::zeros(), |m, p| m + p * p.transpose())
                / 30.0;
            let eig = c.symmetric_eigen();
            let k = eig.eigenvalues.imin();
            let want = eig.eigenvectors.column(k);
            let mut sorted: Vec<f64> = eig.eigenvalues.iter().copied().collect();
            sorted.sort_by(|a, b| b.total_cmp(a));
            let Some((ev, n)) = sym3_smallest(&c) else {
                continue;
            };
            solved += 1;
            for i in 0..3 {
                assert!(
                    (ev[i] - sorted[i]).abs() < 1e-9 * (1.0 + sorted[0]),
                    "{t}: {ev:?} {sorted:?}"
                );
            }
            let dot = (n[0] * want[0] + n[1] * want[1] + n[2] * want[2]).abs();
            assert!(dot > 1.0 - 1e-9, "{t}: {n:?} vs {want}");
        }
        assert!(solved > 450, "{solved}");
        // Repeated smallest eigenvalue (a line) and the zero matrix: left to the iterative solver.
        assert!(sym3_smallest(&Matrix3::from_diagonal(&Vector3::new(4.0, 0.0, 0.0))).is_none());
        assert!(sym3_smallest(&Matrix3::zeros()).is_none());
    }

    #[test]
    fn keypoint_modes_and_empty_input() {
        let c = scene();
        let all = fpfh_keypoints(
            &c,
            &FpfhConfig {
                keypoints: KeypointMode::All,
                ..Default::default()
            },
        );
        let uni = fpfh_keypoints(&c, &FpfhConfig::default());
        let iss = fpfh_keypoints(
            &c,
            &FpfhConfig {
                keypoints: KeypointMode::Iss {
                    nms_radius: 1.0,
                    gamma21: 0.975,
                    gamma32: 0.975,
                },
                ..Default::default()
            },
        );
        assert!(
            uni.len() < all.len() / 3 && !uni.is_empty(),
            "{} {}",
            uni.len(),
            all.len()
        );
        assert!(iss.len() < all.len() && !iss.is_empty());
        assert!(all.is_consistent() && uni.is_consistent() && iss.is_consistent());
        assert!(fpfh_keypoints(&PointCloud::default(), &FpfhConfig::default()).is_empty());
    }
}
