//! Exact k-nearest-neighbour search by L2 over row-major descriptor matrices.
//!
//! Brute force is the right tool here: a map holds thousands of 256-d descriptors, so one query is a
//! few hundred thousand multiply-adds; a tree would not beat a vectorised scan at this dimension.

use rayon::prelude::*;

/// Rows scanned per rayon task; below this a single thread is faster than the fork overhead.
const CHUNK_ROWS: usize = 4096;

/// Squared L2 distance with eight independent accumulators, so that the compiler emits packed
/// SIMD adds without `-ffast-math` reassociation.
#[inline]
pub fn l2_squared(a: &[f32], b: &[f32]) -> f32 {
    debug_assert_eq!(a.len(), b.len());
    let mut acc = [0.0f32; 8];
    let (ca, ra) = a.split_at(a.len() / 8 * 8);
    let (cb, rb) = b.split_at(ca.len());
    for (x, y) in ca.chunks_exact(8).zip(cb.chunks_exact(8)) {
        for l in 0..8 {
            let d = x[l] - y[l];
            acc[l] += d * d;
        }
    }
    let mut s: f32 = acc.iter().sum();
    for (x, y) in ra.iter().zip(rb) {
        let d = x - y;
        s += d * d;
    }
    s
}

/// Keeps the k smallest (index, squared distance) pairs, sorted ascending; ties broken by index
/// so that results are deterministic across thread counts.
fn keep_k(mut v: Vec<(usize, f32)>, k: usize) -> Vec<(usize, f32)> {
    let cmp = |a: &(usize, f32), b: &(usize, f32)| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0));
    if v.len() > k && k > 0 {
        v.select_nth_unstable_by(k - 1, cmp);
        v.truncate(k);
    }
    v.sort_unstable_by(cmp);
    v.truncate(k);
    v
}

/// The `k` rows of `db` (row-major, `dim` columns) nearest to `query` by L2, as
/// (row, distance), nearest first. Rows containing NaN sort last.
pub fn top_k_l2(db: &[f32], dim: usize, query: &[f32], k: usize) -> Vec<(usize, f32)> {
    if dim == 0 || query.len() != dim || k == 0 {
        return Vec::new();
    }
    let n = db.len() / dim;
    let scan = |start: usize, rows: &[f32]| -> Vec<(usize, f32)> {
        let v = rows
            .chunks_exact(dim)
            .enumerate()
            .map(|(i, r)| {
                let d = l2_squared(r, query);
                (start + i, if d.is_nan() { f32::INFINITY } else { d })
            })
            .collect();
        keep_k(v, k)
    };
    let best = if n <= CHUNK_ROWS {
        scan(0, &db[..n * dim])
    } else {
        let parts: Vec<Vec<(usize, f32)>> = db[..n * dim]
            .par_chunks(CHUNK_ROWS * dim)
            .enumerate()
            .map(|(c, rows)| scan(c * CHUNK_ROWS, rows))
            .collect();
        keep_k(parts.into_iter().flatten().collect(), k)
    };
    best.into_iter().map(|(i, d)| (i, d.sqrt())).collect()
}

/// [`top_k_l2`] for many queries (row-major, `dim` columns), parallel over queries.
pub fn top_k_l2_batch(db: &[f32], dim: usize, queries: &[f32], k: usize) -> Vec<Vec<(usize, f32)>> {
    if dim == 0 {
        return Vec::new();
    }
    queries
        .par_chunks_exact(dim)
        .map(|q| top_k_l2(db, dim, q, k))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn brute(db: &[f32], dim: usize, q: &[f32], k: usize) -> Vec<usize> {
        let mut v: Vec<(usize, f64)> = db
            .chunks_exact(dim)
            .enumerate()
            .map(|(i, r)| {
                let d: f64 = r.iter().zip(q).map(|(a, b)| ((a - b) as f64).powi(2)).sum();
                (i, d)
            })
            .collect();
        v.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
        v.into_iter().take(k).map(|x| x.0).collect()
    }

    #[test]
    fn hand_case() {
        // Three 2-d rows; the query (1, 0) is at distance 1, 0, √2 from them.
        let db = [0.0, 0.0, 1.0, 0.0, 0.0, 1.0];
        let r = top_k_l2(&db, 2, &[1.0, 0.0], 2);
        assert_eq!(r[0].0, 1);
        assert_eq!(r[0].1, 0.0);
        assert_eq!(r[1].0, 0);
        assert!((r[1].1 - 1.0).abs() < 1e-6);
        assert_eq!(top_k_l2(&db, 2, &[1.0, 0.0], 10).len(), 3);
        assert!(
            top_k_l2(&db, 2, &[1.0], 1).is_empty(),
            "wrong dim is no result"
        );
    }

    #[test]
    fn matches_brute_force_across_chunks() {
        // Enough rows to take the parallel path; pseudo-random but deterministic values.
        let dim = 19;
        let n = CHUNK_ROWS * 2 + 77;
        let mut s = 12345u64;
        let mut rnd = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 33) as f32) / (1u64 << 31) as f32
        };
        let db: Vec<f32> = (0..n * dim).map(|_| rnd()).collect();
        let qs: Vec<f32> = (0..3 * dim).map(|_| rnd()).collect();
        let got = top_k_l2_batch(&db, dim, &qs, 7);
        for (qi, q) in qs.chunks_exact(dim).enumerate() {
            let ids: Vec<usize> = got[qi].iter().map(|x| x.0).collect();
            assert_eq!(ids, brute(&db, dim, q, 7));
            assert!(got[qi].windows(2).all(|w| w[0].1 <= w[1].1));
        }
    }

    #[test]
    fn nan_rows_sort_last() {
        let db = [f32::NAN, 0.0, 5.0, 5.0];
        let r = top_k_l2(&db, 2, &[0.0, 0.0], 2);
        assert_eq!(r[0].0, 1);
        assert_eq!(r[1].0, 0);
    }
}
