//! The binary's dataset commands on the real data: `inspect --json`, `export-ply`, the settings
//! file (`config dump`, `--config`).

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
fn export_ply() {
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
    // Frames 0..10 at 0.2 m into `out`, with `extra` flags.
    let export_map = |out: &std::path::Path, extra: &[&str]| {
        let head = ["export-ply", raw.to_str().unwrap(), "--frames", "0..10"];
        let tail = ["--voxel", "0.2", "--out", out.to_str().unwrap()];
        solvr(&[&head[..], &tail, extra].concat())
    };
    let out_pcd = dir.join("map.pcd");
    let (ok, out, err) = export_map(&out_pcd, &["--json"]);
    assert!(ok, "{err}");
    let j: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(j["points"].as_u64().unwrap() as usize, map.len());
    assert_eq!(
        (j["scans"].as_u64(), j["frames_without_lidar"].as_u64()),
        (Some(5), Some(5))
    );
    let binary = solvr_io::read_cloud(&out_pcd).unwrap();
    assert_eq!(binary.len(), map.len());
    let packed = dir.join("packed.pcd");
    let (ok, _, err) = export_map(&packed, &["--compress"]);
    assert!(ok, "{err}");
    let head = std::fs::read(&packed).unwrap();
    assert!(head.windows(22).any(|w| w == b"DATA binary_compressed"));
    let unpacked = solvr_io::read_cloud(&packed).unwrap();
    assert_eq!(
        (unpacked.points, unpacked.intensity),
        (binary.points, binary.intensity)
    );
    let (ok, _, err) = solvr(&[
        "export-ply",
        raw.to_str().unwrap(),
        "--frame",
        "0",
        "--out",
        out_ply.to_str().unwrap(),
        "--compress",
    ]);
    assert!(
        !ok && err.contains("map.ply") && err.contains("not .pcd"),
        "{err}"
    );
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

/// SIGTERM mid-run: the interrupt handler removes what was being written and exits 143 (128 +
/// SIGTERM), as a shell reports a terminated job, instead of dying with half-written files.
#[cfg(target_os = "linux")]
#[test]
fn sigterm_exits_cleanly_and_leaves_no_temporaries() {
    let root = tempfile::tempdir().unwrap();
    let out = root.path().join("town");
    let mut child = Command::new(env!("CARGO_BIN_EXE_solvr"))
        .args(["simulate", "--seed", "3", "--frames", "400", "--out"])
        .arg(&out)
        .env("CI", "1")
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_millis(1500));
    let killed = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(143), "{status:?}");
    let mut left = Vec::new();
    for e in walk(root.path()) {
        let name = e.file_name().unwrap().to_string_lossy().into_owned();
        if name.contains(".tmp") || name.contains(".partial") {
            left.push(e);
        }
    }
    assert!(left.is_empty(), "temporaries left: {left:?}");
}

#[cfg(target_os = "linux")]
fn walk(dir: &std::path::Path) -> Vec<PathBuf> {
    let mut all = Vec::new();
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            all.extend(walk(&p));
        }
        all.push(p);
    }
    all
}

