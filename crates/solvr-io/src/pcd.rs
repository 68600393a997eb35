//! PCD v0.7: written binary (`x y z [intensity]` float32); read from `ascii` or `binary` data
//! (`binary_compressed` is refused with a clear error).

use crate::bin::check_intensity;
use crate::ply::{INTENSITY_NAMES, Scalar, find};
use solvr_core::atomic::AtomicFile;
use solvr_core::{Error, PointCloud, Result};
use std::io::Write;
use std::path::Path;

pub fn write_pcd(path: &Path, c: &PointCloud) -> Result<()> {
    check_intensity(c)?;
    let n = c.len();
    let (fields, size, ty, count) = if c.intensity.is_some() {
        ("x y z intensity", "4 4 4 4", "F F F F", "1 1 1 1")
    } else {
        ("x y z", "4 4 4", "F F F", "1 1 1")
    };
    let header = format!(
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS {fields}\nSIZE {size}\n\
         TYPE {ty}\nCOUNT {count}\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA binary\n"
    );
    let mut buf = Vec::with_capacity(header.len() + n * 16);
    buf.extend_from_slice(header.as_bytes());
    for (i, p) in c.points.iter().enumerate() {
        for v in p {
            buf.extend_from_slice(&v.to_le_bytes());
        }
        if let Some(it) = &c.intensity {
            buf.extend_from_slice(&it[i].to_le_bytes());
        }
    }
    let mut f = AtomicFile::create(path)?;
    f.write_all(&buf).map_err(|e| Error::io(path, e))?;
    f.commit()
}

