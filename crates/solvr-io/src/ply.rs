//! PLY: written as binary little-endian (`x y z` float32 + optional float32 scalars);
//! read from binary (either endianness) or ASCII files, vertex element only.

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

#[derive(Clone, Copy, PartialEq)]
enum Encoding {
    Ascii,
    Le,
    Be,
}

#[derive(Clone, Copy)]
pub(crate) enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    pub(crate) fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }

    fn from_ply(s: &str) -> Option<Scalar> {
        Some(match s {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    /// Decodes one value; `b` holds exactly `size()` bytes.
    pub(crate) fn decode(self, b: &[u8], little: bool) -> f64 {
        macro_rules! num {
            ($t:ty) => {{
                let a = b.try_into().expect("sized slice");
                if little {
                    <$t>::from_le_bytes(a) as f64
                } else {
                    <$t>::from_be_bytes(a) as f64
                }
            }};
        }
        match self {
            Scalar::I8 => b[0] as i8 as f64,
            Scalar::U8 => b[0] as f64,
            Scalar::I16 => num!(i16),
            Scalar::U16 => num!(u16),
            Scalar::I32 => num!(i32),
            Scalar::U32 => num!(u32),
            Scalar::F32 => num!(f32),
            Scalar::F64 => num!(f64),
        }
    }
}

struct Element {
    name: String,
    count: usize,
    /// (name, type); `None` type marks a list property.
    props: Vec<(String, Option<Scalar>)>,
}

/// Property names read as the intensity channel, in order of preference.
pub(crate) const INTENSITY_NAMES: [&str; 4] =
    ["intensity", "reflectance", "scalar_intensity", "remission"];

pub fn read_ply(path: &Path) -> Result<PointCloud> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let perr = |line: usize, msg: String| Error::parse(path, line, msg);
    let end = find(&bytes, b"end_header")
        .ok_or_else(|| Error::file(path, "not a PLY file (no `end_header`)"))?;
    let mut body = end + b"end_header".len();
    // The header ends at the newline after `end_header` (\r\n tolerated).
    while body < bytes.len() && bytes[body] != b'\n' {
        body += 1;
    }
    body += 1;
    let header = String::from_utf8_lossy(&bytes[..end]);
    let mut lines = header.lines().enumerate();
    match lines.next() {
        Some((_, l)) if l.trim() == "ply" => {}
        _ => return Err(perr(1, "not a PLY file (first line is not `ply`)".into())),
    }
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    for (i, l) in lines {
        let w: Vec<&str> = l.split_whitespace().collect();
        match w.as_slice() {
            [] | ["comment", ..] | ["obj_info", ..] => {}
            ["format", f, _] => {
                encoding = Some(match *f {
                    "ascii" => Encoding::Ascii,
                    "binary_little_endian" => Encoding::Le,
                    "binary_big_endian" => Encoding::Be,
                    _ => return Err(perr(i + 1, format!("unknown PLY format `{f}`"))),
                })
            }
            ["element", name, count] => elements.push(Element {
                name: name.to_string(),
                count: count
                    .parse()
                    .map_err(|_| perr(i + 1, format!("bad element count `{count}`")))?,
                props: Vec::new(),
            }),
            ["property", "list", _, _, name] => elements
                .last_mut()
                .ok_or_else(|| perr(i + 1, "property before any element".into()))?
                .props
                .push((name.to_string(), None)),
            ["property", ty, name] => {
                let t = Scalar::from_ply(ty)
                    .ok_or_else(|| perr(i + 1, format!("unknown PLY type `{ty}`")))?;
                elements
                    .last_mut()
                    .ok_or_else(|| perr(i + 1, "property before any element".into()))?
                    .props
                    .push((name.to_string(), Some(t)));
            }
            _ => {
                return Err(perr(
                    i + 1,
                    format!("unexpected header line `{}`", l.trim()),
                ));
            }
        }
    }
    let encoding = encoding.ok_or_else(|| Error::file(path, "PLY header has no `format` line"))?;
    let vi = elements
        .iter()
        .position(|e| e.name == "vertex")
        .ok_or_else(|| Error::file(path, "PLY has no `vertex` element"))?;
    let v = &elements[vi];
    let col = |n: &str| v.props.iter().position(|p| p.0 == n);
    let (Some(xi), Some(yi), Some(zi)) = (col("x"), col("y"), col("z")) else {
        return Err(Error::file(path, "PLY vertex element lacks x, y or z"));
    };
    let ii = INTENSITY_NAMES.iter().find_map(|n| col(n));
    if v.props.iter().any(|p| p.1.is_none()) {
        return Err(Error::file(
            path,
            "PLY vertex element has a list property (unsupported)",
        ));
    }
    let mut points = Vec::with_capacity(v.count);
    let mut intensity = Vec::with_capacity(if ii.is_some() { v.count } else { 0 });
    let mut vals = vec![0.0f64; v.props.len()];
    match encoding {
        Encoding::Ascii => {
            let text = String::from_utf8_lossy(&bytes[body.min(bytes.len())..]);
            let header_lines = header.lines().count() + 1;
            let mut rows = text
                .lines()
                .enumerate()
                .filter(|(_, l)| !l.trim().is_empty());
            for e in &elements[..vi] {
                for _ in 0..e.count {
                    rows.next();
                }
            }
            for _ in 0..v.count {
                let (li, l) = rows.next().ok_or_else(|| {
                    Error::file(path, format!("PLY ends before its {} vertices", v.count))
                })?;
                let line = header_lines + li + 1;
                let nums = crate::text::numbers(path, line, l)?;
                if nums.len() < vals.len() {
                    return Err(perr(
                        line,
                        format!("expected {} values, got {}", vals.len(), nums.len()),
                    ));
                }
                points.push([nums[xi] as f32, nums[yi] as f32, nums[zi] as f32]);
                if let Some(ii) = ii {
                    intensity.push(nums[ii] as f32);
                }
            }
        }
        Encoding::Le | Encoding::Be => {
            let little = encoding == Encoding::Le;
            let mut off = body;
            for e in &elements[..vi] {
                let mut row = 0;
                for p in &e.props {
                    row += p.1.map(Scalar::size).ok_or_else(|| {
                        Error::file(path, format!("element `{}` before the vertices has a list property (unsupported)", e.name))
                    })?;
                }
                off += row * e.count;
            }
            let types: Vec<Scalar> = v
                .props
                .iter()
                .map(|p| p.1.expect("checked above"))
                .collect();
            let row: usize = types.iter().map(|t| t.size()).sum();
            let need = off + row * v.count;
            if bytes.len() < need {
                return Err(Error::Binary {
                    path: path.to_path_buf(),
                    offset: bytes.len() as u64,
                    msg: format!("file ends early: {} vertices need {need} bytes", v.count),
                });
            }
            for r in 0..v.count {
                let mut o = off + r * row;
                for (k, t) in types.iter().enumerate() {
                    vals[k] = t.decode(&bytes[o..o + t.size()], little);
                    o += t.size();
                }
                points.push([vals[xi] as f32, vals[yi] as f32, vals[zi] as f32]);
                if let Some(ii) = ii {
                    intensity.push(vals[ii] as f32);
                }
            }
        }
    }
    Ok(match ii {
        Some(_) => PointCloud::with_intensity(points, intensity),
        None => PointCloud::new(points),
    })
}

pub(crate) fn find(hay: &[u8], needle: &[u8]) -> Option<usize> {
    hay.windows(needle.len()).position(|w| w == needle)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_binary() {
        let dir = crate::testutil::tmpdir("ply");
        let p = dir.join("a.ply");
        let c =
            PointCloud::with_intensity(vec![[1.0, 2.0, 3.0], [-1.5, 1e-7, 4e6]], vec![0.1, 0.2]);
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
