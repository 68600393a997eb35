//! solvr-net: a pure-Rust sparse 3-D convolution engine on candle and the EgoNN-style network
//! of docs/DESIGN.md, stage 3 (two branches — submaps and LiDAR scans — of one design with separate weights).
//!
//! - [`sparse`]: coordinate sets (batch index + 3 integer coordinates, a tensor stride), hashed,
//!   with cached kernel maps; [`conv`]: the fused sparse convolution (a candle `CustomOp2` with a
//!   hand-written backward), and the stock-op reference; [`layers`]: BN over active sites, ECA,
//!   GeM, MLPs, residual blocks; [`quant`]: ground removal, radius crop, cylindrical quantisation.
//! - [`Model`]: `new`, `forward` (autograd, for training), `describe` (inference), `save`/`load`.
//!
//! Everything runs on the CPU in f32 (the kernels also run in f64, for gradient checks).

pub mod batchnorm;
pub mod conv;
mod kernels;
pub mod layers;
pub mod model;
mod preset;
pub mod quant;
pub mod sparse;
#[cfg(test)]
mod test_util;

pub use model::ModelConfig;
pub use preset::Preset;
pub use quant::Quantisation;

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::VarMap;
use layers::{ParamBuilder, ce};
use serde::{Deserialize, Serialize};
use solvr_core::{Error, PointCloud, Result};
use std::path::{Path, PathBuf};

/// Which branch (set of weights) to run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Branch {
    Submap,
    Lidar,
}

impl std::str::FromStr for Branch {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "submap" => Ok(Branch::Submap),
            "lidar" => Ok(Branch::Lidar),
            _ => Err(Error::invalid(format!(
                "unknown branch {s:?} (submap or lidar)"
            ))),
        }
    }
}

impl std::fmt::Display for Branch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Branch::Submap => "submap",
            Branch::Lidar => "lidar",
        })
    }
}

/// How the clouds a model was trained on were made, saved with its weights: a network trained
/// on one kind of submap and evaluated on another measures nothing. Submaps are made by fusion
/// (solvr-submap; `mode` is its mode's name), then voxel-downsampled at `submap_voxel`; scans are
/// cropped to `scan_radius` and downsampled at `scan_voxel`. The network's own crops (ground,
/// radius, the submaps' field of view) are in [`Quantisation`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InputRecipe {
    /// Partial submaps per complete submap (odd).
    pub window: usize,
    /// `bayes`, `naive` or `single`.
    pub mode: String,
    /// The fusion's voxel size (m).
    pub fusion_voxel: f32,
    /// Submaps are voxel-downsampled at this size (m) before the network sees them (0: not).
    pub submap_voxel: f32,
    /// Scans are cropped to this radius (m, xy) and downsampled at `scan_voxel` (m; 0: not).
    pub scan_radius: f32,
    pub scan_voxel: f32,
}

impl Default for InputRecipe {
    fn default() -> Self {
        Self {
            window: 3,
            mode: "bayes".into(),
            fusion_voxel: 0.1,
            submap_voxel: 0.2,
            scan_radius: 45.0,
            scan_voxel: 0.1,
        }
    }
}

impl InputRecipe {
    /// A cloud as the network was trained to see it: a submap or scan made by `solvr`'s own
    /// pipeline is downsampled (and a scan cropped) exactly as the training sets were.
    pub fn prepare(&self, cloud: &PointCloud, branch: Branch) -> PointCloud {
        let (cloud, voxel) = match branch {
            Branch::Submap => (cloud.finite(), self.submap_voxel),
            Branch::Lidar => (cloud.finite().cropped_xy(self.scan_radius), self.scan_voxel),
        };
        if voxel > 0.0 {
            solvr_core::voxel::voxel_downsample(&cloud, voxel)
        } else {
            cloud
        }
    }
}

