//! The training configuration (TOML). Every field has a default; `deny_unknown_fields` catches typos.

use crate::augment::AugmentConfig;
use crate::inlier::InlierConfig;
use crate::sources::SourceConfig;
use crate::submap_noise::SubmapNoiseConfig;
use crate::synthetic::ToyConfig;
use crate::tuples::Thresholds;
use serde::{Deserialize, Serialize};
use solvr_core::{Error, Result};
use std::path::{Path, PathBuf};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    pub seed: u64,
    /// The network's size (solvr-net's presets: `small-shared`, `paper`, ...).
    pub model: solvr_net::Preset,
    pub epochs: usize,
    /// Anchors (submaps) per batch; each brings one registration-positive scan.
    pub batch_size: usize,
    pub lr: f64,
    /// From this epoch on (0-based) the rate is `lr_after` (the paper: 1e-3 → 1e-4 at 40 of 80).
    pub lr_drop_epoch: usize,
    pub lr_after: f64,
    pub weight_decay: f64,
    /// The loss on the global descriptors: `infonce` (default) or the paper's `triplet`.
    pub global_loss: GlobalLoss,
    /// InfoNCE's temperature τ (logits are cosine / τ).
    pub temperature: f64,
    /// InfoNCE also draws negatives from a memory of the scan descriptors computed earlier in
    /// the epoch (same set, no gradient): hard negatives of the whole town without big batches.
    /// Cleared at each epoch's start, so a resumed run is the one it would have been.
    pub memory_negatives: bool,
    /// Prefer positives of another drive than the anchor's (`step::draw_positive`).
    pub cross_drive_positives: bool,
    /// The triplet's margin.
    pub margin: f64,
    pub beta: f64,
    /// A moved anchor keypoint is matched to its nearest scan keypoint when within this (m).
    pub match_dist: f32,
    /// Recall@1 radius for the per-epoch validation (m).
    pub val_radius: f64,
    /// Validate each town's submaps against the scans of its other drive only (as `solvr eval`
    /// does), not against every scan of the town; see `validation::validate_with`.
    pub val_cross_drive: bool,
    /// The local losses run only on pairs whose origins lie within this (m, ground plane):
    /// beyond it, 0.5 m matches between supervoxels are mostly chance.
    pub local_max_dist: f64,
    /// Give the scan of each local pair an extra motion (`augment.pair_yaw_deg`,
    /// `pair_shift_m`): the scan then goes through the network twice, once as it is for the
    /// global loss and once moved for the local losses, so the global path never sees it.
    pub local_pair_motion: bool,
    /// Draw each batch from one training set (town or sequence) instead of from all of them.
    pub batch_per_set: bool,
    /// Stop an epoch after this many batches (0 = all): keeps CI runs short.
    pub max_batches_per_epoch: usize,
    /// The second scan of `loss_weights.lidar_pair` lies at most this far from the first (m).
    pub lidar_pair_max_dist: f64,
    /// Checkpoints, summary and final weights go here (relative to the config file).
    pub out: PathBuf,
    /// Inlier-ratio cache folder (relative to the config file).
    pub cache: PathBuf,
    pub thresholds: Thresholds,
    pub inlier: InlierConfig,
    pub augment: AugmentConfig,
    /// Real data's coverage and drift given to the training submaps (off by default).
    #[serde(skip_serializing_if = "SubmapNoiseConfig::is_off")]
    pub submap_noise: SubmapNoiseConfig,
    /// Weights of the four losses; docs/DESIGN.md, learning sums them unweighted (all 1), the default.
    pub loss_weights: LossWeights,
    pub data: DataConfig,
    /// Start from these weights instead of a random initialisation (relative to the config
    /// file): a curriculum's second stage. Their network must be the one `model` names; the
    /// run's input recipe replaces theirs.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub init: Option<PathBuf>,
    /// What the optimiser updates: `all` (default), or `local_head`, a local phase from `init`.
    #[serde(skip_serializing_if = "Trainable::is_all")]
    pub trainable: Trainable,
}

/// What a run trains.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Trainable {
    /// Every variable, the batch norms in training mode.
    #[default]
    All,
    /// The keypoint head alone (`solvr_net::model::LOCAL_HEAD`): the backbone runs in the
    /// deployed mode (running statistics, left as they are), so the global descriptor stays the
    /// `init` weights' bit for bit while the local losses train the keypoints on its features.
    LocalHead,
}

