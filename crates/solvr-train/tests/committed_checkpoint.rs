//! The committed weights' global phase is committed as the checkpoint its joint phase starts
//! from: `configs/train-sim-43.toml`'s run to its full length, named by
//! `configs/train-sim-43-joint.toml`'s `init`, so the second stage reproduces without the first.

use solvr_train::{TrainConfig, checkpoint};
use std::path::Path;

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
