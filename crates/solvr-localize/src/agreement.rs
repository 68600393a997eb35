//! verify, across a sequence: a single submap can fit a wrong place as well as the right one —
//! in a town of repeated blocks, a crossing seen at 90° fits a submap like its own (simulated
//! validation towns: 13 of 38 results whose fit passed 0.5 were wrong places, fits up to 0.69).
//! What a wrong place rarely does is agree with its neighbours: the submaps before and after were
//! fused along the same trajectory, so their estimates, moved by the trajectory's own motion
//! between them, must land on this one's.

use serde::{Deserialize, Serialize};
use solvr_core::Iso3;

/// When estimates of one pose agree, and how many must. Two estimates agree when one, carried
/// over from its submap by the trajectory's motion, lands within 3 m and 7.5° of the other: 1.5×
/// the success rule (5°, 2 m), as each may be off by up to the rule.
///
/// Asking for 2 agreeing submaps among the 12 either side, where an adjacent one used to be
/// enough, was chosen on simulated towns 101, 102, 201 and 202 (csm, committed weights; 143
/// queries, 28 correct): a correct result's immediate neighbours are correct only as often as
/// retrieval is (11 of 28 accepted), a wider window finds the correct ones further along (25 of
/// 28), and the second agreeing submap rejects the consecutive pairs placed one block along a
/// street, which agree with each other (docs/DESIGN.md, verification).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Agreement {
    pub max_m: f64,
    pub max_deg: f64,
    /// Submaps up to this many places before or after along the run are asked.
    pub window: usize,
    /// An estimate is accepted when at least this many of them agree with it (0: its fit
    /// alone decides).
    pub min_support: usize,
}

impl Default for Agreement {
    fn default() -> Self {
        Self {
            max_m: 3.0,
            max_deg: 7.5,
            window: 12,
            min_support: 2,
        }
    }
}

/// `agreeing[k]`: the submaps m within `tol.window` places of k whose estimate (a
/// `world_from_submap` of the map's world), carried over to k by the trajectory
/// (`trajectory[k]`: the submap's pose in the frame of the poses it was fused with), lands on
/// k's own. Submaps without an estimate agree with nothing.
pub fn agreeing(
    estimates: &[Option<Iso3>],
    trajectory: &[Iso3],
    tol: &Agreement,
) -> Vec<Vec<usize>> {
    let n = estimates.len().min(trajectory.len());
    (0..n)
        .map(|k| {
            carried_errors(estimates, trajectory, k, tol.window)
                .filter(|&(_, rre_deg, rte_m)| rte_m <= tol.max_m && rre_deg <= tol.max_deg)
                .map(|(m, ..)| m)
                .collect()
        })
        .collect()
}

/// For submap k with an estimate, each other submap m within `window` places that has one:
/// (m, RRE °, RTE m) between k's estimate and m's carried over to k by the trajectory. Empty
/// when k has no estimate.
fn carried_errors<'a>(
    estimates: &'a [Option<Iso3>],
    trajectory: &'a [Iso3],
    k: usize,
    window: usize,
) -> impl Iterator<Item = (usize, f64, f64)> + 'a {
    let n = estimates.len().min(trajectory.len());
    let own = estimates.get(k).copied().flatten();
    (k.saturating_sub(window)..n.min(k + window + 1))
        .filter(move |&m| m != k)
        .filter_map(move |m| {
            let est = own?;
            let carried = estimates[m]? * trajectory[m].inverse() * trajectory[k];
            let (rre_deg, rte_m) = solvr_core::se3::pose_error(&est, &carried);
            Some((m, rre_deg, rte_m))
        })
}

/// What agreement along the run says of one submap.
#[derive(Clone, Debug, PartialEq)]
pub struct RunVerdict {
    /// The submaps whose estimates agree with this one ([`agreeing`]).
    pub agreeing: Vec<usize>,
    /// They are as many as `tol.min_support` asks for, and no better-supported estimate near it
    /// contradicts it.
    pub agrees: bool,
    /// The run's answer for this submap ([`consensus`]), `world_from_submap`.
    pub world_from_submap: Option<Iso3>,
}

/// verify, across the run: which estimates have the support `tol` asks for and are not
/// contradicted by a better-supported one ([`contradicted`]), and the run's consensus pose of
/// each submap. `localize` and the evaluation both judge a run with this.
pub fn along_the_run(
    estimates: &[Option<Iso3>],
    trajectory: &[Iso3],
    tol: &Agreement,
) -> Vec<RunVerdict> {
    let agreeing = agreeing(estimates, trajectory, tol);
    let fused = consensus(estimates, trajectory, &agreeing);
    let support: Vec<usize> = agreeing.iter().map(Vec::len).collect();
    let refused = contradicted(estimates, trajectory, &support, tol);
    agreeing
        .into_iter()
        .zip(fused)
        .zip(refused)
        .map(|((agreeing, world_from_submap), refused)| RunVerdict {
            agrees: agreeing.len() >= tol.min_support && !refused,
            agreeing,
            world_from_submap,
        })
        .collect()
}