impl Trainable {
    fn is_all(&self) -> bool {
        *self == Trainable::All
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LossWeights {
    /// The global loss (`global_loss`).
    #[serde(alias = "triplet")]
    pub global: f64,
    pub descriptor: f64,
    pub chamfer: f64,
    pub point_to_point: f64,
    /// The descriptor loss between each batch's positive scan and a second scan of the same
    /// place (within `lidar_pair_max_dist`, of the other drive when the set has two): teaches the
    /// local head what a place looks like to two scans, which the cross-modal pairs alone do
    /// not (docs/bench/solvr-train.md). Not in the paper, so 0 (off) by default.
    pub lidar_pair: f64,
}

impl Default for LossWeights {
    fn default() -> Self {
        Self {
            global: 1.0,
            descriptor: 1.0,
            chamfer: 1.0,
            point_to_point: 1.0,
            lidar_pair: 0.0,
        }
    }
}

/// The global descriptors' loss.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GlobalLoss {
    /// Symmetric InfoNCE over the batch's scans (and the memory): `losses::info_nce_loss`.
    #[serde(rename = "infonce")]
    InfoNce,
    /// The paper's batch-hard triplet (the baseline): `losses::triplet_loss`.
    Triplet,
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DataConfig {
    /// Toy worlds (solvr-train's own, `synthetic`) for training and validation.
    pub toy_seeds: Vec<u64>,
    pub toy_val_seeds: Vec<u64>,
    pub toy: ToyConfig,
    /// Simulated towns (solvr-sim, both runs each) for training and validation.
    pub sim_seeds: Vec<u64>,
    pub sim_val_seeds: Vec<u64>,
    /// KITTI-format sequences, `PATH[:SEQ]` (relative to the config file), each needing stereo,
    /// poses and LiDAR.
    pub sequences: Vec<String>,
    pub val_sequences: Vec<String>,
    /// How simulated towns and sequences become submaps and scans.
    pub source: SourceConfig,
    /// What the anchors are: the stereo `submaps` (the product's task) or the query drive's
    /// LiDAR `scans` (EgoNN's own task, to tell the network's limits from the modality gap).
    #[serde(skip_serializing_if = "Anchors::is_submaps")]
    pub anchors: Anchors,
}

/// The anchors of a training set ([`DataConfig::anchors`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Anchors {
    #[default]
    Submaps,
    /// Each set's query-drive scans stand as anchors against all its scans
    /// ([`crate::dataset::TrainSet::with_scans_as_anchors`]); needs sets with two drives.
    Scans,
}

impl Anchors {
    fn is_submaps(&self) -> bool {
        *self == Anchors::Submaps
    }
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            model: solvr_net::Preset::Small,
            epochs: 80,
            batch_size: 8,
            lr: 1e-3,
            lr_drop_epoch: 40,
            lr_after: 1e-4,
            weight_decay: 1e-4,
            global_loss: GlobalLoss::InfoNce,
            // Memorising a toy town's 32 anchors in 120 steps: 97 % at τ 0.05, 91 % at 0.1.
            temperature: 0.05,
            memory_negatives: true,
            cross_drive_positives: false,
            margin: 0.2,
            beta: 4.0,
            match_dist: 0.5,
            val_radius: 5.0,
            val_cross_drive: true,
            local_max_dist: 5.0,
            local_pair_motion: false,
            batch_per_set: false,
            max_batches_per_epoch: 0,
            lidar_pair_max_dist: 4.0,
            out: "target/train".into(),
            cache: "target/train-cache".into(),
            thresholds: Thresholds::default(),
            inlier: InlierConfig::default(),
            augment: AugmentConfig::default(),
            submap_noise: SubmapNoiseConfig::default(),
            loss_weights: LossWeights::default(),
            data: DataConfig::default(),
            init: None,
            trainable: Trainable::All,
        }
    }
}

