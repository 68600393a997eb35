//! Correspondences by nearest neighbour in descriptor space (docs/DESIGN.md, stage 5), brute force: for 33-d FPFH
//! and 128-d learned descriptors a kd-tree loses to a well-vectorised scan. The scan is compiled
//! for AVX-512 or AVX2 + FMA when the CPU has them (picked at run time, plain loops otherwise);
//! the mutual check reads the distance matrix once for both directions.

use crate::consistency::Isa;
use rayon::prelude::*;
use solvr_core::{Keypoints, KeypointsRef};

/// The `n` keypoints with the smallest σ (all of them, in order, without σ or when fewer).
pub fn top_n_by_saliency(kp: &Keypoints, n: usize) -> Keypoints {
    let Some(sigma) = &kp.sigma else {
        return kp.clone();
    };
    if kp.len() <= n {
        return kp.clone();
    }
    let mut idx: Vec<usize> = (0..kp.len()).collect();
    idx.sort_by(|&a, &b| sigma[a].total_cmp(&sigma[b]).then(a.cmp(&b)));
    idx.truncate(n);
    kp.select(&idx)
}

/// Target rows per block: the inner loop runs across the block's rows, so it vectorises for any
/// descriptor length.
const LANES: usize = 16;

/// The smallest (distance, index) over the lanes, ties to the smaller index (the order the
/// parallel merge uses too, so the result does not depend on the split).
fn lane_min(d: &[f32; LANES], i: &[u32; LANES]) -> (f32, u32) {
    let mut best = (f32::INFINITY, u32::MAX);
    for l in 0..LANES {
        if d[l] < best.0 || (d[l] == best.0 && i[l] < best.1) {
            best = (d[l], i[l]);
        }
    }
    best
}

/// `rows` (N × dim, row-major) regrouped as blocks of LANES rows stored dimension-major, padded
/// with zero rows whose squared norm is +∞ so they never win.
struct Blocked {
    data: Vec<f32>,
    norm2: Vec<f32>,
    n: usize,
    dim: usize,
}

impl Blocked {
    fn new(desc: &[f32], dim: usize) -> Self {
        let n = desc.len() / dim;
        let nb = n.div_ceil(LANES);
        let mut data = vec![0.0f32; nb * dim * LANES];
        let mut norm2 = vec![f32::INFINITY; nb * LANES];
        for i in 0..n {
            let (b, l) = (i / LANES, i % LANES);
            let row = &desc[i * dim..(i + 1) * dim];
            for (k, v) in row.iter().enumerate() {
                data[(b * dim + k) * LANES + l] = *v;
            }
            norm2[i] = row.iter().map(|v| v * v).sum();
        }
        Blocked {
            data,
            norm2,
            n,
            dim,
        }
    }
}

/// a·b + c, fused where the caller's instruction set has FMA (one rounding instead of two).
#[inline(always)]
fn madd<const FUSED: bool>(a: f32, b: f32, c: f32) -> f32 {
    if FUSED { a.mul_add(b, c) } else { a * b + c }
}

type Best = Vec<(f32, u32)>;

impl Blocked {
    /// q · r for the LANES rows of block `b`.
    #[inline(always)]
    fn dots<const FUSED: bool>(&self, b: usize, q: &[f32]) -> [f32; LANES] {
        let block = &self.data[b * self.dim * LANES..(b + 1) * self.dim * LANES];
        let mut acc = [0.0f32; LANES];
        for (col, &qk) in block.chunks_exact(LANES).zip(q) {
            for l in 0..LANES {
                acc[l] = madd::<FUSED>(qk, col[l], acc[l]);
            }
        }
        acc
    }

