//! Where the committed weights are found at run time, so that a moved or installed binary
//! (`cargo install --path crates/solvr`) still finds them.

use std::path::PathBuf;

/// The weights file's name inside a `weights/` folder.
pub const COMMITTED: &str = "solvr-small.safetensors";

/// The committed weights (configs/train-sim-43.toml, then configs/train-sim-43-joint.toml), searched
/// in order: `$SOLVR_WEIGHTS`, then `weights/` in the working folder, beside the binary, and in
/// the repository the binary was built from (`target/release/solvr` → `../../weights`).
pub fn committed() -> Option<PathBuf> {
    candidates().into_iter().find(|p| p.is_file())
}

/// The committed weights, or the error naming every place they were looked for.
pub fn required() -> anyhow::Result<PathBuf> {
    committed().ok_or_else(|| anyhow::anyhow!("{}", not_found()))
}

/// Every place [`committed`] looks, for the message when none has them.
pub fn candidates() -> Vec<PathBuf> {
    let mut out: Vec<PathBuf> = std::env::var_os("SOLVR_WEIGHTS")
        .map(PathBuf::from)
        .into_iter()
        .collect();
    out.push(PathBuf::from("weights").join(COMMITTED));
    if let Some(dir) = std::env::current_exe()
        .ok()
        .and_then(|e| e.parent().map(PathBuf::from))
    {
        out.push(dir.join("weights").join(COMMITTED));
        out.push(dir.join("../../weights").join(COMMITTED));
    }
    out.push(
        PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("../../weights")
            .join(COMMITTED),
    );
    out
}

/// One line naming where the weights were looked for.
pub fn not_found() -> String {
    let places: Vec<String> = candidates()
        .iter()
        .map(|p| p.display().to_string())
        .collect();
    format!(
        "no trained weights found (looked for {}); pass --model WEIGHTS.safetensors or set SOLVR_WEIGHTS",
        places.join(", ")
    )
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_repository_weights_are_found() {
        // The tests run from the crate's folder: the repository's copy is among the candidates.
        let found = super::committed().expect("weights/solvr-small.safetensors is committed");
        assert!(
            found.ends_with("weights/solvr-small.safetensors"),
            "{}",
            found.display()
        );
        assert!(super::not_found().contains("SOLVR_WEIGHTS"));
    }
}
