//! Fast Point Feature Histograms (Rusu, Blodow & Beetz, ICRA 2009), computed as Open3D does:
//! PCA normals, the (α, φ, θ) pair features binned 11 ways each into an SPFH, and the FPFH as a
//! point's SPFH plus the 1/d²-weighted mean of its neighbours' SPFHs. Neighbourhoods are Open3D's
//! "hybrid" search: at most `max_nn` nearest points within the radius.
//!
//! SPFHs are computed for every downsampled point (the neighbours of keypoints need them), the
//! FPFH only for the keypoints.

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
    let eig = cov.symmetric_eigen();
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let ev = [
        eig.eigenvalues[order[0]] as f32,
        eig.eigenvalues[order[1]] as f32,
        eig.eigenvalues[order[2]] as f32,
    ];
    let n = eig.eigenvectors.column(order[2]);
    let mut n = [n[0] as f32, n[1] as f32, n[2] as f32];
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

/// One radius query per point serves both neighbourhoods: the normal's (the `normal_max_nn`
/// nearest within `normal_radius`) and the feature's (the `feature_max_nn` nearest within
/// `feature_radius`, self excluded, with squared distances).
fn normals_and_neighbourhoods(
    points: &[[f32; 3]],
    tree: &KdTree3,
    cfg: &FpfhConfig,
) -> (Vec<[f32; 3]>, Vec<[f32; 3]>, Vec<Vec<(u32, f32)>>) {
    let outer = cfg.feature_radius.max(cfg.normal_radius);
    let per_point: Vec<(([f32; 3], [f32; 3]), Vec<(u32, f32)>)> = points
        .par_iter()
        .enumerate()
        .map(|(i, p)| {
            let all = tree.within(p, outer);
            let mut nn: Vec<(usize, f32)> = all
                .iter()
                .copied()
                .filter(|(_, d)| *d <= cfg.normal_radius)
                .collect();
            nearest_first(&mut nn, cfg.normal_max_nn);
            let idx: Vec<usize> = nn.iter().map(|(j, _)| *j).collect();
            let normal = normal_of(points, p, &idx, &cfg.orientation);
            let mut fb: Vec<(usize, f32)> = all
                .into_iter()
                .filter(|&(j, d)| j != i && d <= cfg.feature_radius)
                .collect();
            nearest_first(&mut fb, cfg.feature_max_nn);
            (
                normal,
                fb.into_iter().map(|(j, d)| (j as u32, d * d)).collect(),
            )
        })
        .collect();
    let (nev, nbrs): (Vec<_>, Vec<_>) = per_point.into_iter().unzip();
    let (normals, ev) = nev.into_iter().unzip();
    (normals, ev, nbrs)
}

/// Open3D's pair feature (α, φ, θ) of a point pair with normals; `None` when undefined.
#[inline]
fn pair_features(p1: &[f32; 3], n1: &[f32; 3], p2: &[f32; 3], n2: &[f32; 3]) -> Option<[f32; 3]> {
    let mut d = [p2[0] - p1[0], p2[1] - p1[1], p2[2] - p1[2]];
    let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    if len == 0.0 {
        return None;
    }
    let dot = |a: &[f32; 3], b: &[f32; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let cross = |a: &[f32; 3], b: &[f32; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let a1 = dot(n1, &d) / len;
    let a2 = dot(n2, &d) / len;
    // The source of the Darboux frame is the point whose normal is more parallel to the line
    // (acos(|a1|) > acos(|a2|) ⇔ |a1| < |a2|).
    let (u, n2c, theta) = if a1.abs() < a2.abs() {
        d = [-d[0], -d[1], -d[2]];
        (*n2, *n1, -a2)
    } else {
        (*n1, *n2, a1)
    };
    let mut v = cross(&d, &u);
    let vn = dot(&v, &v).sqrt();
    if vn == 0.0 {
        return None;
    }
    v = [v[0] / vn, v[1] / vn, v[2] / vn];
    let w = cross(&u, &v);
    let phi = dot(&v, &n2c);
    let alpha = dot(&w, &n2c).atan2(dot(&u, &n2c));
    Some([alpha, phi, theta])
}

#[inline]
fn bin(x: f32) -> usize {
    ((11.0 * x).floor().max(0.0) as usize).min(10)
}

fn spfh(
    points: &[[f32; 3]],
    normals: &[[f32; 3]],
    nbrs: &[Vec<(u32, f32)>],
) -> Vec<[f32; FPFH_DIM]> {
    (0..points.len())
        .into_par_iter()
        .map(|i| {
            let mut h = [0.0f32; FPFH_DIM];
            let nb = &nbrs[i];
            if nb.is_empty() || normals[i] == [0.0; 3] {
                return h;
            }
            let inc = 100.0 / nb.len() as f32;
            for &(j, _) in nb {
                let j = j as usize;
                if normals[j] == [0.0; 3] {
                    continue;
                }
                let Some([alpha, phi, theta]) =
                    pair_features(&points[i], &normals[i], &points[j], &normals[j])
                else {
                    continue;
                };
                h[bin((alpha + std::f32::consts::PI) / std::f32::consts::TAU)] += inc;
                h[11 + bin((phi + 1.0) * 0.5)] += inc;
                h[22 + bin((theta + 1.0) * 0.5)] += inc;
            }
            h
        })
        .collect()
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
    let tree = KdTree3::new(&points);
    let (normals, ev, nbrs) = normals_and_neighbourhoods(&points, &tree, cfg);
    let keys: Vec<usize> = match &cfg.keypoints {
        KeypointMode::All => (0..points.len()).collect(),
        KeypointMode::Uniform { voxel } => uniform_keypoints(&points, *voxel),
        KeypointMode::Iss {
            nms_radius,
            gamma21,
            gamma32,
        } => iss_keypoints(&points, &tree, &ev, *nms_radius, *gamma21, *gamma32),
    };
    // Points without a normal have no meaningful histogram: they are not keypoints.
    let keys: Vec<usize> = keys
        .into_iter()
        .filter(|&i| normals[i] != [0.0; 3] && !nbrs[i].is_empty())
        .collect();
    let sp = spfh(&points, &normals, &nbrs);
    let desc: Vec<f32> = keys
        .par_iter()
        .flat_map_iter(|&i| {
            let mut f = [0.0f32; FPFH_DIM];
            let mut sum = [0.0f32; 3];
            for &(j, d2) in &nbrs[i] {
                if d2 == 0.0 {
                    continue;
                }
                let h = &sp[j as usize];
                for k in 0..FPFH_DIM {
                    let v = h[k] / d2;
                    sum[k / 11] += v;
                    f[k] += v;
                }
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
