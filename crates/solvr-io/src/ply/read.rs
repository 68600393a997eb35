//! The PLY reader: a line-by-line header, then the body checked against it. Every element's
//! rows are accounted for, so a header that over- or under-counts is an error, never a silent
//! truncation, and nothing is allocated before the counts are known to fit in the file.

use crate::points::{Points, at_byte, no_trailing, rows_end, text_rows_fit};
use crate::scalar::Scalar;
use crate::text::{ByteLine, byte_lines, clip, line_text};
use solvr_core::{Error, PointCloud, Result};
use std::path::Path;

#[derive(Clone, Copy, PartialEq)]
enum Encoding {
    Ascii,
    Le,
    Be,
}

enum Kind {
    Scalar(Scalar),
    List { count: Scalar, item: Scalar },
}

struct Element {
    name: String,
    count: usize,
    props: Vec<(String, Kind)>,
}

struct Header {
    encoding: Encoding,
    elements: Vec<Element>,
    /// Offset of the first body byte.
    body: usize,
    /// Number of the `end_header` line.
    lines: usize,
}

/// Property indices of the vertex element that make the cloud.
struct Columns {
    xyz: [usize; 3],
    intensity: Option<usize>,
}

/// Property names read as the intensity channel, in order of preference.
pub(crate) const INTENSITY_NAMES: [&str; 4] =
    ["intensity", "reflectance", "scalar_intensity", "remission"];

pub fn read_ply(path: &Path) -> Result<PointCloud> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let h = parse_header(path, &bytes)?;
    let vi = h
        .elements
        .iter()
        .position(|e| e.name == "vertex")
        .ok_or_else(|| Error::file(path, "PLY has no `vertex` element"))?;
    let cols = columns(path, &h.elements[vi])?;
    let points = match h.encoding {
        Encoding::Ascii => read_ascii(path, &bytes, &h, vi, &cols)?,
        e => read_binary(path, &bytes, &h, vi, &cols, e == Encoding::Le)?,
    };
    Ok(points.finish(path))
}

fn parse_header(path: &Path, bytes: &[u8]) -> Result<Header> {
    let perr = |line: usize, msg: String| Error::parse(path, line, msg);
    let mut lines = byte_lines(bytes, 0, 1);
    match lines.next() {
        Some(l) if l.text.trim_ascii() == b"ply" => {}
        _ => return Err(perr(1, "not a PLY file (first line is not `ply`)".into())),
    }
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    for l in lines {
        let text = line_text(path, &l)?;
        let w: Vec<&str> = text.split_whitespace().collect();
        let prop = |elements: &mut Vec<Element>, name: &str, kind: Kind| -> Result<()> {
            let e = elements
                .last_mut()
                .ok_or_else(|| perr(l.no, "property before any element".into()))?;
            e.props.push((name.to_string(), kind));
            Ok(())
        };
        let scalar = |t: &str| {
            Scalar::from_ply(t).ok_or_else(|| perr(l.no, format!("unknown PLY type `{}`", clip(t))))
        };
        match w.as_slice() {
            ["end_header"] => {
                let encoding =
                    encoding.ok_or_else(|| Error::file(path, "PLY header has no `format` line"))?;
                return finish_header(path, encoding, elements, &l);
            }
            [] | ["comment", ..] | ["obj_info", ..] => {}
            ["format", f, _] => {
                encoding = Some(match *f {
                    "ascii" => Encoding::Ascii,
                    "binary_little_endian" => Encoding::Le,
                    "binary_big_endian" => Encoding::Be,
                    _ => return Err(perr(l.no, format!("unknown PLY format `{}`", clip(f)))),
                })
            }
            ["element", name, count] => elements.push(Element {
                name: name.to_string(),
                count: count
                    .parse()
                    .map_err(|_| perr(l.no, format!("bad element count `{}`", clip(count))))?,
                props: Vec::new(),
            }),
            ["property", "list", c, i, name] => {
                let (count, item) = (scalar(c)?, scalar(i)?);
                if !count.is_integer() {
                    return Err(perr(
                        l.no,
                        format!("list count type `{c}` is not an integer"),
                    ));
                }
                prop(&mut elements, name, Kind::List { count, item })?;
            }
            ["property", ty, name] => prop(&mut elements, name, Kind::Scalar(scalar(ty)?))?,
            _ => {
                return Err(perr(
                    l.no,
                    format!("unexpected header line `{}`", clip(text)),
                ));
            }
        }
    }
    Err(Error::file(path, "not a PLY file (no `end_header` line)"))
}

fn finish_header(
    path: &Path,
    encoding: Encoding,
    elements: Vec<Element>,
    end: &ByteLine,
) -> Result<Header> {
    // Rows without properties take no bytes, so nothing in the body could check their count.
    if let Some(e) = elements.iter().find(|e| e.props.is_empty() && e.count > 0) {
        return Err(Error::file(
            path,
            format!(
                "PLY element `{}` has {} rows but no properties",
                e.name, e.count
            ),
        ));
    }
    Ok(Header {
        encoding,
        elements,
        body: end.next,
        lines: end.no,
    })
}

