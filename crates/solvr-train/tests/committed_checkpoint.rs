//! The checkpoint committed between the two runs of `configs/train-sim-joint.toml` resumes with
//! that config: its recipe is the config's, folders aside, and it stops short of the config's
//! length, so `--resume-from` continues it to the committed weights.

use solvr_train::{TrainConfig, checkpoint};
use std::path::Path;

#[test]
fn the_committed_joint_checkpoint_resumes_with_the_committed_config() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let cfg = TrainConfig::load(&root.join("configs/train-sim-joint.toml")).unwrap();
    let dir = root.join("weights/checkpoints/train-sim-joint-0060");
    let (_, _, state) = checkpoint::read(&dir, &cfg).unwrap();
    assert_eq!(state.epochs_done, 60);
    assert_eq!(state.history.len(), 60);
    assert!(state.epochs_done < cfg.epochs, "nothing left to resume");
}

#[test]
fn the_forty_three_town_joint_stage_starts_from_its_committed_global_phase() {
    // The global phase is committed as weights (the joint stage's `init`), not as a folder to
    // resume: it must be that config's run to its full length.
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let global = TrainConfig::load(&root.join("configs/train-sim-43.toml")).unwrap();
    let joint = TrainConfig::load(&root.join("configs/train-sim-43-joint.toml")).unwrap();
    let dir = root.join("weights/checkpoints/train-sim-43-global");
    let state = checkpoint::read_state(&dir, &global).unwrap();
    assert_eq!(state.epochs_done, global.epochs);
    let init = joint.init.clone().expect("the joint stage names its start");
    assert_eq!(
        init.canonicalize().unwrap(),
        dir.join("model.safetensors").canonicalize().unwrap()
    );
    assert_eq!((&joint.model, &joint.data), (&global.model, &global.data));
    assert_eq!(global.loss_weights.descriptor, 0.0);
    assert!(joint.loss_weights.descriptor > 0.0 && joint.loss_weights.lidar_pair > 0.0);
}
