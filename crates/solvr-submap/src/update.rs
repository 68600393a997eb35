//! The per-voxel update of one integration (docs/DESIGN.md, stage 2): each voxel centre of a block is projected
//! into the depth image, compared with the measured depth along its ray, and fused with the
//! sensor model's log-odds sample. This is where an integration spends its time (several million
//! voxels per KITTI frame), so a row of 8 voxels is evaluated at once with AVX2 where the CPU
//! has it; the scalar path is the reference and gives bit-identical samples (same operations in
//! the same order, no fused multiply-add).

use crate::config::{SensorModel, SigmaSource};
use crate::occupancy::{BLOCK, Block, L_MAX, L_MIN};
use solvr_core::{Calibration, DepthImage, Iso3};

/// The camera's view: cam_from_world as f32 rows plus the intrinsics.
pub(crate) struct View {
    pub(crate) r: [[f32; 3]; 3],
    pub(crate) t: [f32; 3],
    pub(crate) fx: f32,
    pub(crate) fy: f32,
    pub(crate) cx: f32,
    pub(crate) cy: f32,
    pub(crate) width: usize,
    pub(crate) height: usize,
}

impl View {
    pub(crate) fn new(world_from_cam: &Iso3, calib: &Calibration) -> Self {
        let cam_from_world = world_from_cam.inverse().to_homogeneous();
        let mut r = [[0.0; 3]; 3];
        let mut t = [0.0; 3];
        for i in 0..3 {
            for j in 0..3 {
                r[i][j] = cam_from_world[(i, j)] as f32;
            }
            t[i] = cam_from_world[(i, 3)] as f32;
        }
        Self {
            r,
            t,
            fx: calib.fx as f32,
            fy: calib.fy as f32,
            cx: calib.cx as f32,
            cy: calib.cy as f32,
            width: calib.width,
            height: calib.height,
        }
    }

    #[inline]
    pub(crate) fn to_cam(&self, p: [f32; 3]) -> [f32; 3] {
        let r = &self.r;
        [
            r[0][0] * p[0] + r[0][1] * p[1] + r[0][2] * p[2] + self.t[0],
            r[1][0] * p[0] + r[1][1] * p[1] + r[1][2] * p[2] + self.t[1],
            r[2][0] * p[0] + r[2][1] * p[1] + r[2][2] * p[2] + self.t[2],
        ]
    }

    /// Conservative test of a sphere (camera frame) against the frustum's four side planes and
    /// its near/far planes.
    pub(crate) fn sphere_visible(&self, c: [f32; 3], radius: f32, near: f32, far: f32) -> bool {
        if c[2] + radius < near || c[2] - radius > far {
            return false;
        }
        let left = (-0.5 - self.cx) / self.fx;
        let right = (self.width as f32 - 0.5 - self.cx) / self.fx;
        let top = (-0.5 - self.cy) / self.fy;
        let bottom = (self.height as f32 - 0.5 - self.cy) / self.fy;
        let side = |x: f32, a: f32, sign: f32| sign * (x - a * c[2]) / (1.0 + a * a).sqrt();
        side(c[0], left, 1.0) >= -radius
            && side(c[0], right, -1.0) >= -radius
            && side(c[1], top, 1.0) >= -radius
            && side(c[1], bottom, -1.0) >= -radius
    }
}

/// The log-odds sample of a voxel `delta` metres behind the measured surface along the ray
/// (negative = in front), or `None` when it is occluded (docs/DESIGN.md, stage 2).
#[inline]
pub fn sample(delta: f32, sigma: f32, tau: f32) -> Option<f32> {
    if delta < -3.0 * sigma {
        Some(L_MIN)
    } else if delta < tau / 2.0 {
        Some((L_MIN - (L_MIN / (3.0 * sigma)) * (delta + 3.0 * sigma)).min(L_MAX))
    } else if delta < tau {
        Some((-L_MIN * tau / (6.0 * sigma)).min(L_MAX))
    } else {
        None
    }
}