    /// Index of the row nearest to `q` in L2 (ties to the lower index).
    #[inline(always)]
    fn nearest_generic<const FUSED: bool>(&self, q: &[f32]) -> usize {
        let (mut best, mut best_i) = (f32::INFINITY, 0usize);
        for b in 0..self.norm2.len() / LANES {
            let acc = self.dots::<FUSED>(b, q);
            // ‖q − r‖² − ‖q‖² = ‖r‖² − 2 q·r: ‖q‖² is common to every row.
            let norms = &self.norm2[b * LANES..(b + 1) * LANES];
            for l in 0..LANES {
                let s = norms[l] - 2.0 * acc[l];
                if s < best {
                    best = s;
                    best_i = b * LANES + l;
                }
            }
        }
        best_i.min(self.n.saturating_sub(1))
    }

    /// One pass over the distance matrix of `queries` (rows `first..`) against every row, for
    /// both directions at once: for each query its nearest row, and for each row its nearest
    /// query of this chunk, as (‖q − r‖², index) pairs. Both directions read the same matrix
    /// entries, so the mutual check compares like with like; ties go to the lower index.
    #[inline(always)]
    fn both_ways_generic<const FUSED: bool>(&self, queries: &[f32], first: usize) -> (Best, Best) {
        let nb = self.norm2.len() / LANES;
        let mut col_d = vec![f32::INFINITY; nb * LANES];
        let mut col_i = vec![u32::MAX; nb * LANES];
        let mut rows = Vec::with_capacity(queries.len() / self.dim);
        for (k, q) in queries.chunks_exact(self.dim).enumerate() {
            let qi = (first + k) as u32;
            let qn: f32 = q.iter().map(|v| v * v).sum();
            let mut rd = [f32::INFINITY; LANES];
            let mut ri = [0u32; LANES];
            for b in 0..nb {
                let acc = self.dots::<FUSED>(b, q);
                let norms = &self.norm2[b * LANES..(b + 1) * LANES];
                let cd = &mut col_d[b * LANES..(b + 1) * LANES];
                let ci = &mut col_i[b * LANES..(b + 1) * LANES];
                // Selects rather than branches, so the lanes stay vectorised.
                for l in 0..LANES {
                    let d = qn + norms[l] - 2.0 * acc[l];
                    let row_better = d < rd[l];
                    rd[l] = if row_better { d } else { rd[l] };
                    ri[l] = if row_better {
                        (b * LANES + l) as u32
                    } else {
                        ri[l]
                    };
                    let col_better = d < cd[l];
                    cd[l] = if col_better { d } else { cd[l] };
                    ci[l] = if col_better { qi } else { ci[l] };
                }
            }
            rows.push(lane_min(&rd, &ri));
        }
        let cols = col_d.into_iter().zip(col_i).take(self.n).collect();
        (rows, cols)
    }

    fn nearest(&self, isa: Isa, q: &[f32]) -> usize {
        match isa {
            // SAFETY: the variants are only constructed after detecting the features.
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => unsafe { self.nearest_avx512(q) },
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => unsafe { self.nearest_avx2(q) },
            Isa::Scalar => self.nearest_generic::<false>(q),
        }
    }

