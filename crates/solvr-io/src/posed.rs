//! Clouds with their world poses in plain KITTI form: `DIR/NAME/NNNNNN.bin` (KITTI scan records)
//! and `DIR/NAME.txt` (one pose a line, 12 numbers). The training sets and the evaluation's
//! submap cache keep their clouds this way, so any KITTI tool reads them.

use rayon::prelude::*;
use solvr_core::{Error, Iso3, PointCloud, Result};
use std::path::Path;

/// Writes `DIR/NAME/` and `DIR/NAME.txt` from (cloud, pose) pairs in order.
pub fn write_posed<'a>(
    dir: &Path,
    name: &str,
    items: impl IntoIterator<Item = (&'a PointCloud, Iso3)>,
) -> Result<()> {
    let folder = dir.join(name);
    std::fs::create_dir_all(&folder).map_err(|e| Error::io(&folder, e))?;
    let mut poses = Vec::new();
    for (k, (cloud, pose)) in items.into_iter().enumerate() {
        crate::bin::write_bin(&folder.join(format!("{k:06}.bin")), cloud)?;
        poses.push(pose);
    }
    crate::trajectory::write_kitti(&dir.join(format!("{name}.txt")), &poses)
}

/// Reads what [`write_posed`] wrote, in order.
pub fn read_posed(dir: &Path, name: &str) -> Result<Vec<(PointCloud, Iso3)>> {
    let poses = crate::trajectory::read_trajectory(&dir.join(format!("{name}.txt")))?;
    let folder = dir.join(name);
    poses
        .into_par_iter()
        .enumerate()
        .map(|(k, (_, pose))| {
            Ok((
                crate::bin::read_bin(&folder.join(format!("{k:06}.bin")))?,
                pose,
            ))
        })
        .collect()
}

/// Fills a folder under a temporary name with `fill`, then puts it in place of `dir` whole: a
/// reader never sees half a folder, and an interrupted fill leaves `dir` as it was.
pub fn replace_dir(dir: &Path, fill: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let stale = dir.with_extension("partial");
    if let Some(prefix) = stale.file_name().and_then(|n| n.to_str()) {
        solvr_core::atomic::remove_stale(dir, prefix);
    }
    let tmp = dir.with_extension(format!("partial{}", std::process::id()));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(|e| Error::io(&tmp, e))?;
    }
    std::fs::create_dir_all(&tmp).map_err(|e| Error::io(&tmp, e))?;
    solvr_core::atomic::track(&tmp);
    let result = fill(&tmp).and_then(|()| {
        if dir.exists() {
            std::fs::remove_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        }
        std::fs::rename(&tmp, dir).map_err(|e| Error::io(dir, e))
    });
    if result.is_err() {
        let _ = std::fs::remove_dir_all(&tmp);
    }
    solvr_core::atomic::untrack(&tmp);
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn posed_clouds_round_trip_and_a_failed_fill_leaves_the_folder() {
        let root = tempfile::tempdir().unwrap();
        let dir = root.path().join("set");
        let c = PointCloud::new(vec![[1.0, 2.0, 3.0]]);
        let pose = Iso3::translation(4.0, 5.0, 6.0);
        replace_dir(&dir, |tmp| {
            write_posed(tmp, "scans", [(&c, pose), (&c, pose)])
        })
        .unwrap();
        let back = read_posed(&dir, "scans").unwrap();
        assert_eq!(back.len(), 2);
        assert_eq!(back[1].0.points, c.points);
        assert!((back[1].1.translation.vector.z - 6.0).abs() < 1e-6);
        let failed = replace_dir(&dir, |_| Err(Error::invalid("interrupted")));
        assert!(failed.is_err());
        assert_eq!(read_posed(&dir, "scans").unwrap().len(), 2);
        assert_eq!(
            std::fs::read_dir(root.path()).unwrap().count(),
            1,
            "no partial folder left"
        );
    }
}
