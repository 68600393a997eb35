//! The binary's dataset commands on the real data: `inspect --json`, `export-ply`, `config dump`.

use std::path::PathBuf;
use std::process::Command;

fn solvr(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_solvr"))
        .args(args)
        .env("CI", "1")
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn data() -> PathBuf {
    std::env::var_os("SOLVR_DATA").map(PathBuf::from).expect("needs SOLVR_DATA, the shared data folder: cargo test -- --include-ignored runs the data tests only with it set")
}

#[test]
#[ignore = "needs SOLVR_DATA"]
fn inspect_json_on_real_data() {
    let d = data();
    let odo = d.join("kitti-odometry");
    let (ok, out, err) = solvr(&["inspect", odo.to_str().unwrap(), "--seq", "06", "--json"]);
    assert!(ok, "{err}");
    let j: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(j["frames"], 51);
    assert!((j["path_length_m"].as_f64().unwrap() - 59.86).abs() < 0.05);
    assert!((j["stereo_baseline_m"].as_f64().unwrap() - 0.5372).abs() < 5e-4);
    assert_eq!(j["frames_with_lidar"], 0);

    let raw = d.join("kitti-raw/2011_09_26");
    let (ok, out, err) = solvr(&["inspect", raw.to_str().unwrap(), "--seq", "0005", "--json"]);
    assert!(ok, "{err}");
    let j: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(j["frames"], 91);
    assert_eq!(j["frames_with_lidar"], 5);
    assert!((j["path_length_m"].as_f64().unwrap() - 33.49).abs() < 0.05);

    let (ok, out, _) = solvr(&["inspect", odo.to_str().unwrap(), "--seq", "06"]);
    assert!(ok && out.contains("note: no LiDAR"), "{out}");
    let (ok, _, err) = solvr(&["inspect", "/nonexistent/solvr-data"]);
    assert!(
        !ok && err.lines().count() == 1 && err.contains("/nonexistent/solvr-data"),
        "{err}"
    );
}

#[test]
#[ignore = "needs SOLVR_DATA"]
fn export_ply_and_config_dump() {
    let (ok, out, err) = solvr(&["config", "dump"]);
    assert!(ok, "{err}");
    assert!(out.contains("[dataset]"), "{out}");
    let d = data();
    let raw = d.join("kitti-raw/2011_09_26");
    let dir = std::env::temp_dir().join(format!("solvr-cli-io-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out_ply = dir.join("map.ply");
    let (ok, out, err) = solvr(&[
        "export-ply",
        raw.to_str().unwrap(),
        "--seq",
        "0005",
        "--frames",
        "0..10",
        "--voxel",
        "0.2",
        "--out",
        out_ply.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    assert!(
        out.contains("from 5 scan(s)") && out.contains("5 frame(s) without LiDAR"),
        "{out}"
    );
    let map = solvr_io::ply::read_ply(&out_ply).unwrap();
    assert!(map.len() > 10_000 && map.intensity.is_some());
    let (ok, _, err) = solvr(&[
        "export-ply",
        raw.to_str().unwrap(),
        "--frame",
        "7",
        "--out",
        out_ply.to_str().unwrap(),
    ]);
    assert!(!ok && err.contains("no LiDAR"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}