/// The inference result for one cloud.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Description {
    /// The global descriptor (`global_dim`, 256); unit length with `global_l2`.
    pub global: Vec<f32>,
    /// Keypoints in the cloud's frame, the `num_keypoints` with the smallest σ, σ ascending.
    pub keypoints: Vec<[f32; 3]>,
    /// K×desc_dim (128) row-major, unit rows.
    pub descriptors: Vec<f32>,
    pub sigma: Vec<f32>,
}

impl Description {
    /// Length of one keypoint descriptor (0 without keypoints).
    pub fn descriptor_dim(&self) -> usize {
        self.descriptors
            .len()
            .checked_div(self.keypoints.len())
            .unwrap_or(0)
    }
}

/// The differentiable outputs of a batch (candle tensors of the model's graph).
pub struct BatchOutput {
    /// B×global_dim.
    pub global: Tensor,
    /// Per cloud K_b×3 keypoints (Cartesian, the cloud's frame); K_b = active stride-8 cells.
    pub keypoints: Vec<Tensor>,
    /// Per cloud K_b×desc_dim, L2-normalised rows.
    pub descriptors: Vec<Tensor>,
    /// Per cloud K_b, σ ≥ 0 (small = salient).
    pub sigma: Vec<Tensor>,
    /// Per cloud the lowest corner of each keypoint's stride-8 cell (cylindrical base-voxel units).
    pub cells: Vec<Vec<[i32; 3]>>,
    /// Per cloud the points the network saw: after dropping invalid points, the ground and the
    /// radius crop, one point per cylindrical cell.
    pub inputs: Vec<Vec<[f32; 3]>>,
}

/// Version of the weight files' layout; bumped whenever parameter names or shapes change
/// (2: each branch has its own batch norms, also with shared convolutions).
pub const FORMAT_VERSION: u32 = 2;
const FORMAT_NAME: &str = "solvr-net";

#[derive(Serialize, Deserialize)]
struct SavedConfig {
    format: String,
    version: u32,
    config: ModelConfig,
}

/// Both branches, separate weights in one [`VarMap`] (names `submap.*` and `lidar.*`).
pub struct Model {
    config: ModelConfig,
    varmap: VarMap,
    branches: model::Branches,
}

/// The JSON file written beside a weight file: `model.safetensors` → `model.json`.
pub fn model_config_path(weights: &Path) -> PathBuf {
    weights.with_extension("json")
}

impl Model {
    /// A seeded random initialisation.
    pub fn new(config: ModelConfig, seed: u64) -> Result<Model> {
        model::check_config(&config)?;
        let varmap = VarMap::new();
        let branches = {
            let mut pb = ParamBuilder::new(&varmap, seed, DType::F32);
            model::Branches::new(&mut pb, &config)?
        };
        Ok(Model {
            config,
            varmap,
            branches,
        })
    }

    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// Records how the clouds it is (further) trained on are made; the weights are untouched.
    pub fn set_recipe(&mut self, recipe: InputRecipe) {
        self.config.recipe = recipe;
    }

    /// How many keypoints [`Model::describe`] keeps (docs/DESIGN.md, stage 3: 128, configurable); an
    /// inference setting, not part of the weights.
    pub fn set_num_keypoints(&mut self, n: usize) {
        self.config.num_keypoints = n;
    }

    pub fn varmap(&self) -> &VarMap {
        &self.varmap
    }

    /// The variables the optimiser should update (everything except BN running statistics,
    /// which are updated by `forward(.., train = true)` itself).
    pub fn trainable_vars(&self) -> Vec<Var> {
        self.trainable_named_vars()
            .into_iter()
            .map(|(_, v)| v)
            .collect()
    }

    /// [`Model::trainable_vars`] with their names, sorted by name (so that optimiser state, and
    /// so training, is deterministic).
    pub fn trainable_named_vars(&self) -> Vec<(String, Var)> {
        let data = self.varmap.data().lock().expect("varmap lock");
        let mut named: Vec<(String, Var)> = data
            .iter()
            .filter(|(k, _)| !k.contains("running_"))
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        named.sort_by(|a, b| a.0.cmp(&b.0));
        named
    }

