//! A 3-D kd-tree over `f32` points (kiddo's immutable tree), with the queries solvr needs.

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;
use std::num::NonZero;

type Tree = ImmutableKdTree<f32, 3>;
type Sq = SquaredEuclidean<f32>;

/// `tree` is `None` for an empty point set (kiddo refuses to build one).
pub struct KdTree3 {
    tree: Option<Tree>,
    len: usize,
}

impl KdTree3 {
    pub fn new(points: &[[f32; 3]]) -> Self {
        Self {
            tree: if points.is_empty() {
                None
            } else {
                Tree::new_from_slice(points).ok()
            },
            len: points.len(),
        }
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Index and Euclidean distance of the nearest point, `None` for an empty tree.
    pub fn nearest(&self, q: &[f32; 3]) -> Option<(usize, f32)> {
        let n = self.tree.as_ref()?.query(q).nearest_one::<Sq>().execute();
        Some((n.item as usize, n.distance.sqrt()))
    }

    /// Distance to the nearest point for every query, in parallel (`f32::INFINITY` when empty).
    pub fn nearest_distances(&self, queries: &[[f32; 3]]) -> Vec<f32> {
        queries
            .par_iter()
            .map(|q| self.nearest(q).map_or(f32::INFINITY, |(_, d)| d))
            .collect()
    }

    /// The `k` nearest points as (index, distance), nearest first.
    pub fn nearest_k(&self, q: &[f32; 3], k: usize) -> Vec<(usize, f32)> {
        let (Some(tree), Some(k)) = (&self.tree, NonZero::new(k.min(self.len))) else {
            return Vec::new();
        };
        tree.query(q)
            .nearest_n::<Sq>(k)
            .execute()
            .into_iter()
            .map(|n| (n.item as usize, n.distance.sqrt()))
            .collect()
    }

    /// All points within `radius` as (index, distance), in no particular order.
    pub fn within(&self, q: &[f32; 3], radius: f32) -> Vec<(usize, f32)> {
        let Some(tree) = &self.tree else {
            return Vec::new();
        };
        tree.query(q)
            .within::<Sq>(radius * radius)
            .unsorted()
            .execute()
            .into_iter()
            .map(|n| (n.item as usize, n.distance.sqrt()))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_brute_force() {
        let pts: Vec<[f32; 3]> = (0..500)
            .map(|i| {
                let f = i as f32;
                [
                    (f * 0.37).sin() * 10.0,
                    (f * 0.11).cos() * 10.0,
                    (f * 0.07).sin(),
                ]
            })
            .collect();
        let t = KdTree3::new(&pts);
        let q = [0.3, -0.2, 0.1];
        let brute = pts
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let d =
                    ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt();
                (i, d)
            })
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap();
        let (_, d) = t.nearest(&q).unwrap();
        assert!((d - brute.1).abs() < 1e-5);
        let w = t.within(&q, 3.0);
        let wb = pts
            .iter()
            .filter(|p| {
                ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)) <= 9.0
            })
            .count();
        assert_eq!(w.len(), wb);
        assert_eq!(t.nearest_k(&q, 5).len(), 5);
        assert!(KdTree3::new(&[]).nearest(&q).is_none());
    }
}
