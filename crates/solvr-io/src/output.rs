//! Output paths checked before any work: a run that computes for minutes and then finds it
//! cannot write has lost those minutes. Every command and `solvr_sim::write_dataset` check
//! their outputs here.

use solvr_core::{Error, Result};
use std::path::Path;

/// An output folder: not an existing file, absent or empty unless `force`, inside a folder
/// this process can write (where a whole-folder write puts its temporary sibling).
pub fn check_folder(dir: &Path, force: bool) -> Result<()> {
    if dir.is_file() {
        return Err(Error::file(dir, "is a file, and a folder is needed here"));
    }
    if dir.is_dir() {
        let mut entries = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
        if entries.next().is_some() && !force {
            return Err(Error::file(
                dir,
                "not empty; pass --force to replace its contents",
            ));
        }
    }
    check_parent(dir)
}

/// An output file: not a folder, named with one of `formats` (extensions, lower case; empty
/// accepts any name), inside a folder this process can write.
pub fn check_file(path: &Path, formats: &[&str]) -> Result<()> {
    let ext = crate::extension(path);
    if !formats.is_empty() && !formats.contains(&ext.as_str()) {
        let known: Vec<String> = formats.iter().map(|f| format!(".{f}")).collect();
        return Err(Error::file(
            path,
            format!("unknown output format {ext:?} ({})", known.join(", ")),
        ));
    }
    if path.is_dir() {
        return Err(Error::file(path, "is a folder, and a file is needed here"));
    }
    check_parent(path)
}

/// Creates the parent folders and proves one can be written by creating and removing a file.
fn check_parent(path: &Path) -> Result<()> {
    let parent = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
    let probe = parent.join(format!(".solvr-write-check{}", std::process::id()));
    std::fs::write(&probe, b"")
        .map_err(|e| Error::file(parent, format!("cannot write here: {e}")))?;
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
        let e = check_file(&full, &[]).unwrap_err().to_string();
        assert!(e.contains("is a folder"), "{e}");
        check_file(&root.path().join("traj"), &[]).unwrap();
        // Under a file nothing can be created.
        assert!(check_file(&file.join("traj"), &[]).is_err());
        let e = check_file(&root.path().join("d.jpg"), &["png"])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("unknown output format") && e.contains(".png"),
            "{e}"
        );
        check_file(&root.path().join("D.PNG"), &["png"]).unwrap();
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