    /// The keypoint head's trainable variables ([`model::LOCAL_HEAD`], in every branch), sorted
    /// by name as [`Model::trainable_named_vars`].
    pub fn local_head_named_vars(&self) -> Vec<(String, Var)> {
        self.trainable_named_vars()
            .into_iter()
            .filter(|(k, _)| model::in_local_head(k))
            .collect()
    }

    /// Takes every variable outside the keypoint head ([`model::LOCAL_HEAD`]) — backbone, global
    /// head, batch-norm statistics — from `other`, which must be the same network up to that
    /// head: a keypoint head on another grid can then train on a backbone that already
    /// describes places. Returns how many variables were copied.
    pub fn copy_backbone_from(&self, other: &Model) -> Result<usize> {
        if other.config.with_local_head_of(&self.config) != self.config {
            return Err(Error::invalid(format!(
                "the `{}` network's backbone does not fit the `{}` network",
                other.config.name, self.config.name
            )));
        }
        let src = other.varmap.data().lock().expect("varmap lock");
        let dst = self.varmap.data().lock().expect("varmap lock");
        let mut copied = 0;
        for (name, var) in dst.iter().filter(|(name, _)| !model::in_local_head(name)) {
            let from = src.get(name).ok_or_else(|| {
                Error::invalid(format!("`{}` has no variable {name}", other.config.name))
            })?;
            var.set(from.as_tensor()).map_err(ce)?;
            copied += 1;
        }
        Ok(copied)
    }

    /// Number of scalar parameters (trainable ones).
    pub fn num_params(&self) -> usize {
        self.trainable_vars().iter().map(|v| v.elem_count()).sum()
    }

    /// Runs a batch through one branch with autograd. `train` uses batch statistics in BN (and
    /// updates the running ones); `false` uses the running statistics.
    pub fn forward(
        &self,
        clouds: &[PointCloud],
        branch: Branch,
        train: bool,
    ) -> Result<BatchOutput> {
        self.branches.forward(&self.config, clouds, branch, train)
    }

    /// [`Model::forward`] with batch statistics in BN, leaving the running statistics as they
    /// were: for diagnoses that compare the two without changing the model they probe.
    pub fn forward_batch_statistics(
        &self,
        clouds: &[PointCloud],
        branch: Branch,
    ) -> Result<BatchOutput> {
        // `Var::set` copies into the variable's storage, so the snapshot must own its data.
        let saved: Vec<(Var, Tensor)> = {
            let data = self.varmap.data().lock().expect("varmap lock");
            data.iter()
                .filter(|(k, _)| k.contains("running_"))
                .map(|(_, v)| Ok((v.clone(), v.as_tensor().copy()?)))
                .collect::<candle_core::Result<_>>()
                .map_err(ce)?
        };
        let out = self.forward(clouds, branch, true);
        for (v, t) in saved {
            v.set(&t).map_err(ce)?;
        }
        out
    }

    /// Inference on one cloud in its (virtual) LiDAR frame, prepared by the weights' recipe
    /// ([`InputRecipe::prepare`]) first.
    pub fn describe(&self, cloud: &PointCloud, branch: Branch) -> Result<Description> {
        let cloud = self.config.recipe.prepare(cloud, branch);
        let out = self.forward(std::slice::from_ref(&cloud), branch, false)?;
        let f = || -> candle_core::Result<Description> {
            let global: Vec<f32> = out.global.detach().get(0)?.to_vec1()?;
            let xyz: Vec<[f32; 3]> = out.keypoints[0]
                .detach()
                .to_vec2::<f32>()?
                .into_iter()
                .map(|r| [r[0], r[1], r[2]])
                .collect();
            let desc: Vec<Vec<f32>> = out.descriptors[0].detach().to_vec2()?;
            let sigma: Vec<f32> = out.sigma[0].detach().to_vec1()?;
            let mut order: Vec<usize> = (0..sigma.len()).collect();
            order.sort_by(|&a, &b| sigma[a].total_cmp(&sigma[b]).then(a.cmp(&b)));
            order.truncate(self.config.num_keypoints);
            Ok(Description {
                global,
                keypoints: order.iter().map(|&i| xyz[i]).collect(),
                descriptors: order
                    .iter()
                    .flat_map(|&i| desc[i].iter().copied())
                    .collect(),
                sigma: order.iter().map(|&i| sigma[i]).collect(),
            })
        };
        f().map_err(ce)
    }

