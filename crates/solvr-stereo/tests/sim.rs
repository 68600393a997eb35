//! Depth of the simulated town against the renderer's true depth (docs/DESIGN.md, stage 1, issue checks).

use solvr_sim::{CameraConfig, RunConfig, Town, TownConfig, kitti_calibration, plan_runs};
use solvr_stereo::{DepthEstimator, Sgm, SgmConfig};

// Measured with the defaults (P1 20, P2 70, equiangular sub-pixel): median 1.77 %
// within 30 m at 34 % coverage, median signed +0.1 %. Earlier defaults (P1 6, P2 80, parabolic
// sub-pixel) gave 2.23 % at 36 %.
// Coverage is low because the town's untextured facades and the road far ahead fail the
// uniqueness and left-right checks; the bound only guards against a matcher that buys accuracy by
// dropping almost everything.
#[test]
fn synthetic_world_depth_within_two_percent() {
    let town = Town::generate(7, &TownConfig::default());
    let calib = kitti_calibration();
    let runs = plan_runs(&town, &RunConfig::default(), &calib.cam_from_velo).unwrap();
    let config: SgmConfig = match std::env::var("SIM_CONFIG") {
        Ok(j) => serde_json::from_str(&j).unwrap(),
        Err(_) => SgmConfig::default(),
    };
    let sgm = Sgm::new(config);
    let mut signed = Vec::new();
    let mut rel = Vec::new();
    let (mut truth_30m, mut covered_30m) = (0usize, 0usize);
    for frame in [5usize, 25] {
        let st = town.render_stereo(
            &runs.mapping.town_from_cam[frame],
            &calib,
            &CameraConfig::default(),
            frame as u64,
        );
        let est = sgm.estimate(&st.left, &st.right, &calib).unwrap();
        for (z_est, z_true) in est.depth.iter().zip(&st.depth.depth) {
            if z_true.is_finite() && *z_true <= 30.0 {
                truth_30m += 1;
                if z_est.is_finite() {
                    covered_30m += 1;
                    rel.push((z_est - z_true).abs() / z_true);
                    signed.push((z_est - z_true) / z_true);
                }
            }
        }
    }
    rel.sort_by(f32::total_cmp);
    signed.sort_by(f32::total_cmp);
    println!("median signed rel. err {:.4}", signed[signed.len() / 2]);
    let median = rel[rel.len() / 2];
    let coverage = covered_30m as f32 / truth_30m as f32;
    println!(
        "simulated town, 2 frames: median rel. err {median:.4} within 30 m, coverage {coverage:.3}"
    );
    assert!(median < 0.02, "median relative depth error {median}");
    assert!(coverage > 0.3, "coverage within 30 m {coverage}");
}
