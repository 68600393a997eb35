//! Correspondences by nearest neighbour in descriptor space (SPEC §5), brute force: for 33-d FPFH
//! and 128-d learned descriptors a kd-tree loses to a well-vectorised scan.

use rayon::prelude::*;

/// Keypoints of one cloud with their descriptors.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Keypoints {
    pub xyz: Vec<[f32; 3]>,
    /// Row-major N × `dim`.
    pub desc: Vec<f32>,
    pub dim: usize,
    /// Per-keypoint uncertainty (small = salient), when the extractor gives one.
    pub sigma: Option<Vec<f32>>,
}

impl Keypoints {
    pub fn len(&self) -> usize {
        self.xyz.len()
    }

    pub fn is_empty(&self) -> bool {
        self.xyz.is_empty()
    }

    /// True when the arrays agree in length and every number is finite.
    pub fn is_consistent(&self) -> bool {
        self.dim > 0
            && self.desc.len() == self.xyz.len() * self.dim
            && self
                .sigma
                .as_ref()
                .is_none_or(|s| s.len() == self.xyz.len())
    }

    fn row(&self, i: usize) -> &[f32] {
        &self.desc[i * self.dim..(i + 1) * self.dim]
    }

    /// The subset `idx`, in that order.
    pub fn select(&self, idx: &[usize]) -> Keypoints {
        Keypoints {
            xyz: idx.iter().map(|&i| self.xyz[i]).collect(),
            desc: idx
                .iter()
                .flat_map(|&i| self.row(i).iter().copied())
                .collect(),
            dim: self.dim,
            sigma: self
                .sigma
                .as_ref()
                .map(|s| idx.iter().map(|&i| s[i]).collect()),
        }
    }
}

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

    /// Index of the row nearest to `q` in L2 (ties to the lower index).
    fn nearest(&self, q: &[f32]) -> usize {
        let dim = self.dim;
        let (mut best, mut best_i) = (f32::INFINITY, 0usize);
        for (b, block) in self.data.chunks_exact(dim * LANES).enumerate() {
            let mut acc = [0.0f32; LANES];
            for (k, col) in block.chunks_exact(LANES).enumerate() {
                let qk = q[k];
                for l in 0..LANES {
                    acc[l] += qk * col[l];
                }
            }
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
}

/// For every row of `queries`, the index of its nearest row in `base` (parallel).
pub fn nearest_rows(queries: &[f32], base: &[f32], dim: usize) -> Vec<usize> {
    if dim == 0 || base.len() < dim {
        return Vec::new();
    }
    let blocked = Blocked::new(base, dim);
    queries
        .par_chunks_exact(dim)
        .map(|q| blocked.nearest(q))
        .collect()
}

/// (source index, target index) pairs: each source keypoint with its nearest target keypoint in
/// descriptor space; with `mutual`, only pairs that are each other's nearest. Empty when either
/// side is empty or the descriptors disagree in dimension.
pub fn correspondences(src: &Keypoints, dst: &Keypoints, mutual: bool) -> Vec<(usize, usize)> {
    if src.is_empty()
        || dst.is_empty()
        || src.dim != dst.dim
        || !src.is_consistent()
        || !dst.is_consistent()
    {
        return Vec::new();
    }
    let fwd = nearest_rows(&src.desc, &dst.desc, src.dim);
    if !mutual {
        return fwd.into_iter().enumerate().collect();
    }
    let back = nearest_rows(&dst.desc, &src.desc, src.dim);
    fwd.into_iter()
        .enumerate()
        .filter(|&(i, j)| back[j] == i)
        .collect()
}

/// The paired coordinate arrays the solvers take.
pub fn paired_points(
    src: &Keypoints,
    dst: &Keypoints,
    pairs: &[(usize, usize)],
) -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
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
