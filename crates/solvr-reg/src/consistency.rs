//! The pairwise length-consistency matrix of spectral matching (docs/DESIGN.md, stage 5),
//! m_ij = max(0, 1 − d_ij²/d_thr²), d_ij = | ‖a_i − a_j‖ − ‖b_i − b_j‖ |, m_ii = 0.
//!
//! M is symmetric, so only the strict upper triangle is computed, row by row in f32 over
//! structure-of-arrays coordinates. Two square roots per pair dominate the cost and `sqrtps`
//! retires ~1.3 lanes per cycle at any vector width, so the x86-64 kernels (`x86`) use the
//! reciprocal square-root estimate plus one Newton step (full f32 accuracy at a fraction of the
//! cost), picked at run time: AVX-512 (F, BW, VL), else AVX2 + FMA, else a plain loop with
//! `sqrt`. On AVX-512 one pass per row computes the values, their row and column sums and the
//! storage. The kernels round
//! differently from each other, so results are deterministic per machine, not bit-equal across
//! instruction sets.
//!
//! The storage (`Consistency`) keeps the non-zero 16-column blocks, quantised to u16. The row
//! sums M·1, the first power-iteration step from a vector of ones, come free with the
//! construction.

/// A zeroed f32 buffer of length n whose element 0 is 64-byte aligned (a whole cache line):
/// a 16-lane load from an unaligned address always straddles two lines, which halves the load
/// throughput the kernel depends on. Returns the storage and the offset of element 0.
fn aligned_zeros(n: usize) -> (Vec<f32>, usize) {
    let buf = vec![0.0f32; n + 16];
    let off = buf.as_ptr().align_offset(64).min(16);
    (buf, off)
}

/// Coordinates as three arrays (each 64-byte aligned), so a row of pairs is three contiguous
/// streams.
pub(crate) struct Soa {
    buf: [(Vec<f32>, usize); 3],
    n: usize,
}

impl Soa {
    pub fn new(p: &[[f32; 3]]) -> Self {
        let n = p.len();
        let buf = std::array::from_fn(|k| {
            let (mut v, off) = aligned_zeros(n);
            for (d, q) in v[off..off + n].iter_mut().zip(p) {
                *d = q[k];
            }
            (v, off)
        });
        Soa { buf, n }
    }

    fn point(&self, i: usize) -> [f32; 3] {
        std::array::from_fn(|k| self.buf[k].0[self.buf[k].1 + i])
    }

    fn tail(&self, s: usize, e: usize) -> [&[f32]; 3] {
        std::array::from_fn(|k| {
            let (v, off) = &self.buf[k];
            &v[off + s..off + e]
        })
    }

    pub fn all(&self) -> [&[f32]; 3] {
        self.tail(0, self.n)
    }
}

/// Instruction set of the kernels, detected once per call site.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Isa {
    Scalar,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    #[cfg(target_arch = "x86_64")]
    Avx512,
}

impl Isa {
    /// The widest set the CPU has, or a narrower one named by `SOLVR_REG_ISA` (`scalar`,
    /// `avx2`) for benchmarks and for checking the kernels against each other.
    pub fn detect() -> Isa {
        let cap = std::env::var("SOLVR_REG_ISA").unwrap_or_default();
        if cap == "scalar" {
            return Isa::Scalar;
        }
        #[cfg(target_arch = "x86_64")]
        {
            if cap != "avx2"
                && std::arch::is_x86_feature_detected!("avx512f")
                && std::arch::is_x86_feature_detected!("avx512bw")
                && std::arch::is_x86_feature_detected!("avx512vl")
            {
                return Isa::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                return Isa::Avx2;
            }
        }
        Isa::Scalar
    }
}

/// m between the pair (pa, pb) and every (a[k], b[k]) into `out` (length of the slices).
pub(crate) fn values(
    isa: Isa,
    pa: [f32; 3],
    pb: [f32; 3],
    a: [&[f32]; 3],
    b: [&[f32]; 3],
    inv_thr2: f32,
    out: &mut [f32],
) {
    let n = out.len();
    assert!(a.iter().chain(&b).all(|s| s.len() == n));
    let done = match isa {
        Isa::Scalar => 0,
        // SAFETY: the variant is only constructed after detecting the features; every slice
        // was checked to hold `n` elements.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => unsafe { x86::values_avx2(pa, pb, a, b, inv_thr2, out) },
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => unsafe { x86::values_avx512(pa, pb, a, b, inv_thr2, out) },
    };
    values_scalar(pa, pb, a, b, inv_thr2, done, out);
}

fn values_scalar(
    pa: [f32; 3],
    pb: [f32; 3],
    a: [&[f32]; 3],
    b: [&[f32]; 3],
    inv_thr2: f32,
    from: usize,
    out: &mut [f32],
) {
    for k in from..out.len() {
        let (dx, dy, dz) = (a[0][k] - pa[0], a[1][k] - pa[1], a[2][k] - pa[2]);
        let (ex, ey, ez) = (b[0][k] - pb[0], b[1][k] - pb[1], b[2][k] - pb[2]);
        let d = (dx * dx + dy * dy + dz * dz).sqrt() - (ex * ex + ey * ey + ez * ez).sqrt();
        out[k] = (1.0 - d * d * inv_thr2).max(0.0);
    }
}

