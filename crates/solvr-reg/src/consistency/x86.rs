//! x86-64 kernels of the consistency matrix. Callers construct `Isa::Avx2` / `Isa::Avx512`
//! only after detecting the features, which makes the `target_feature` functions sound to call.
//!
//! √x is the reciprocal square-root estimate y refined by one Newton step, written as s = x·y,
//! √x ≈ s + s·(0.5 − s·y/2): four operations where `sqrtps` retires ~1.3 lanes per cycle at
//! any width. The squared lengths start from 1e-30 instead of 0 (folded into the first FMA), so
//! a zero length gives √ ≈ 1e-15 rather than 0·∞.

use std::arch::x86_64::*;

const TINY: f32 = 1e-30;

/// The broadcast constants of one row.
#[derive(Clone, Copy)]
struct Row512 {
    pa: [__m512; 3],
    pb: [__m512; 3],
    k: __m512,
}

impl Row512 {
    #[target_feature(enable = "avx512f")]
    #[inline]
    fn new(pa: [f32; 3], pb: [f32; 3], inv_thr2: f32) -> Self {
        Row512 {
            pa: pa.map(|v| _mm512_set1_ps(v)),
            pb: pb.map(|v| _mm512_set1_ps(v)),
            k: _mm512_set1_ps(inv_thr2),
        }
    }

    /// m for the 16 pairs from `i`; lanes outside `mask` are 0.
    ///
    /// # Safety
    /// avx512f present; lanes of `mask` at i.. lie inside every slice.
    #[target_feature(enable = "avx512f")]
    #[inline]
    unsafe fn m(&self, a: [&[f32]; 3], b: [&[f32]; 3], i: usize, mask: __mmask16) -> __m512 {
        // SAFETY: masked-off lanes are not read; the others are in bounds (caller).
        let ld = |s: &[f32]| unsafe { _mm512_maskz_loadu_ps(mask, s.as_ptr().add(i)) };
        let half = _mm512_set1_ps(0.5);
        let len = |p: [&[f32]; 3], c: [__m512; 3]| {
            let (dx, dy, dz) = (
                _mm512_sub_ps(ld(p[0]), c[0]),
                _mm512_sub_ps(ld(p[1]), c[1]),
                _mm512_sub_ps(ld(p[2]), c[2]),
            );
            let x = _mm512_fmadd_ps(
                dz,
                dz,
                _mm512_fmadd_ps(dy, dy, _mm512_fmadd_ps(dx, dx, _mm512_set1_ps(TINY))),
            );
            let y = _mm512_rsqrt14_ps(x);
            let s = _mm512_mul_ps(x, y);
            let r = _mm512_fnmadd_ps(s, _mm512_mul_ps(y, half), half);
            _mm512_fmadd_ps(s, r, s)
        };
        let d = _mm512_sub_ps(len(a, self.pa), len(b, self.pb));
        let m = _mm512_fnmadd_ps(_mm512_mul_ps(d, d), self.k, _mm512_set1_ps(1.0));
        _mm512_maskz_max_ps(mask, m, _mm512_setzero_ps())
    }
}

/// The mask of the first `r` lanes (r < 16).
#[inline(always)]
fn tail_mask(r: usize) -> __mmask16 {
    ((1u32 << r) - 1) as __mmask16
}

/// m between (pa, pb) and every (a[k], b[k]) into `out`; all elements. Returns out.len().
#[target_feature(enable = "avx512f")]
pub(super) fn values_avx512(
    pa: [f32; 3],
    pb: [f32; 3],
    a: [&[f32]; 3],
    b: [&[f32]; 3],
    inv_thr2: f32,
    out: &mut [f32],
) -> usize {
    let len = out.len();
    let row = Row512::new(pa, pb, inv_thr2);
    let mut i = 0;
    while i < len {
        let mask = if i + 16 <= len {
            0xffff
        } else {
            tail_mask(len - i)
        };
        // SAFETY: the mask keeps every lane below len = every slice's length (caller).
        unsafe {
            let m = row.m(a, b, i, mask);
            _mm512_mask_storeu_ps(out.as_mut_ptr().add(i), mask, m);
        }
        i += 16;
    }
    len
}

