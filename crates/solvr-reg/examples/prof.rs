fn main() {
    let c = solvr_io::read_cloud(std::path::Path::new("/work/shared/data/kitti-raw/2011_09_26/2011_09_26_drive_0005_sync/velodyne_points/data/0000000000.bin")).unwrap();
    let cfg = solvr_reg::fpfh::FpfhConfig::default();
    for _ in 0..3 {
        let t = std::time::Instant::now();
        let k = solvr_reg::fpfh::fpfh_keypoints(&c, &cfg);
        eprintln!("total {:?} keypoints {}", t.elapsed(), k.len());
    }
    let k = solvr_reg::fpfh::fpfh_keypoints(&c, &cfg);
    let t = std::time::Instant::now();
    let p = solvr_reg::correspondences(&k, &k, true);
    eprintln!("mutual matching {:?} {}", t.elapsed(), p.len());
}