#[cfg(target_arch = "x86_64")]
mod x86;

/// The strict upper triangle as blocks of 16 columns at absolute multiples of 16, only the
/// blocks holding a non-zero (all of them at low outlier ratios, ~30–50 % at 90–97 %). The
/// values are quantised to u16 (m·65535, error ≤ 7.7e-6) so that at n = 1,000 the matrix stays
/// in L2. Every product is then dense 16-lane work on aligned chunks of x and y, with no
/// gather, and one storage serves every density.
pub(crate) struct Consistency {
    pub n: usize,
    /// Row i's blocks are row_ptr[i]..row_ptr[i + 1].
    row_ptr: Vec<u32>,
    /// First column of each block.
    base: Vec<u32>,
    /// 16 values per block; columns ≤ i of row i's first block, and ≥ n, hold 0.
    vals: Vec<u16>,
    /// M·1.
    pub row_sums: Vec<f32>,
    isa: Isa,
}

/// Scale of the u16 values.
const QUANT: f32 = 65535.0;

/// Blocks of one row from its values for columns c0.. (c0 a multiple of 16; entries left of
/// the diagonal already zeroed), appended at `*at`.
fn push_blocks(c0: usize, row: &[f32], base: &mut [u32], vals: &mut [u16], at: &mut usize) {
    for (k, chunk) in row.chunks(16).enumerate() {
        // Values are ≥ +0.0, so zero bits mean zero; the OR vectorises.
        if chunk.iter().fold(0u32, |acc, v| acc | v.to_bits()) == 0 {
            continue;
        }
        base[*at] = (c0 + 16 * k) as u32;
        let out = &mut vals[*at * 16..*at * 16 + 16];
        out.fill(0);
        for (o, v) in out.iter_mut().zip(chunk) {
            *o = (v * QUANT + 0.5) as u16;
        }
        *at += 1;
    }
}

/// Adds each value (column c0 + k) to that column's sum; returns their total, kept in 16
/// lanes so the loop vectorises (a single f32 accumulator would not).
fn add_sums(c0: usize, row: &[f32], sums: &mut [f32]) -> f32 {
    let mut acc = [0.0f32; 16];
    let targets = &mut sums[c0..c0 + row.len()];
    let mut rc = row.chunks_exact(16);
    let mut tc = targets.chunks_exact_mut(16);
    for (r, t) in (&mut rc).zip(&mut tc) {
        for l in 0..16 {
            t[l] += r[l];
            acc[l] += r[l];
        }
    }
    let mut s: f32 = acc.iter().sum();
    for (r, t) in rc.remainder().iter().zip(tc.into_remainder()) {
        *t += r;
        s += r;
    }
    s
}

impl Consistency {
    /// Builds M for paired points (finite, equal lengths: checked by the caller).
    pub fn build(src: &[[f32; 3]], dst: &[[f32; 3]], d_thr: f32) -> Self {
        Self::build_with(Isa::detect(), src, dst, d_thr)
    }

    pub fn build_with(isa: Isa, src: &[[f32; 3]], dst: &[[f32; 3]], d_thr: f32) -> Self {
        let n = src.len();
        let (a, b) = (Soa::new(src), Soa::new(dst));
        let inv_thr2 = 1.0 / (d_thr * d_thr);
        let (mut sums_buf, sums_off) = aligned_zeros(n);
        let sums = &mut sums_buf[sums_off..sums_off + n];
        let mut row = vec![0.0f32; n + 16];
        let mut row_ptr = Vec::with_capacity(n + 1);
        row_ptr.push(0u32);
        let (mut base, mut vals, mut at) = (Vec::new(), Vec::new(), 0usize);
        for i in 0..n {
            let s = i + 1;
            let c0 = s / 16 * 16;
            let blocks = (n - c0.min(n)).div_ceil(16);
            if base.len() < at + blocks {
                let cap = (at + blocks).max(2 * base.len());
                base.resize(cap, 0);
                vals.resize(16 * cap, 0);
            }
            if s < n {
                let (pa, pb) = (a.point(i), b.point(i));
                let own = match isa {
                    // SAFETY: Avx512 is only constructed after detection; `base`/`vals` have
                    // room for this row's blocks from `at`.
                    #[cfg(target_arch = "x86_64")]
                    Isa::Avx512 => unsafe {
                        x86::row_avx512(
                            pa,
                            pb,
                            (a.all(), b.all(), s),
                            inv_thr2,
                            sums,
                            (&mut base[..], &mut vals[..], &mut at),
                        )
                    },
                    _ => {
                        let r = &mut row[..n - c0];
                        values(isa, pa, pb, a.tail(c0, n), b.tail(c0, n), inv_thr2, r);
                        r[..s - c0].fill(0.0);
                        let own = add_sums(c0, r, sums);
                        push_blocks(c0, r, &mut base, &mut vals, &mut at);
                        own
                    }
                };
                sums[i] += own;
            }
            row_ptr.push(at as u32);
        }
        base.truncate(at);
        vals.truncate(16 * at);
        Consistency {
            n,
            row_ptr,
            base,
            vals,
            row_sums: sums.to_vec(),
            isa,
        }
    }

