//! Model-level checks: output shapes, keypoint count and placement, save → load, data errors.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rustc_hash::FxHashSet;
use solvr_core::PointCloud;
use solvr_net::{Branch, Model, ModelConfig};

/// A street-like scene: poles and wall segments above the ground within 30 m.
fn scene(seed: u64, n_points: usize) -> PointCloud {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let objects: Vec<([f32; 2], [f32; 2], f32)> = (0..12)
        .map(|_| {
            let c = [rng.random_range(-25.0..25.0), rng.random_range(-25.0..25.0)];
            let dir = [rng.random_range(-3.0..3.0), rng.random_range(-3.0..3.0)];
            (c, dir, rng.random_range(1.0..4.0))
        })
        .collect();
    let mut pts = Vec::with_capacity(n_points);
    while pts.len() < n_points {
        let (c, d, h) = objects[rng.random_range(0..objects.len())];
        let t: f32 = rng.random_range(0.0..1.0);
        pts.push([c[0] + t * d[0], c[1] + t * d[1], rng.random_range(-1.4..h)]);
    }
    // Ground points, which pre-processing must drop.
    for _ in 0..n_points / 4 {
        pts.push([
            rng.random_range(-20.0..20.0),
            rng.random_range(-20.0..20.0),
            -1.7,
        ]);
    }
    PointCloud::new(pts)
}

fn stride8_cells(model: &Model, cloud: &PointCloud) -> FxHashSet<[i32; 3]> {
    let q = &model.config().quant;
    let (cells, _) = q.quantise(&q.preprocess(cloud));
    cells
        .iter()
        .map(|c| c.map(|v| v.div_euclid(8) * 8))
        .collect()
}

#[test]
fn output_shapes_and_one_keypoint_per_stride8_cell() {
    let model = Model::new(ModelConfig::small(), 3).unwrap();
    let clouds = [scene(1, 3000), scene(2, 2000)];
    let out = model.forward(&clouds, Branch::Lidar, true).unwrap();
    assert_eq!(out.global.dims(), &[2, 256]);
    for (b, cloud) in clouds.iter().enumerate() {
        let expected = stride8_cells(&model, cloud);
        let k = out.keypoints[b].dims()[0];
        assert_eq!(
            k,
            expected.len(),
            "cloud {b}: keypoints vs active stride-8 cells"
        );
        assert_eq!(out.descriptors[b].dims(), &[k, 128]);
        assert_eq!(out.sigma[b].dims(), &[k]);
        let got: FxHashSet<[i32; 3]> = out.cells[b].iter().copied().collect();
        assert_eq!(got, expected);
        assert!(out.inputs[b].iter().all(|p| p[2] > -1.5), "ground removed");
        let desc: Vec<Vec<f32>> = out.descriptors[b].to_vec2().unwrap();
        assert!(
            desc.iter()
                .all(|d| (d.iter().map(|v| v * v).sum::<f32>() - 1.0).abs() < 1e-4)
        );
        let sigma: Vec<f32> = out.sigma[b].to_vec1().unwrap();
        assert!(sigma.iter().all(|s| *s >= 0.0 && s.is_finite()));
        // Each keypoint lies inside its own supervoxel (8°, 2.4 m, 1.6 m from the cell corner).
        let steps = model.config().quant.steps;
        let xyz: Vec<Vec<f32>> = out.keypoints[b].to_vec2().unwrap();
        for (p, c) in xyz.iter().zip(&out.cells[b]) {
            let theta = 180.0 + (p[1] as f64).atan2(p[0] as f64).to_degrees();
            let r = (p[0] as f64).hypot(p[1] as f64);
            let cyl = [theta, r, p[2] as f64];
            for a in 0..3 {
                let lo = c[a] as f64 * steps[a] as f64;
                let hi = (c[a] + 8) as f64 * steps[a] as f64;
                assert!(
                    cyl[a] >= lo - 1e-3 && cyl[a] <= hi + 1e-3,
                    "axis {a}: {} not in [{lo}, {hi}]",
                    cyl[a]
                );
            }
        }
    }
}