/// Everything a row evaluation reads, fixed for one integration.
pub(crate) struct Frame<'a> {
    pub view: &'a View,
    pub depth: &'a DepthImage,
    /// 1 / depth per pixel (NaN stays NaN): the interpolation is linear in it on planes.
    pub inv_depth: &'a [f32],
    pub model: &'a SensorModel,
    pub voxel: f32,
    pub far: f32,
    /// Use the AVX2 row kernel (checked once per integration).
    pub simd: bool,
}

impl Frame<'_> {
    pub(crate) fn simd_available() -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            std::arch::is_x86_feature_detected!("avx2")
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            false
        }
    }
}

/// Depth along the exact ray of image point (uf, vf): the bilinear interpolation of inverse depth
/// (exact on a plane) over the four surrounding pixels, when all four are valid and lie on one
/// surface (largest / smallest depth < 1.25). Nearest-pixel depth alone puts voxels on grazing
/// surfaces (the road far ahead) up to half a pixel's depth step off, which at 30 m is metres.
#[inline]
fn interpolated_depth(depth: &DepthImage, inv_depth: &[f32], uf: f32, vf: f32) -> Option<f32> {
    // For uf ≥ 0, truncation is ⌊uf⌋ and ⌊uf⌋ + 1 < W ⟺ uf < W − 1 (W is an integer).
    if !(uf >= 0.0 && vf >= 0.0 && uf < depth.width as f32 - 1.0 && vf < depth.height as f32 - 1.0)
    {
        return None;
    }
    let (u0, v0) = (uf as usize, vf as usize);
    let (a, b) = (uf - u0 as f32, vf - v0 as f32);
    let i = v0 * depth.width + u0;
    let w = depth.width;
    let q = [
        inv_depth[i],
        inv_depth[i + 1],
        inv_depth[i + w],
        inv_depth[i + w + 1],
    ];
    // NaN (no depth) fails the comparison, so an invalid neighbour falls back as well.
    let (lo, hi) = (
        q[0].min(q[1]).min(q[2]).min(q[3]),
        q[0].max(q[1]).max(q[2]).max(q[3]),
    );
    if !(q.iter().all(|v| v.is_finite()) && lo > 0.0 && hi < 1.25 * lo) {
        return None;
    }
    let inv = (1.0 - b) * ((1.0 - a) * q[0] + a * q[1]) + b * ((1.0 - a) * q[2] + a * q[3]);
    Some(1.0 / inv)
}

/// The samples of the 8 voxels `row + i·ax` (camera frame, i = 0..8): bit i of the result says
/// that `out[i]` holds voxel i's sample; a clear bit means outside the view or occluded.
fn row_samples_scalar(row: [f32; 3], ax: [f32; 3], fr: &Frame, out: &mut [f32; 8]) -> u32 {
    let (view, depth, model) = (fr.view, fr.depth, fr.model);
    let (w, h) = (view.width as f32, view.height as f32);
    let mut mask = 0;
    for (i, o) in out.iter_mut().enumerate() {
        let f = i as f32;
        let p = [row[0] + f * ax[0], row[1] + f * ax[1], row[2] + f * ax[2]];
        if p[2] < model.near || p[2] > fr.far {
            continue;
        }
        let inv_z = 1.0 / p[2];
        let uf = view.fx * p[0] * inv_z + view.cx;
        let vf = view.fy * p[1] * inv_z + view.cy;
        // Rounded to the nearest pixel; for u ≥ 0 truncation is ⌊u⌋, and ⌊u⌋ < W ⟺ u < W.
        let (u, v) = (uf + 0.5, vf + 0.5);
        if !(u >= 0.0 && u < w && v >= 0.0 && v < h) {
            continue;
        }
        let px = v as usize * view.width + u as usize;
        let nearest = depth.depth[px];
        if !(nearest >= model.near && nearest <= model.max_depth) {
            continue;
        }
        let zm = interpolated_depth(depth, fr.inv_depth, uf, vf).unwrap_or(nearest);
        let (sigma, tau) = model.sigma_tau(zm, depth.sigma[px], fr.voxel);
        let range = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
        let delta = (p[2] - zm) * range * inv_z;
        if let Some(s) = sample(delta, sigma, tau) {
            *o = s;
            mask |= 1 << i;
        }
    }
    mask
}

