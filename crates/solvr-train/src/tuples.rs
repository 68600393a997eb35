//! Training tuples from inlier ratios: the two thresholds of SOLVR and EgoNN's single one (docs/DESIGN.md, learning).

use crate::inlier::InlierTable;
use serde::{Deserialize, Serialize};
use solvr_core::Iso3;

/// `alpha_pr`: place-recognition positives (triplet loss); `alpha_reg`: registration positives
/// (the three local losses); `negative_dist`: a scan farther than this from the submap's
/// reference position is a negative. The single-threshold baseline sets `alpha_pr == alpha_reg`.
///
/// `positive_max_dist` also bounds the place-recognition positives by distance: 5 m, the radius
/// at which Recall@1 is scored, so the global objective asks for what is measured. In street
/// canyons the inlier ratio hardly falls with distance: facades seen by a submap are seen by
/// every scan along the street (simulated towns: median ratio 0.39 at 0–5 m, 0.15–0.24 at
/// 30–35 m, the 90th percentile ≈ 0.5 out to 40 m). By ratio alone, a third of the scans
/// 20–40 m away were positives, and beyond `negative_dist` also negatives.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Thresholds {
    pub alpha_pr: f32,
    pub alpha_reg: f32,
    pub negative_dist: f64,
    /// PosedCloud-recognition positives lie within this distance (m); at most `negative_dist`.
    pub positive_max_dist: f64,
}

impl Default for Thresholds {
    fn default() -> Self {
        Self {
            alpha_pr: 0.3,
            alpha_reg: 0.1,
            negative_dist: 20.0,
            positive_max_dist: 5.0,
        }
    }
}

impl Thresholds {
    /// EgoNN's baseline: one positive threshold for both losses.
    pub fn single(alpha: f32) -> Self {
        Self {
            alpha_pr: alpha,
            alpha_reg: alpha,
            ..Self::default()
        }
    }
}

/// The candidates of one anchor submap, as scan indices in increasing order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Tuple {
    pub anchor: usize,
    pub pr_positives: Vec<usize>,
    pub reg_positives: Vec<usize>,
    pub negatives: Vec<usize>,
}

/// One tuple per submap. Distances are in the ground plane between the submap's reference
/// position and the scan position, as the evaluation measures them.
pub fn mine(
    table: &InlierTable,
    world_from_submap: &[Iso3],
    world_from_scan: &[Iso3],
    th: &Thresholds,
) -> Vec<Tuple> {
    let geo = solvr_core::ground::Geometry::new(world_from_submap, world_from_scan);
    (0..table.n_submaps)
        .map(|a| {
            let row = table.row(a);
            let mut t = Tuple {
                anchor: a,
                ..Default::default()
            };
            let max_pos = th.positive_max_dist.min(th.negative_dist);
            for (s, r) in row.iter().enumerate() {
                let d = geo.distance(a, s);
                if *r >= th.alpha_pr && d <= max_pos {
                    t.pr_positives.push(s);
                }
                if *r >= th.alpha_reg {
                    t.reg_positives.push(s);
                }
                if d > th.negative_dist {
                    t.negatives.push(s);
                }
            }
            t
        })
        .collect()
}

/// Relation of a scan to an anchor inside a batch, derived from the same rules as [`mine`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Relation {
    Positive,
    Negative,
    Neither,
}

impl Tuple {
    pub fn relation(&self, scan: usize) -> Relation {
        if self.pr_positives.binary_search(&scan).is_ok() {
            Relation::Positive
        } else if self.negatives.binary_search(&scan).is_ok() {
            Relation::Negative
        } else {
            Relation::Neither
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dual_and_single_thresholds() {
        let table = InlierTable {
            n_submaps: 1,
            n_scans: 4,
            pairs: vec![(0, 0, 0.6), (0, 1, 0.2), (0, 2, 0.05)],
        };
        let sub = [Iso3::identity()];
        let scans: Vec<Iso3> = [0.0, 5.0, 15.0, 25.0]
            .iter()
            .map(|x| Iso3::translation(*x, 0.0, 0.0))
            .collect();
        let t = &mine(&table, &sub, &scans, &Thresholds::default())[0];
        assert_eq!(t.pr_positives, vec![0]);
        assert_eq!(t.reg_positives, vec![0, 1]);
        assert_eq!(t.negatives, vec![3]);
        assert_eq!(t.relation(0), Relation::Positive);
        assert_eq!(t.relation(1), Relation::Neither);
        assert_eq!(t.relation(3), Relation::Negative);
        let s = &mine(&table, &sub, &scans, &Thresholds::single(0.1))[0];
        assert_eq!(s.pr_positives, vec![0, 1]);
        assert_eq!(s.reg_positives, vec![0, 1]);
        let s = &mine(&table, &sub, &scans, &Thresholds::single(0.3))[0];
        assert_eq!(s.reg_positives, vec![0]);
    }

    #[test]
    fn far_scans_are_never_positives() {
        // Scan 1 at 15 m and scan 2 at 25 m both explain the submap well (a long street).
        let table = InlierTable {
            n_submaps: 1,
            n_scans: 3,
            pairs: vec![(0, 0, 0.4), (0, 1, 0.5), (0, 2, 0.5)],
        };
        let sub = [Iso3::identity()];
        let scans: Vec<Iso3> = [2.0, 15.0, 25.0]
            .iter()
            .map(|x| Iso3::translation(*x, 0.0, 0.0))
            .collect();
        let t = &mine(&table, &sub, &scans, &Thresholds::default())[0];
        // A scan 2 m away but 6 m higher (a bridge above) is 2 m away in the ground plane.
        let above = [Iso3::translation(2.0, 0.0, 6.0)];
        let up = InlierTable {
            n_submaps: 1,
            n_scans: 1,
            pairs: vec![(0, 0, 0.4)],
        };
        assert_eq!(
            mine(&up, &sub, &above, &Thresholds::default())[0].pr_positives,
            vec![0]
        );
        assert_eq!(t.pr_positives, vec![0]);
        assert_eq!(t.reg_positives, vec![0, 1, 2]);
        assert_eq!(t.negatives, vec![2]);
        let wide = Thresholds {
            positive_max_dist: 100.0,
            ..Thresholds::default()
        };
        // Even unbounded, a negative (beyond 20 m) is not also a positive.
        assert_eq!(
            mine(&table, &sub, &scans, &wide)[0].pr_positives,
            vec![0, 1]
        );
    }
}
