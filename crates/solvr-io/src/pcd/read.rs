//! The PCD reader: `ascii`, `binary` and `binary_compressed` (LZF, column-wise) bodies, each
//! checked against the header's POINTS before anything is allocated for them.

use crate::lzf;
use crate::ply::INTENSITY_NAMES;
use crate::points::{Points, at_byte, no_trailing, rows_end, text_rows_fit};
use crate::scalar::Scalar;
use crate::text::{byte_lines, clip, line_text, numbers};
use solvr_core::{Error, PointCloud, Result};
use std::path::Path;

#[derive(Clone, Copy, PartialEq, Debug)]
enum Data {
    Ascii,
    Binary,
    Compressed,
}

/// Where one field used for the cloud sits.
#[derive(Clone, Copy)]
struct Col {
    scalar: Scalar,
    /// Byte offset of the field in a binary row. binary_compressed stores all x, then all
    /// y, ..., so there the field's block starts at `off × points`.
    off: usize,
    /// Bytes of the field in one point (SIZE × COUNT).
    stride: usize,
    /// Index of its first value in an ascii row.
    val: usize,
}

struct Header {
    points: usize,
    data: Data,
    /// Offset of the first body byte, and the number of the DATA line.
    body: usize,
    lines: usize,
    /// Bytes and values of one point.
    row: usize,
    nvals: usize,
    xyz: [Col; 3],
    intensity: Option<Col>,
}

/// Old PCL writers sized binary files to a page beyond the data, leaving zeros after it.
/// Zeros shorter than the largest page size are that padding; anything else is refused.
const PCL_PADDING: usize = 1 << 16;

pub fn read_pcd(path: &Path) -> Result<PointCloud> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let h = parse_header(path, &bytes)?;
    let pts = match h.data {
        Data::Ascii => read_ascii(path, &bytes, &h)?,
        Data::Binary => {
            let end = rows_end(path, h.body, h.points, h.row, bytes.len(), "points")?;
            padding_only(path, &bytes, end)?;
            columns(&bytes[h.body..end], &h, false)
        }
        Data::Compressed => {
            let raw = decompress(path, &bytes, &h)?;
            columns(&raw, &h, true)
        }
    };
    Ok(pts.finish(path))
}

#[derive(Default)]
struct Raw<'a> {
    fields: Vec<&'a str>,
    sizes: Vec<usize>,
    types: Vec<&'a str>,
    counts: Vec<usize>,
    width: Option<usize>,
    height: Option<usize>,
    points: Option<(usize, usize)>,
}

fn parse_header(path: &Path, bytes: &[u8]) -> Result<Header> {
    let mut raw = Raw::default();
    for l in byte_lines(bytes, 0, 1) {
        let perr = |msg: String| Error::parse(path, l.no, msg);
        let text = line_text(path, &l)?;
        let mut w = text.split_whitespace();
        let Some(key) = w.next() else { continue };
        let rest: Vec<&str> = w.collect();
        let ints = |v: &[&str]| -> Result<Vec<usize>> {
            v.iter()
                .map(|t| {
                    t.parse()
                        .map_err(|_| perr(format!("`{key}`: `{}` is not a count", clip(t))))
                })
                .collect()
        };
        let one = |v: &[&str]| match ints(v)?.as_slice() {
            [n] => Ok(*n),
            _ => Err(perr(format!("`{key}` needs one count"))),
        };
        match key {
            k if k.starts_with('#') => {}
            "VERSION" | "VIEWPOINT" => {}
            "FIELDS" | "COLUMNS" => raw.fields = rest,
            "SIZE" => raw.sizes = ints(&rest)?,
            "TYPE" => raw.types = rest,
            "COUNT" => raw.counts = ints(&rest)?,
            "WIDTH" => raw.width = Some(one(&rest)?),
            "HEIGHT" => raw.height = Some(one(&rest)?),
            "POINTS" => raw.points = Some((one(&rest)?, l.no)),
            "DATA" => {
                let data = match rest.as_slice() {
                    ["ascii"] => Data::Ascii,
                    ["binary"] => Data::Binary,
                    ["binary_compressed"] => Data::Compressed,
                    _ => {
                        return Err(perr(format!(
                            "`DATA {}` is not ascii, binary or binary_compressed",
                            clip(&rest.join(" "))
                        )));
                    }
                };
                return layout(path, raw, data, l.next, l.no);
            }
            _ => return Err(perr(format!("unknown PCD header key `{}`", clip(key)))),
        }
    }
    Err(Error::file(path, "not a PCD file (no `DATA` line)"))
}

