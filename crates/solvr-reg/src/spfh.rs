//! Simplified point feature histograms (the SPFH half of FPFH, Rusu et al. 2009), as Open3D
//! computes them: for each neighbour the pair feature (α, φ, θ) in the Darboux frame of the
//! point whose normal is more parallel to the line between them, each binned 11 ways.
//!
//! SPFH is most of FPFH's time (~100 neighbours for each of ~22k points per scan), so the pair
//! features of one point's neighbours are computed as one branch-free loop over
//! structure-of-arrays copies (choices as selects, atan2 as an inlined polynomial), compiled for
//! AVX-512 or AVX2 + FMA when the CPU has them; only the histogram increments stay scalar.

use crate::consistency::Isa;
use crate::fpfh::FPFH_DIM;
use rayon::prelude::*;

/// atan2 within ~2e-7 rad (Abramowitz & Stegun 4.4.49 on [0, 1], then the octant), branch-free
/// so that it vectorises; libm's atan2f is a call per neighbour pair. Signed zeros and the axes
/// give what `f32::atan2` gives. A bin edge can only move for angles within that error of it.
#[inline(always)]
pub(crate) fn atan2_fast(y: f32, x: f32) -> f32 {
    use std::f32::consts::{FRAC_PI_2, PI};
    let (ax, ay) = (x.abs(), y.abs());
    let (lo, hi) = (ax.min(ay), ax.max(ay));
    let a = if hi > 0.0 { lo / hi } else { 0.0 };
    let s = a * a;
    let p = -0.333_331_45
        + s * (0.199_935_51
            + s * (-0.142_089
                + s * (0.106_562_64
                    + s * (-0.075_289_64
                        + s * (0.042_909_614 + s * (-0.016_165_737 + s * 0.002_866_225_7))))));
    let r = a + a * s * p;
    let r = if ay > ax { FRAC_PI_2 - r } else { r };
    let r = if x.is_sign_negative() { PI - r } else { r };
    r.copysign(y)
}

/// floor(11·x) clamped to 0..=10; the float-to-int cast truncates, which is floor for the
/// non-negative values that reach it (and avoids a libm floorf call).
#[inline(always)]
fn bin(x: f32) -> usize {
    ((11.0 * x).max(0.0) as usize).min(10)
}

/// One point's neighbours as arrays, and their pair features.
#[derive(Default)]
struct Scratch {
    p: [Vec<f32>; 3],
    n: [Vec<f32>; 3],
    alpha: Vec<f32>,
    phi: Vec<f32>,
    theta: Vec<f32>,
    valid: Vec<bool>,
}

impl Scratch {
    fn fill(&mut self, points: &[[f32; 3]], normals: &[[f32; 3]], nb: &[(u32, f32)]) {
        let len = nb.len();
        for v in self.p.iter_mut().chain(self.n.iter_mut()) {
            v.clear();
        }
        for &(j, _) in nb {
            let (p, n) = (points[j as usize], normals[j as usize]);
            for k in 0..3 {
                self.p[k].push(p[k]);
                self.n[k].push(n[k]);
            }
        }
        for v in [&mut self.alpha, &mut self.phi, &mut self.theta] {
            v.resize(len, 0.0);
        }
        self.valid.resize(len, false);
    }
}

