//! KITTI velodyne `.bin`: float32 little-endian records (x, y, z, reflectance), 16 bytes each.

use crate::points::Points;
use solvr_core::atomic::AtomicFile;
use solvr_core::{Error, PointCloud, Result};
use std::io::Write;
use std::path::Path;

pub fn read_bin(path: &Path) -> Result<PointCloud> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    parse_bin(path, &bytes)
}

pub(crate) fn parse_bin(path: &Path, bytes: &[u8]) -> Result<PointCloud> {
    if bytes.is_empty() {
        return Err(Error::file(path, "empty scan (0 bytes)"));
    }
    if !bytes.len().is_multiple_of(16) {
        return Err(Error::Binary {
            path: path.to_path_buf(),
            offset: (bytes.len() - bytes.len() % 16) as u64,
            msg: format!(
                "size {} is not a multiple of 16 (records of x, y, z, reflectance float32); trailing {} bytes",
                bytes.len(),
                bytes.len() % 16
            ),
        });
    }
    let mut pts = Points::with_capacity(bytes.len() / 16, true);
    let f = |b: &[u8]| f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
    for rec in bytes.chunks_exact(16) {
        pts.push(
            [f(&rec[0..4]), f(&rec[4..8]), f(&rec[8..12])],
            f(&rec[12..16]),
        );
    }
    Ok(pts.finish(path))
}

/// Number of records of a `.bin` scan from its size alone (no read); reading may drop some
/// (non-finite or out-of-range points).
pub fn bin_point_count(path: &Path) -> Result<usize> {
    let len = std::fs::metadata(path)
        .map_err(|e| Error::io(path, e))?
        .len();
    if !len.is_multiple_of(16) {
        return Err(Error::Binary {
            path: path.to_path_buf(),
            offset: len - len % 16,
            msg: format!("size {len} is not a multiple of 16"),
        });
    }
    Ok((len / 16) as usize)
}

/// Writes a scan; a cloud without intensity gets reflectance 0.
pub fn write_bin(path: &Path, c: &PointCloud) -> Result<()> {
    check_intensity(c)?;
    let mut buf = Vec::with_capacity(c.len() * 16);
    for (i, p) in c.points.iter().enumerate() {
        for v in p {
            buf.extend_from_slice(&v.to_le_bytes());
        }
        let r = c.intensity.as_ref().map_or(0.0, |v| v[i]);
        buf.extend_from_slice(&r.to_le_bytes());
    }
    let mut f = AtomicFile::create(path)?;
    f.write_all(&buf).map_err(|e| Error::io(path, e))?;
    f.commit()
}

pub(crate) fn check_intensity(c: &PointCloud) -> Result<()> {
    if let Some(i) = &c.intensity
        && i.len() != c.points.len()
    {
        return Err(Error::invalid(format!(
            "cloud has {} points but {} intensities",
            c.points.len(),
            i.len()
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_bad_sizes() {
        let dir = crate::testutil::tmpdir("bin");
        let p = dir.join("a.bin");
        let c = PointCloud::with_intensity(
            vec![[1.0, -2.5, 3.25], [9999.0, 0.0, -0.0]],
            vec![0.5, 0.99],
        );
        write_bin(&p, &c).unwrap();
        assert_eq!(read_bin(&p).unwrap(), c);
        assert_eq!(bin_point_count(&p).unwrap(), 2);
        let mut bad = c.clone();
        bad.points.push([f32::MAX, 0.0, 0.0]);
        bad.points.push([0.0, f32::NAN, 0.0]);
        bad.intensity.as_mut().unwrap().extend([0.1, 0.2]);
        write_bin(&p, &bad).unwrap();
        assert_eq!(read_bin(&p).unwrap(), c);
        assert_eq!(bin_point_count(&p).unwrap(), 4);

        std::fs::write(&p, [0u8; 37]).unwrap();
        let e = read_bin(&p).unwrap_err().to_string();
        assert!(
            e.contains("a.bin") && e.contains("byte 32") && e.contains("multiple of 16"),
            "{e}"
        );
        assert_eq!(e.lines().count(), 1);

        std::fs::write(&p, []).unwrap();
        let e = read_bin(&p).unwrap_err().to_string();
        assert!(e.contains("a.bin") && e.contains("empty scan"), "{e}");

        let e = read_bin(&dir.join("missing.bin")).unwrap_err().to_string();
        assert!(e.contains("missing.bin"), "{e}");
    }
}
