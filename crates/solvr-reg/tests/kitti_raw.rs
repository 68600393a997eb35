//! FPFH + spectral matching on the real KITTI raw scans (needs SOLVR_DATA).

use nalgebra::Vector3;
use solvr_core::Iso3;
use solvr_reg::metrics::{rre_deg, rte, success};
use solvr_reg::{Method, PipelineConfig, register_clouds};
use std::path::PathBuf;

fn root() -> PathBuf {
    let d = std::env::var_os("SOLVR_DATA").expect("needs SOLVR_DATA, the shared data folder: cargo test -- --include-ignored runs the data tests only with it set");
    PathBuf::from(d).join("kitti-raw/2011_09_26")
}

#[test]
#[ignore = "needs SOLVR_DATA"]
fn fpfh_registers_scan_0_to_4_after_a_large_move() {
    let root = root();
    let seq = solvr_io::open(&root, None, None).unwrap();
    let scan = |i| seq.lidar(i).unwrap().expect("scan present");
    let (s0, s4) = (scan(0), scan(4));
    // velo4_from_velo0, then the source is moved by a yaw and shift the method is not told.
    let gt_raw = seq.world_from_velo(4).inverse() * seq.world_from_velo(0);
    let moved_from_velo0 = Iso3::new(Vector3::new(-7.0, 6.0, 0.0), Vector3::new(0.0, 0.0, 2.5));
    let source = s0.transformed(&moved_from_velo0);
    let gt = gt_raw * moved_from_velo0.inverse();
    for method in [Method::Spectral, Method::Ransac] {
        let cfg = PipelineConfig {
            solver: solvr_reg::Solver {
                method,
                ..Default::default()
            },
            ..Default::default()
        };
        let (r, stats) = register_clouds(&source, &s4, &cfg).unwrap();
        let (e_r, e_t) = (
            rre_deg(&r.target_from_source, &gt),
            rte(&r.target_from_source, &gt),
        );
        eprintln!(
            "{method}: {e_r:.2}° {e_t:.2} m, {} inliers, {:.0} ms ({stats:?})",
            r.inliers, r.ms
        );
        assert!(
            success(&r.target_from_source, &gt),
            "{method}: {e_r}° {e_t} m"
        );
    }
}