#[test]
fn describe_keeps_the_most_salient_keypoints() {
    let mut cfg = ModelConfig::small();
    cfg.num_keypoints = 10;
    let model = Model::new(cfg, 4).unwrap();
    let d = model.describe(&scene(5, 3000), Branch::Submap).unwrap();
    assert_eq!(d.global.len(), 256);
    assert_eq!(d.keypoints.len(), 10);
    assert_eq!(d.descriptors.len(), 10 * 128);
    assert!(d.sigma.windows(2).all(|w| w[0] <= w[1]), "σ ascending");
}

#[test]
fn branches_have_separate_weights_and_inference_is_deterministic() {
    let model = Model::new(ModelConfig::small(), 6).unwrap();
    let c = scene(7, 2000);
    let a = model.describe(&c, Branch::Submap).unwrap();
    let b = model.describe(&c, Branch::Lidar).unwrap();
    assert_ne!(a.global, b.global);
    let a2 = model.describe(&c, Branch::Submap).unwrap();
    assert_eq!(a.global, a2.global);
    let again = Model::new(ModelConfig::small(), 6).unwrap();
    assert_eq!(
        again.describe(&c, Branch::Submap).unwrap().global,
        a.global,
        "seeded init"
    );
}

#[test]
fn save_load_gives_identical_outputs_and_checks_the_version() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.safetensors");
    let model = Model::new(ModelConfig::small(), 8).unwrap();
    // Train-mode passes move the BN running statistics away from their initial values.
    model
        .forward(&[scene(9, 2000)], Branch::Lidar, true)
        .unwrap();
    model.save(&path).unwrap();
    let loaded = Model::load(&path).unwrap();
    assert_eq!(loaded.config(), model.config());
    let c = scene(10, 2500);
    for branch in [Branch::Submap, Branch::Lidar] {
        let a = model.describe(&c, branch).unwrap();
        let b = loaded.describe(&c, branch).unwrap();
        assert_eq!(a.global, b.global);
        assert_eq!(a.keypoints, b.keypoints);
        assert_eq!(a.descriptors, b.descriptors);
        assert_eq!(a.sigma, b.sigma);
    }
    let cfg_path = solvr_net::model_config_path(&path);
    let text = std::fs::read_to_string(&cfg_path).unwrap();
    std::fs::write(
        &cfg_path,
        text.replace(
            &format!("\"version\": {}", solvr_net::FORMAT_VERSION),
            "\"version\": 99",
        ),
    )
    .unwrap();
    let err = Model::load(&path)
        .err()
        .expect("version mismatch refused")
        .to_string();
    assert!(err.contains("version 99"), "{err}");
    std::fs::write(&cfg_path, text).unwrap();
    std::fs::write(&path, b"not safetensors").unwrap();
    assert!(Model::load(&path).is_err());
    // A missing file is named as the user gave it, and a missing configuration as what it is.
    let missing = dir.path().join("nonexist.safetensors");
    let err = Model::load(&missing).err().expect("missing").to_string();
    assert!(
        err.contains("nonexist.safetensors") && !err.contains("nonexist.json"),
        "{err}"
    );
    std::fs::remove_file(&cfg_path).unwrap();
    let err = Model::load(&path).err().expect("no json").to_string();
    assert!(
        err.contains("m.safetensors") && err.contains("m.json is missing"),
        "{err}"
    );
}

#[test]
fn batch_statistics_pass_leaves_the_running_statistics() {
    let model = Model::new(ModelConfig::small(), 4).unwrap();
    let c = scene(11, 2000);
    let before = model.describe(&c, Branch::Lidar).unwrap();
    let batch = model
        .forward_batch_statistics(&[scene(12, 2000)], Branch::Lidar)
        .unwrap();
    assert_eq!(
        model.describe(&c, Branch::Lidar).unwrap().global,
        before.global
    );
    // The same batch through `forward(.., true)` gives the same output and does move them.
    let trained = model
        .forward(&[scene(12, 2000)], Branch::Lidar, true)
        .unwrap();
    assert_eq!(
        batch.global.to_vec2::<f32>().unwrap(),
        trained.global.to_vec2::<f32>().unwrap()
    );
    assert_ne!(
        model.describe(&c, Branch::Lidar).unwrap().global,
        before.global
    );
}

#[test]
fn empty_input_is_an_error_not_a_panic() {
    let model = Model::new(ModelConfig::small(), 1).unwrap();
    let ground_only = PointCloud::new(vec![[5.0, 0.0, -1.7]; 10]);
    let err = model
        .describe(&ground_only, Branch::Lidar)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("no points"), "{err}");
    assert!(model.forward(&[], Branch::Lidar, true).is_err());
}

