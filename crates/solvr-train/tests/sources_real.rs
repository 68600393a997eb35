//! A KITTI sequence as training data: the raw drive 0005 (91 stereo frames, LiDAR for frames 0–4)
//! becomes SGM submaps and scans whose inlier ratios under the OXTS poses are those of the same
//! place — a check of every frame on the way (camera, virtual LiDAR, Velodyne, world).

use solvr_train::inlier::{InlierConfig, inlier_ratio};
use solvr_train::sources::{SourceConfig, sequence_set};

#[test]
#[ignore = "needs SOLVR_DATA"]
fn raw_drive_gives_matching_submaps_and_scans() {
    let data = std::env::var_os("SOLVR_DATA").expect("needs SOLVR_DATA, the shared data folder: cargo test -- --include-ignored runs the data tests only with it set");
    let spec = format!(
        "{}:0005",
        std::path::Path::new(&data)
            .join("kitti-raw/2011_09_26")
            .display()
    );
    let cache = tempfile::tempdir().unwrap();
    let cfg = SourceConfig {
        scan_spacing_m: 0.0,
        ..SourceConfig::default()
    };
    let set = sequence_set(&spec, &cfg, cache.path(), &|_, _, _| {}).unwrap();
    assert_eq!(set.scans.len(), 5, "the drive has 5 scans");
    assert!(!set.submaps.is_empty());
    // The submap nearest the scans (frames 0–4 lie within its window) against scan 0.
    let scan = &set.scans[0];
    let (k, d) =
        solvr_train::dataset::nearest(&set.submaps, &scan.world_from_frame.translation.vector)
            .unwrap();
    let sub = &set.submaps[k];
    let t = scan.world_from_frame.inverse() * sub.world_from_frame;
    let ic = InlierConfig::default();
    let r = inlier_ratio(&sub.cloud, &scan.cloud, &t, &ic);
    // A wrong frame anywhere (a transposed rotation, the camera instead of the virtual LiDAR)
    // puts the two clouds metres apart and the ratio near 0.
    let shifted = nalgebra::Translation3::new(3.0, 0.0, 0.0) * t;
    let r_off = inlier_ratio(&sub.cloud, &scan.cloud, &shifted, &ic);
    eprintln!("submap {k} at {d:.1} m from scan 0: ratio {r:.3} (shifted 3 m: {r_off:.3})");
    // Measured: 0.236 at the true pose, 0.042 shifted by 3 m.
    assert!(r > 0.15, "ratio {r}");
    assert!(r > 3.0 * r_off, "{r} vs shifted {r_off}");
    // The second call reads the cache.
    let again = sequence_set(&spec, &cfg, cache.path(), &|_, _, _| {}).unwrap();
    assert_eq!(again.submaps.len(), set.submaps.len());
}
