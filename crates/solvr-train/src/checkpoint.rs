//! Per-epoch checkpoints: `out/ckpt-NNNN/` holds the model (safetensors + json), the optimiser
//! moments and `state.json`; it is written completely first, then `out/latest` is replaced
//! atomically to name it, so an interrupted write never leaves a half checkpoint as the latest.

use crate::adam::Adam;
use crate::config::TrainConfig;
use crate::trainer::EpochRecord;
use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};
use solvr_core::{Error, Result};
use solvr_net::Model;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct State {
    pub config: TrainConfig,
    pub epochs_done: usize,
    pub step_t: u64,
    pub untrained_recall_at_1: Option<f64>,
    pub history: Vec<EpochRecord>,
}

/// The latest complete checkpoint folder, if any.
pub fn latest(out: &Path) -> Option<PathBuf> {
    let name = std::fs::read_to_string(out.join("latest")).ok()?;
    let dir = out.join(name.trim());
    dir.join("state.json").is_file().then_some(dir)
}

/// A checkpoint's run state alone, refused as [`read`] refuses it: checks a checkpoint without
/// loading its model and optimiser moments.
pub fn read_state(dir: &Path, cfg: &TrainConfig) -> Result<State> {
    let spath = dir.join("state.json");
    if !spath.is_file() {
        return Err(Error::file(dir, "not a checkpoint folder (no state.json)"));
    }
    let bytes = std::fs::read(&spath).map_err(|e| Error::io(&spath, e))?;
    let mut state: State = serde_json::from_slice(&bytes)
        .map_err(|e| Error::parse(&spath, e.line(), e.to_string()))?;
    if !same_recipe(&state.config, cfg) {
        return Err(Error::file(
            &spath,
            "checkpoint was written with a different training config",
        ));
    }
    state.config = cfg.clone();
    Ok(state)
}

/// `a` and `b` train the same weights up to their epoch counts.
fn same_recipe(a: &TrainConfig, b: &TrainConfig) -> bool {
    let mut a = a.clone();
    a.epochs = b.epochs;
    a.out.clone_from(&b.out);
    a.cache.clone_from(&b.cache);
    a.init.clone_from(&b.init);
    a == *b
}

pub fn write(out: &Path, model: &Model, opt: &Adam, state: &State) -> Result<()> {
    let name = format!("ckpt-{:04}", state.epochs_done);
    let dir = out.join(&name);
    std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
    model.save(&dir.join("model.safetensors"))?;
    let optim = dir.join("optim.safetensors");
    let tmp = dir.join(".optim.safetensors.tmp");
    candle_core::safetensors::save(&opt.state(), &tmp)
        .map_err(|e| Error::file(&optim, format!("writing optimiser state: {e}")))?;
    std::fs::rename(&tmp, &optim).map_err(|e| Error::io(&optim, e))?;
    let json = serde_json::to_vec_pretty(state).map_err(|e| Error::invalid(e.to_string()))?;
    solvr_core::atomic::write_atomic(dir.join("state.json"), &json)?;
    let previous = latest(out);
    solvr_core::atomic::write_atomic(out.join("latest"), name.as_bytes())?;
    if let Some(p) = previous
        && p != dir
    {
        let _ = std::fs::remove_dir_all(p);
    }
    Ok(())
}

/// Reads a checkpoint; refuses one written by a different recipe. `epochs` may be raised to
/// train longer, and the folders (`out`, `cache`, `init`) may differ: they say where files live
/// on the machine that wrote it, not what was trained, so a committed checkpoint resumes on
/// another machine. The state carries `cfg` from here on.
pub fn read(dir: &Path, cfg: &TrainConfig) -> Result<(Model, HashMap<String, Tensor>, State)> {
    let state = read_state(dir, cfg)?;
    let model = Model::load(&dir.join("model.safetensors"))?;
    let optim = dir.join("optim.safetensors");
    let moments = candle_core::safetensors::load(&optim, &Device::Cpu)
        .map_err(|e| Error::file(&optim, format!("reading optimiser state: {e}")))?;
    Ok((model, moments, state))
}