/// `contradicted[k]`: a submap within `tol.window` places of k has more support than k and an
/// estimate that, carried over to k, lands more than twice the agreement tolerance from k's —
/// the run places the same stretch in two places, and k is the weaker. A stretch of a street
/// that aliases another one block away agrees with itself (simulated town 20: four consecutive
/// submaps placed 132 m off alike, two of them fitting); the right estimates just after it agree
/// with each other more. Twice the tolerance, so two right estimates (each within the success
/// rule) never contradict each other.
pub fn contradicted(
    estimates: &[Option<Iso3>],
    trajectory: &[Iso3],
    support: &[usize],
    tol: &Agreement,
) -> Vec<bool> {
    let n = estimates.len().min(trajectory.len()).min(support.len());
    (0..n)
        .map(|k| {
            carried_errors(&estimates[..n], &trajectory[..n], k, tol.window).any(
                |(m, rre_deg, rte_m)| {
                    support[m] > support[k]
                        && (rte_m > 2.0 * tol.max_m || rre_deg > 2.0 * tol.max_deg)
                },
            )
        })
        .collect()
}

/// The run's estimate of each submap: its own estimate averaged with the agreeing ones
/// (`agreeing`, from [`agreeing`]) carried over to it — the mean translation and the normalised
/// mean of the quaternions, signs aligned to its own. A lone estimate is its own; a submap
/// without one has none. Each estimate may be off by up to the success rule; those agreeing
/// with it are off independently, so their mean is nearer the truth (simulated towns 101, 102,
/// 201, 202: an accepted result 2.43 m off, among agreeing ones 1–2 m off).
pub fn consensus(
    estimates: &[Option<Iso3>],
    trajectory: &[Iso3],
    agreeing: &[Vec<usize>],
) -> Vec<Option<Iso3>> {
    agreeing
        .iter()
        .enumerate()
        .map(|(k, with)| {
            let own = estimates[k]?;
            let carried = with
                .iter()
                .filter_map(|&m| Some(estimates[m]? * trajectory[m].inverse() * trajectory[k]));
            let all: Vec<Iso3> = std::iter::once(own).chain(carried).collect();
            Some(mean_pose(&all, &own))
        })
        .collect()
}

