//! verify, across a sequence: a single submap can fit a wrong place as well as the right one —
//! in a town of repeated blocks, a crossing seen at 90° fits a submap like its own (simulated
//! validation towns: 13 of 38 results whose fit passed 0.5 were wrong places, fits up to 0.69).
//! What a wrong place rarely does is agree with its neighbours: the submaps before and after were
//! fused along the same trajectory, so their estimates, moved by the trajectory's own motion
//! between them, must land on this one's.

use solvr_core::Iso3;

/// How far two estimates of one pose, one carried over from a neighbour by the trajectory's
/// motion, may differ and still agree: 1.5× the success rule (5°, 2 m), as each may be off by
/// up to the rule.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Agreement {
    pub max_m: f64,
    pub max_deg: f64,
}

impl Default for Agreement {
    fn default() -> Self {
        Self {
            max_m: 3.0,
            max_deg: 7.5,
        }
    }
}

/// `agrees[k]`: estimate k (a `world_from_submap` of the map's world) agrees with the estimate of
/// submap k − 1 or k + 1 carried over by the trajectory (`trajectory[k]`: the submap's pose in
/// the frame of the poses it was fused with). Submaps without an estimate agree with nothing.
pub fn agreeing_neighbours(
    estimates: &[Option<Iso3>],
    trajectory: &[Iso3],
    tol: &Agreement,
) -> Vec<bool> {
    let n = estimates.len().min(trajectory.len());
    (0..n)
        .map(|k| {
            let Some(est) = estimates[k] else {
                return false;
            };
            [k.checked_sub(1), Some(k + 1)]
                .into_iter()
                .flatten()
                .filter(|&m| m < n)
                .any(|m| {
                    estimates[m].is_some_and(|other| {
                        let carried = other * trajectory[m].inverse() * trajectory[k];
                        let (rre_deg, rte_m) = solvr_core::se3::pose_error(&est, &carried);
                        rte_m <= tol.max_m && rre_deg <= tol.max_deg
                    })
                })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn pose(x: f64, y: f64, yaw: f64) -> Iso3 {
        Iso3::from_parts(
            Translation3::new(x, y, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
        )
    }

    #[test]
    fn neighbours_on_the_trajectory_agree_and_a_wrong_place_does_not() {
        // The trajectory in its own (odometry) frame; the map's world is turned and shifted.
        let trajectory: Vec<Iso3> = (0..4).map(|k| pose(10.0 * k as f64, 0.0, 0.0)).collect();
        let world_from_odo = pose(100.0, -50.0, 0.7);
        let truth: Vec<Iso3> = trajectory.iter().map(|t| world_from_odo * t).collect();
        let mut estimates: Vec<Option<Iso3>> = truth.iter().map(|t| Some(*t)).collect();
        // Submap 1 off by 1 m (within the rule): still agrees. Submap 3 at a wrong crossing.
        estimates[1] = Some(pose(1.0, 0.0, 0.0) * truth[1]);
        estimates[3] = Some(pose(-40.0, 30.0, 1.57) * truth[3]);
        let a = agreeing_neighbours(&estimates, &trajectory, &Agreement::default());
        assert_eq!(a, vec![true, true, true, false]);
        // Alone, or with its only neighbour missing, nothing agrees.
        estimates[2] = None;
        let a = agreeing_neighbours(&estimates, &trajectory, &Agreement::default());
        assert_eq!(a, vec![true, true, false, false]);
        assert_eq!(
            agreeing_neighbours(&[Some(truth[0])], &trajectory[..1], &Agreement::default()),
            vec![false]
        );
    }
}