/// Checks the header's parts agree and places the fields the cloud needs.
fn layout(path: &Path, mut raw: Raw, data: Data, body: usize, lines: usize) -> Result<Header> {
    let (points, pline) = raw
        .points
        .ok_or_else(|| Error::file(path, "PCD header has no POINTS line"))?;
    if let Some(w) = raw.width {
        let h = raw.height.unwrap_or(1);
        if w.checked_mul(h) != Some(points) {
            return Err(Error::parse(
                path,
                pline,
                format!("POINTS {points}, but WIDTH × HEIGHT is {w} × {h}"),
            ));
        }
    }
    let n = raw.fields.len();
    if raw.counts.is_empty() {
        raw.counts = vec![1; n];
    }
    if raw.sizes.len() != n || raw.types.len() != n || raw.counts.len() != n {
        return Err(Error::file(
            path,
            "PCD FIELDS, SIZE, TYPE and COUNT differ in length",
        ));
    }
    let too_big = || Error::file(path, "PCD fields too large (SIZE × COUNT overflows)");
    let (mut cols, mut row, mut nvals) = (Vec::with_capacity(n), 0usize, 0usize);
    for k in 0..n {
        let scalar = Scalar::from_pcd(raw.types[k], raw.sizes[k]).ok_or_else(|| {
            Error::file(
                path,
                format!(
                    "unsupported PCD field type {}{}",
                    clip(raw.types[k]),
                    raw.sizes[k]
                ),
            )
        })?;
        let stride = scalar
            .size()
            .checked_mul(raw.counts[k])
            .ok_or_else(too_big)?;
        cols.push(Col {
            scalar,
            off: row,
            stride,
            val: nvals,
        });
        row = row.checked_add(stride).ok_or_else(too_big)?;
        nvals = nvals.checked_add(raw.counts[k]).ok_or_else(too_big)?;
    }
    let fi = |name: &str| raw.fields.iter().position(|f| *f == name);
    let (Some(x), Some(y), Some(z)) = (fi("x"), fi("y"), fi("z")) else {
        return Err(Error::file(path, "PCD lacks x, y or z fields"));
    };
    if let Some(k) = [x, y, z].into_iter().find(|&k| raw.counts[k] == 0) {
        return Err(Error::file(
            path,
            format!("PCD field `{}` has COUNT 0", raw.fields[k]),
        ));
    }
    Ok(Header {
        points,
        data,
        body,
        lines,
        row,
        nvals,
        xyz: [cols[x], cols[y], cols[z]],
        intensity: INTENSITY_NAMES.iter().find_map(|n| fi(n)).map(|k| cols[k]),
    })
}

/// The cloud of a binary body (`block` false: point after point) or of a decompressed
/// binary_compressed one (`block` true: field after field); `data` holds exactly the points.
fn columns(data: &[u8], h: &Header, block: bool) -> Points {
    let n = h.points;
    let at = |c: &Col, r: usize| {
        let o = if block {
            c.off * n + r * c.stride
        } else {
            r * h.row + c.off
        };
        // The caller sized `data` to the points, so this is in bounds; NaN would only drop.
        c.scalar.read(data, o, true).unwrap_or(f64::NAN) as f32
    };
    let mut pts = Points::with_capacity(n, h.intensity.is_some());
    for r in 0..n {
        let [x, y, z] = h.xyz.map(|c| at(&c, r));
        pts.push([x, y, z], h.intensity.map_or(0.0, |c| at(&c, r)));
    }
    pts
}

fn padding_only(path: &Path, bytes: &[u8], end: usize) -> Result<()> {
    let tail = &bytes[end..];
    if tail.len() < PCL_PADDING && tail.iter().all(|&b| b == 0) {
        return Ok(());
    }
    no_trailing(path, end, bytes.len(), "points")
}

fn decompress(path: &Path, bytes: &[u8], h: &Header) -> Result<Vec<u8>> {
    let b = h.body;
    let word = |o: usize| {
        bytes
            .get(o..o + 4)
            .map(|w| u32::from_le_bytes([w[0], w[1], w[2], w[3]]) as usize)
            .ok_or_else(|| {
                at_byte(
                    path,
                    bytes.len(),
                    "file ends inside the binary_compressed sizes",
                )
            })
    };
    let (packed, unpacked) = (word(b)?, word(b + 4)?);
    let start = b + 8;
    let end = rows_end(path, start, 1, packed, bytes.len(), "compressed block")?;
    padding_only(path, bytes, end)?;
    let expect = h.points.checked_mul(h.row);
    if expect != Some(unpacked) {
        return Err(at_byte(
            path,
            b + 4,
            format!(
                "uncompressed size {unpacked}, but {} points of {} bytes make {}",
                h.points,
                h.row,
                expect.map_or("more than any file holds".into(), |e| e.to_string())
            ),
        ));
    }
    if unpacked > packed.saturating_mul(lzf::MAX_RATIO) {
        return Err(at_byte(
            path,
            b + 4,
            format!("uncompressed size {unpacked} is more than LZF makes of {packed} bytes"),
        ));
    }
    lzf::decompress(&bytes[start..end], unpacked)
        .map_err(|e| at_byte(path, start + e.offset, format!("bad LZF data: {}", e.msg)))
}

fn read_ascii(path: &Path, bytes: &[u8], h: &Header) -> Result<Points> {
    let avail = bytes.len().saturating_sub(h.body);
    text_rows_fit(path, h.body, h.points, h.nvals, avail, "points")?;
    let mut rows =
        byte_lines(bytes, h.body, h.lines + 1).filter(|l| !l.text.trim_ascii().is_empty());
    let mut pts = Points::with_capacity(h.points, h.intensity.is_some());
    for r in 0..h.points {
        let l = rows.next().ok_or_else(|| {
            at_byte(
                path,
                bytes.len(),
                format!(
                    "file ends after {r} of the {} points the header declares",
                    h.points
                ),
            )
        })?;
        let v = numbers(path, l.no, line_text(path, &l)?)?;
        if v.len() != h.nvals {
            return Err(Error::parse(
                path,
                l.no,
                format!("expected {} values (one point), got {}", h.nvals, v.len()),
            ));
        }
        let [x, y, z] = h.xyz.map(|c| v[c.val] as f32);
        pts.push([x, y, z], h.intensity.map_or(0.0, |c| v[c.val] as f32));
    }
    if let Some(l) = rows.next() {
        return Err(at_byte(
            path,
            l.start,
            format!(
                "line {}: data after the {} points the header declares (does it under-count?)",
                l.no, h.points
            ),
        ));
    }
    Ok(pts)
}