/// `depth`'s metric outputs on a real KITTI raw frame: KITTI's 16-bit disparity PNG (× 256, 0 =
/// none) agrees with the float depth through the calibration, z = f·B / d.
#[test]
#[ignore = "needs SOLVR_DATA"]
fn depth_writes_kitti_disparity_and_float_depth() {
    let raw = data().join("kitti-raw/2011_09_26");
    let dir = tempfile::tempdir().unwrap();
    let (d16, z, s) = (
        dir.path().join("disp.png"),
        dir.path().join("depth.npy"),
        dir.path().join("sigma.pfm"),
    );
    let (ok, _, err) = solvr(&[
        "depth",
        raw.to_str().unwrap(),
        "--frame",
        "3",
        "--disparity16",
        d16.to_str().unwrap(),
        "--depth",
        z.to_str().unwrap(),
        "--sigma",
        s.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    let (w, h, disp) = solvr_io::png::read_gray16(&d16).unwrap();
    let bytes = std::fs::read(&z).unwrap();
    let hl = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    assert_eq!(bytes.len(), 10 + hl + 4 * w * h, "one f32 per pixel");
    let depth: Vec<f32> = bytes[10 + hl..]
        .chunks(4)
        .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
        .collect();
    let seq = solvr_io::open(&raw, None, None).unwrap();
    let fb = seq.calib().fx * seq.calib().baseline;
    let mut checked = 0;
    for (d, z) in disp.iter().zip(&depth) {
        if *d > 0 && z.is_finite() {
            let from_disp = fb / (*d as f64 / 256.0);
            assert!(
                (from_disp - *z as f64).abs() < 0.01 * from_disp,
                "{from_disp} vs {z}"
            );
            checked += 1;
        }
    }
    assert!(checked > w * h / 4, "{checked} of {} pixels", w * h);
    assert!(std::fs::read(&s).unwrap().starts_with(b"Pf\n"));
    let bar = dir.path().join("disp-bar.png");
    let (ok, _, err) = solvr(&[
        "depth",
        raw.to_str().unwrap(),
        "--frame",
        "3",
        "--out",
        bar.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    let (bw, bh) = solvr_io::png::image_size(&bar).unwrap();
    assert_eq!(bh, h);
    assert!(
        bw > w + 50,
        "a colour bar beside the image: {bw} px wide, image {w}"
    );
    let (ok, _, err) = solvr(&["depth", raw.to_str().unwrap(), "--depth", "x.tif"]);
    assert!(!ok && err.contains("x.tif"), "{err}");
}

/// `config dump` writes the settings file `index` reads: a changed ScanContext ring count
/// changes the map's global descriptor; an unknown key is refused with its file and line and no
/// map is written.
#[test]
#[ignore = "needs SOLVR_DATA"]
fn settings_file_is_honoured_and_checked() {
    let (ok, dump, err) = solvr(&["config", "dump"]);
    assert!(ok, "{err}");
    for table in [
        "[stereo]",
        "[submap]",
        "[classical.scancontext]",
        "[registration.verify]",
    ] {
        assert!(dump.contains(table), "{table} missing: {dump}");
    }
    let raw = data().join("kitti-raw/2011_09_26");
    let dir = tempfile::tempdir().unwrap();
    let index = |settings: &str| {
        let file = dir.path().join("settings.toml");
        std::fs::write(&file, settings).unwrap();
        let db = dir.path().join("map.db");
        let _ = std::fs::remove_file(&db);
        let r = solvr(&[
            "index",
            raw.to_str().unwrap(),
            "--config",
            file.to_str().unwrap(),
            "--json",
            "--out",
            db.to_str().unwrap(),
        ]);
        (r, db.exists())
    };
    let global_dim = |r: &(bool, String, String)| {
        assert!(r.0, "{}", r.2);
        let v: serde_json::Value = serde_json::from_str(&r.1).unwrap();
        v["global_dim"].as_u64().unwrap()
    };
    let (r, _) = index(&dump);
    assert_eq!(global_dim(&r), 20, "the default ring key");
    let fewer = dump.replacen("rings = 20", "rings = 10", 1);
    assert_ne!(fewer, dump);
    let (r, _) = index(&fewer);
    assert_eq!(global_dim(&r), 10, "the file's ring count");
    assert!(r.2.contains("10 rings"), "{}", r.2);
    let typo = dump.replacen("[submap]\n", "[submap]\nwindw = 3\n", 1);
    let ((ok, _, err), written) = index(&typo);
    assert!(!ok && !written, "{err}");
    let line = 2 + typo.lines().position(|l| l == "[submap]").unwrap();
    assert!(
        err.contains("settings.toml")
            && err.contains(&format!("line {line}"))
            && err.contains("windw"),
        "{err}"
    );
}