    fn both_ways(&self, isa: Isa, queries: &[f32], first: usize) -> (Best, Best) {
        match isa {
            // SAFETY: as above.
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => unsafe { self.both_ways_avx512(queries, first) },
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => unsafe { self.both_ways_avx2(queries, first) },
            Isa::Scalar => self.both_ways_generic::<false>(queries, first),
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn nearest_avx2(&self, q: &[f32]) -> usize {
        self.nearest_generic::<true>(q)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    fn nearest_avx512(&self, q: &[f32]) -> usize {
        self.nearest_generic::<true>(q)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn both_ways_avx2(&self, queries: &[f32], first: usize) -> (Best, Best) {
        self.both_ways_generic::<true>(queries, first)
    }

    /// As `both_ways_generic`, with the per-lane minimum updates as masked moves: LLVM keeps
    /// the generic selects scalar (a compare and branch per lane, as costly as the dots).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    fn both_ways_avx512(&self, queries: &[f32], first: usize) -> (Best, Best) {
        use std::arch::x86_64::*;
        const _: () = assert!(LANES == 16);
        let nb = self.norm2.len() / LANES;
        let mut col_d = vec![f32::INFINITY; nb * LANES];
        let mut col_i = vec![u32::MAX; nb * LANES];
        let mut rows = Vec::with_capacity(queries.len() / self.dim);
        let lane = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
        for (k, q) in queries.chunks_exact(self.dim).enumerate() {
            let qi = _mm512_set1_epi32((first + k) as i32);
            let qn = _mm512_set1_ps(q.iter().map(|v| v * v).sum());
            let mut rd = _mm512_set1_ps(f32::INFINITY);
            let mut ri = _mm512_setzero_si512();
            for b in 0..nb {
                let acc = self.dots::<true>(b, q);
                // SAFETY: norm2, col_d and col_i hold nb·16 elements; acc holds 16.
                unsafe {
                    let at = b * LANES;
                    let norms = _mm512_loadu_ps(self.norm2.as_ptr().add(at));
                    let d = _mm512_fnmadd_ps(
                        _mm512_set1_ps(2.0),
                        _mm512_loadu_ps(acc.as_ptr()),
                        _mm512_add_ps(qn, norms),
                    );
                    let m = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(d, rd);
                    rd = _mm512_mask_mov_ps(rd, m, d);
                    let idx = _mm512_add_epi32(_mm512_set1_epi32(at as i32), lane);
                    ri = _mm512_mask_mov_epi32(ri, m, idx);
                    let cp = col_d.as_mut_ptr().add(at);
                    let cd = _mm512_loadu_ps(cp);
                    let mc = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(d, cd);
                    _mm512_mask_storeu_ps(cp, mc, d);
                    _mm512_mask_storeu_epi32(col_i.as_mut_ptr().add(at).cast(), mc, qi);
                }
            }
            let (mut dl, mut il) = ([0.0f32; LANES], [0u32; LANES]);
            // SAFETY: both arrays hold 16 elements.
            unsafe {
                _mm512_storeu_ps(dl.as_mut_ptr(), rd);
                _mm512_storeu_si512(il.as_mut_ptr().cast(), ri);
            }
            rows.push(lane_min(&dl, &il));
        }
        let cols = col_d.into_iter().zip(col_i).take(self.n).collect();
        (rows, cols)
    }
}

/// For every row of `queries`, the index of its nearest row in `base` (parallel).
pub fn nearest_rows(queries: &[f32], base: &[f32], dim: usize) -> Vec<usize> {
    if dim == 0 || base.len() < dim {
        return Vec::new();
    }
    let blocked = Blocked::new(base, dim);
    let isa = Isa::detect();
    queries
        .par_chunks_exact(dim)
        .map(|q| blocked.nearest(isa, q))
        .collect()
}

/// Each `src` row's nearest `dst` row and each `dst` row's nearest `src` row (`u32::MAX`: none),
/// from one pass over the distance matrix (rayon over chunks of source rows, each with its own
/// column minima, merged by (distance, index) so the result does not depend on the split).
fn nearest_both_ways(src: &[f32], dst: &[f32], dim: usize) -> (Vec<u32>, Vec<u32>) {
    let blocked = Blocked::new(dst, dim);
    let isa = Isa::detect();
    let chunk_rows = 256;
    let parts: Vec<(Best, Best)> = src
        .par_chunks(chunk_rows * dim)
        .enumerate()
        .map(|(c, q)| blocked.both_ways(isa, q, c * chunk_rows))
        .collect();
    let mut col_best = vec![(f32::INFINITY, u32::MAX); blocked.n];
    let mut row_best = Vec::with_capacity(src.len() / dim);
    for (rows, cols) in parts {
        row_best.extend(rows.into_iter().map(|(_, j)| j));
        for (b, c) in col_best.iter_mut().zip(cols) {
            if c.0 < b.0 || (c.0 == b.0 && c.1 < b.1) {
                *b = c;
            }
        }
    }
    let n = blocked.n as u32;
    let rows = row_best
        .into_iter()
        .map(|j| if j < n { j } else { u32::MAX });
    (
        rows.collect(),
        col_best.into_iter().map(|(_, i)| i).collect(),
    )
}

/// Mutual nearest neighbours of `src` rows among `dst` rows and back.
fn mutual_pairs(src: &[f32], dst: &[f32], dim: usize) -> Vec<(usize, usize)> {
    let (fwd, back) = nearest_both_ways(src, dst, dim);
    fwd.into_iter()
        .enumerate()
        .filter(|&(i, j)| j != u32::MAX && back[j as usize] as usize == i)
        .map(|(i, j)| (i, j as usize))
        .collect()
}

/// The union of each `src` row's nearest `dst` row and each `dst` row's nearest `src` row,
/// sorted: the same pass as the mutual check, so every mutual pair is among them.
fn nearest_pairs_both_ways(src: &[f32], dst: &[f32], dim: usize) -> Vec<(usize, usize)> {
    let (fwd, back) = nearest_both_ways(src, dst, dim);
    let some = |(a, b): (usize, u32)| (b != u32::MAX).then_some((a, b as usize));
    let mut pairs: Vec<(usize, usize)> = (fwd.into_iter().enumerate().filter_map(some))
        .chain(
            back.into_iter()
                .enumerate()
                .filter_map(some)
                .map(|(j, i)| (i, j)),
        )
        .collect();
    pairs.sort_unstable();
    pairs.dedup();
    pairs
}

/// (source index, target index) pairs: each source keypoint with its nearest target keypoint in
/// descriptor space; with `mutual`, only pairs that are each other's nearest. Empty when either
/// side is empty or the descriptors disagree in dimension.
pub fn correspondences<'a, 'b>(
    src: impl Into<KeypointsRef<'a>>,
    dst: impl Into<KeypointsRef<'b>>,
    mutual: bool,
) -> Vec<(usize, usize)> {
    let (src, dst) = (src.into(), dst.into());
    if !matchable(&src, &dst) {
        return Vec::new();
    }
    if !mutual {
        let fwd = nearest_rows(src.desc, dst.desc, src.dim);
        return fwd.into_iter().enumerate().collect();
    }
    mutual_pairs(src.desc, dst.desc, src.dim)
}

/// Both sides hold keypoints whose arrays agree, with descriptors of one dimension.
fn matchable(src: &KeypointsRef<'_>, dst: &KeypointsRef<'_>) -> bool {
    !src.is_empty()
        && !dst.is_empty()
        && src.dim == dst.dim
        && src.is_consistent()
        && dst.is_consistent()
}

/// (source index, target index) pairs: each source keypoint with its `k` nearest target
/// keypoints in descriptor space and each target keypoint with its `k` nearest source keypoints,
/// the union, sorted. With `k` = 1 it keeps the true matches the mutual check drops when a
/// cross-modal keypoint's partner is nearest one way only (docs/DESIGN.md, "Correspondences");
/// empty when `k` = 0 and under the conditions of [`correspondences`].
pub fn knn_correspondences<'a, 'b>(
    src: impl Into<KeypointsRef<'a>>,
    dst: impl Into<KeypointsRef<'b>>,
    k: usize,
) -> Vec<(usize, usize)> {
    let (src, dst) = (src.into(), dst.into());
    if k == 0 || !matchable(&src, &dst) {
        return Vec::new();
    }
    if k == 1 {
        // The deployed rule: the vectorised pass, not the plain scan below.
        return nearest_pairs_both_ways(src.desc, dst.desc, src.dim);
    }
    let fwd = k_nearest_rows(src.desc, dst.desc, src.dim, k);
    let bwd = k_nearest_rows(dst.desc, src.desc, src.dim, k);
    let mut pairs: Vec<(usize, usize)> = fwd
        .into_iter()
        .enumerate()
        .flat_map(|(i, js)| js.into_iter().map(move |j| (i, j)))
        .chain(
            bwd.into_iter()
                .enumerate()
                .flat_map(|(j, is)| is.into_iter().map(move |i| (i, j))),
        )
        .collect();
    pairs.sort_unstable();
    pairs.dedup();
    pairs
}

/// For every row of `queries`, the indices of its `k` nearest rows of `base` in L2, nearest
/// first, ties to the lower index (parallel over queries; a plain scan, as the keypoint sets it
/// serves hold hundreds of rows).
fn k_nearest_rows(queries: &[f32], base: &[f32], dim: usize, k: usize) -> Vec<Vec<usize>> {
    let rows: Vec<&[f32]> = base.chunks_exact(dim).collect();
    queries
        .par_chunks_exact(dim)
        .map(|q| {
            let mut d: Vec<(f32, usize)> = rows
                .iter()
                .enumerate()
                .map(|(j, r)| (q.iter().zip(*r).map(|(a, b)| (a - b) * (a - b)).sum(), j))
                .collect();
            let k = k.min(d.len());
            let by = |a: &(f32, usize), b: &(f32, usize)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
            if k < d.len() {
                d.select_nth_unstable_by(k - 1, by);
                d.truncate(k);
            }
            d.sort_unstable_by(by);
            d.into_iter().map(|(_, j)| j).collect()
        })
        .collect()
}

/// The paired coordinate arrays the solvers take.
pub fn paired_points<'a, 'b>(
    src: impl Into<KeypointsRef<'a>>,
    dst: impl Into<KeypointsRef<'b>>,
    pairs: &[(usize, usize)],
) -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
    let (src, dst) = (src.into(), dst.into());
    pairs.iter().map(|&(i, j)| (src.xyz[i], dst.xyz[j])).unzip()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_kp(rng: &mut ChaCha8Rng, n: usize, dim: usize) -> Keypoints {
        Keypoints {
            xyz: vec![[0.0; 3]; n],
            desc: (0..n * dim)
                .map(|_| rng.random_range(-1.0f32..1.0))
                .collect(),
            dim,
            sigma: Some((0..n).map(|_| rng.random_range(0.0f32..1.0)).collect()),
        }
    }

    #[test]
    fn matches_brute_force_in_every_dimension() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        for (dim, n, m) in [(33, 57, 41), (128, 20, 100), (1, 5, 3), (7, 40, 17)] {
            let (a, b) = (random_kp(&mut rng, n, dim), random_kp(&mut rng, m, dim));
            let c = correspondences(&a, &b, false);
            assert_eq!(c.len(), n);
            for &(i, j) in &c {
                let d = |k: usize| {
                    (0..dim)
                        .map(|x| (a.row(i)[x] - b.row(k)[x]).powi(2))
                        .sum::<f32>()
                };
                let brute = (0..m).min_by(|&x, &y| d(x).total_cmp(&d(y))).unwrap();
                assert!(d(j) <= d(brute) + 1e-4, "dim {dim}: {j} vs {brute}");
            }
            for &(i, j) in &correspondences(&a, &b, true) {
                assert_eq!(correspondences(&b, &a, false)[j].1, i);
            }
        }
        let (a, b) = (random_kp(&mut rng, 5, 33), random_kp(&mut rng, 5, 32));
        assert!(correspondences(&a, &b, false).is_empty());
        assert!(correspondences(&a, &Keypoints::default(), false).is_empty());
    }

    #[test]
    fn knn_pairs_are_the_k_nearest_both_ways() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let (a, b) = (random_kp(&mut rng, 30, 16), random_kp(&mut rng, 45, 16));
        let d = |i: usize, j: usize| {
            (0..16)
                .map(|x| (a.row(i)[x] - b.row(j)[x]).powi(2))
                .sum::<f32>()
        };
        let pairs = knn_correspondences(&a, &b, 3);
        let mut want = Vec::new();
        for i in 0..30 {
            let mut js: Vec<usize> = (0..45).collect();
            js.sort_by(|&x, &y| d(i, x).total_cmp(&d(i, y)));
            want.extend(js[..3].iter().map(|&j| (i, j)));
        }
        for j in 0..45 {
            let mut is: Vec<usize> = (0..30).collect();
            is.sort_by(|&x, &y| d(x, j).total_cmp(&d(y, j)));
            want.extend(is[..3].iter().map(|&i| (i, j)));
        }
        want.sort_unstable();
        want.dedup();
        assert_eq!(pairs, want);
        // Every mutual pair is among them, and k beyond the set's size keeps every pair.
        for p in correspondences(&a, &b, true) {
            assert!(pairs.binary_search(&p).is_ok());
        }
        // k = 1 (the vectorised pass) is the union of the one-way nearest pairs both ways.
        let mut one: Vec<(usize, usize)> = correspondences(&a, &b, false);
        one.extend(
            correspondences(&b, &a, false)
                .into_iter()
                .map(|(j, i)| (i, j)),
        );
        one.sort_unstable();
        one.dedup();
        assert_eq!(knn_correspondences(&a, &b, 1), one);
        assert_eq!(knn_correspondences(&a, &b, 100).len(), 30 * 45);
        assert!(knn_correspondences(&a, &b, 0).is_empty());
    }

