//! Fixed-radius neighbourhoods of every point of a cloud, by a uniform grid with cells of the
//! radius: the points of one cell share their 27 neighbouring cells, so the candidates are
//! gathered once per cell as arrays and each point of the cell is scanned against them in a
//! loop that vectorises. For FPFH's ~22k points and 1.5 m this is several times faster than one
//! kd-tree query per point, and it finds exactly the points within the radius.

use rayon::prelude::*;
use rustc_hash::FxHashMap;

fn cell_of(p: &[f32; 3], inv: f32) -> [i32; 3] {
    [
        (p[0] * inv).floor() as i32,
        (p[1] * inv).floor() as i32,
        (p[2] * inv).floor() as i32,
    ]
}

/// Candidates of one cell's points, as arrays.
#[derive(Default)]
struct Scratch {
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
    idx: Vec<u32>,
    d2: Vec<f32>,
    hits: Vec<(u32, f32)>,
}

#[inline(always)]
fn squared_distances(p: [f32; 3], x: &[f32], y: &[f32], z: &[f32], out: &mut [f32]) {
    let n = out.len();
    let (x, y, z) = (&x[..n], &y[..n], &z[..n]);
    for k in 0..n {
        let (dx, dy, dz) = (x[k] - p[0], y[k] - p[1], z[k] - p[2]);
        out[k] = dx * dx + dy * dy + dz * dz;
    }
}

/// `f(i, hits)` for every point i, with hits = every (j, ‖p_j − p_i‖²) within `radius` (i
/// included, in no particular but deterministic order); the results in point order. Points must
/// be finite.
pub(crate) fn for_each_neighbourhood<T: Send>(
    points: &[[f32; 3]],
    radius: f32,
    f: impl Fn(usize, &[(u32, f32)]) -> T + Sync,
) -> Vec<T> {
    let n = points.len();
    if n == 0 {
        return Vec::new();
    }
    let cells = Cells::new(points, 1.0 / radius);
    let r2 = radius * radius;
    let isa = crate::consistency::Isa::detect();
    let per_cell: Vec<Vec<(u32, T)>> = cells
        .runs
        .par_iter()
        .map_init(Scratch::default, |sc, &(k, s, e)| {
            sc.gather(points, &cells, k);
            cells.order[s..e]
                .iter()
                .map(|&i| {
                    let hits = sc.within(points[i as usize], isa, r2);
                    (i, f(i as usize, hits))
                })
                .collect()
        })
        .collect();
    in_point_order(per_cell, n)
}

/// The points sorted by cell, and where each cell's run of them is.
struct Cells {
    /// Point indices by (cell, index).
    order: Vec<u32>,
    /// Cell → its run `order[start..end]`.
    runs_by_cell: FxHashMap<[i32; 3], (usize, usize)>,
    /// (cell, start, end) of every occupied cell, in `order`'s order.
    runs: Vec<([i32; 3], usize, usize)>,
}

impl Cells {
    fn new(points: &[[f32; 3]], inv: f32) -> Self {
        let n = points.len();
        let keys: Vec<[i32; 3]> = points.iter().map(|p| cell_of(p, inv)).collect();
        let mut order: Vec<u32> = (0..n as u32).collect();
        order.sort_unstable_by_key(|&i| (keys[i as usize], i));
        let mut runs_by_cell: FxHashMap<[i32; 3], (usize, usize)> = FxHashMap::default();
        let mut runs = Vec::new();
        let mut s = 0;
        while s < n {
            let k = keys[order[s] as usize];
            let mut e = s + 1;
            while e < n && keys[order[e] as usize] == k {
                e += 1;
            }
            runs_by_cell.insert(k, (s, e));
            runs.push((k, s, e));
            s = e;
        }
        Self {
            order,
            runs_by_cell,
            runs,
        }
    }
}

impl Scratch {
    /// Loads the points of cell `k` and its 26 neighbours as the candidates.
    #[inline]
    fn gather(&mut self, points: &[[f32; 3]], cells: &Cells, k: [i32; 3]) {
        self.x.clear();
        self.y.clear();
        self.z.clear();
        self.idx.clear();
        for dz in -1..=1 {
            for dy in -1..=1 {
                for dx in -1..=1 {
                    let Some(&(cs, ce)) =
                        cells.runs_by_cell.get(&[k[0] + dx, k[1] + dy, k[2] + dz])
                    else {
                        continue;
                    };
                    for &j in &cells.order[cs..ce] {
                        let p = points[j as usize];
                        self.x.push(p[0]);
                        self.y.push(p[1]);
                        self.z.push(p[2]);
                        self.idx.push(j);
                    }
                }
            }
        }
        self.d2.resize(self.idx.len(), 0.0);
    }

    /// The candidates within `r2` (squared) of `p`, with their squared distances.
    // Always inlined: it runs once per point, and outlined it would be one call per point shared
    // by every instantiation of the caller.
    #[inline(always)]
    fn within(&mut self, p: [f32; 3], isa: crate::consistency::Isa, r2: f32) -> &[(u32, f32)] {
        match isa {
            // SAFETY: the variants are only constructed after detection.
            #[cfg(target_arch = "x86_64")]
            crate::consistency::Isa::Avx512 => unsafe {
                d2_avx512(p, &self.x, &self.y, &self.z, &mut self.d2)
            },
            _ => squared_distances(p, &self.x, &self.y, &self.z, &mut self.d2),
        }
        // Branch-free: every candidate is written, the cursor passes only hits
        // (~15 % of candidates, so a branch per candidate mispredicts).
        self.hits.resize(self.idx.len(), (0, 0.0));
        let mut w = 0;
        for (k, &d2) in self.d2.iter().enumerate() {
            self.hits[w] = (self.idx[k], d2);
            w += (d2 <= r2) as usize;
        }
        &self.hits[..w]
    }
}

/// The per-cell results, (point index, result), in point order.
fn in_point_order<T>(per_cell: Vec<Vec<(u32, T)>>, n: usize) -> Vec<T> {
    let mut out: Vec<Option<T>> = (0..n).map(|_| None).collect();
    for (i, t) in per_cell.into_iter().flatten() {
        out[i as usize] = Some(t);
    }
    out.into_iter()
        .map(|t| t.expect("every point lies in its own cell"))
        .collect()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn d2_avx512(p: [f32; 3], x: &[f32], y: &[f32], z: &[f32], out: &mut [f32]) {
    squared_distances(p, x, y, z, out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};

    #[test]
    fn finds_exactly_the_points_within_the_radius() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        // Negative and positive coordinates: cells on both sides of zero.
        let pts: Vec<[f32; 3]> = (0..8000)
            .map(|_| std::array::from_fn(|_| rng.random_range(-6.0f32..6.0)))
            .collect();
        let got = for_each_neighbourhood(&pts, 1.3, |_, hits| {
            let mut v: Vec<u32> = hits.iter().map(|h| h.0).collect();
            v.sort_unstable();
            v
        });
        for (i, p) in pts.iter().enumerate().step_by(37) {
            let want: Vec<u32> = (0..pts.len() as u32)
                .filter(|&j| {
                    let q = pts[j as usize];
                    (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)
                        <= 1.3 * 1.3
                })
                .collect();
            assert!(want.len() > 5);
            assert_eq!(got[i], want, "point {i}");
        }
        assert!(for_each_neighbourhood(&[], 1.0, |_, _| 0).is_empty());
    }
}
