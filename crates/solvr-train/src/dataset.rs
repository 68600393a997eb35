//! Training sets: submaps (anchors) and LiDAR scans (candidates) with their world poses.

use crate::sources::{Progress, sequence_set, sim_set};
use solvr_core::{Iso3, PointCloud, Result};

/// A cloud in its own (virtual) LiDAR frame and that frame's world pose.
#[derive(Clone, Debug)]
pub struct PosedCloud {
    pub cloud: PointCloud,
    pub world_from_frame: Iso3,
}

impl PosedCloud {
    /// The frame's origin in the world.
    pub fn position(&self) -> [f64; 3] {
        let t = self.world_from_frame.translation.vector;
        [t.x, t.y, t.z]
    }
}

/// One sequence's anchors (submaps) and candidates (scans); poses share one world frame.
#[derive(Clone, Debug)]
pub struct TrainSet {
    pub name: String,
    pub submaps: Vec<PosedCloud>,
    pub scans: Vec<PosedCloud>,
    /// The drive each submap and scan comes from, when the set holds several (a simulated
    /// town's mapping and query runs); `None` for one drive or when unknown.
    pub drives: Option<Drives>,
}

/// Drive indices parallel to a set's `submaps` and `scans`.
#[derive(Clone, Debug, PartialEq)]
pub struct Drives {
    pub submaps: Vec<u8>,
    pub scans: Vec<u8>,
}

/// The place of `places` nearest to the position `t` (world frame), and its distance (m).
pub fn nearest(places: &[PosedCloud], t: &nalgebra::Vector3<f64>) -> Option<(usize, f64)> {
    places
        .iter()
        .enumerate()
        .map(|(j, p)| (j, (p.world_from_frame.translation.vector - t).norm()))
        .min_by(|a, b| a.1.total_cmp(&b.1))
}

impl TrainSet {
    /// A set without drive labels.
    pub fn new(name: impl Into<String>, submaps: Vec<PosedCloud>, scans: Vec<PosedCloud>) -> Self {
        Self {
            name: name.into(),
            submaps,
            scans,
            drives: None,
        }
    }

    /// The submaps' and the scans' positions in the ground plane (`[x, y, 0]`, axes orthogonal
    /// to the scans' mean vertical), so that distances between them are the evaluation's
    /// ground-plane distances ([`solvr_core::ground::Geometry`]).
    pub fn positions(&self) -> (Vec<[f64; 3]>, Vec<[f64; 3]>) {
        let poses = |ps: &[PosedCloud]| ps.iter().map(|p| p.world_from_frame).collect::<Vec<_>>();
        let g = solvr_core::ground::Geometry::new(&poses(&self.submaps), &poses(&self.scans));
        let flat = |v: &[nalgebra::Vector3<f64>]| -> Vec<[f64; 3]> {
            v.iter()
                .map(|p| {
                    let [x, y] = g.ground_xy(p);
                    [x, y, 0.0]
                })
                .collect()
        };
        (flat(&g.query_xyz), flat(&g.db_xyz))
    }

    pub fn submap_pairs(&self) -> Vec<(&PointCloud, Iso3)> {
        self.submaps
            .iter()
            .map(|p| (&p.cloud, p.world_from_frame))
            .collect()
    }
    /// LiDAR to LiDAR: the query drive's scans become the anchors and the mapping drive's
    /// scans the candidates, as `solvr eval --query-source lidar` pairs them. An anchor is
    /// then never its own candidate. Refused for a set without two labelled drives.
    pub fn with_scans_as_anchors(self) -> Result<TrainSet> {
        let Some(d) = &self.drives else {
            solvr_core::invalid!(
                "{}: data.anchors = \"scans\" needs a set with two drives (a simulated town)",
                self.name
            );
        };
        let of = |drive: u8| -> Vec<PosedCloud> {
            self.scans
                .iter()
                .zip(&d.scans)
                .filter(|(_, x)| **x == drive)
                .map(|(p, _)| p.clone())
                .collect()
        };
        let (queries, map) = (of(1), of(0));
        if queries.is_empty() || map.is_empty() {
            solvr_core::invalid!(
                "{}: data.anchors = \"scans\" needs scans of both drives",
                self.name
            );
        }
        Ok(TrainSet {
            drives: Some(Drives {
                submaps: vec![1; queries.len()],
                scans: vec![0; map.len()],
            }),
            name: self.name,
            submaps: queries,
            scans: map,
        })
    }

    pub fn scan_pairs(&self) -> Vec<(&PointCloud, Iso3)> {
        self.scans
            .iter()
            .map(|p| (&p.cloud, p.world_from_frame))
            .collect()
    }
}

/// The training and validation sets a config asks for: toy worlds, simulated towns and
/// KITTI-format sequences, in that order. Towns and sequences are built once and cached.
pub fn from_config(
    cfg: &crate::TrainConfig,
    progress: Progress,
) -> Result<(Vec<TrainSet>, Vec<TrainSet>)> {
    use rayon::prelude::*;
    if !cfg.has_data() {
        solvr_core::invalid!(
            "train config: no training data (data.toy_seeds, data.sim_seeds and data.sequences are all empty)"
        );
    }
    let d = &cfg.data;
    let build = |toy: &[u64], sim: &[u64], seqs: &[String]| -> Result<Vec<TrainSet>> {
        let mut sets: Vec<TrainSet> = toy
            .par_iter()
            .map(|s| crate::synthetic::toy_town(*s, &d.toy))
            .collect();
        for &s in sim {
            sets.push(sim_set(s, &d.source, &cfg.cache, progress)?);
        }
        for s in seqs {
            sets.push(sequence_set(s, &d.source, &cfg.cache, progress)?);
        }
        Ok(sets)
    };
    let anchored = |sets: Vec<TrainSet>| -> Result<Vec<TrainSet>> {
        match d.anchors {
            crate::config::Anchors::Submaps => Ok(sets),
            crate::config::Anchors::Scans => sets
                .into_iter()
                .map(TrainSet::with_scans_as_anchors)
                .collect(),
        }
    };
    Ok((
        anchored(build(&d.toy_seeds, &d.sim_seeds, &d.sequences)?)?,
        anchored(build(&d.toy_val_seeds, &d.sim_val_seeds, &d.val_sequences)?)?,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn place(x: f64) -> PosedCloud {
        PosedCloud {
            cloud: PointCloud::default(),
            world_from_frame: Iso3::translation(x, 0.0, 0.0),
        }
    }

    #[test]
    fn scans_as_anchors_pair_the_query_drive_with_the_map_drive() {
        let mut set = TrainSet::new(
            "t",
            vec![place(0.0)],
            (0..5).map(|i| place(i as f64)).collect(),
        );
        assert!(
            set.clone().with_scans_as_anchors().is_err(),
            "no drives: refused"
        );
        set.drives = Some(Drives {
            submaps: vec![1],
            scans: vec![0, 1, 0, 1, 1],
        });
        let l2l = set.with_scans_as_anchors().unwrap();
        let xs = |p: &[PosedCloud]| p.iter().map(|p| p.position()[0]).collect::<Vec<_>>();
        assert_eq!(xs(&l2l.submaps), [1.0, 3.0, 4.0]);
        assert_eq!(xs(&l2l.scans), [0.0, 2.0]);
        let d = l2l.drives.unwrap();
        assert_eq!((d.submaps, d.scans), (vec![1; 3], vec![0; 2]));
    }
}
