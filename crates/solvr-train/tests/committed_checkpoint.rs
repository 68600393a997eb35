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
