//! Recall@1 from global descriptors and positions (the per-epoch validation; solvr-eval has the
//! full protocol).

fn d3(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// Squared L2 distance of two descriptors.
pub fn l2_sq(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// Per query, the database entry with the nearest descriptor (L2, ties to the lower index);
/// `None` for an empty database.
pub fn nearest_l2(query_desc: &[Vec<f32>], db_desc: &[Vec<f32>]) -> Vec<Option<usize>> {
    let all = |n: usize| (0..n).collect::<Vec<_>>();
    nearest_l2_among(
        query_desc,
        db_desc,
        &all(query_desc.len()),
        &all(db_desc.len()),
    )
}

/// [`nearest_l2`] of the queries `q` against the database entries `d` only (indices into
/// `query_desc` / `db_desc`); each answer is a position in `d`. For validation splits, without
/// copying the descriptors out.
pub fn nearest_l2_among(
    query_desc: &[Vec<f32>],
    db_desc: &[Vec<f32>],
    q: &[usize],
    d: &[usize],
) -> Vec<Option<usize>> {
    q.iter()
        .map(|&qi| {
            d.iter()
                .enumerate()
                .map(|(k, &di)| (k, l2_sq(&db_desc[di], &query_desc[qi])))
                .min_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)))
                .map(|(k, _)| k)
        })
        .collect()
}

/// (hits, evaluated) of Recall@1 for any retrieval: the queries with a database entry within
/// `radius` are evaluated, and a hit is one whose retrieved entry lies within `radius`.
pub fn hits_at_1(
    retrieved: &[Option<usize>],
    query_pos: &[[f64; 3]],
    db_pos: &[[f64; 3]],
    radius: f64,
) -> (usize, usize) {
    let (mut hits, mut evaluated) = (0, 0);
    for (r, qp) in retrieved.iter().zip(query_pos) {
        if !db_pos.iter().any(|p| d3(p, qp) <= radius) {
            continue;
        }
        evaluated += 1;
        hits += r.is_some_and(|i| d3(&db_pos[i], qp) <= radius) as usize;
    }
    (hits, evaluated)
}

/// Recall@1 of any retrieval: [`hits_at_1`] as a fraction, `None` when no query can be
/// evaluated.
pub fn recall_of(
    retrieved: &[Option<usize>],
    query_pos: &[[f64; 3]],
    db_pos: &[[f64; 3]],
    radius: f64,
) -> Option<f64> {
    let (hits, evaluated) = hits_at_1(retrieved, query_pos, db_pos, radius);
    (evaluated > 0).then(|| hits as f64 / evaluated as f64)
}

/// Fraction of queries, among those with a database entry within `radius`, whose nearest database
/// descriptor (L2) belongs to an entry within `radius`. `None` when no query can be evaluated.
pub fn recall_at_1(
    query_desc: &[Vec<f32>],
    query_pos: &[[f64; 3]],
    db_desc: &[Vec<f32>],
    db_pos: &[[f64; 3]],
    radius: f64,
) -> Option<f64> {
    recall_of(&nearest_l2(query_desc, db_desc), query_pos, db_pos, radius)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_computed() {
        let db = vec![vec![0.0, 0.0], vec![1.0, 0.0], vec![5.0, 5.0]];
        let db_pos = [[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [100.0, 0.0, 0.0]];
        // q0 at x=1 retrieves db0 (hit); q1 at x=9 also retrieves db0 (miss); q2 at x=50 has no
        // entry within 5 m and is not evaluated.
        let q = vec![vec![0.1, 0.0], vec![0.2, 0.1], vec![5.0, 5.0]];
        let q_pos = [[1.0, 0.0, 0.0], [9.0, 0.0, 0.0], [50.0, 0.0, 0.0]];
        assert_eq!(recall_at_1(&q, &q_pos, &db, &db_pos, 5.0), Some(0.5));
        assert_eq!(recall_at_1(&q[2..], &q_pos[2..], &db, &db_pos, 5.0), None);
    }

    #[test]
    fn nearest_among_answers_positions_in_the_subset() {
        let db = vec![vec![0.0], vec![1.0], vec![2.0], vec![3.0]];
        let q = vec![vec![0.9], vec![2.9]];
        assert_eq!(nearest_l2(&q, &db), vec![Some(1), Some(3)]);
        // Queries 1 then 0 against entries 2 and 0 only: query 1 (2.9) finds entry 2, at
        // position 0; query 0 (0.9) finds entry 0, at position 1.
        assert_eq!(
            nearest_l2_among(&q, &db, &[1, 0], &[2, 0]),
            vec![Some(0), Some(1)]
        );
        // Ties go to the earlier position; an empty database answers None.
        assert_eq!(
            nearest_l2_among(&[vec![1.0]], &db, &[0], &[2, 0]),
            vec![Some(0)]
        );
        assert_eq!(nearest_l2_among(&q, &db, &[0], &[]), vec![None]);
    }
}
