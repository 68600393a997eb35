//! The second scan of a place for the LiDAR-pair descriptor loss (`loss_weights.lidar_pair`):
//! two scans of one place sample its surfaces differently, and the local descriptors must match
//! across that before they can match a scan to a stereo submap.

use crate::augment::{AugmentConfig, augment};
use crate::dataset::TrainSet;
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use solvr_core::{Iso3, PointCloud};

/// A scan of `set` other than `s` whose origin lies within `max_dist` of scan `s`'s, drawn at
/// random; one of the other drive when the set's drives are known and one is in reach (the
/// sampling differs most between drives). `None` when no other scan is that close.
pub fn partner(set: &TrainSet, s: usize, max_dist: f64, rng: &mut ChaCha8Rng) -> Option<usize> {
    let at = set.scans[s].world_from_frame.translation.vector;
    let near: Vec<usize> = (0..set.scans.len())
        .filter(|&j| {
            j != s && (set.scans[j].world_from_frame.translation.vector - at).norm() <= max_dist
        })
        .collect();
    let other: Vec<usize> = match &set.drives {
        Some(d) => near
            .iter()
            .copied()
            .filter(|&j| d.scans[j] != d.scans[s])
            .collect(),
        None => Vec::new(),
    };
    let pool = if other.is_empty() { near } else { other };
    (!pool.is_empty()).then(|| pool[rng.random_range(0..pool.len())])
}

/// The ground truth between the two inputs: scan `s` as the network saw it (`p_from_s`: its
/// augmentation and pair motion) and scan `q` as the network saw it (`q_in_from_q`).
pub fn q_in_from_p(
    set: &TrainSet,
    s: usize,
    q: usize,
    p_from_s: &Iso3,
    q_in_from_q: &Iso3,
) -> Iso3 {
    let q_from_s = set.scans[q].world_from_frame.inverse() * set.scans[s].world_from_frame;
    q_in_from_q * q_from_s * p_from_s.inverse()
}

/// For each scan the network saw (its set, its index, and `p_from_s`, how it was moved), a
/// partner scan, augmented: (the batch position and the truth `q_in_from_p`, the cloud), in batch
/// order, for those with a partner in reach.
pub fn draw(
    seen: &[(&TrainSet, usize, Iso3)],
    max_dist: f64,
    cfg: &AugmentConfig,
    rng: &mut ChaCha8Rng,
) -> (Vec<(usize, Iso3)>, Vec<PointCloud>) {
    let (mut pairs, mut clouds) = (Vec::new(), Vec::new());
    for (i, &(set, s, p_from_s)) in seen.iter().enumerate() {
        let Some(q) = partner(set, s, max_dist, rng) else {
            continue;
        };
        let (cloud, q_aug) = augment(&set.scans[q].cloud, cfg, rng);
        pairs.push((i, q_in_from_p(set, s, q, &p_from_s, &q_aug)));
        clouds.push(cloud);
    }
    (pairs, clouds)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::{Drives, PosedCloud};
    use rand::SeedableRng;

    fn place(x: f64) -> PosedCloud {
        PosedCloud {
            cloud: PointCloud::new(vec![[0.0, 0.0, 0.0]]),
            world_from_frame: Iso3::translation(x, 0.0, 0.0),
        }
    }

    #[test]
    fn partner_is_near_and_prefers_the_other_drive() {
        let mut set = TrainSet::new("t", vec![], [0.0, 1.0, 2.5, 10.0].map(place).to_vec());
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        // One drive: any other scan within reach, never itself nor the far one.
        for _ in 0..20 {
            let p = partner(&set, 0, 3.0, &mut rng).unwrap();
            assert!(p == 1 || p == 2, "{p}");
        }
        assert_eq!(partner(&set, 3, 3.0, &mut rng), None);
        // Scans 0 and 1 from drive 0, scan 2 from drive 1: scan 0's partner is scan 2.
        set.drives = Some(Drives {
            submaps: vec![],
            scans: vec![0, 0, 1, 1],
        });
        for _ in 0..20 {
            assert_eq!(partner(&set, 0, 3.0, &mut rng), Some(2));
        }
        // Nothing of the other drive in reach: fall back to the same drive.
        assert_eq!(partner(&set, 1, 1.2, &mut rng), Some(0));
    }

    #[test]
    fn pair_transform_maps_one_input_onto_the_other() {
        let yaw = |a: f64, t: [f64; 3]| {
            Iso3::from_parts(
                nalgebra::Translation3::new(t[0], t[1], t[2]),
                nalgebra::UnitQuaternion::from_euler_angles(0.0, 0.0, a),
            )
        };
        let world_from = [yaw(0.3, [5.0, 1.0, 0.0]), yaw(-0.4, [7.0, 2.0, 0.1])];
        let set = TrainSet::new(
            "t",
            vec![],
            world_from
                .iter()
                .map(|w| PosedCloud {
                    cloud: PointCloud::new(vec![]),
                    world_from_frame: *w,
                })
                .collect(),
        );
        let (p_from_s, q_in_from_q) = (yaw(1.1, [0.5, -2.0, 0.0]), yaw(-2.0, [1.0, 0.3, 0.2]));
        let world = nalgebra::Point3::new(9.0, -3.0, 1.5);
        // One world point as each input holds it.
        let in_p = p_from_s * world_from[0].inverse() * world;
        let in_q = q_in_from_q * world_from[1].inverse() * world;
        let moved = q_in_from_p(&set, 0, 1, &p_from_s, &q_in_from_q) * in_p;
        assert!((moved - in_q).norm() < 1e-9, "{moved} vs {in_q}");
    }
}
