#[test]
fn quick() {
    let Some(d) = std::env::var_os("SOLVR_DATA") else { return };
    let d = std::path::PathBuf::from(d);
    for (p, s) in [("kitti-odometry", Some("06")), ("kitti-raw/2011_09_26", None)] {
        let seq = solvr_io::open(&d.join(p), s, None).unwrap();
        println!("{:#?}", solvr_io::summarize(seq.as_ref()).unwrap());
    }
}