/// The paper configuration on the real KITTI scan: shapes and voxel counts.
#[test]
#[ignore = "needs SOLVR_DATA"]
fn paper_model_on_a_real_scan() {
    let root = std::env::var("SOLVR_DATA").expect("needs SOLVR_DATA, the shared data folder: cargo test -- --include-ignored runs the data tests only with it set");
    let path = std::path::Path::new(&root).join(
        "kitti-raw/2011_09_26/2011_09_26_drive_0005_sync/velodyne_points/data/0000000000.bin",
    );
    let bytes = std::fs::read(&path).unwrap();
    let floats: Vec<f32> = bytes
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
        .collect();
    let cloud = PointCloud::new(floats.chunks_exact(4).map(|r| [r[0], r[1], r[2]]).collect());
    let model = Model::new(ModelConfig::paper(), 0).unwrap();
    let out = model
        .forward(std::slice::from_ref(&cloud), Branch::Lidar, false)
        .unwrap();
    let n_in = out.inputs[0].len();
    assert!((10_000..60_000).contains(&n_in), "{n_in} voxels");
    assert_eq!(
        out.keypoints[0].dims()[0],
        stride8_cells(&model, &cloud).len()
    );
    let d = model.describe(&cloud, Branch::Lidar).unwrap();
    assert_eq!(d.keypoints.len(), 128);
    assert!(d.global.iter().all(|v| v.is_finite()));
}

/// Shared convolutions, separate normalisation: the LiDAR branch of `shared_branches` uses the
/// submap branch's convolution weights (the same storage) but batch norms of its own, so
/// training one modality never moves the other's running statistics, and the two branches give
/// different descriptors of one cloud once their statistics differ.
#[test]
fn shared_branches_keep_batch_norm_per_branch() {
    let cfg = ModelConfig {
        shared_branches: true,
        ..ModelConfig::small()
    };
    let model = Model::new(cfg, 5).unwrap();
    let names: Vec<String> = model
        .trainable_named_vars()
        .into_iter()
        .map(|(n, _)| n)
        .collect();
    assert!(names.iter().any(|n| n == "lidar.bn0.weight"), "{names:?}");
    assert!(
        !names.iter().any(|n| n.starts_with("lidar.conv0")),
        "convolutions are shared"
    );
    let stat = |name: &str| -> Vec<f32> {
        let data = model.varmap().data().lock().unwrap();
        data[name].as_tensor().to_vec1().unwrap()
    };
    let before = stat("lidar.bn0.running_mean");
    model
        .forward(&[scene(1, 3000), scene(2, 2000)], Branch::Submap, true)
        .unwrap();
    assert_eq!(
        stat("lidar.bn0.running_mean"),
        before,
        "the submap pass moved LiDAR statistics"
    );
    assert_ne!(stat("submap.bn0.running_mean"), before);
    let c = scene(3, 3000);
    let g = |b| model.describe(&c, b).unwrap().global;
    assert_ne!(g(Branch::Submap), g(Branch::Lidar));
}

/// The global descriptor is normalised per cloud (unit length) and never by its batch: the same
/// cloud gets the same descriptor alone or beside another.
#[test]
fn global_descriptor_is_unit_and_independent_of_its_batch() {
    let model = Model::new(ModelConfig::small(), 2).unwrap();
    let (a, b) = (scene(1, 3000), scene(2, 2000));
    let alone: Vec<Vec<f32>> = model
        .forward(std::slice::from_ref(&a), Branch::Lidar, false)
        .unwrap()
        .global
        .to_vec2()
        .unwrap();
    let pair: Vec<Vec<f32>> = model
        .forward(&[a, b], Branch::Lidar, false)
        .unwrap()
        .global
        .to_vec2()
        .unwrap();
    let norm: f32 = alone[0].iter().map(|v| v * v).sum::<f32>().sqrt();
    assert!((norm - 1.0).abs() < 1e-5, "{norm}");
    for (x, y) in alone[0].iter().zip(&pair[0]) {
        assert!((x - y).abs() < 1e-5, "{x} vs {y}");
    }
}

