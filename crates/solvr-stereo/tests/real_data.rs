//! Middlebury Motorcycle and KITTI raw against LiDAR (need SOLVR_DATA).

use solvr_stereo::SgmConfig;
use solvr_stereo::eval::{eval_kitti, eval_middlebury};
use std::path::PathBuf;

fn data() -> PathBuf {
    std::env::var_os("SOLVR_DATA").map(PathBuf::from).expect("needs SOLVR_DATA, the shared data folder: cargo test -- --include-ignored runs the data tests only with it set")
}

#[test]
#[ignore = "needs SOLVR_DATA"]
fn middlebury_bad2_below_bound() {
    let d = data();
    let r = eval_middlebury(&SgmConfig::default(), &d.join("middlebury-motorcycle"), 1).unwrap();
    println!("{r:?}");
    assert!(
        r.metrics.bad2_pct < BAD2_BOUND,
        "bad-2.0 {} %",
        r.metrics.bad2_pct
    );
    assert!(
        r.metrics.mae_px < MAE_BOUND,
        "mean abs. error {} px",
        r.metrics.mae_px
    );
}

#[test]
#[ignore = "needs SOLVR_DATA"]
fn kitti_raw_depth_against_lidar() {
    let d = data();
    let raw = d.join("kitti-raw/2011_09_26");
    let r = eval_kitti(&SgmConfig::default(), &raw, Some("0005"), 5, 1, &|_| {}).unwrap();
    println!("{:?}", r.metrics);
    assert_eq!(r.metrics.frames_used, 5);
    assert!(
        r.metrics.median_rel_err < REL_BOUND,
        "median relative error {}",
        r.metrics.median_rel_err
    );
    assert!(
        r.metrics.lidar_coverage > COV_BOUND,
        "coverage {}",
        r.metrics.lidar_coverage
    );
}

// Bounds from the measurement with the default configuration (2 threads):
// bad-2.0 13.37 %, MAE 0.83 px; KITTI raw 0005 frames 0-4 median relative error 1.65 %, coverage
// 72.1 %. Every bound stays on the right side of OpenCV StereoSGBM 3WAY's figures in the same run
// (bad-2.0 18.1 %, MAE 1.03 px, 1.75 % at 70.3 % coverage), so a regression that loses the lead over
// the peer fails here. Coverage and error are bounded together because each can be bought with the
// other; the small margins absorb band-seam differences between thread counts.
const BAD2_BOUND: f64 = 15.0;
const MAE_BOUND: f64 = 1.0;
const REL_BOUND: f64 = 0.0172;
const COV_BOUND: f64 = 0.705;
