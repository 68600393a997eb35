//! What every point reader shares: the bound on coordinates, the one rule for points that
//! break it, and errors that name the byte where a file stops agreeing with its header.

use solvr_core::{Error, PointCloud, Result};
use std::path::Path;

/// Largest |coordinate| (m) a reader keeps. A LiDAR scan or a local map lies well within it;
/// a value beyond is a corrupt field or a foreign datum (UTM, ECEF), and a single one would
/// blow up the voxel grids and k-d trees downstream.
pub const MAX_COORD_M: f32 = 10_000.0;

/// True for a point readers keep: every coordinate finite and within [`MAX_COORD_M`].
pub fn is_sane_point(p: &[f32; 3]) -> bool {
    p.iter().all(|v| v.is_finite() && v.abs() <= MAX_COORD_M)
}

/// Points as a reader decodes them. Points failing [`is_sane_point`] are dropped and counted,
/// so every reader applies the same rule and says it the same way.
pub(crate) struct Points {
    points: Vec<[f32; 3]>,
    intensity: Option<Vec<f32>>,
    dropped: usize,
}

impl Points {
    /// `n` must already be checked against the file's size: it is allocated as given.
    pub fn with_capacity(n: usize, with_intensity: bool) -> Self {
        Self {
            points: Vec::with_capacity(n),
            intensity: with_intensity.then(|| Vec::with_capacity(n)),
            dropped: 0,
        }
    }

    /// `intensity` is ignored when the cloud has none.
    pub fn push(&mut self, p: [f32; 3], intensity: f32) {
        if !is_sane_point(&p) {
            self.dropped += 1;
            return;
        }
        self.points.push(p);
        if let Some(i) = &mut self.intensity {
            i.push(intensity);
        }
    }

    /// The cloud; what was dropped is said once on stderr, as the count alone is useful and a
    /// line per point would drown a run.
    pub fn finish(self, path: &Path) -> PointCloud {
        if self.dropped > 0 {
            eprintln!(
                "{}: dropped {} non-finite points (NaN, infinite or beyond ±{MAX_COORD_M} m)",
                path.display(),
                self.dropped
            );
        }
        PointCloud {
            points: self.points,
            intensity: self.intensity,
        }
    }
}

/// The error of a file that disagrees with its header at byte `offset`.
pub(crate) fn at_byte(path: &Path, offset: usize, msg: impl Into<String>) -> Error {
    Error::Binary {
        path: path.to_path_buf(),
        offset: offset as u64,
        msg: msg.into(),
    }
}

/// End offset of `count` rows of `row` bytes from `start`, checked against the file's `len`
/// before anything is allocated for them.
pub(crate) fn rows_end(
    path: &Path,
    start: usize,
    count: usize,
    row: usize,
    len: usize,
    what: &str,
) -> Result<usize> {
    let end = count
        .checked_mul(row)
        .and_then(|b| b.checked_add(start))
        .ok_or_else(|| {
            at_byte(
                path,
                start,
                format!("header declares {count} {what} of {row} bytes: more than any file holds"),
            )
        })?;
    if end > len {
        return Err(at_byte(
            path,
            len,
            format!(
                "file ends early: {count} {what} of {row} bytes need bytes {start}..{end}, \
                 the file has {len}"
            ),
        ));
    }
    Ok(end)
}

/// Refuses bytes after the last row a header declares (an under-counting header).
pub(crate) fn no_trailing(path: &Path, end: usize, len: usize, what: &str) -> Result<()> {
    if end < len {
        return Err(at_byte(
            path,
            end,
            format!(
                "{} bytes after the {what} the header declares (does it under-count?)",
                len - end
            ),
        ));
    }
    Ok(())
}

/// Text rows need at least one character and one separator per value, so a header whose
/// `count` rows of `values` numbers cannot fit in `avail` bytes is refused before allocating.
pub(crate) fn text_rows_fit(
    path: &Path,
    body: usize,
    count: usize,
    values: usize,
    avail: usize,
    what: &str,
) -> Result<()> {
    let need = count
        .checked_mul(values.max(1))
        .and_then(|v| v.checked_mul(2));
    match need {
        Some(b) if b <= avail + 1 => Ok(()),
        _ => Err(at_byte(
            path,
            body,
            format!(
                "header declares {count} {what} of {values} values; the {avail} bytes after \
                 the header cannot hold them"
            ),
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn drops_and_bounds() {
        let mut p = Points::with_capacity(4, true);
        p.push([1.0, 2.0, 3.0], 0.5);
        p.push([f32::NAN, 0.0, 0.0], 0.1);
        p.push([0.0, -MAX_COORD_M - 1.0, 0.0], 0.2);
        p.push([MAX_COORD_M, 0.0, f32::INFINITY], 0.3);
        p.push([MAX_COORD_M, -MAX_COORD_M, 0.0], 0.4);
        let c = p.finish(Path::new("t.ply"));
        assert_eq!(
            c.points,
            vec![[1.0, 2.0, 3.0], [MAX_COORD_M, -MAX_COORD_M, 0.0]]
        );
        assert_eq!(c.intensity, Some(vec![0.5, 0.4]));

        let p = Path::new("f.ply");
        assert_eq!(rows_end(p, 10, 3, 4, 22, "vertices").unwrap(), 22);
        let e = rows_end(p, 10, 3, 4, 21, "vertices")
            .unwrap_err()
            .to_string();
        assert!(e.contains("f.ply: byte 21:") && e.contains("10..22"), "{e}");
        let e = rows_end(p, 10, usize::MAX, 12, 99, "vertices")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("byte 10") && e.contains("more than any file"),
            "{e}"
        );
        assert!(no_trailing(p, 22, 22, "vertices").is_ok());
        let e = no_trailing(p, 20, 22, "vertices").unwrap_err().to_string();
        assert!(e.contains("byte 20") && e.contains("2 bytes after"), "{e}");
        assert!(text_rows_fit(p, 0, 2, 3, 11, "vertices").is_ok());
        assert!(text_rows_fit(p, 0, 2, 3, 10, "vertices").is_err());
        assert!(text_rows_fit(p, 0, usize::MAX, 3, 10, "vertices").is_err());
    }
}