fn columns(path: &Path, v: &Element) -> Result<Columns> {
    if v.props.iter().any(|p| matches!(p.1, Kind::List { .. })) {
        return Err(Error::file(
            path,
            "PLY vertex element has a list property (unsupported)",
        ));
    }
    let col = |n: &str| v.props.iter().position(|p| p.0 == n);
    let (Some(x), Some(y), Some(z)) = (col("x"), col("y"), col("z")) else {
        return Err(Error::file(path, "PLY vertex element lacks x, y or z"));
    };
    Ok(Columns {
        xyz: [x, y, z],
        intensity: INTENSITY_NAMES.iter().find_map(|n| col(n)),
    })
}

fn read_binary(
    path: &Path,
    bytes: &[u8],
    h: &Header,
    vi: usize,
    cols: &Columns,
    little: bool,
) -> Result<Points> {
    let mut start = h.body;
    for e in &h.elements[..vi] {
        start = skip_element(path, bytes, start, e, little)?;
    }
    let v = &h.elements[vi];
    let mut types = Vec::with_capacity(v.props.len());
    let mut offs = Vec::with_capacity(v.props.len());
    let mut row = 0;
    for (_, k) in &v.props {
        if let Kind::Scalar(s) = k {
            offs.push(row);
            types.push(*s);
            row += s.size();
        }
    }
    let end = rows_end(path, start, v.count, row, bytes.len(), "vertices")?;
    let mut tail = end;
    for e in &h.elements[vi + 1..] {
        tail = skip_element(path, bytes, tail, e, little)?;
    }
    no_trailing(path, tail, bytes.len(), "elements")?;
    let mut pts = Points::with_capacity(v.count, cols.intensity.is_some());
    // `rows_end` checked the span, so every read below is in bounds; NaN would only drop.
    let val = |r: &[u8], k: usize| types[k].read(r, offs[k], little).unwrap_or(f64::NAN) as f32;
    for r in bytes[start..end].chunks_exact(row) {
        let [x, y, z] = cols.xyz;
        let i = cols.intensity.map_or(0.0, |k| val(r, k));
        pts.push([val(r, x), val(r, y), val(r, z)], i);
    }
    Ok(pts)
}

/// Offset just past element `e`'s rows from `off`. Fixed-size rows are counted against the
/// file's size at once; rows with lists are walked, each taking at least one byte, so a huge
/// count runs into the end of the file, not into an allocation.
fn skip_element(path: &Path, bytes: &[u8], off: usize, e: &Element, little: bool) -> Result<usize> {
    let len = bytes.len();
    let what = format!("`{}` rows", e.name);
    let fixed: usize = e
        .props
        .iter()
        .map(|(_, k)| match k {
            Kind::Scalar(s) => s.size(),
            Kind::List { count, .. } => count.size(),
        })
        .sum();
    if !e.props.iter().any(|p| matches!(p.1, Kind::List { .. })) {
        return rows_end(path, off, e.count, fixed, len, &what);
    }
    if e.count > (len - off.min(len)) / fixed {
        return Err(at_byte(
            path,
            len,
            format!(
                "file ends early: {} {what} need at least {fixed} bytes each",
                e.count
            ),
        ));
    }
    let mut o = off;
    for r in 0..e.count {
        for (name, k) in &e.props {
            let step = match k {
                Kind::Scalar(s) => Some(s.size()),
                Kind::List { count, item } => {
                    let n = count.read(bytes, o, little).filter(|n| *n >= 0.0);
                    n.and_then(|n| (n as usize).checked_mul(item.size()))
                        .and_then(|b| b.checked_add(count.size()))
                }
            };
            o = step
                .and_then(|s| o.checked_add(s))
                .filter(|&end| end <= len)
                .ok_or_else(|| {
                    at_byte(
                        path,
                        o,
                        format!(
                            "`{}` row {r}: `{name}` has a negative length or runs past the end",
                            e.name
                        ),
                    )
                })?;
        }
    }
    Ok(o)
}

fn read_ascii(path: &Path, bytes: &[u8], h: &Header, vi: usize, cols: &Columns) -> Result<Points> {
    let v = &h.elements[vi];
    let nprops = v.props.len();
    let avail = bytes.len().saturating_sub(h.body);
    text_rows_fit(path, h.body, v.count, nprops, avail, "vertices")?;
    let mut rows =
        byte_lines(bytes, h.body, h.lines + 1).filter(|l| !l.text.trim_ascii().is_empty());
    let mut pts = Points::with_capacity(v.count, cols.intensity.is_some());
    let mut total = 0usize;
    for (ei, e) in h.elements.iter().enumerate() {
        for r in 0..e.count {
            let l = rows.next().ok_or_else(|| {
                at_byte(
                    path,
                    bytes.len(),
                    format!(
                        "file ends after {r} of the {} `{}` rows the header declares",
                        e.count, e.name
                    ),
                )
            })?;
            if ei != vi {
                continue;
            }
            let nums = crate::text::numbers(path, l.no, line_text(path, &l)?)?;
            if nums.len() != nprops {
                return Err(Error::parse(
                    path,
                    l.no,
                    format!("expected {nprops} values (one vertex), got {}", nums.len()),
                ));
            }
            let [x, y, z] = cols.xyz.map(|k| nums[k] as f32);
            pts.push([x, y, z], cols.intensity.map_or(0.0, |k| nums[k] as f32));
        }
        total = total.saturating_add(e.count);
    }
    if let Some(l) = rows.next() {
        return Err(at_byte(
            path,
            l.start,
            format!(
                "line {}: data after the {total} rows the header declares (does it under-count?)",
                l.no
            ),
        ));
    }
    Ok(pts)
}