/// Fuses the frame into one block; returns the number of voxels updated.
pub(crate) fn update_block(key: &[i32; 3], block: &mut Block, fr: &Frame) -> usize {
    let voxel = fr.voxel;
    let origin = [
        (key[0] * BLOCK) as f32 * voxel,
        (key[1] * BLOCK) as f32 * voxel,
        (key[2] * BLOCK) as f32 * voxel,
    ];
    // Voxel centres step along the world axes; in the camera frame that is a fixed vector.
    let r = &fr.view.r;
    let ax = [r[0][0] * voxel, r[1][0] * voxel, r[2][0] * voxel];
    let ay = [r[0][1] * voxel, r[1][1] * voxel, r[2][1] * voxel];
    let az = [r[0][2] * voxel, r[1][2] * voxel, r[2][2] * voxel];
    let base = fr.view.to_cam([
        origin[0] + 0.5 * voxel,
        origin[1] + 0.5 * voxel,
        origin[2] + 0.5 * voxel,
    ]);
    let mut updated = 0;
    let mut s = [0f32; 8];
    for k in 0..BLOCK as usize {
        for j in 0..BLOCK as usize {
            let (kf, jf) = (k as f32, j as f32);
            let row = [
                base[0] + jf * ay[0] + kf * az[0],
                base[1] + jf * ay[1] + kf * az[1],
                base[2] + jf * ay[2] + kf * az[2],
            ];
            let mut mask = row_samples(row, ax, fr, &mut s);
            updated += mask.count_ones() as usize;
            let first = 8 * j + 64 * k;
            while mask != 0 {
                let i = mask.trailing_zeros() as usize;
                block[first + i].update(s[i]);
                mask &= mask - 1;
            }
        }
    }
    updated
}

