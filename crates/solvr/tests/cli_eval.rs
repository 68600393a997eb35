//! End to end: the demo on a tiny simulated town, and the cross-modal check on the real raw drive.

use std::process::Command;

fn solvr() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_solvr"));
    c.env("CI", "1");
    c
}

fn last_json(stdout: &[u8]) -> serde_json::Value {
    let text = String::from_utf8_lossy(stdout);
    let line = text
        .lines()
        .rev()
        .find(|l| l.starts_with('{'))
        .expect("a JSON line");
    serde_json::from_str(line).expect("valid JSON")
}

fn f(v: &serde_json::Value, path: &[&str]) -> f64 {
    let mut x = v;
    for p in path {
        x = &x[*p];
    }
    x.as_f64()
        .unwrap_or_else(|| panic!("{path:?} is not a number: {x}"))
}

/// Runs a `--json` command, asserts it succeeded, and returns its last JSON line.
fn json_of(cmd: &mut Command) -> serde_json::Value {
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "{cmd:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    last_json(&out.stdout)
}

/// `solvr demo --size tiny --json` with `extra` arguments: its output folder and its report.
fn tiny_demo(extra: &[&str]) -> (tempfile::TempDir, serde_json::Value) {
    let dir = tempfile::tempdir().unwrap();
    let v = json_of(
        solvr()
            .args(["demo", "--size", "tiny", "--json"])
            .args(extra)
            .arg("--out")
            .arg(dir.path()),
    );
    (dir, v)
}

#[test]
fn demo_tiny_town_is_non_trivial() {
    let (dir, v) = tiny_demo(&["--descriptors", "scancontext", "--registration", "csm"]);
    let queries = f(&v, &["queries"]);
    assert!(queries >= 3.0, "too few queries: {v}");
    assert!(f(&v, &["candidates"]) >= 20.0);
    // ScanContext recall clearly above chance (measured: R@1 20 m 0.83 against chance 0.56).
    let (r1, chance) = (
        f(&v, &["recall", "r1_20m"]),
        f(&v, &["recall", "chance_r1_20m"]),
    );
    assert!(
        r1 >= chance + 0.15 && r1 > 0.3,
        "R@1 20 m {r1} vs chance {chance}"
    );
    // Every metric is defined and in range.
    for k in ["r1_5m", "r5_5m", "r5_20m"] {
        let x = f(&v, &["recall", k]);
        assert!((0.0..=1.0).contains(&x), "{k} = {x}");
    }
    assert!(f(&v, &["recall", "r5_20m"]) >= r1);
    let pairs = f(&v, &["comprehensive", "pairs"]);
    assert!(
        pairs >= queries,
        "comprehensive registers every scan within 20 m: {v}"
    );
    // Correlative matching registers across modalities (measured on this town: Comprehensive
    // 152/267 = 0.57; descriptor-based spectral matching gets 0). Top-1 pairs follow
    // ScanContext's retrieval, which sees the submap cropped to the LiDAR's field of view and
    // picks scans farther off, where csm succeeds less (measured: 2 of 6).
    let acc = f(&v, &["comprehensive", "acc"]);
    assert!(acc >= 0.4, "comprehensive accuracy {acc}: {v}");
    assert!(f(&v, &["top1", "acc"]) > 0.0, "{v}");
    assert!(f(&v, &["top1", "rte_m"]) < 2.0 && f(&v, &["top1", "rre_deg"]) < 5.0);
    for file in [
        "tables.md",
        "report.json",
        "success_vs_distance.png",
        "recall_at_n.png",
        "top_view.png",
    ] {
        assert!(dir.path().join(file).is_file(), "{file} written");
    }
}

