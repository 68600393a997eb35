//! Output paths checked before any work: a run that computes for minutes and then finds it
//! cannot write has lost those minutes.

use anyhow::bail;
use std::path::Path;

/// An output folder: not an existing file, absent or empty unless `force` (whose contents
/// are then replaced as a whole), inside a folder this process can write.
pub fn check_folder(dir: &Path, force: bool) -> anyhow::Result<()> {
    if dir.is_file() {
        bail!("{}: is a file, and a folder is needed here", dir.display());
    }
    if dir.is_dir() {
        let mut entries = std::fs::read_dir(dir)
            .map_err(|e| anyhow::anyhow!("{}: cannot read: {e}", dir.display()))?;
        if entries.next().is_some() && !force {
            bail!(
                "{}: not empty; pass --force to replace its contents",
                dir.display()
            );
        }
    }
    check_parent(dir)
}

/// An output file: not a folder, inside a folder this process can write.
pub fn check_file(path: &Path) -> anyhow::Result<()> {
    if path.is_dir() {
        bail!("{}: is a folder, and a file is needed here", path.display());
    }
    check_parent(path)
}

/// Creates the parent folders and proves one can be written by creating and removing a file.
fn check_parent(path: &Path) -> anyhow::Result<()> {
    let parent = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    std::fs::create_dir_all(parent)
        .map_err(|e| anyhow::anyhow!("{}: cannot create: {e}", parent.display()))?;
    let probe = parent.join(format!(".solvr-write-check{}", std::process::id()));
    std::fs::write(&probe, b"")
        .map_err(|e| anyhow::anyhow!("{}: cannot write here: {e}", parent.display()))?;
    let _ = std::fs::remove_file(&probe);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refuses_files_for_folders_full_folders_and_unwritable_places() {
        let root = tempfile::tempdir().unwrap();
        let file = root.path().join("f.txt");
        std::fs::write(&file, b"x").unwrap();
        let e = check_folder(&file, false).unwrap_err().to_string();
        assert!(e.contains("f.txt") && e.contains("is a file"), "{e}");
        let full = root.path().join("full");
        std::fs::create_dir(&full).unwrap();
        std::fs::write(full.join("000000.bin"), b"old").unwrap();
        let e = check_folder(&full, false).unwrap_err().to_string();
        assert!(e.contains("not empty") && e.contains("--force"), "{e}");
        check_folder(&full, true).unwrap();
        check_folder(&root.path().join("new/deeper"), false).unwrap();
        let e = check_file(&full).unwrap_err().to_string();
        assert!(e.contains("is a folder"), "{e}");
        check_file(&root.path().join("traj")).unwrap();
        // Under a file nothing can be created.
        assert!(check_file(&file.join("traj")).is_err());
        assert!(
            std::fs::read_dir(root.path()).unwrap().all(|e| !e
                .unwrap()
                .file_name()
                .to_string_lossy()
                .contains("write-check")),
            "the probe is removed"
        );
    }
}
