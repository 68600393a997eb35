//! Trajectories in KITTI format (12 numbers a line, `world_from_cam` 3×4 row-major) and TUM
//! format (`t tx ty tz qx qy qz qw`), as evo reads them.

use nalgebra::{Quaternion, Translation3, UnitQuaternion};
use solvr_core::atomic::AtomicFile;
use solvr_core::se3::{iso_from_3x4, iso_to_3x4};
use solvr_core::{Error, Iso3, Result};
use std::io::Write;
use std::path::Path;

// `{:e}` prints the shortest text that parses back to the same f64, so files round-trip.
pub fn write_kitti(path: &Path, poses: &[Iso3]) -> Result<()> {
    let mut out = String::with_capacity(poses.len() * 200);
    for p in poses {
        let m = iso_to_3x4(p);
        let line: Vec<String> = m.iter().map(|v| format!("{v:e}")).collect();
        out.push_str(&line.join(" "));
        out.push('\n');
    }
    write_text(path, &out)
}

/// Writes a TUM trajectory; its timestamps must increase (evo and the TUM tools require it).
pub fn write_tum(path: &Path, stamped: &[(f64, Iso3)]) -> Result<()> {
    if let Some(k) = (1..stamped.len())
        .find(|&k| stamped[k].0.partial_cmp(&stamped[k - 1].0) != Some(std::cmp::Ordering::Greater))
    {
        return Err(Error::invalid(format!(
            "{}: pose {k}'s timestamp {} s is not after pose {}'s {} s: a TUM file must be \
             ascending",
            path.display(),
            stamped[k].0,
            k - 1,
            stamped[k - 1].0
        )));
    }
    let mut out = String::from("# timestamp tx ty tz qx qy qz qw\n");
    for (t, p) in stamped {
        let tr = p.translation.vector;
        let q = p.rotation.quaternion();
        out.push_str(&format!(
            "{t} {:e} {:e} {:e} {:e} {:e} {:e} {:e}\n",
            tr.x, tr.y, tr.z, q.i, q.j, q.k, q.w
        ));
    }
    write_text(path, &out)
}

pub(crate) fn write_text(path: &Path, text: &str) -> Result<()> {
    let mut f = AtomicFile::create(path)?;
    f.write_all(text.as_bytes())
        .map_err(|e| Error::io(path, e))?;
    f.commit()
}

/// Reads a KITTI (12 numbers, no time) or TUM (8 numbers) trajectory; the format is taken from
/// the first data line and every line must follow it. `#` lines are comments.
pub fn read_trajectory(path: &Path) -> Result<Vec<(Option<f64>, Iso3)>> {
    let text = crate::text::read_to_string(path)?;
    let mut out = Vec::new();
    let mut width = None;
    for (i, line) in text.lines().enumerate() {
        let l = line.trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        let v = crate::text::numbers(path, i + 1, l)?;
        let w = *width.get_or_insert(v.len());
        if v.len() != w {
            return Err(Error::parse(
                path,
                i + 1,
                format!("{} numbers, earlier lines have {w}", v.len()),
            ));
        }
        out.push(parse_pose(path, i + 1, &v)?);
    }
    Ok(out)
}

fn parse_pose(path: &Path, line: usize, v: &[f64]) -> Result<(Option<f64>, Iso3)> {
    match v.len() {
        12 => Ok((
            None,
            iso_from_3x4(v).map_err(|e| Error::parse(path, line, e.to_string()))?,
        )),
        8 => {
            if v.iter().any(|x| !x.is_finite()) {
                return Err(Error::parse(path, line, "non-finite number"));
            }
            let q = Quaternion::new(v[7], v[4], v[5], v[6]);
            if (q.norm() - 1.0).abs() > 1e-3 {
                return Err(Error::parse(
                    path,
                    line,
                    format!("quaternion norm {:.6} is not 1: not a rotation", q.norm()),
                ));
            }
            let iso = Iso3::from_parts(
                Translation3::new(v[1], v[2], v[3]),
                UnitQuaternion::from_quaternion(q),
            );
            Ok((Some(v[0]), iso))
        }
        n => Err(Error::parse(
            path,
            line,
            format!("{n} numbers: expected 12 (KITTI 3×4) or 8 (TUM t tx ty tz qx qy qz qw)"),
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn poses() -> Vec<Iso3> {
        (0..5)
            .map(|i| {
                let f = i as f64;
                Iso3::new(
                    Vector3::new(f, -2.0 * f, 0.1 * f),
                    Vector3::new(0.01 * f, 0.3 * f, -0.2),
                )
            })
            .collect()
    }

    #[test]
    fn kitti_and_tum_round_trip() {
        let dir = crate::testutil::tmpdir("traj");
        let p = dir.join("k.txt");
        write_kitti(&p, &poses()).unwrap();
        let back = read_trajectory(&p).unwrap();
        assert_eq!(back.len(), 5);
        for (a, (t, b)) in poses().iter().zip(&back) {
            assert!(t.is_none());
            assert!((a.to_homogeneous() - b.to_homogeneous()).abs().max() < 1e-14);
        }
        let stamped: Vec<(f64, Iso3)> = poses()
            .into_iter()
            .enumerate()
            .map(|(i, p)| (i as f64 * 0.1, p))
            .collect();
        let p = dir.join("t.txt");
        write_tum(&p, &stamped).unwrap();
        for ((ta, a), (tb, b)) in stamped.iter().zip(read_trajectory(&p).unwrap()) {
            assert_eq!(Some(*ta), tb);
            assert!((a.to_homogeneous() - b.to_homogeneous()).abs().max() < 1e-14);
        }
        // Equal times are refused before anything is written.
        let mut still = stamped.clone();
        still[3].0 = still[2].0;
        let q = dir.join("still.txt");
        let e = write_tum(&q, &still).unwrap_err().to_string();
        assert!(
            e.contains("pose 3's timestamp") && e.contains("ascending"),
            "{e}"
        );
        assert!(!q.exists());
    }

    #[test]
    fn refuses_non_rotation_and_mixed_lines() {
        let dir = crate::testutil::tmpdir("traj-bad");
        let p = dir.join("k.txt");
        std::fs::write(&p, "1 0 0 0 0 1 0 0 0 0 1 0\n2 0 0 0 0 1 0 0 0 0 1 0\n").unwrap();
        let e = read_trajectory(&p).unwrap_err().to_string();
        assert!(
            e.contains("k.txt:2:") && e.contains("not a rotation"),
            "{e}"
        );
        std::fs::write(&p, "1 0 0 0 0 1 0 0 0 0 1 0\n0 0 0 0 0 0 0 1\n").unwrap();
        assert!(
            read_trajectory(&p)
                .unwrap_err()
                .to_string()
                .contains("k.txt:2:")
        );
        std::fs::write(&p, "0 0 0 0 0 0 0 2\n").unwrap();
        assert!(
            read_trajectory(&p)
                .unwrap_err()
                .to_string()
                .contains("not a rotation")
        );
    }
}
