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
    let out_pcd = dir.join("map.pcd");
    let (ok, out, err) = solvr(&[
        "export-ply",
        raw.to_str().unwrap(),
        "--frames",
        "0..10",
        "--voxel",
        "0.2",
        "--out",
        out_pcd.to_str().unwrap(),
        "--json",
    ]);
    assert!(ok, "{err}");
    let j: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(j["points"].as_u64().unwrap() as usize, map.len());
    assert_eq!(
        (j["scans"].as_u64(), j["frames_without_lidar"].as_u64()),
        (Some(5), Some(5))
    );
    assert_eq!(solvr_io::read_cloud(&out_pcd).unwrap().len(), map.len());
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

/// Ranges and output paths are checked before any data is read: every case here names a dataset
/// that does not exist, so an error about the dataset would mean the check came too late.
#[test]
fn bad_parameters_and_outputs_are_refused_before_any_work() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("a-file");
    std::fs::write(&file, b"x").unwrap();
    let full = dir.path().join("full");
    std::fs::create_dir(&full).unwrap();
    std::fs::write(full.join("000000.bin"), b"old").unwrap();
    let (f, full_s) = (file.to_str().unwrap(), full.to_str().unwrap());
    let missing = "/nonexistent/solvr-dataset";
    let fresh = dir.path().join("fresh");
    let fresh = fresh.to_str().unwrap();
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec!["submaps", missing, "--voxel", "1e-6", "--out", fresh],
            "accepted range",
        ),
        (
            vec!["submaps", missing, "--voxel", "1e9", "--out", fresh],
            "accepted range",
        ),
        (vec!["depth", missing, "--max-depth", "0"], "accepted range"),
        (
            vec!["depth", missing, "--max-depth", "nan"],
            "accepted range",
        ),
        (vec!["depth", missing, "--max-depth=-5"], "accepted range"),
        (
            vec!["index", missing, "--min-spacing=-1", "--out", fresh],
            "accepted range",
        ),
        (
            vec!["index", missing, "--keypoints", "0", "--out", fresh],
            "accepted range",
        ),
        (vec!["submaps", missing, "--out", f], "is a file"),
        (vec!["submaps", missing, "--out", full_s], "not empty"),
        (vec!["index", missing, "--out", full_s], "is a folder"),
        (
            vec!["depth", missing, "--out", "x.jpg"],
            "unknown output format",
        ),
        (
            vec!["localize", missing, missing, "--out", "/proc/solvr-traj"],
            "/proc",
        ),
    ];
    for (args, want) in cases {
        let (ok, _, err) = solvr(&args);
        assert!(!ok, "{args:?} succeeded");
        assert!(
            err.contains(want) && !err.contains(missing),
            "{args:?}: `{err}` lacks `{want}` or reached the dataset"
        );
    }
    // With --force the check passes and the run goes on to the (missing) dataset.
    let (ok, _, err) = solvr(&["submaps", missing, "--out", full_s, "--force"]);
    assert!(!ok && err.contains(missing), "{err}");
    assert!(
        full.join("000000.bin").exists(),
        "a failed run leaves the folder as it was"
    );
}
