//! PLY: written as binary little-endian (`x y z` float32 + optional float32 scalars);
//! read from binary (either endianness) or ASCII files, vertex element only.

mod read;

pub(crate) use read::INTENSITY_NAMES;
pub use read::read_ply;

use crate::bin::check_intensity;
use solvr_core::atomic::AtomicFile;
use solvr_core::{Error, PointCloud, Result};
use std::io::Write;
use std::path::Path;

/// Writes `c` with an `intensity` property when it has one, then each `extra` scalar field.
pub fn write_ply(path: &Path, c: &PointCloud, extra: &[(&str, &[f32])]) -> Result<()> {
    check_intensity(c)?;
    let n = c.len();
    for (name, v) in extra {
        if v.len() != n {
            return Err(Error::invalid(format!(
                "{}: PLY field `{name}` has {} values for {n} points",
                path.display(),
                v.len()
            )));
        }
        if name.is_empty() || name.chars().any(char::is_whitespace) {
            return Err(Error::invalid(format!(
                "{}: PLY field name `{name}` must be one word",
                path.display()
            )));
        }
    }
    let mut header = format!(
        "ply\nformat binary_little_endian 1.0\ncomment written by solvr\nelement vertex {n}\n\
         property float x\nproperty float y\nproperty float z\n"
    );
    let mut fields: Vec<&[f32]> = Vec::new();
    if let Some(i) = &c.intensity {
        header.push_str("property float intensity\n");
        fields.push(i);
    }
    for (name, v) in extra {
        header.push_str(&format!("property float {name}\n"));
        fields.push(v);
    }
    header.push_str("end_header\n");
    let mut buf = Vec::with_capacity(header.len() + n * 4 * (3 + fields.len()));
    buf.extend_from_slice(header.as_bytes());
    for (i, p) in c.points.iter().enumerate() {
        for v in p {
            buf.extend_from_slice(&v.to_le_bytes());
        }
        for f in &fields {
            buf.extend_from_slice(&f[i].to_le_bytes());
        }
    }
    let mut f = AtomicFile::create(path)?;
    f.write_all(&buf).map_err(|e| Error::io(path, e))?;
    f.commit()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_binary() {
        let dir = crate::testutil::tmpdir("ply");
        let p = dir.join("a.ply");
        let c =
            PointCloud::with_intensity(vec![[1.0, 2.0, 3.0], [-1.5, 1e-7, 4e3]], vec![0.1, 0.2]);
        write_ply(&p, &c, &[("sigma", &[0.5, 0.25])]).unwrap();
        assert_eq!(read_ply(&p).unwrap(), c);
        let plain = PointCloud::new(vec![[0.0, 0.0, 1.0]]);
        write_ply(&p, &plain, &[]).unwrap();
        assert_eq!(read_ply(&p).unwrap(), plain);
        assert!(write_ply(&p, &plain, &[("bad", &[1.0, 2.0])]).is_err());
    }

    #[test]
    fn reads_ascii_and_big_endian_and_refuses_truncated() {
        let dir = crate::testutil::tmpdir("ply-ascii");
        let p = dir.join("a.ply");
        std::fs::write(
            &p,
            "ply\nformat ascii 1.0\nelement vertex 2\nproperty double x\nproperty double y\n\
             property double z\nproperty uchar reflectance\nelement face 0\n\
             property list uchar int vertex_indices\nend_header\n1 2 3 10\n4 5 6 20\n",
        )
        .unwrap();
        let c = read_ply(&p).unwrap();
        assert_eq!(c.points, vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]);
        assert_eq!(c.intensity, Some(vec![10.0, 20.0]));

        let mut b = b"ply\nformat binary_big_endian 1.0\nelement vertex 1\nproperty float x\n\
                      property float y\nproperty float z\nend_header\n"
            .to_vec();
        for v in [1.0f32, 2.0, 3.0] {
            b.extend_from_slice(&v.to_be_bytes());
        }
        std::fs::write(&p, &b).unwrap();
        assert_eq!(read_ply(&p).unwrap().points, vec![[1.0, 2.0, 3.0]]);
        std::fs::write(&p, &b[..b.len() - 2]).unwrap();
        let e = read_ply(&p).unwrap_err().to_string();
        assert!(e.contains("a.ply") && e.contains("byte"), "{e}");
        std::fs::write(
            &p,
            "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n",
        )
        .unwrap();
        assert!(read_ply(&p).unwrap_err().to_string().contains("lacks x"));
    }
}