pub fn read_pcd(path: &Path) -> Result<PointCloud> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let perr = |line: usize, msg: String| Error::parse(path, line, msg);
    let data_at = find(&bytes, b"\nDATA ")
        .map(|i| i + 1)
        .or_else(|| bytes.starts_with(b"DATA ").then_some(0))
        .ok_or_else(|| Error::file(path, "not a PCD file (no `DATA` line)"))?;
    let nl = bytes[data_at..]
        .iter()
        .position(|&b| b == b'\n')
        .map_or(bytes.len(), |p| data_at + p);
    let body = (nl + 1).min(bytes.len());
    let header = String::from_utf8_lossy(&bytes[..nl]);
    let (mut fields, mut sizes, mut types, mut counts) = (vec![], vec![], vec![], vec![]);
    let (mut points, mut data) = (None, String::new());
    let header_lines = header.lines().count();
    for (i, l) in header.lines().enumerate() {
        let mut w = l.split_whitespace();
        let Some(key) = w.next() else { continue };
        let rest: Vec<&str> = w.collect();
        let ints = |v: &[&str]| -> Result<Vec<usize>> {
            v.iter()
                .map(|t| {
                    t.parse()
                        .map_err(|_| perr(i + 1, format!("`{key}`: `{t}` is not a count")))
                })
                .collect()
        };
        match key {
            k if k.starts_with('#') => {}
            "VERSION" | "VIEWPOINT" | "WIDTH" | "HEIGHT" => {}
            "FIELDS" => fields = rest.iter().map(|s| s.to_string()).collect(),
            "SIZE" => sizes = ints(&rest)?,
            "COUNT" => counts = ints(&rest)?,
            "TYPE" => types = rest.iter().map(|s| s.to_string()).collect(),
            "POINTS" => points = Some(ints(&rest)?.first().copied().unwrap_or(0)),
            "DATA" => data = rest.first().unwrap_or(&"").to_string(),
            _ => return Err(perr(i + 1, format!("unknown PCD header key `{key}`"))),
        }
    }
    let n = points.ok_or_else(|| Error::file(path, "PCD header has no POINTS line"))?;
    if counts.is_empty() {
        counts = vec![1; fields.len()];
    }
    if sizes.len() != fields.len() || types.len() != fields.len() || counts.len() != fields.len() {
        return Err(Error::file(
            path,
            "PCD FIELDS, SIZE, TYPE and COUNT differ in length",
        ));
    }
    let mut scalars = Vec::new();
    for k in 0..fields.len() {
        let s = match (types[k].as_str(), sizes[k]) {
            ("F", 4) => Scalar::F32,
            ("F", 8) => Scalar::F64,
            ("U", 1) => Scalar::U8,
            ("U", 2) => Scalar::U16,
            ("U", 4) => Scalar::U32,
            ("I", 1) => Scalar::I8,
            ("I", 2) => Scalar::I16,
            ("I", 4) => Scalar::I32,
            (t, s) => {
                return Err(Error::file(
                    path,
                    format!("unsupported PCD field type {t}{s}"),
                ));
            }
        };
        scalars.push(s);
    }
    // Column (in values, counting COUNT) of the first element of each field.
    let mut col = Vec::new();
    let mut acc = 0;
    for c in &counts {
        col.push(acc);
        acc += c;
    }
    let nvals = acc;
    let fi = |name: &str| fields.iter().position(|f| f == name);
    let (Some(xi), Some(yi), Some(zi)) = (fi("x"), fi("y"), fi("z")) else {
        return Err(Error::file(path, "PCD lacks x, y or z fields"));
    };
    let ii = INTENSITY_NAMES.iter().find_map(|n| fi(n));
    let mut pts = Vec::with_capacity(n);
    let mut inten = Vec::new();
    let mut vals = vec![0.0f64; nvals];
    match data.as_str() {
        "ascii" => {
            let text = String::from_utf8_lossy(&bytes[body..]);
            let mut rows = text
                .lines()
                .enumerate()
                .filter(|(_, l)| !l.trim().is_empty());
            for _ in 0..n {
                let (li, l) = rows
                    .next()
                    .ok_or_else(|| Error::file(path, format!("PCD ends before its {n} points")))?;
                let line = header_lines + li + 1;
                let v = crate::text::numbers(path, line, l)?;
                if v.len() < nvals {
                    return Err(perr(
                        line,
                        format!("expected {nvals} values, got {}", v.len()),
                    ));
                }
                pts.push([v[col[xi]] as f32, v[col[yi]] as f32, v[col[zi]] as f32]);
                if let Some(ii) = ii {
                    inten.push(v[col[ii]] as f32);
                }
            }
        }
        "binary" => {
            let row: usize = scalars.iter().zip(&counts).map(|(s, c)| s.size() * c).sum();
            let need = body + row * n;
            if bytes.len() < need {
                return Err(Error::Binary {
                    path: path.to_path_buf(),
                    offset: bytes.len() as u64,
                    msg: format!("file ends early: {n} points need {need} bytes"),
                });
            }
            for r in 0..n {
                let mut o = body + r * row;
                let mut k = 0;
                for (s, c) in scalars.iter().zip(&counts) {
                    for _ in 0..*c {
                        vals[k] = s.decode(&bytes[o..o + s.size()], true);
                        o += s.size();
                        k += 1;
                    }
                }
                pts.push([
                    vals[col[xi]] as f32,
                    vals[col[yi]] as f32,
                    vals[col[zi]] as f32,
                ]);
                if let Some(ii) = ii {
                    inten.push(vals[col[ii]] as f32);
                }
            }
        }
        other => {
            return Err(Error::file(
                path,
                format!("PCD `DATA {other}` is not supported (ascii or binary)"),
            ));
        }
    }
    Ok(match ii {
        Some(_) => PointCloud::with_intensity(pts, inten),
        None => PointCloud::new(pts),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_ascii() {
        let dir = crate::testutil::tmpdir("pcd");
        let p = dir.join("a.pcd");
        let c =
            PointCloud::with_intensity(vec![[1.0, 2.0, 3.0], [-4.0, 5.5, 1e-9]], vec![0.0, 1.0]);
        write_pcd(&p, &c).unwrap();
        assert_eq!(read_pcd(&p).unwrap(), c);
        let plain = PointCloud::new(vec![[7.0, 8.0, 9.0]]);
        write_pcd(&p, &plain).unwrap();
        assert_eq!(read_pcd(&p).unwrap(), plain);

        std::fs::write(
            &p,
            "VERSION .7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F U\nCOUNT 1 1 1 1\nWIDTH 2\n\
             HEIGHT 1\nPOINTS 2\nDATA ascii\n1 2 3 0\n4 5 x 0\n",
        )
        .unwrap();
        let e = read_pcd(&p).unwrap_err().to_string();
        assert!(e.contains("a.pcd:11:") && e.contains("`x`"), "{e}");
    }
}