#[inline]
fn row_samples(row: [f32; 3], ax: [f32; 3], fr: &Frame, out: &mut [f32; 8]) -> u32 {
    #[cfg(target_arch = "x86_64")]
    if fr.simd {
        // SAFETY: `simd` is only set when the CPU reports AVX2 (`Frame::simd_available`).
        return unsafe { avx2::row_samples(row, ax, fr, out) };
    }
    row_samples_scalar(row, ax, fr, out)
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::*;
    use std::arch::x86_64::*;

    /// [`super::row_samples_scalar`] for 8 lanes: the same operations in the same order (so the
    /// same bits), with every `continue` turned into a lane mask and the pixel reads gathered.
    /// Each stage is a function of its own, inlined here (they share the target feature).
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn row_samples(
        row: [f32; 3],
        ax: [f32; 3],
        fr: &Frame,
        out: &mut [f32; 8],
    ) -> u32 {
        let f = _mm256_setr_ps(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0);
        let lane = |k: usize| _mm256_add_ps(set(row[k]), _mm256_mul_ps(f, set(ax[k])));
        let p = [lane(0), lane(1), lane(2)];
        let Some(px) = project(fr, p) else {
            return 0;
        };
        let nearest = gather(&fr.depth.depth, px.pix, px.m);
        let model = fr.model;
        let m = and(
            px.m,
            and(
                _mm256_cmp_ps::<_CMP_GE_OQ>(nearest, set(model.near)),
                _mm256_cmp_ps::<_CMP_LE_OQ>(nearest, set(model.max_depth)),
            ),
        );
        if _mm256_movemask_ps(m) == 0 {
            return 0;
        }
        let zm = interpolated_depth(fr, m, px.uf, px.vf, nearest);
        let (s, seen) = sample(fr, p, px.inv_z, zm, px.pix, m);
        // A free lane is also `seen` (−3σ < τ), so `seen` alone decides the update.
        let m = and(m, seen);
        // SAFETY: `out` holds exactly 8 f32.
        unsafe { _mm256_storeu_ps(out.as_mut_ptr(), s) };
        _mm256_movemask_ps(m) as u32
    }

    /// The lanes that project into the image within the depth limits: mask, 1/z, the
    /// projection and the nearest pixel's index (0 for masked-off lanes, so no lane leaves the
    /// image).
    struct Projected {
        m: __m256,
        inv_z: __m256,
        uf: __m256,
        vf: __m256,
        pix: __m256i,
    }

    #[inline]
    #[target_feature(enable = "avx2")]
    fn set(x: f32) -> __m256 {
        _mm256_set1_ps(x)
    }

    #[inline]
    #[target_feature(enable = "avx2")]
    fn and(a: __m256, b: __m256) -> __m256 {
        _mm256_and_ps(a, b)
    }

    #[inline]
    #[target_feature(enable = "avx2")]
    fn gather(src: &[f32], idx: __m256i, mask: __m256) -> __m256 {
        // SAFETY: every lane the mask keeps indexes inside `src` (checked against the image
        // size by the caller), and masked-off lanes are not read.
        unsafe { _mm256_mask_i32gather_ps::<4>(_mm256_setzero_ps(), src.as_ptr(), idx, mask) }
    }

    #[inline]
    #[target_feature(enable = "avx2")]
    fn project(fr: &Frame, p: [__m256; 3]) -> Option<Projected> {
        let (view, model) = (fr.view, fr.model);
        let [px, py, pz] = p;
        let m = and(
            _mm256_cmp_ps::<_CMP_GE_OQ>(pz, set(model.near)),
            _mm256_cmp_ps::<_CMP_LE_OQ>(pz, set(fr.far)),
        );
        if _mm256_movemask_ps(m) == 0 {
            return None;
        }
        let inv_z = _mm256_div_ps(set(1.0), pz);
        let uf = _mm256_add_ps(
            _mm256_mul_ps(_mm256_mul_ps(set(view.fx), px), inv_z),
            set(view.cx),
        );
        let vf = _mm256_add_ps(
            _mm256_mul_ps(_mm256_mul_ps(set(view.fy), py), inv_z),
            set(view.cy),
        );
        let (u, v) = (_mm256_add_ps(uf, set(0.5)), _mm256_add_ps(vf, set(0.5)));
        let (w, h) = (view.width as f32, view.height as f32);
        let m = and(
            m,
            and(
                and(
                    _mm256_cmp_ps::<_CMP_GE_OQ>(u, set(0.0)),
                    _mm256_cmp_ps::<_CMP_LT_OQ>(u, set(w)),
                ),
                and(
                    _mm256_cmp_ps::<_CMP_GE_OQ>(v, set(0.0)),
                    _mm256_cmp_ps::<_CMP_LT_OQ>(v, set(h)),
                ),
            ),
        );
        if _mm256_movemask_ps(m) == 0 {
            return None;
        }
        let width = _mm256_set1_epi32(view.width as i32);
        let pix = _mm256_blendv_epi8(
            _mm256_setzero_si256(),
            _mm256_add_epi32(
                _mm256_mullo_epi32(_mm256_cvttps_epi32(v), width),
                _mm256_cvttps_epi32(u),
            ),
            _mm256_castps_si256(m),
        );
        Some(Projected {
            m,
            inv_z,
            uf,
            vf,
            pix,
        })
    }

    /// [`super::interpolated_depth`], lane-wise: the bilinear depth where the four pixels
    /// around the projection agree, else the nearest pixel's.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn interpolated_depth(
        fr: &Frame,
        m: __m256,
        uf: __m256,
        vf: __m256,
        nearest: __m256,
    ) -> __m256 {
        let depth = fr.depth;
        let zero = _mm256_setzero_ps();
        let zero_i = _mm256_setzero_si256();
        let width = _mm256_set1_epi32(fr.view.width as i32);
        let mut mq = and(
            m,
            and(
                and(
                    _mm256_cmp_ps::<_CMP_GE_OQ>(uf, zero),
                    _mm256_cmp_ps::<_CMP_GE_OQ>(vf, zero),
                ),
                and(
                    _mm256_cmp_ps::<_CMP_LT_OQ>(uf, set(depth.width as f32 - 1.0)),
                    _mm256_cmp_ps::<_CMP_LT_OQ>(vf, set(depth.height as f32 - 1.0)),
                ),
            ),
        );
        let (u0, v0) = (_mm256_cvttps_epi32(uf), _mm256_cvttps_epi32(vf));
        let a = _mm256_sub_ps(uf, _mm256_cvtepi32_ps(u0));
        let b = _mm256_sub_ps(vf, _mm256_cvtepi32_ps(v0));
        let i00 = _mm256_blendv_epi8(
            zero_i,
            _mm256_add_epi32(_mm256_mullo_epi32(v0, width), u0),
            _mm256_castps_si256(mq),
        );
        let one_i = _mm256_set1_epi32(1);
        let q0 = gather(fr.inv_depth, i00, mq);
        let q1 = gather(fr.inv_depth, _mm256_add_epi32(i00, one_i), mq);
        let i10 = _mm256_add_epi32(i00, width);
        let q2 = gather(fr.inv_depth, i10, mq);
        let q3 = gather(fr.inv_depth, _mm256_add_epi32(i10, one_i), mq);
        let finite = |q| _mm256_cmp_ps::<_CMP_EQ_OQ>(_mm256_sub_ps(q, q), zero);
        let lo = _mm256_min_ps(_mm256_min_ps(_mm256_min_ps(q0, q1), q2), q3);
        let hi = _mm256_max_ps(_mm256_max_ps(_mm256_max_ps(q0, q1), q2), q3);
        mq = and(
            mq,
            and(
                and(and(finite(q0), finite(q1)), and(finite(q2), finite(q3))),
                and(
                    _mm256_cmp_ps::<_CMP_GT_OQ>(lo, zero),
                    _mm256_cmp_ps::<_CMP_LT_OQ>(hi, _mm256_mul_ps(set(1.25), lo)),
                ),
            ),
        );
        let one = set(1.0);
        let (na, nb) = (_mm256_sub_ps(one, a), _mm256_sub_ps(one, b));
        let top = _mm256_add_ps(_mm256_mul_ps(na, q0), _mm256_mul_ps(a, q1));
        let bottom = _mm256_add_ps(_mm256_mul_ps(na, q2), _mm256_mul_ps(a, q3));
        let inv = _mm256_add_ps(_mm256_mul_ps(nb, top), _mm256_mul_ps(b, bottom));
        _mm256_blendv_ps(nearest, _mm256_div_ps(one, inv), mq)
    }

    /// `SensorModel::sigma_tau` and `sample()`, lane-wise: the log-odds sample of each lane
    /// and the mask of the lanes the measurement has seen.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn sample(
        fr: &Frame,
        p: [__m256; 3],
        inv_z: __m256,
        zm: __m256,
        pix: __m256i,
        m: __m256,
    ) -> (__m256, __m256) {
        let model = fr.model;
        let [px, py, pz] = p;
        // Clamp = max then min for the non-NaN values here.
        let raw = match model.sigma_source {
            SigmaSource::Linear => _mm256_mul_ps(set(model.k_sigma), zm),
            SigmaSource::Stereo => gather(&fr.depth.sigma, pix, m),
        };
        let clamp = |x, lo: f32, hi: f32| _mm256_min_ps(_mm256_max_ps(x, set(lo)), set(hi));
        let sigma = clamp(
            raw,
            model.sigma_min_vox * fr.voxel,
            model.sigma_max_vox * fr.voxel,
        );
        let tau = clamp(
            _mm256_mul_ps(set(model.k_tau), zm),
            model.tau_min_vox * fr.voxel,
            model.tau_max_vox * fr.voxel,
        );
        let range = _mm256_sqrt_ps(_mm256_add_ps(
            _mm256_add_ps(_mm256_mul_ps(px, px), _mm256_mul_ps(py, py)),
            _mm256_mul_ps(pz, pz),
        ));
        let delta = _mm256_mul_ps(_mm256_mul_ps(_mm256_sub_ps(pz, zm), range), inv_z);
        let three_sigma = _mm256_mul_ps(set(3.0), sigma);
        let free = _mm256_cmp_ps::<_CMP_LT_OQ>(delta, _mm256_mul_ps(set(-3.0), sigma));
        let ramp_zone = _mm256_cmp_ps::<_CMP_LT_OQ>(delta, _mm256_div_ps(tau, set(2.0)));
        let seen = _mm256_cmp_ps::<_CMP_LT_OQ>(delta, tau);
        let ramp = _mm256_min_ps(
            _mm256_sub_ps(
                set(L_MIN),
                _mm256_mul_ps(
                    _mm256_div_ps(set(L_MIN), three_sigma),
                    _mm256_add_ps(delta, three_sigma),
                ),
            ),
            set(L_MAX),
        );
        let plateau = _mm256_min_ps(
            _mm256_div_ps(
                _mm256_mul_ps(set(-L_MIN), tau),
                _mm256_mul_ps(set(6.0), sigma),
            ),
            set(L_MAX),
        );
        let s = _mm256_blendv_ps(_mm256_blendv_ps(plateau, ramp, ramp_zone), set(L_MIN), free);
        (s, seen)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// xorshift64*: a deterministic generator for the test's inputs.
    struct Rng(u64);
    impl Rng {
        fn next(&mut self) -> f32 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            (self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 40) as f32 / (1u64 << 24) as f32
        }
        fn range(&mut self, lo: f32, hi: f32) -> f32 {
            lo + (hi - lo) * self.next()
        }
    }

    #[test]
    fn simd_rows_match_the_scalar_reference_bit_for_bit() {
        if !Frame::simd_available() {
            eprintln!("skipped: this CPU has no AVX2, only the scalar path runs");
            return;
        }
        let (w, h) = (64usize, 48usize);
        let calib = Calibration {
            fx: 50.0,
            fy: 50.0,
            cx: 31.5,
            cy: 23.5,
            baseline: 0.5,
            width: w,
            height: h,
            cam_from_velo: Iso3::identity(),
            cam_from_velo_is_default: true,
        };
        let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
        // A slanted plane with a step (depth discontinuity), holes and a few out-of-range pixels.
        let mut depth = DepthImage::new(w, h);
        for v in 0..h {
            for u in 0..w {
                let i = v * w + u;
                // Neighbour ratios spread over the 1.25 "same surface" limit.
                let step = if u > 40 { 0.25 * v as f32 } else { 0.0 };
                let mut z = (4.0 + 0.4 * v as f32 + step) * rng.range(0.85, 1.15);
                if rng.next() < 0.08 {
                    z = f32::NAN;
                } else if rng.next() < 0.02 {
                    z = 60.0;
                }
                depth.depth[i] = z;
                depth.sigma[i] = rng.range(0.0, 0.6);
            }
        }
        let inv_depth: Vec<f32> = depth.depth.iter().map(|z| 1.0 / z).collect();
        let world_from_cam = Iso3::new(
            nalgebra::Vector3::new(1.0, -2.0, 0.5),
            nalgebra::Vector3::new(0.1, -0.3, 0.2),
        );
        let view = View::new(&world_from_cam, &calib);
        let mut compared = 0;
        for source in [SigmaSource::Linear, SigmaSource::Stereo] {
            let model = SensorModel {
                sigma_source: source,
                ..SensorModel::default()
            };
            let frame = |simd| Frame {
                view: &view,
                depth: &depth,
                inv_depth: &inv_depth,
                model: &model,
                voxel: 0.1,
                far: model.max_depth + model.tau_max_vox * 0.1,
                simd,
            };
            let (scalar, simd) = (frame(false), frame(true));
            for _ in 0..20_000 {
                let z = rng.range(0.3, 45.0);
                let row = [rng.range(-0.8, 0.8) * z, rng.range(-0.6, 0.6) * z, z];
                let ax = [
                    rng.range(-0.1, 0.1),
                    rng.range(-0.1, 0.1),
                    rng.range(-0.1, 0.1),
                ];
                let (mut a, mut b) = ([0f32; 8], [0f32; 8]);
                let ma = row_samples_scalar(row, ax, &scalar, &mut a);
                let mb = row_samples(row, ax, &simd, &mut b);
                assert_eq!(ma, mb, "lane masks differ at row {row:?}, step {ax:?}");
                for i in (0..8).filter(|i| ma >> i & 1 == 1) {
                    assert_eq!(a[i].to_bits(), b[i].to_bits(), "lane {i} of row {row:?}");
                    compared += 1;
                }
            }
        }
        // Enough lanes of each kind (free, ramp, plateau) to mean something.
        assert!(compared > 50_000, "only {compared} lanes were compared");
    }
}
