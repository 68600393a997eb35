//! PCD v0.7: written `binary` or `binary_compressed` (`x y z [intensity]` float32); read from
//! `ascii`, `binary` or `binary_compressed` data.

mod read;

pub use read::read_pcd;

use crate::bin::check_intensity;
use solvr_core::atomic::AtomicFile;
use solvr_core::{Error, PointCloud, Result};
use std::io::Write;
use std::path::Path;

fn header(c: &PointCloud, data: &str) -> String {
    let n = c.len();
    let (fields, size, ty, count) = if c.intensity.is_some() {
        ("x y z intensity", "4 4 4 4", "F F F F", "1 1 1 1")
    } else {
        ("x y z", "4 4 4", "F F F", "1 1 1")
    };
    format!(
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION .7\nFIELDS {fields}\nSIZE {size}\n\
         TYPE {ty}\nCOUNT {count}\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\n\
         DATA {data}\n"
    )
}

fn write_all(path: &Path, header: &str, body: &[u8]) -> Result<()> {
    let mut f = AtomicFile::create(path)?;
    f.write_all(header.as_bytes())
        .and_then(|_| f.write_all(body))
        .map_err(|e| Error::io(path, e))?;
    f.commit()
}

/// Writes `DATA binary`: point after point.
pub fn write_pcd(path: &Path, c: &PointCloud) -> Result<()> {
    check_intensity(c)?;
    let mut buf = Vec::with_capacity(c.len() * 16);
    for (i, p) in c.points.iter().enumerate() {
        for v in p {
            buf.extend_from_slice(&v.to_le_bytes());
        }
        if let Some(it) = &c.intensity {
            buf.extend_from_slice(&it[i].to_le_bytes());
        }
    }
    write_all(path, &header(c, "binary"), &buf)
}

/// Writes `DATA binary_compressed`, as PCL does for large maps: the fields column by column
/// (all x, then all y, ...), LZF-compressed, after their compressed and uncompressed sizes.
pub fn write_pcd_compressed(path: &Path, c: &PointCloud) -> Result<()> {
    check_intensity(c)?;
    let mut raw = Vec::with_capacity(c.len() * 16);
    for k in 0..3 {
        for p in &c.points {
            raw.extend_from_slice(&p[k].to_le_bytes());
        }
    }
    for v in c.intensity.iter().flatten() {
        raw.extend_from_slice(&v.to_le_bytes());
    }
    let packed = crate::lzf::compress(&raw);
    let (Ok(np), Ok(nr)) = (u32::try_from(packed.len()), u32::try_from(raw.len())) else {
        return Err(Error::invalid(format!(
            "{}: {} points are more than binary_compressed PCD holds (4 GiB)",
            path.display(),
            c.len()
        )));
    };
    let mut body = Vec::with_capacity(packed.len() + 8);
    body.extend_from_slice(&np.to_le_bytes());
    body.extend_from_slice(&nr.to_le_bytes());
    body.extend_from_slice(&packed);
    write_all(path, &header(c, "binary_compressed"), &body)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn f32s(v: &[f32]) -> Vec<u8> {
        v.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    #[test]
    fn round_trip_and_ascii() {
        let dir = crate::testutil::tmpdir("pcd");
        let p = dir.join("a.pcd");
        let c =
            PointCloud::with_intensity(vec![[1.0, 2.0, 3.0], [-4.0, 5.5, 1e-9]], vec![0.0, 1.0]);
        let big = PointCloud::new(
            (0..3000)
                .map(|k| [(k % 17) as f32, 0.5, -(k as f32)])
                .collect(),
        );
        for cloud in [
            &c,
            &PointCloud::new(vec![[7.0, 8.0, 9.0]]),
            &big,
            &PointCloud::default(),
        ] {
            write_pcd(&p, cloud).unwrap();
            assert_eq!(read_pcd(&p).unwrap(), *cloud);
            write_pcd_compressed(&p, cloud).unwrap();
            assert_eq!(read_pcd(&p).unwrap(), *cloud);
        }
        write_pcd_compressed(&p, &big).unwrap();
        assert!(std::fs::metadata(&p).unwrap().len() < 3000 * 12 / 2);

        std::fs::write(
            &p,
            "VERSION .7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F U\nCOUNT 1 1 1 1\nWIDTH 2\n\
             HEIGHT 1\nPOINTS 2\nDATA ascii\n1 2 3 0\n4 5 x 0\n",
        )
        .unwrap();
        let e = read_pcd(&p).unwrap_err().to_string();
        assert!(e.contains("a.pcd:11:") && e.contains("`x`"), "{e}");
    }

    #[test]
    fn reads_hand_made_compressed() {
        let dir = crate::testutil::tmpdir("pcd-lzf");
        let p = dir.join("h.pcd");
        let head = "VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\n\
                    HEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\nDATA binary_compressed\n";
        let file = |lzf: &[u8], unpacked: u32| {
            let mut b = head.as_bytes().to_vec();
            b.extend_from_slice(&(lzf.len() as u32).to_le_bytes());
            b.extend_from_slice(&unpacked.to_le_bytes());
            b.extend_from_slice(lzf);
            b
        };
        // One literal run of the columns: x = (1, 4), y = (2, 5), z = (3, 6).
        let mut lit = vec![23u8];
        lit.extend(f32s(&[1.0, 4.0, 2.0, 5.0, 3.0, 6.0]));
        std::fs::write(&p, file(&lit, 24)).unwrap();
        assert_eq!(
            read_pcd(&p).unwrap().points,
            vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]
        );
        // 1.0 once, then a back-reference 4 bytes back for 20 more (long form: 7 + 11 + 2).
        let mut rep = vec![3u8];
        rep.extend(f32s(&[1.0]));
        rep.extend([7 << 5, 11, 3]);
        std::fs::write(&p, file(&rep, 24)).unwrap();
        assert_eq!(read_pcd(&p).unwrap().points, vec![[1.0; 3]; 2]);

        for (bytes, must) in [
            (file(&rep, 28), "uncompressed size 28"),
            (file(&rep[..7], 24), "bad LZF data"),
            (
                file(&[3, 0, 0, 0x80, 0x3f, 7 << 5, 11, 9], 24),
                "bytes back",
            ),
        ] {
            std::fs::write(&p, bytes).unwrap();
            let e = read_pcd(&p).unwrap_err().to_string();
            assert!(e.contains("h.pcd: byte") && e.contains(must), "{e}");
        }
        let mut b = file(&rep, 24);
        b.truncate(b.len() - 1);
        std::fs::write(&p, &b).unwrap();
        let e = read_pcd(&p).unwrap_err().to_string();
        assert!(e.contains("file ends early"), "{e}");
        // A small file may not make the reader allocate 4 GiB.
        let n = u32::MAX / 12;
        let mut b = head.replace('2', &n.to_string()).into_bytes();
        b.extend_from_slice(&8u32.to_le_bytes());
        b.extend_from_slice(&(n * 12).to_le_bytes());
        b.extend_from_slice(&[0; 8]);
        std::fs::write(&p, &b).unwrap();
        let e = read_pcd(&p).unwrap_err().to_string();
        assert!(e.contains("more than LZF makes of 8 bytes"), "{e}");
    }
}