    #[test]
    fn mutual_pass_equals_two_nearest_searches_on_every_isa() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        // 600 source rows: several rayon chunks of 256, so the column-minimum merge runs.
        let (a, b) = (random_kp(&mut rng, 600, 33), random_kp(&mut rng, 70, 33));
        let d = |i: usize, j: usize| {
            (0..33)
                .map(|x| (a.row(i)[x] as f64 - b.row(j)[x] as f64).powi(2))
                .sum::<f64>()
        };
        let fwd: Vec<usize> = (0..600)
            .map(|i| {
                (0..70)
                    .min_by(|&x, &y| d(i, x).total_cmp(&d(i, y)))
                    .unwrap()
            })
            .collect();
        let back: Vec<usize> = (0..70)
            .map(|j| {
                (0..600)
                    .min_by(|&x, &y| d(x, j).total_cmp(&d(y, j)))
                    .unwrap()
            })
            .collect();
        let want: Vec<(usize, usize)> = (0..600)
            .filter(|&i| back[fwd[i]] == i)
            .map(|i| (i, fwd[i]))
            .collect();
        assert!(want.len() > 10);
        let blocked = Blocked::new(&b.desc, 33);
        let mut isas = vec![Isa::Scalar, Isa::detect()];
        isas.dedup();
        for isa in isas {
            let (rows, cols) = blocked.both_ways(isa, &a.desc, 0);
            let got: Vec<(usize, usize)> = rows
                .iter()
                .enumerate()
                .filter(|&(i, r)| cols[r.1 as usize].1 as usize == i)
                .map(|(i, r)| (i, r.1 as usize))
                .collect();
            assert_eq!(got, want, "{isa:?}");
        }
        assert_eq!(mutual_pairs(&a.desc, &b.desc, 33), want);
    }

    #[test]
    fn saliency_keeps_smallest_sigma() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let kp = random_kp(&mut rng, 50, 4);
        let top = top_n_by_saliency(&kp, 10);
        let s = kp.sigma.as_ref().unwrap();
        let mut sorted = s.clone();
        sorted.sort_by(f32::total_cmp);
        assert_eq!(top.len(), 10);
        assert_eq!(top.sigma.as_ref().unwrap()[9], sorted[9]);
        assert!(top.is_consistent());
    }
}