    /// Stored blocks of 16.
    #[cfg(test)]
    pub fn blocks(&self) -> usize {
        self.base.len()
    }

    /// y = M x with M symmetric, from the upper triangle: each stored m_ij adds to y_i and y_j.
    pub fn matvec(&self, x: &[f32], y: &mut [f32]) {
        // Padded to whole blocks, so every block reads and writes 16 lanes.
        let pad = self.n.div_ceil(16) * 16 + 16;
        let mut xp = vec![0.0f32; pad];
        xp[..self.n].copy_from_slice(&x[..self.n]);
        let mut yp = vec![0.0f32; pad];
        match self.isa {
            // SAFETY: Avx2 and Avx512 are only constructed after detection.
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => unsafe { x86::blocks_matvec_avx2(self, &xp, &mut yp) },
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => unsafe { x86::blocks_matvec_avx512(self, &xp, &mut yp) },
            Isa::Scalar => blocks_matvec_generic::<false>(self, &xp, &mut yp),
        }
        y[..self.n].copy_from_slice(&yp[..self.n]);
    }
}

/// The block product on padded x, y. Rows of consecutive i touch the same absolute chunks of
/// y, so each chunk load is forwarded from the previous row's store of the same chunk.
#[inline(always)]
fn blocks_matvec_generic<const FUSED: bool>(m: &Consistency, x: &[f32], y: &mut [f32]) {
    let madd = |a: f32, b: f32, c: f32| if FUSED { a.mul_add(b, c) } else { a * b + c };
    let scale = 1.0 / QUANT;
    for i in 0..m.n {
        let (s, e) = (m.row_ptr[i] as usize, m.row_ptr[i + 1] as usize);
        // The quantisation scale folds into x_i for the column half and into the dot product.
        let xi = x[i] * scale;
        let mut acc = [0.0f32; 16];
        for (k, r) in m.vals[16 * s..16 * e].chunks_exact(16).enumerate() {
            let c = m.base[s + k] as usize;
            let (xv, yv) = (&x[c..c + 16], &mut y[c..c + 16]);
            for l in 0..16 {
                let v = r[l] as f32;
                acc[l] = madd(v, xv[l], acc[l]);
                yv[l] = madd(v, xi, yv[l]);
            }
        }
        y[i] += acc.iter().sum::<f32>() * scale;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn isas() -> Vec<Isa> {
        let mut v = vec![Isa::Scalar];
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                v.push(Isa::Avx2);
            }
            if Isa::detect() == Isa::Avx512 {
                v.push(Isa::Avx512);
            }
        }
        v
    }

    #[test]
    fn every_kernel_matches_f64() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let n = 203; // not a multiple of any lane count: the scalar tail runs too
        let pts = |rng: &mut ChaCha8Rng| -> Vec<[f32; 3]> {
            (0..n)
                .map(|_| std::array::from_fn(|_| rng.random_range(-40.0f32..40.0)))
                .collect()
        };
        let (s, mut d) = (pts(&mut rng), pts(&mut rng));
        // Consistent pairs, and duplicates (zero lengths), must come out right too.
        for i in 0..60 {
            d[i] = [s[i][1] + 3.0, -s[i][0] + 0.1 * (i % 3) as f32, s[i][2]];
        }
        d[70] = d[71];
        let (a, b) = (Soa::new(&s), Soa::new(&d));
        let len = |p: [f32; 3], q: [f32; 3]| {
            (0..3)
                .map(|k| (p[k] as f64 - q[k] as f64).powi(2))
                .sum::<f64>()
                .sqrt()
        };
        for isa in isas() {
            let mut out = vec![0.0f32; n];
            for i in [0, 5, 70] {
                values(
                    isa,
                    a.point(i),
                    b.point(i),
                    a.tail(0, n),
                    b.tail(0, n),
                    4.0,
                    &mut out,
                );
                for j in 0..n {
                    let dd = len(s[i], s[j]) - len(d[i], d[j]);
                    let want = (1.0 - dd * dd * 4.0).max(0.0);
                    assert!(
                        (out[j] as f64 - want).abs() < 2e-4,
                        "{isa:?} {i} {j}: {} vs {want}",
                        out[j]
                    );
                }
            }
        }
    }

    #[test]
    fn row_sums_are_the_product_with_ones() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        for half in [0.8f32, 30.0] {
            let pts: Vec<[f32; 3]> = (0..150)
                .map(|_| std::array::from_fn(|_| rng.random_range(-half..half)))
                .collect();
            let m = Consistency::build(&pts, &pts.iter().rev().copied().collect::<Vec<_>>(), 0.5);
            let mut y = vec![0.0; 150];
            m.matvec(&[1.0; 150], &mut y);
            for i in 0..150 {
                assert!(
                    (y[i] - m.row_sums[i]).abs() < 1e-3 * (1.0 + y[i]),
                    "{half} {i}"
                );
            }
        }
    }
}
