//! Float images for other tools: PFM (Middlebury's and many stereo tools' format) and NumPy's
//! `.npy`, both little-endian f32, NaN where there is no value.

use solvr_core::{Error, Result};
use std::io::Write;
use std::path::Path;

/// The extensions [`write_f32`] writes.
pub const FLOAT_FORMATS: &[&str] = &["pfm", "npy"];

/// Writes a row-major `height × width` f32 image; the extension (`.pfm` or `.npy`) decides the
/// format. Atomic: an interrupted write leaves nothing under `path`.
pub fn write_f32(path: &Path, width: usize, height: usize, data: &[f32]) -> Result<()> {
    if data.len() != width * height {
        return Err(Error::invalid(format!(
            "{}: {} values for a {width}×{height} image",
            path.display(),
            data.len()
        )));
    }
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let bytes = match ext.as_deref() {
        Some("pfm") => pfm(width, height, data),
        Some("npy") => npy(width, height, data),
        _ => {
            return Err(Error::file(
                path,
                "unknown float image extension (expected .pfm or .npy)",
            ));
        }
    };
    solvr_core::atomic::write_atomic(path, &bytes)
}

/// PFM: "Pf" (one channel), the size, a negative scale for little-endian, then the rows from
/// the bottom up.
fn pfm(width: usize, height: usize, data: &[f32]) -> Vec<u8> {
    let mut out = format!("Pf\n{width} {height}\n-1.0\n").into_bytes();
    out.reserve(data.len() * 4);
    for row in data.chunks(width.max(1)).rev() {
        for v in row {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

/// NPY 1.0: magic, a header dict padded with spaces to a 64-byte boundary, then the data.
fn npy(width: usize, height: usize, data: &[f32]) -> Vec<u8> {
    let dict =
        format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({height}, {width}), }}");
    let unpadded = 10 + dict.len() + 1;
    let pad = (64 - unpadded % 64) % 64;
    let header_len = dict.len() + pad + 1;
    let mut out = Vec::with_capacity(10 + header_len + data.len() * 4);
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header_len as u16).to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    out.extend(std::iter::repeat_n(b' ', pad));
    out.push(b'\n');
    for v in data {
        out.write_all(&v.to_le_bytes()).expect("writing to a Vec");
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pfm_and_npy_layouts() {
        let data = [1.0f32, 2.0, 3.0, 4.0, 5.0, f32::NAN];
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("d.pfm");
        write_f32(&p, 3, 2, &data).unwrap();
        let b = std::fs::read(&p).unwrap();
        let head = b"Pf\n3 2\n-1.0\n";
        assert_eq!(&b[..head.len()], head);
        let vals: Vec<f32> = b[head.len()..]
            .chunks(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
            .collect();
        // Bottom row first.
        assert_eq!(&vals[..2], &[4.0, 5.0]);
        assert!(vals[2].is_nan());
        assert_eq!(&vals[3..], &[1.0, 2.0, 3.0]);

        let p = dir.path().join("d.npy");
        write_f32(&p, 3, 2, &data).unwrap();
        let b = std::fs::read(&p).unwrap();
        assert_eq!(&b[..8], b"\x93NUMPY\x01\x00");
        let hl = u16::from_le_bytes([b[8], b[9]]) as usize;
        assert_eq!((10 + hl) % 64, 0, "data starts on a 64-byte boundary");
        let header = std::str::from_utf8(&b[10..10 + hl]).unwrap();
        assert!(
            header.contains("'shape': (2, 3)") && header.ends_with('\n'),
            "{header}"
        );
        assert_eq!(b.len(), 10 + hl + 24);
        assert_eq!(
            f32::from_le_bytes(b[10 + hl..14 + hl].try_into().unwrap()),
            1.0
        );

        assert!(write_f32(&dir.path().join("d.tif"), 3, 2, &data).is_err());
        assert!(write_f32(&dir.path().join("e.npy"), 4, 2, &data).is_err());
        assert!(!dir.path().join("e.npy").exists());
    }
}