/// Pair features of (p1, n1) with every neighbour in `sc`, written to sc.alpha/phi/theta; valid
/// is false where the feature is undefined (coincident points, a line parallel to the source
/// normal, a neighbour without a normal).
#[inline(always)]
fn features_generic(p1: [f32; 3], n1: [f32; 3], sc: &mut Scratch) {
    let len = sc.alpha.len();
    let [px, py, pz] = &sc.p;
    let [nx, ny, nz] = &sc.n;
    let (px, py, pz, nx, ny, nz) = (
        &px[..len],
        &py[..len],
        &pz[..len],
        &nx[..len],
        &ny[..len],
        &nz[..len],
    );
    let (alpha, phi, theta, valid) = (
        &mut sc.alpha[..len],
        &mut sc.phi[..len],
        &mut sc.theta[..len],
        &mut sc.valid[..len],
    );
    for k in 0..len {
        let (dx, dy, dz) = (px[k] - p1[0], py[k] - p1[1], pz[k] - p1[2]);
        let (mx, my, mz) = (nx[k], ny[k], nz[k]);
        let l2 = dx * dx + dy * dy + dz * dz;
        let inv = 1.0 / l2.sqrt();
        let a1 = (n1[0] * dx + n1[1] * dy + n1[2] * dz) * inv;
        let a2 = (mx * dx + my * dy + mz * dz) * inv;
        // The frame's source is the point whose normal is more parallel to the line.
        let swap = a1.abs() < a2.abs();
        let sgn = if swap { -1.0 } else { 1.0 };
        let (ux, uy, uz) = if swap {
            (mx, my, mz)
        } else {
            (n1[0], n1[1], n1[2])
        };
        let (cx, cy, cz) = if swap {
            (n1[0], n1[1], n1[2])
        } else {
            (mx, my, mz)
        };
        let th = if swap { -a2 } else { a1 };
        let (ex, ey, ez) = (sgn * dx, sgn * dy, sgn * dz);
        let (vx, vy, vz) = (ey * uz - ez * uy, ez * ux - ex * uz, ex * uy - ey * ux);
        let vn2 = vx * vx + vy * vy + vz * vz;
        let iv = 1.0 / vn2.sqrt();
        let (vx, vy, vz) = (vx * iv, vy * iv, vz * iv);
        let (wx, wy, wz) = (uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx);
        phi[k] = vx * cx + vy * cy + vz * cz;
        alpha[k] = atan2_fast(wx * cx + wy * cy + wz * cz, ux * cx + uy * cy + uz * cz);
        theta[k] = th;
        valid[k] = l2 > 0.0 && vn2 > 0.0 && (mx != 0.0 || my != 0.0 || mz != 0.0);
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn features_avx2(p1: [f32; 3], n1: [f32; 3], sc: &mut Scratch) {
    features_generic(p1, n1, sc)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn features_avx512(p1: [f32; 3], n1: [f32; 3], sc: &mut Scratch) {
    features_generic(p1, n1, sc)
}

fn features(isa: Isa, p1: [f32; 3], n1: [f32; 3], sc: &mut Scratch) {
    match isa {
        // SAFETY: the variants are only constructed after detecting the features.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => unsafe { features_avx512(p1, n1, sc) },
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => unsafe { features_avx2(p1, n1, sc) },
        Isa::Scalar => features_generic(p1, n1, sc),
    }
}

/// The SPFH of every point from its feature neighbourhood (index, squared distance). Points
/// without a normal or neighbours get an all-zero histogram.
pub(crate) fn spfh(
    points: &[[f32; 3]],
    normals: &[[f32; 3]],
    nbrs: &[Vec<(u32, f32)>],
) -> Vec<[f32; FPFH_DIM]> {
    let isa = Isa::detect();
    (0..points.len())
        .into_par_iter()
        .map_init(Scratch::default, |sc, i| {
            let mut h = [0.0f32; FPFH_DIM];
            let nb = &nbrs[i];
            if nb.is_empty() || normals[i] == [0.0; 3] {
                return h;
            }
            sc.fill(points, normals, nb);
            features(isa, points[i], normals[i], sc);
            let inc = 100.0 / nb.len() as f32;
            let inv_tau = 1.0 / std::f32::consts::TAU;
            for k in 0..nb.len() {
                if !sc.valid[k] {
                    continue;
                }
                h[bin((sc.alpha[k] + std::f32::consts::PI) * inv_tau)] += inc;
                h[11 + bin((sc.phi[k] + 1.0) * 0.5)] += inc;
                h[22 + bin((sc.theta[k] + 1.0) * 0.5)] += inc;
            }
            h
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};

    /// The per-pair reference: Open3D's ComputePairFeatures, with f32::atan2.
    fn reference(p1: &[f32; 3], n1: &[f32; 3], p2: &[f32; 3], n2: &[f32; 3]) -> Option<[f32; 3]> {
        let mut d = [p2[0] - p1[0], p2[1] - p1[1], p2[2] - p1[2]];
        let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        if len == 0.0 || *n2 == [0.0; 3] {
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
        let (a1, a2) = (dot(n1, &d) / len, dot(n2, &d) / len);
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
        Some([dot(&w, &n2c).atan2(dot(&u, &n2c)), dot(&v, &n2c), theta])
    }

    #[test]
    fn batched_features_match_the_pairwise_reference_on_every_isa() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(12);
        let unit = |rng: &mut rand_chacha::ChaCha8Rng| {
            let v: [f32; 3] = std::array::from_fn(|_| rng.random_range(-1.0f32..1.0));
            let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            [v[0] / l, v[1] / l, v[2] / l]
        };
        let mut points: Vec<[f32; 3]> = (0..61)
            .map(|_| std::array::from_fn(|_| rng.random_range(-1.0f32..1.0)))
            .collect();
        let mut normals: Vec<[f32; 3]> = (0..61).map(|_| unit(&mut rng)).collect();
        points[5] = points[0]; // coincident: undefined
        normals[6] = [0.0; 3]; // no normal: undefined
        points[7] = [points[0][0], points[0][1], points[0][2] + 0.5];
        normals[0] = [0.0, 0.0, 1.0]; // line parallel to both normals: undefined
        normals[7] = [0.0, 0.0, 1.0];
        let nb: Vec<(u32, f32)> = (1..61).map(|j| (j as u32, 0.0)).collect();
        let mut isas = vec![Isa::Scalar, Isa::detect()];
        isas.dedup();
        for isa in isas {
            let mut sc = Scratch::default();
            sc.fill(&points, &normals, &nb);
            features(isa, points[0], normals[0], &mut sc);
            for (k, &(j, _)) in nb.iter().enumerate() {
                let j = j as usize;
                match reference(&points[0], &normals[0], &points[j], &normals[j]) {
                    None => assert!(!sc.valid[k], "{isa:?} {j}"),
                    Some([a, p, t]) => {
                        assert!(sc.valid[k], "{isa:?} {j}");
                        for (x, y) in [(sc.alpha[k], a), (sc.phi[k], p), (sc.theta[k], t)] {
                            assert!((x - y).abs() < 1e-5, "{isa:?} {j}: {x} vs {y}");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn fast_atan2_matches_std() {
        let mut worst = 0.0f32;
        for i in -200..=200 {
            for j in -200..=200 {
                let (y, x) = (i as f32 * 0.013, j as f32 * 0.0171);
                let (a, b) = (atan2_fast(y, x), y.atan2(x));
                worst = worst.max((a - b).abs());
            }
        }
        assert!(worst < 1e-6, "{worst}");
        for (y, x) in [
            (0.0f32, 0.0f32),
            (0.0, -1.0),
            (-0.0, -1.0),
            (1.0, 0.0),
            (-1.0, 0.0),
            (3.0, -3.0),
        ] {
            assert!((atan2_fast(y, x) - y.atan2(x)).abs() < 1e-6, "{y} {x}");
        }
    }
}