fn mean_pose(poses: &[Iso3], reference: &Iso3) -> Iso3 {
    let n = poses.len() as f64;
    let t = poses.iter().fold(nalgebra::Vector3::zeros(), |acc, p| {
        acc + p.translation.vector
    }) / n;
    let r0 = reference.rotation.coords;
    let q = poses.iter().fold(nalgebra::Vector4::zeros(), |acc, p| {
        let c = p.rotation.coords;
        if c.dot(&r0) < 0.0 { acc - c } else { acc + c }
    });
    let rotation = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::from(q));
    Iso3::from_parts(nalgebra::Translation3::from(t), rotation)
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
        let (trajectory, truth, mut estimates) = straight_run(4);
        let adjacent = Agreement {
            window: 1,
            min_support: 1,
            ..Agreement::default()
        };
        // Submap 1 off by 1 m (within the rule): still agrees. Submap 3 at a wrong crossing.
        estimates[1] = Some(pose(1.0, 0.0, 0.0) * truth[1]);
        estimates[3] = Some(pose(-40.0, 30.0, 1.57) * truth[3]);
        let a = agrees(&estimates, &trajectory, &adjacent);
        assert_eq!(a, vec![true, true, true, false]);
        // Alone, or with its only neighbour missing, nothing agrees.
        estimates[2] = None;
        let a = agrees(&estimates, &trajectory, &adjacent);
        assert_eq!(a, vec![true, true, false, false]);
        assert_eq!(
            agrees(&[Some(truth[0])], &trajectory[..1], &adjacent),
            vec![false]
        );
    }

    #[test]
    fn a_wider_window_reaches_past_wrong_neighbours_and_support_rejects_a_wrong_pair() {
        let (trajectory, truth, mut estimates) = straight_run(7);
        // 1 and 2: one block along the street, consistently (they agree with each other); 4 and
        // 5 lost. 0, 3 and 6 are right but none has a right neighbour next to it.
        let block = pose(0.0, 60.0, 0.0);
        estimates[1] = Some(block * truth[1]);
        estimates[2] = Some(block * truth[2]);
        estimates[4] = None;
        estimates[5] = None;
        let near = Agreement {
            window: 1,
            min_support: 1,
            ..Agreement::default()
        };
        assert_eq!(
            agrees(&estimates, &trajectory, &near),
            vec![false, true, true, false, false, false, false]
        );
        let wide = Agreement {
            window: 3,
            min_support: 2,
            ..near
        };
        assert_eq!(agreeing(&estimates, &trajectory, &wide)[3], vec![0, 6]);
        assert_eq!(
            agrees(&estimates, &trajectory, &wide),
            vec![false, false, false, true, false, false, false]
        );
        // The default asks two of the twelve either side: the three right ones support each
        // other, the wrong pair has only itself.
        assert_eq!(
            agrees(&estimates, &trajectory, &Agreement::default()),
            vec![true, false, false, true, false, false, true]
        );
    }

    #[test]
    fn a_stretch_placed_a_block_off_alike_yields_to_the_better_supported_run() {
        let (trajectory, _, mut estimates) = straight_run(9);
        // 0–2 one block along the street, consistently: each has the other two as support.
        let block = pose(0.0, 130.0, 0.0);
        for e in &mut estimates[..3] {
            *e = Some(block * e.unwrap());
        }
        let tol = Agreement::default();
        let run = along_the_run(&estimates, &trajectory, &tol);
        assert_eq!(run[0].agreeing, vec![1, 2]);
        // 3–8 agree with each other (support 5 > 2): the stretch is refused, they are not.
        let a: Vec<bool> = run.iter().map(|v| v.agrees).collect();
        assert_eq!(
            a,
            vec![false, false, false, true, true, true, true, true, true]
        );
        // Alone, the stretch would have been accepted.
        let alone = agrees(&estimates[..3], &trajectory[..3], &tol);
        assert_eq!(alone, vec![true, true, true]);
        // Right estimates 4 m apart (each within the rule) do not contradict each other.
        let (trajectory, truth, mut estimates) = straight_run(4);
        estimates[0] = Some(truth[0] * pose(1.9, 0.0, 0.0));
        estimates[1] = Some(truth[1] * pose(-1.9, 0.0, 0.0));
        let support = vec![0, 3, 3, 3];
        assert_eq!(
            contradicted(&estimates, &trajectory, &support, &tol),
            vec![false; 4]
        );
    }

    #[test]
    fn the_consensus_averages_agreeing_estimates_and_leaves_lone_ones() {
        let (trajectory, truth, mut estimates) = straight_run(4);
        // 0 is 2.4 m and 2° off, 1 and 2 right, 3 elsewhere.
        estimates[0] = Some(truth[0] * pose(2.4, 0.0, 2f64.to_radians()));
        estimates[3] = Some(pose(-40.0, 30.0, 1.57) * truth[3]);
        let tol = Agreement::default();
        let agreeing = agreeing(&estimates, &trajectory, &tol);
        assert_eq!(agreeing[0], vec![1, 2]);
        let fused = consensus(&estimates, &trajectory, &agreeing);
        let (rre_deg, rte_m) = solvr_core::se3::pose_error(&fused[0].unwrap(), &truth[0]);
        assert!(rte_m < 0.9 && rre_deg < 0.8, "{rte_m} m {rre_deg}°");
        // Alone, the wrong one stays what it was; a submap without an estimate gets none.
        assert_eq!(fused[3], estimates[3]);
        estimates[2] = None;
        let run = along_the_run(&estimates, &trajectory, &tol);
        assert!(run[2].world_from_submap.is_none() && !run[2].agrees);
        assert_eq!(run[3].world_from_submap, estimates[3]);
    }

    /// A run along x, 10 m between submaps, in its own (odometry) frame; the map's world is
    /// turned and shifted. The estimates start right.
    fn straight_run(n: usize) -> (Vec<Iso3>, Vec<Iso3>, Vec<Option<Iso3>>) {
        let trajectory: Vec<Iso3> = (0..n).map(|k| pose(10.0 * k as f64, 0.0, 0.0)).collect();
        let world_from_odo = pose(100.0, -50.0, 0.7);
        let truth: Vec<Iso3> = trajectory.iter().map(|t| world_from_odo * t).collect();
        let estimates = truth.iter().map(|t| Some(*t)).collect();
        (trajectory, truth, estimates)
    }

    fn agrees(estimates: &[Option<Iso3>], trajectory: &[Iso3], tol: &Agreement) -> Vec<bool> {
        along_the_run(estimates, trajectory, tol)
            .iter()
            .map(|v| v.agrees)
            .collect()
    }
}