#[test]
fn demo_rejects_an_even_window_before_simulating() {
    let out = solvr()
        .args(["demo", "--size", "tiny", "--window", "4"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("--window") && err.contains("odd"), "{err}");
    // One line, so not after "simulating a Tiny town ...".
    assert_eq!(err.trim().lines().count(), 1, "{err}");
}

#[test]
fn demo_tiny_town_with_the_committed_weights() {
    // The default: the committed weights exist, so the demo uses them, with ScanContext beside
    // them on the same submaps (whose cache it removes).
    let (dir, v) = tiny_demo(&[]);
    assert_eq!(v["descriptors"], "learned", "{v}");
    let rows = std::fs::read_to_string(dir.path().join("place_recognition.csv")).unwrap();
    assert!(
        rows.contains("learned") && rows.contains("scancontext"),
        "{rows}"
    );
    assert!(!dir.path().join(".query-submaps").exists());
    assert!(f(&v, &["queries"]) >= 3.0, "{v}");
    for k in ["r1_5m", "r5_5m", "r1_20m", "r5_20m"] {
        let x = f(&v, &["recall", k]);
        assert!((0.0..=1.0).contains(&x), "{k} = {x}");
    }
    assert!(f(&v, &["comprehensive", "pairs"]) >= f(&v, &["queries"]));
    // Trained weights retrieve better than chance and their keypoints register. Measured on
    // this town's 6 queries: R@1 5 m 0.5 (chance 0.13), R@5 20 m 0.83 (chance R@1 0.56);
    // learned keypoints + spectral register 150 of 267 Comprehensive pairs (56.2 %; 130 with
    // 128 keypoints a cloud, 121 with the solver's answer alone, 76 with mutual matches at
    // 0.5 m), where the global-only weights whose keypoint head no local loss trained
    // registered 5 (1.9 %).
    assert!(
        f(&v, &["recall", "r1_5m"]) > f(&v, &["recall", "chance_r1_5m"]),
        "{v}"
    );
    let (r5, chance) = (
        f(&v, &["recall", "r5_20m"]),
        f(&v, &["recall", "chance_r1_20m"]),
    );
    assert!(r5 > chance, "R@5 20 m {r5} vs chance R@1 {chance}");
    let registered = f(&v, &["comprehensive", "acc"]);
    assert!(
        registered >= 0.08,
        "keypoints + spectral register {registered}"
    );
}

#[test]
#[ignore = "needs SOLVR_DATA"]
fn kitti_raw_cross_modal() {
    let data = std::env::var_os("SOLVR_DATA").expect("needs SOLVR_DATA, the shared data folder: cargo test -- --include-ignored runs the data tests only with it set");
    let ds = std::path::Path::new(&data).join("kitti-raw/2011_09_26");
    let spec = format!("{}:0005", ds.display());
    let v = json_of(solvr().args([
        "eval",
        "--map",
        &spec,
        "--query",
        &spec,
        "--window",
        "3",
        "--registration",
        "csm",
        "--json",
    ]));
    assert_eq!(f(&v, &["candidates"]), 5.0, "the drive has 5 LiDAR scans");
    assert!(f(&v, &["queries"]) >= 2.0, "{v}");
    let pairs = f(&v, &["comprehensive", "pairs"]);
    assert!(pairs >= 1.0, "{v}");
    // Measured: 18 of 20 submap–scan pairs within 20 m registered (RRE 1.7°, RTE 1.2 m), where
    // FPFH with spectral matching or RANSAC registers none.
    let acc = f(&v, &["comprehensive", "acc"]);
    assert!(acc >= 0.6, "comprehensive accuracy {acc}: {v}");
    assert!(f(&v, &["comprehensive", "rte_m"]) < 3.0, "{v}");
}

/// `eval --sim-seeds` pools freshly simulated towns; `--query-source lidar` runs the
/// LiDAR-to-LiDAR rung (the query run's scans against the mapping run's). The single-evaluation
/// keys (`recall.r1_5m`, `comprehensive.acc`) stand at the top of the pooled JSON too.
#[test]
fn eval_pools_simulated_towns_with_lidar_queries() {
    let cache = tempfile::tempdir().unwrap();
    let v = json_of(
        solvr()
            .args([
                "eval",
                "--sim-seeds",
                "3",
                "--sim-frames",
                "40",
                "--query-source",
                "lidar",
                "--descriptors",
                "scancontext",
                "--registration",
                "spectral",
                "--json",
                "--cache",
            ])
            .arg(cache.path()),
    );
    assert_eq!(v["query_source"], "lidar", "{v}");
    assert_eq!(v["towns"], serde_json::json!([3]), "{v}");
    assert_eq!(v["per_town"].as_array().map(|a| a.len()), Some(1), "{v}");
    let n = f(&v, &["recall", "evaluated_5m"]);
    assert!(n >= 5.0, "{v}");
    // A scan against the other run's scans of the same street: ScanContext finds most.
    assert!(f(&v, &["recall", "r1_5m"]) >= 0.5, "{v}");
    let by: f64 = (v["by_revisit"].as_array().unwrap().iter())
        .map(|k| k["evaluated"].as_f64().unwrap())
        .sum();
    assert_eq!(by, n, "every evaluated query has one revisit type");
    assert!(
        (0.0..=1.0).contains(&f(&v, &["comprehensive", "acc"])),
        "{v}"
    );
    // The rung's pairs (up to 10 m apart) are some of the Comprehensive ones, and the distance
    // bins hold every one of those.
    let all = f(&v, &["comprehensive", "pairs"]);
    let near = f(&v, &["comprehensive_10m", "pairs"]);
    assert!(near > 0.0 && near <= all, "{v}");
    let binned: f64 = (v["by_distance"].as_array().unwrap().iter())
        .map(|b| b["pairs"].as_f64().unwrap())
        .sum();
    assert_eq!(binned, all, "{v}");
}

/// An evaluation's figures do not depend on how many threads ran it: stereo splits each frame
/// into a fixed number of row bands, not one per thread, whose seams change a few rows of depth
/// (and with them the submaps, their partial boundaries and every figure downstream).
#[test]
fn eval_gives_the_same_figures_on_one_thread_and_two() {
    let run = |threads: &str| {
        let cache = tempfile::tempdir().unwrap();
        let v = json_of(
            solvr()
                .env("RAYON_NUM_THREADS", threads)
                .args(["eval", "--sim-seeds", "3", "--sim-frames", "60"])
                .args(["--descriptors", "scancontext", "--window", "3"])
                .args(["--registration", "spectral", "--candidates", "1"])
                .args(["--no-comprehensive", "--json", "--cache"])
                .arg(cache.path()),
        );
        let pairs: Vec<String> = (v["localisation_pairs"].as_array().unwrap().iter())
            .map(|p| {
                format!(
                    "{} {} {} {} {}",
                    p["query"], p["db"], p["rre_deg"], p["rte_m"], p["confidence"]
                )
            })
            .collect();
        (v["queries"].clone(), v["recall"].clone(), pairs)
    };
    let (one, two) = (run("1"), run("2"));
    assert!(!one.2.is_empty(), "{one:?}");
    assert_eq!(one, two);
}

/// `--candidates N` registers each query's N nearest map scans and answers with the best fit
/// (`recall.answer_r1_5m`, each answer's `rank`); `--no-comprehensive` leaves the
/// Comprehensive setup out.
#[test]
fn eval_answers_with_the_best_fitting_candidate() {
    let cache = tempfile::tempdir().unwrap();
    let v = json_of(
        solvr()
            .args(["eval", "--sim-seeds", "3", "--sim-frames", "40"])
            .args(["--query-source", "lidar", "--descriptors", "scancontext"])
            .args([
                "--registration",
                "csm",
                "--candidates",
                "3",
                "--no-comprehensive",
            ])
            .args(["--json", "--cache"])
            .arg(cache.path()),
    );
    assert_eq!(f(&v, &["comprehensive", "pairs"]), 0.0, "{v}");
    assert_eq!(f(&v, &["recall", "candidates"]), 3.0, "{v}");
    // LiDAR to LiDAR, ScanContext shortlists the right street and csm registers it.
    assert!(f(&v, &["recall", "answer_r1_5m"]) >= 0.5, "{v}");
    let pairs = v["localisation_pairs"].as_array().unwrap();
    assert!(!pairs.is_empty(), "{v}");
    assert!(pairs.iter().all(|p| f(p, &["rank"]) < 3.0), "{v}");
    let out = solvr()
        .args(["eval", "--sim-seeds", "3", "--candidates", "101"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("1..=100"));
    // A mode ablation over towns is refused at once, not cut to its first mode.
    let out = solvr()
        .args(["eval", "--sim-seeds", "3", "--mode", "bayes,naive"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("--mode") && err.trim().lines().count() == 1,
        "{err}"
    );
}

/// `--model` alone selects the learned descriptors: what a user with trained weights types.
#[test]
fn eval_with_a_model_uses_the_learned_descriptors() {
    let weights = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../weights/solvr-small.safetensors");
    let cache = tempfile::tempdir().unwrap();
    let v = json_of(
        solvr()
            .args([
                "eval",
                "--sim-seeds",
                "3",
                "--sim-frames",
                "30",
                "--query-source",
                "lidar",
            ])
            .args(["--registration", "spectral", "--json", "--model"])
            .arg(&weights)
            .arg("--cache")
            .arg(cache.path()),
    );
    assert_eq!(v["descriptors"], "learned", "{v}");
}

/// `localize` knows when it failed: on the real raw drive (5 LiDAR scans, the first 5 frames)
/// the submap 30 m off is rejected and the accepted poses hold; a run from another place
/// (odometry 06) is accepted nowhere. Measured with the default 25 candidates (here all 5
/// scans): 5 of 6 accepted (fits 0.52–0.57, errors 0.63–0.81 m), the rejected one 29.4 m off
/// with fit 0.42; odometry 06: fits 0.46–0.50 and no support, none accepted.
/// A settings file with an unreachable fit threshold accepts none.
#[test]
#[ignore = "needs SOLVR_DATA"]
fn localize_rejects_wrong_places() {
    let data = std::path::PathBuf::from(std::env::var_os("SOLVR_DATA").expect("needs SOLVR_DATA"));
    let raw = data.join("kitti-raw/2011_09_26");
    let dir = tempfile::tempdir().unwrap();
    let map = dir.path().join("map.db");
    let out = solvr()
        .arg("index")
        .arg(&raw)
        .args(["--descriptors", "learned", "--out"])
        .arg(&map)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines = |args: &[&std::ffi::OsStr]| -> Vec<serde_json::Value> {
        let out = solvr().arg("localize").args(args).output().unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout)
            .lines()
            .map(|l| serde_json::from_str(l).expect("one JSON object per line"))
            .collect()
    };
    let prefix = dir.path().join("run");
    let own = lines(&[
        map.as_os_str(),
        raw.as_os_str(),
        "--json".as_ref(),
        "--out".as_ref(),
        prefix.as_os_str(),
    ]);
    assert!(own.len() >= 4, "{own:?}");
    let accepted: Vec<&serde_json::Value> = own.iter().filter(|r| r["localized"] == true).collect();
    assert!(accepted.len() >= 3, "{own:?}");
    for r in &own {
        let (err, fit) = (f(r, &["error_m"]), f(r, &["confidence"]));
        assert!((0.0..=1.0).contains(&fit), "{r}");
        if r["localized"] == true {
            assert!(
                err < 3.0 && f(r, &["error_deg"]) < 5.0,
                "accepted but off: {r}"
            );
        }
        if err > 10.0 {
            assert_eq!(r["localized"], false, "a wrong place accepted: {r}");
        }
    }
    assert!(dir.path().join("run.png").is_file());
    let kitti = std::fs::read_to_string(dir.path().join("run.kitti.txt")).unwrap();
    assert_eq!(
        kitti.lines().count(),
        accepted.len(),
        "only accepted poses are written"
    );
    let odo = data.join("kitti-odometry");
    let elsewhere = lines(&[
        map.as_os_str(),
        odo.as_os_str(),
        "--seq".as_ref(),
        "06".as_ref(),
        "--json".as_ref(),
    ]);
    assert!(!elsewhere.is_empty());
    assert!(
        elsewhere.iter().all(|r| r["localized"] == false),
        "another place accepted: {elsewhere:?}"
    );
    // The settings file reaches verification: a fit no pose can reach accepts nothing.
    let settings = dir.path().join("strict.toml");
    std::fs::write(&settings, "[registration.verify]\nmin_fit = 1.01\n").unwrap();
    let strict = lines(&[
        map.as_os_str(),
        raw.as_os_str(),
        "--json".as_ref(),
        "--config".as_ref(),
        settings.as_os_str(),
    ]);
    assert_eq!(strict.len(), own.len());
    assert!(strict.iter().all(|r| r["localized"] == false), "{strict:?}");
}
