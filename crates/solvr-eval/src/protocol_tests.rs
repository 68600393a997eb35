use super::*;
use nalgebra::{UnitQuaternion, Vector3};

fn at(x: f64, y: f64, z: f64) -> Iso3 {
    Iso3::translation(x, y, z)
}

/// Map scans at x = 0, 10, 30, 100; queries at x = 1, 12, 60, 29 (query 3 also 4 m higher,
/// which must not count: distances are in the ground plane).
fn tiny() -> (Geometry, Vec<Vec<usize>>) {
    let db = [
        at(0.0, 0.0, 0.0),
        at(10.0, 0.0, 0.0),
        at(30.0, 0.0, 0.0),
        at(100.0, 0.0, 0.0),
    ];
    let q = [
        at(1.0, 0.0, 0.0),
        at(12.0, 0.0, 0.0),
        at(60.0, 0.0, 0.0),
        at(29.0, 0.0, 4.0),
    ];
    let ranked = vec![vec![1, 0, 2], vec![1, 2, 0], vec![3, 2, 1], vec![3, 0, 2]];
    (Geometry::new(&q, &db), ranked)
}

#[test]
fn recall_hand_case() {
    let (g, ranked) = tiny();
    let r5 = recall(&g, &ranked, 5.0, 3);
    assert_eq!(r5.evaluated, 3, "query 2 has nothing within 5 m");
    let v: Vec<f64> = r5.at.iter().map(|x| x.unwrap()).collect();
    assert_eq!(v, vec![1.0 / 3.0, 2.0 / 3.0, 1.0]);
    let r20 = recall(&g, &ranked, 20.0, 3);
    assert_eq!(r20.evaluated, 3);
    assert_eq!(r20.at_n(1), Some(2.0 / 3.0));
    assert_eq!(r20.at_n(2), Some(2.0 / 3.0));
    assert_eq!(r20.at_n(3), Some(1.0));
    assert_eq!(r20.at_n(0), None);
    // Within 5 m: queries 0, 1, 3 each have 1 of 4 scans; query 2 is not evaluated.
    assert_eq!(chance_recall_at_1(&g, 5.0), Some(0.25));
    assert_eq!(chance_recall_at_1(&g, 0.1), None);
    let none = recall(&g, &ranked, 0.1, 2);
    assert_eq!(none.evaluated, 0);
    assert_eq!(none.at_n(1), None);
}

#[test]
fn top1_counts_only_successful_retrievals() {
    let (g, ranked) = tiny();
    // Query 2's and 3's top-1 (scan 3) are 40 m and 71 m away: not registered.
    assert_eq!(top1_pairs(&g, &ranked, 20.0), vec![(0, 1), (1, 1)]);
}

#[test]
fn comprehensive_counts_every_scan_within_radius() {
    let (g, _) = tiny();
    assert_eq!(
        comprehensive_pairs(&g, 20.0),
        vec![(0, 0), (0, 1), (1, 0), (1, 1), (1, 2), (3, 1), (3, 2)]
    );
}

#[test]
fn ground_plane_follows_the_lidar_vertical() {
    // KITTI odometry style world: y points down, so the LiDAR's z axis is world −y.
    let level = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2);
    let db = [Iso3::from_parts(Vector3::new(0.0, 0.0, 0.0).into(), level)];
    let q = [at(3.0, 7.0, 4.0)];
    let g = Geometry::new(&q, &db);
    assert!((g.up - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-12);
    assert!((g.distance(0, 0) - 5.0).abs() < 1e-12, "y is vertical here");
}

fn pr(rre: f64, rte: f64, success: bool, d: f64) -> PairResult {
    PairResult {
        query: 0,
        db: 0,
        distance_m: d,
        rre_deg: rre,
        rte_m: rte,
        success,
        inliers: 10,
        ms: 2.0,
        failed: false,
        confidence: None,
        localized: false,
        agrees: false,
        agreeing: Vec::new(),
        rank: 0,
        estimate: None,
    }
}