    /// Writes the weights (safetensors) and, beside them, the config with the format version
    /// ([`model_config_path`]); both atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        let tensors: std::collections::HashMap<String, Tensor> = self
            .varmap
            .data()
            .lock()
            .expect("varmap lock")
            .iter()
            .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
            .collect();
        let name = path
            .file_name()
            .ok_or_else(|| Error::file(path, "not a file name"))?
            .to_string_lossy()
            .into_owned();
        let tmp = path.with_file_name(format!(".{name}.tmp{}", std::process::id()));
        candle_core::safetensors::save(&tensors, &tmp).map_err(|e| {
            let _ = std::fs::remove_file(&tmp);
            Error::file(path, format!("writing weights: {e}"))
        })?;
        std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))?;
        let saved = SavedConfig {
            format: FORMAT_NAME.into(),
            version: FORMAT_VERSION,
            config: self.config.clone(),
        };
        let json = serde_json::to_vec_pretty(&saved).map_err(|e| Error::invalid(e.to_string()))?;
        solvr_core::atomic::write_atomic(model_config_path(path), &json)
    }

    /// Reads weights written by [`Model::save`]; refuses a missing or mismatching config,
    /// another format version, and missing, extra or mis-shaped tensors.
    pub fn load(path: &Path) -> Result<Model> {
        // The file the user named comes first: a missing weight file is not a missing JSON.
        if !path.is_file() {
            return Err(Error::file(
                path,
                "no such weight file (a .safetensors file)",
            ));
        }
        let cpath = model_config_path(path);
        if !cpath.is_file() {
            return Err(Error::file(
                path,
                format!(
                    "its configuration {} is missing (written beside the weights by `solvr train`)",
                    cpath.display()
                ),
            ));
        }
        let text = std::fs::read(&cpath).map_err(|e| Error::io(&cpath, e))?;
        let saved: SavedConfig = serde_json::from_slice(&text)
            .map_err(|e| Error::parse(&cpath, e.line(), e.to_string()))?;
        if saved.format != FORMAT_NAME || saved.version != FORMAT_VERSION {
            return Err(Error::file(
                &cpath,
                format!(
                    "format {} version {} (this build reads {FORMAT_NAME} version {FORMAT_VERSION})",
                    saved.format, saved.version
                ),
            ));
        }
        let model = Model::new(saved.config, 0).map_err(|e| Error::file(&cpath, e.to_string()))?;
        let tensors = candle_core::safetensors::load(path, &Device::Cpu)
            .map_err(|e| Error::file(path, format!("reading weights: {e}")))?;
        {
            let data = model.varmap.data().lock().expect("varmap lock");
            for (name, var) in data.iter() {
                let t = tensors
                    .get(name)
                    .ok_or_else(|| Error::file(path, format!("tensor {name} missing")))?;
                if t.dims() != var.dims() {
                    return Err(Error::file(
                        path,
                        format!(
                            "tensor {name} has shape {:?}, the config wants {:?}",
                            t.dims(),
                            var.dims()
                        ),
                    ));
                }
                let t = t.to_dtype(var.dtype()).map_err(ce)?;
                var.set(&t)
                    .map_err(|e| Error::file(path, format!("tensor {name}: {e}")))?;
            }
            if let Some(extra) = tensors.keys().find(|k| !data.contains_key(*k)) {
                return Err(Error::file(path, format!("unexpected tensor {extra}")));
            }
        }
        Ok(model)
    }
}