/// One row of the upper triangle in a single pass: m between (pa, pb) and the columns
/// start..n of the full arrays (n = `sums.len()`), in chunks at absolute multiples of 16 (the
/// first masked below `start`, the last beyond n; with 64-byte aligned arrays every load is
/// aligned); each m_ij added to `sums[j]`; the chunks holding a non-zero stored as blocks at
/// `*at` (u16, base column); the row's own sum returned. The caller gives `base`/`vals` room
/// for the row's blocks from `*at`.
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
pub(super) fn row_avx512(
    pa: [f32; 3],
    pb: [f32; 3],
    columns: ([&[f32]; 3], [&[f32]; 3], usize),
    inv_thr2: f32,
    sums: &mut [f32],
    blocks: (&mut [u32], &mut [u16], &mut usize),
) -> f32 {
    let (a, b, start) = columns;
    let n = sums.len();
    let (base, vals, at) = blocks;
    let row = Row512::new(pa, pb, inv_thr2);
    let zero = _mm512_setzero_ps();
    let quant = _mm512_set1_ps(super::QUANT);
    let mut acc = _mm512_setzero_ps();
    let mut w = *at;
    let mut c = start / 16 * 16;
    while c < n {
        let lo = start.saturating_sub(c);
        let hi = (n - c).min(16);
        let mask = (((1u32 << hi) - 1) & !((1u32 << lo) - 1)) as __mmask16;
        // SAFETY: unmasked lanes are columns in start..n, inside every full array and `sums`;
        // block w < *at + the row's block count ≤ the room the caller gave. Masked-off lanes
        // are 0, so they store 0.
        unsafe {
            let m = row.m(a, b, c, mask);
            acc = _mm512_add_ps(acc, m);
            let sp = sums.as_mut_ptr().add(c);
            _mm512_mask_storeu_ps(sp, mask, _mm512_add_ps(_mm512_maskz_loadu_ps(mask, sp), m));
            let q = _mm512_cvtepi32_epi16(_mm512_cvtps_epi32(_mm512_mul_ps(m, quant)));
            // Branch-free: the block is always written and kept only if it holds a non-zero
            // (about half the chunks at 90 % outliers, where a branch would mispredict).
            _mm256_storeu_si256(vals.as_mut_ptr().add(16 * w).cast(), q);
            *base.as_mut_ptr().add(w) = c as u32;
            w += (_mm512_cmp_ps_mask::<_CMP_GT_OQ>(m, zero) != 0) as usize;
        }
        c += 16;
    }
    *at = w;
    _mm512_reduce_add_ps(acc)
}

/// m for the leading multiple of 8 elements; returns how many were written.
#[target_feature(enable = "avx2,fma")]
pub(super) fn values_avx2(
    pa: [f32; 3],
    pb: [f32; 3],
    a: [&[f32]; 3],
    b: [&[f32]; 3],
    inv_thr2: f32,
    out: &mut [f32],
) -> usize {
    let n = out.len() / 8 * 8;
    let (ca, cb) = (pa.map(|v| _mm256_set1_ps(v)), pb.map(|v| _mm256_set1_ps(v)));
    let (one, k, half) = (
        _mm256_set1_ps(1.0),
        _mm256_set1_ps(inv_thr2),
        _mm256_set1_ps(0.5),
    );
    let mut i = 0;
    while i < n {
        // SAFETY: i + 8 ≤ n ≤ every slice's length (checked by the caller).
        unsafe {
            let ld = |s: &[f32]| _mm256_loadu_ps(s.as_ptr().add(i));
            let len = |p: [&[f32]; 3], c: [__m256; 3]| {
                let (dx, dy, dz) = (
                    _mm256_sub_ps(ld(p[0]), c[0]),
                    _mm256_sub_ps(ld(p[1]), c[1]),
                    _mm256_sub_ps(ld(p[2]), c[2]),
                );
                let x = _mm256_fmadd_ps(
                    dz,
                    dz,
                    _mm256_fmadd_ps(dy, dy, _mm256_fmadd_ps(dx, dx, _mm256_set1_ps(TINY))),
                );
                let y = _mm256_rsqrt_ps(x);
                let s = _mm256_mul_ps(x, y);
                let r = _mm256_fnmadd_ps(s, _mm256_mul_ps(y, half), half);
                _mm256_fmadd_ps(s, r, s)
            };
            let d = _mm256_sub_ps(len(a, ca), len(b, cb));
            let m = _mm256_fnmadd_ps(_mm256_mul_ps(d, d), k, one);
            _mm256_storeu_ps(
                out.as_mut_ptr().add(i),
                _mm256_max_ps(m, _mm256_setzero_ps()),
            );
        }
        i += 8;
    }
    n
}

/// The block product, compiled for AVX2 + FMA so its plain loops vectorise 8 wide.
#[target_feature(enable = "avx2,fma")]
pub(super) fn blocks_matvec_avx2(m: &super::Consistency, x: &[f32], y: &mut [f32]) {
    super::blocks_matvec_generic::<true>(m, x, y)
}

#[target_feature(enable = "avx512f")]
pub(super) fn blocks_matvec_avx512(m: &super::Consistency, x: &[f32], y: &mut [f32]) {
    super::blocks_matvec_generic::<true>(m, x, y)
}