/// Sets `KEY=VALUE` (dotted key into the tables) in a parsed config.
fn apply_override(table: &mut toml::Table, o: &str) -> Result<()> {
    let Some((key, raw)) = o.split_once('=') else {
        solvr_core::invalid!("--set {o}: expected KEY=VALUE, e.g. epochs=5");
    };
    let value = toml::from_str::<toml::Table>(&format!("v = {raw}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(raw.to_string()));
    let mut parts: Vec<&str> = key.trim().split('.').collect();
    let last = parts.pop().filter(|l| !l.is_empty());
    let Some(last) = last else {
        solvr_core::invalid!("--set {o}: empty key");
    };
    let mut at = table;
    for p in parts {
        let next = at
            .entry(p.to_string())
            .or_insert_with(|| toml::Value::Table(Default::default()));
        let Some(t) = next.as_table_mut() else {
            solvr_core::invalid!("--set {o}: `{p}` is not a table");
        };
        at = t;
    }
    at.insert(last.to_string(), value);
    Ok(())
}

/// How many `base` links a config may chain: enough for a curriculum's stages, few enough that
/// a cycle is refused at once.
const MAX_BASE_DEPTH: usize = 8;

/// `table` over the config its `base` key names (relative to `path`'s folder), which may name
/// its own base in turn: a curriculum's later stage states only what it changes.
fn with_base(path: &Path, table: toml::Table) -> Result<toml::Table> {
    with_base_at(path, table, 0)
}

fn with_base_at(path: &Path, mut table: toml::Table, depth: usize) -> Result<toml::Table> {
    let Some(base) = table.remove("base") else {
        return Ok(table);
    };
    let Some(name) = base.as_str() else {
        return Err(Error::file(path, "`base` must be a file name"));
    };
    if depth == MAX_BASE_DEPTH {
        return Err(Error::file(
            path,
            format!("more than {MAX_BASE_DEPTH} `base` links (a cycle?)"),
        ));
    }
    let base_path = path.parent().unwrap_or(Path::new(".")).join(name);
    let text = std::fs::read_to_string(&base_path).map_err(|e| Error::io(&base_path, e))?;
    let parsed: toml::Table = parse_toml(&base_path, &text)?;
    let mut merged = with_base_at(&base_path, parsed, depth + 1)?;
    merge(&mut merged, table);
    Ok(merged)
}

/// `text` (the contents of `path`) as `T`; an error names the line it is on.
fn parse_toml<T: serde::de::DeserializeOwned>(path: &Path, text: &str) -> Result<T> {
    toml::from_str(text).map_err(|e: toml::de::Error| {
        let line = e
            .span()
            .map_or(0, |s| text[..s.start].lines().count().max(1));
        Error::parse(path, line, e.message().to_string())
    })
}

/// `over`'s keys replace `into`'s, table by table.
fn merge(into: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (into.get_mut(&k), v) {
            (Some(toml::Value::Table(a)), toml::Value::Table(b)) => merge(a, b),
            (_, v) => {
                into.insert(k, v);
            }
        }
    }
}

impl TrainConfig {
    /// Reads a TOML file; relative `out` / `cache` are resolved against the file's folder.
    pub fn load(path: &Path) -> Result<Self> {
        Self::load_with(path, &[])
    }

    /// [`load`](Self::load) with `KEY=VALUE` overrides applied to the file's TOML first:
    /// `epochs=5`, `augment.enabled=false`, `data.sim_seeds=[101, 102]`. A value that is not
    /// TOML is taken as a string (`model=small`).
    pub fn load_with(path: &Path, overrides: &[String]) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let mut table: toml::Table = parse_toml(path, &text)?;
        let mut cfg: TrainConfig = if overrides.is_empty() && !table.contains_key("base") {
            // Typed straight from the text, so an unknown key's error names its line.
            parse_toml(path, &text)?
        } else {
            table = with_base(path, table)?;
            for o in overrides {
                apply_override(&mut table, o)?;
            }
            toml::Value::Table(table)
                .try_into()
                .map_err(|e: toml::de::Error| {
                    Error::invalid(format!(
                        "{}{}: {}",
                        path.display(),
                        if overrides.is_empty() {
                            String::new()
                        } else {
                            format!(" with --set {}", overrides.join(" --set "))
                        },
                        e.message()
                    ))
                })?
        };
        let base = path.parent().unwrap_or(Path::new("."));
        for p in [&mut cfg.out, &mut cfg.cache]
            .into_iter()
            .chain(cfg.init.as_mut())
        {
            if p.is_relative() {
                *p = base.join(&*p);
            }
        }
        for s in cfg
            .data
            .sequences
            .iter_mut()
            .chain(&mut cfg.data.val_sequences)
        {
            if Path::new(s.as_str()).is_relative() {
                *s = base.join(&*s).display().to_string();
            }
        }
        cfg.validate()?;
        Ok(cfg)
    }

    /// A config read from a file must name some training data (a config built in code may pass
    /// its sets to `train` directly).
    pub fn has_data(&self) -> bool {
        let d = &self.data;
        !(d.toy_seeds.is_empty() && d.sim_seeds.is_empty() && d.sequences.is_empty())
    }

    pub fn validate(&self) -> Result<()> {
        let t = &self.thresholds;
        if !(0.0..=1.0).contains(&t.alpha_pr) || !(0.0..=1.0).contains(&t.alpha_reg) {
            solvr_core::invalid!("train config: thresholds must lie in [0, 1]");
        }
        if self.batch_size < 2 {
            solvr_core::invalid!(
                "train config: batch_size must be at least 2 (triplets need negatives)"
            );
        }
        if !(self.temperature.is_finite() && self.temperature > 0.0) {
            solvr_core::invalid!("train config: temperature must be positive");
        }
        if self.epochs == 0 {
            solvr_core::invalid!("train config: epochs must be at least 1");
        }
        let w = &self.loss_weights;
        if [
            w.global,
            w.descriptor,
            w.chamfer,
            w.point_to_point,
            w.lidar_pair,
        ]
        .iter()
        .any(|v| !(v.is_finite() && *v >= 0.0))
        {
            solvr_core::invalid!("train config: loss weights must be finite and non-negative");
        }
        if self.trainable == Trainable::LocalHead && self.init.is_none() {
            solvr_core::invalid!(
                "train config: trainable = \"local_head\" trains the keypoint head on given weights: set init"
            );
        }
        let d = &self.data;
        if let Some(s) = d.sim_val_seeds.iter().find(|s| d.sim_seeds.contains(s)) {
            solvr_core::invalid!(
                "train config: town seed {s} is in both sim_seeds and sim_val_seeds"
            );
        }
        if d.source.lidar_only && d.anchors != Anchors::Scans {
            solvr_core::invalid!(
                "train config: data.source.lidar_only builds no submaps: it needs data.anchors = \"scans\""
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lidar_only_sets_need_scan_anchors() {
        let mut cfg: TrainConfig = toml::from_str("[data.source]\nlidar_only = true").unwrap();
        let e = cfg.validate().unwrap_err().to_string();
        assert!(e.contains("lidar_only") && e.contains("scans"), "{e}");
        cfg.data.anchors = Anchors::Scans;
        cfg.validate().unwrap();
    }

    #[test]
    fn loss_weights_default_to_the_spec_sum_and_are_checked() {
        let cfg: TrainConfig = toml::from_str("[loss_weights]\ndescriptor = 0.0").unwrap();
        assert_eq!(cfg.loss_weights.global, 1.0);
        // The old name of the global weight still reads.
        let old: TrainConfig = toml::from_str("[loss_weights]\ntriplet = 0.5").unwrap();
        assert_eq!(old.loss_weights.global, 0.5);
        assert_eq!(cfg.loss_weights.descriptor, 0.0);
        assert_eq!(TrainConfig::default().loss_weights, LossWeights::default());
        assert!(cfg.validate().is_ok());
        let bad: TrainConfig = toml::from_str("[loss_weights]\nchamfer = -1.0").unwrap();
        assert!(bad.validate().is_err());
        assert!(toml::from_str::<TrainConfig>("[loss_weights]\ntriplets = 1.0").is_err());
    }

    #[test]
    fn set_overrides_any_key_of_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.toml");
        std::fs::write(
            &path,
            "epochs = 9\nmodel = \"small\"\n[data]\ntoy_seeds = [1]\n",
        )
        .unwrap();
        let set = |o: &[&str]| {
            let o: Vec<String> = o.iter().map(|s| s.to_string()).collect();
            TrainConfig::load_with(&path, &o)
        };
        let cfg = set(&[
            "epochs=3",
            "model=medium",
            "augment.enabled=false",
            "data.sim_seeds=[101, 102]",
            "thresholds.alpha_pr=0.25",
            "submap_noise.cell_drop_max=0.4",
        ])
        .unwrap();
        assert_eq!(cfg.submap_noise.cell_drop_max, 0.4);
        assert!(set(&[]).unwrap().submap_noise.is_off());
        assert_eq!((cfg.epochs, cfg.model), (3, solvr_net::Preset::Medium));
        assert!(!cfg.augment.enabled);
        assert_eq!(cfg.data.sim_seeds, vec![101, 102]);
        assert_eq!(cfg.data.toy_seeds, vec![1], "the file's other keys stay");
        assert_eq!(cfg.thresholds.alpha_pr, 0.25);
        assert_eq!(set(&[]).unwrap().epochs, 9);
        for (bad, says) in [
            (&["epochz=3"][..], "epochz"),
            (&["epochs"], "KEY=VALUE"),
            (&["epochs=many"], "epochs"),
            (&["model.x=1"], "not a table"),
        ] {
            let e = set(bad).unwrap_err().to_string();
            assert!(e.contains(says), "{bad:?}: {e}");
        }
    }

    /// Every config the repository ships (the committed weights' and the experiments') still
    /// reads and validates, names training data, and keeps its outputs under `target/`.
    #[test]
    fn shipped_configs_load() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
        let mut n = 0;
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "toml") {
                let cfg = TrainConfig::load(&path).unwrap_or_else(|e| panic!("{e}"));
                assert!(cfg.has_data(), "{} names no data", path.display());
                assert!(
                    cfg.out.to_string_lossy().contains("target/"),
                    "{}: out {}",
                    path.display(),
                    cfg.out.display()
                );
                n += 1;
            }
        }
        assert!(n >= 2, "{n} configs in {}", dir.display());
    }

    #[test]
    fn the_joint_stage_continues_the_global_stage() {
        // The sixteen-town recipe is the two configs run in turn: the second must start from
        // the first's output, on the same network, towns and input recipe.
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
        let global = TrainConfig::load(&dir.join("train-sim.toml")).unwrap();
        let joint = TrainConfig::load(&dir.join("train-sim-joint.toml")).unwrap();
        assert_eq!(joint.init, Some(global.out.join("model.safetensors")));
        assert_eq!(joint.model, global.model);
        assert_eq!(joint.data, global.data);
        assert_eq!(joint.cache, global.cache);
        assert_ne!(joint.out, global.out);
        assert_eq!(global.loss_weights.descriptor, 0.0);
        assert!(joint.loss_weights.descriptor > 0.0 && joint.loss_weights.lidar_pair > 0.0);
    }

    #[test]
    fn a_base_may_have_a_base_and_a_cycle_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("a.toml"), "epochs = 3\nlr = 0.5\n").unwrap();
        std::fs::write(dir.path().join("b.toml"), "base = \"a.toml\"\nepochs = 4\n").unwrap();
        let c = dir.path().join("c.toml");
        std::fs::write(&c, "base = \"b.toml\"\nlr = 0.25\n").unwrap();
        let table = with_base(
            &c,
            parse_toml(&c, &std::fs::read_to_string(&c).unwrap()).unwrap(),
        )
        .unwrap();
        assert_eq!(table["epochs"].as_integer(), Some(4));
        assert_eq!(table["lr"].as_float(), Some(0.25));
        let d = dir.path().join("d.toml");
        std::fs::write(&d, "base = \"d.toml\"\n").unwrap();
        let err = with_base(&d, parse_toml(&d, "base = \"d.toml\"\n").unwrap())
            .unwrap_err()
            .to_string();
        assert!(err.contains("d.toml") && err.contains("cycle"), "{err}");
    }

    #[test]
    fn a_broken_base_is_named_with_its_line() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("base.toml"), "epochs = 3\nlr = [\n").unwrap();
        let stage = dir.path().join("stage.toml");
        std::fs::write(&stage, "base = \"base.toml\"\nepochs = 4\n").unwrap();
        let err = TrainConfig::load(&stage).unwrap_err().to_string();
        assert!(
            err.contains("base.toml:2:") || err.contains("base.toml:3:"),
            "{err}"
        );
    }
}