/// The ring-pooled global head: unit length, independent of its batch, and it tells apart two
/// scenes made of the same structures at different ranges, which one GeM over the cloud
/// barely does.
#[test]
fn ring_pooled_global_head_keeps_range_layout() {
    let model = Model::new(solvr_net::Preset::SmallSharedRings.config(), 2).unwrap();
    let (a, b) = (scene(1, 3000), scene(2, 2000));
    let alone: Vec<f32> = model
        .forward(std::slice::from_ref(&a), Branch::Lidar, false)
        .unwrap()
        .global
        .to_vec2::<f32>()
        .unwrap()
        .remove(0);
    let pair: Vec<Vec<f32>> = model
        .forward(&[a.clone(), b], Branch::Lidar, false)
        .unwrap()
        .global
        .to_vec2()
        .unwrap();
    let norm: f32 = alone.iter().map(|v| v * v).sum::<f32>().sqrt();
    assert!((norm - 1.0).abs() < 1e-5, "{norm}");
    for (x, y) in alone.iter().zip(&pair[0]) {
        assert!((x - y).abs() < 1e-5, "{x} vs {y}");
    }
    // The same cloud pushed out by 12 m (radially, as seen from the sensor): same structures,
    // other rings.
    let far = PointCloud::new(
        a.points
            .iter()
            .map(|p| {
                let r = (p[0] * p[0] + p[1] * p[1]).sqrt().max(1e-3);
                let k = (r + 12.0) / r;
                [p[0] * k, p[1] * k, p[2]]
            })
            .collect(),
    );
    let dist = |m: &Model| {
        let (u, v) = (
            m.describe(&a, Branch::Lidar).unwrap().global,
            m.describe(&far, Branch::Lidar).unwrap().global,
        );
        u.iter()
            .zip(&v)
            .map(|(x, y)| (x - y).powi(2))
            .sum::<f32>()
            .sqrt()
    };
    let gem_model = Model::new(solvr_net::Preset::SmallShared.config(), 2).unwrap();
    let (rings, gem) = (dist(&model), dist(&gem_model));
    assert!(rings > 2.0 * gem, "rings {rings} vs gem {gem}");
}

/// The keypoint head's variables are the local FPN and its three MLPs of each branch: nothing
/// of the backbone or the global head, whose descriptor a local phase must leave as it is.
#[test]
fn local_head_is_the_keypoint_head_only() {
    for shared_branches in [false, true] {
        let cfg = ModelConfig {
            shared_branches,
            ..ModelConfig::small()
        };
        let model = Model::new(cfg, 5).unwrap();
        let head: Vec<String> = model
            .local_head_named_vars()
            .into_iter()
            .map(|(n, _)| n)
            .collect();
        let scope = |n: &String| n.split('.').nth(1).unwrap_or("").to_string();
        for s in solvr_net::model::LOCAL_HEAD {
            assert!(head.iter().any(|n| scope(n) == s), "{s} missing: {head:?}");
        }
        assert!(
            head.iter()
                .all(|n| solvr_net::model::LOCAL_HEAD.contains(&scope(n).as_str())),
            "{head:?}"
        );
        let all = model.trainable_named_vars().len();
        assert!(head.len() < all / 4, "{} of {all}", head.len());
    }
}

/// A keypoint head on another grid takes the backbone and global head of trained weights: the
/// global descriptor is theirs exactly, the keypoints come from the finer grid, and a network
/// with another backbone is refused.
#[test]
fn a_finer_keypoint_head_keeps_the_backbone_it_is_given() {
    use solvr_net::Preset;
    let coarse = Model::new(Preset::SmallShared.config(), 3).unwrap();
    let fine = Model::new(Preset::SmallSharedS4.config(), 4).unwrap();
    let cloud = scene(9, 4000);
    let before = fine.describe(&cloud, Branch::Lidar).unwrap();
    let copied = fine.copy_backbone_from(&coarse).unwrap();
    assert!(copied > 20, "{copied}");
    let want = coarse.describe(&cloud, Branch::Lidar).unwrap();
    let got = fine.describe(&cloud, Branch::Lidar).unwrap();
    assert_ne!(before.global, want.global);
    assert_eq!(got.global, want.global);
    assert_eq!(fine.config().keypoint_stride(), 4);
    let other = Model::new(Preset::SmallSharedK3.config(), 3).unwrap();
    let err = fine.copy_backbone_from(&other).unwrap_err().to_string();
    assert!(err.contains("small-shared-k3"), "{err}");
}