#[test]
fn score_thresholds() {
    let gt = Iso3::new(Vector3::new(5.0, 1.0, 0.0), Vector3::new(0.0, 0.0, 0.2));
    let off = |deg: f64, dx: f64| {
        let d = Iso3::new(
            Vector3::new(dx, 0.0, 0.0),
            Vector3::new(0.0, 0.0, deg.to_radians()),
        );
        Iso3::from_parts(
            (gt.translation.vector + d.translation.vector).into(),
            d.rotation * gt.rotation,
        )
    };
    let ok = score(0, 0, 3.0, Some((&off(4.0, 1.9), 5, 1.0)), &gt);
    assert!(ok.success && (ok.rre_deg - 4.0).abs() < 1e-9 && (ok.rte_m - 1.9).abs() < 1e-9);
    assert!(!score(0, 0, 3.0, Some((&off(6.0, 0.0), 5, 1.0)), &gt).success);
    assert!(!score(0, 0, 3.0, Some((&off(0.0, 2.1), 5, 1.0)), &gt).success);
    let failed = score(0, 0, 3.0, None, &gt);
    assert!(failed.failed && !failed.success);
    assert!(
        (failed.rte_m - 26f64.sqrt()).abs() < 1e-9,
        "scored as identity"
    );
}

#[test]
fn summaries_hand_case() {
    let pairs = [
        pr(1.0, 0.5, true, 1.0),
        pr(10.0, 0.2, false, 3.0),
        pr(3.0, 1.5, true, 19.5),
    ];
    let t = top1_summary(&pairs);
    assert_eq!((t.pairs, t.successes), (3, 2));
    assert!((t.acc.unwrap() - 2.0 / 3.0).abs() < 1e-12);
    assert!((t.rre_deg.unwrap() - 2.0).abs() < 1e-12, "successes only");
    assert!((t.rte_m.unwrap() - 1.0).abs() < 1e-12);
    let c = comprehensive_summary(&pairs);
    assert!((c.rre_deg.unwrap() - 14.0 / 3.0).abs() < 1e-12, "all pairs");
    assert!((c.rte_m.unwrap() - 2.2 / 3.0).abs() < 1e-12);
    assert!(top1_summary(&[]).acc.is_none());

    let bins = success_by_distance(&pairs, 2.0, 20.0);
    assert_eq!(bins.len(), 10);
    assert_eq!((bins[0].pairs, bins[0].successes), (1, 1));
    assert_eq!((bins[1].pairs, bins[1].successes), (1, 0));
    assert_eq!(bins[9].pairs, 1);
    assert_eq!(bins[5].acc, None);
    assert_eq!(bins.iter().map(|b| b.pairs).sum::<usize>(), 3);

    let near = comprehensive_within(&pairs, NEAR_PAIR_M);
    assert_eq!(
        (near.pairs, near.successes),
        (2, 1),
        "the 19.5 m pair is out"
    );
    assert!((near.rte_m.unwrap() - 0.35).abs() < 1e-12);
    assert_eq!(comprehensive_within(&pairs, 0.5).acc, None);
}

#[test]
fn acceptance_counts_wrong_results_among_the_accepted() {
    // (correct against the truth, accepted by verification)
    let cases = [
        (true, true),
        (true, true),
        (true, false),
        (false, true),
        (false, false),
    ];
    let pairs: Vec<PairResult> = cases
        .iter()
        .map(|&(success, localized)| PairResult {
            success,
            localized,
            confidence: Some(if localized { 0.8 } else { 0.2 }),
            ..score(0, 0, 1.0, None, &Iso3::identity())
        })
        .collect();
    let a = acceptance_summary(&pairs);
    assert_eq!(
        (a.queries, a.correct, a.accepted, a.accepted_wrong),
        (5, 3, 3, 1)
    );
    assert_eq!(a.wrong_acceptance, Some(1.0 / 3.0));
    assert_eq!(a.correct_acceptance, Some(2.0 / 3.0));
    let none = acceptance_summary(&[]);
    assert_eq!(
        (none.wrong_acceptance, none.correct_acceptance),
        (None, None)
    );
}
