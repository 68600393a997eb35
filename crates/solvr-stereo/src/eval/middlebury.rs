//! Middlebury 2014 scenes: PFM ground truth, `calib.txt`, and the standard error measures.

use serde::Serialize;
use solvr_core::{Error, Gray8, Result};
use std::path::Path;

/// A float image read from a PFM file, rows top to bottom.
pub struct Pfm {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

/// Reads a one-channel PFM ("Pf"); Middlebury stores rows bottom to top, flipped here.
pub fn read_pfm(path: &Path) -> Result<Pfm> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let mut pos = 0usize;
    let mut token = |what: &str| -> Result<String> {
        while pos < bytes.len() && bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        let start = pos;
        while pos < bytes.len() && !bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        if start == pos {
            return Err(Error::Binary {
                path: path.into(),
                offset: start as u64,
                msg: format!("missing {what} in the PFM header"),
            });
        }
        Ok(String::from_utf8_lossy(&bytes[start..pos]).into_owned())
    };
    let magic = token("magic")?;
    if magic != "Pf" {
        return Err(Error::Binary {
            path: path.into(),
            offset: 0,
            msg: format!("not a one-channel PFM (magic {magic:?}, expected \"Pf\")"),
        });
    }
    let parse = |s: String, what: &str| -> Result<f64> {
        s.parse::<f64>()
            .map_err(|_| Error::file(path, format!("bad {what} {s:?} in the PFM header")))
    };
    let width = parse(token("width")?, "width")? as usize;
    let height = parse(token("height")?, "height")? as usize;
    let scale = parse(token("scale")?, "scale")?;
    // Exactly one whitespace byte separates the header from the data.
    let data_start = pos + 1;
    let need = width * height * 4;
    if width == 0 || height == 0 || bytes.len() < data_start + need {
        return Err(Error::Binary {
            path: path.into(),
            offset: bytes.len() as u64,
            msg: format!("{width}x{height} PFM needs {need} data bytes after the header"),
        });
    }
    let raw = &bytes[data_start..data_start + need];
    let mut data = vec![0f32; width * height];
    for y in 0..height {
        let src_row = height - 1 - y;
        for x in 0..width {
            let o = (src_row * width + x) * 4;
            let b = [raw[o], raw[o + 1], raw[o + 2], raw[o + 3]];
            data[y * width + x] = if scale < 0.0 {
                f32::from_le_bytes(b)
            } else {
                f32::from_be_bytes(b)
            };
        }
    }
    Ok(Pfm {
        width,
        height,
        data,
    })
}

/// The numbers of a Middlebury `calib.txt` this crate uses.
#[derive(Clone, Debug, PartialEq)]
pub struct MiddleburyCalib {
    pub fx: f64,
    pub cx0: f64,
    pub cx1: f64,
    pub cy: f64,
    pub doffs: f64,
    pub baseline_mm: f64,
    pub width: usize,
    pub height: usize,
    pub ndisp: usize,
}

pub fn read_calib(path: &Path) -> Result<MiddleburyCalib> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let mut cam0 = None;
    let mut cam1 = None;
    let mut kv = std::collections::HashMap::new();
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let Some((k, v)) = line.split_once('=') else {
            return Err(Error::parse(path, n + 1, "expected key=value"));
        };
        let k = k.trim();
        if k == "cam0" || k == "cam1" {
            let nums: Vec<f64> = v
                .trim()
                .trim_start_matches('[')
                .trim_end_matches(']')
                .split([' ', ';'])
                .filter(|s| !s.is_empty())
                .map(|s| s.parse::<f64>())
                .collect::<std::result::Result<_, _>>()
                .map_err(|_| Error::parse(path, n + 1, format!("bad number in {k}")))?;
            if nums.len() != 9 {
                return Err(Error::parse(
                    path,
                    n + 1,
                    format!("{k} needs 9 numbers, got {}", nums.len()),
                ));
            }
            if k == "cam0" {
                cam0 = Some(nums);
            } else {
                cam1 = Some(nums);
            }
        } else {
            let x = v
                .trim()
                .parse::<f64>()
                .map_err(|_| Error::parse(path, n + 1, format!("bad number for {k}")))?;
            kv.insert(k.to_string(), x);
        }
    }
    let cam0 = cam0.ok_or_else(|| Error::file(path, "no cam0 line"))?;
    let cam1 = cam1.ok_or_else(|| Error::file(path, "no cam1 line"))?;
    let get = |k: &str| {
        kv.get(k)
            .copied()
            .ok_or_else(|| Error::file(path, format!("no {k} line")))
    };
    Ok(MiddleburyCalib {
        fx: cam0[0],
        cx0: cam0[2],
        cx1: cam1[2],
        cy: cam0[5],
        doffs: get("doffs")?,
        baseline_mm: get("baseline")?,
        width: get("width")? as usize,
        height: get("height")? as usize,
        ndisp: get("ndisp")? as usize,
    })
}

/// RGB (or grey) PNG to grey with the BT.601 integer weights OpenCV's `cvtColor` uses, so that
/// solvr and the OpenCV peer match the very same pixels.
pub fn read_grey_601(path: &Path) -> Result<Gray8> {
    let img = image::ImageReader::open(path)
        .map_err(|e| Error::io(path, e))?
        .decode()
        .map_err(|e| Error::file(path, format!("cannot decode image: {e}")))?
        .to_rgb8();
    let (w, h) = (img.width() as usize, img.height() as usize);
    let data = img
        .pixels()
        .map(|p| {
            let [r, g, b] = p.0;
            ((r as u32 * 4899 + g as u32 * 9617 + b as u32 * 1868 + 8192) >> 14) as u8
        })
        .collect();
    Ok(Gray8::new(w, h, data))
}

/// A scene: grey pair, ground truth (non-finite = unknown) and calibration.
pub struct Scene {
    pub left: Gray8,
    pub right: Gray8,
    pub gt: Pfm,
    pub calib: MiddleburyCalib,
}

pub fn load_scene(dir: &Path) -> Result<Scene> {
    let left = read_grey_601(&dir.join("im0.png"))?;
    let right = read_grey_601(&dir.join("im1.png"))?;
    let gt_path = dir.join("disp0GT.pfm");
    let gt = read_pfm(&gt_path)?;
    let calib = read_calib(&dir.join("calib.txt"))?;
    if (gt.width, gt.height) != (left.width, left.height) {
        return Err(Error::file(
            &gt_path,
            format!(
                "ground truth is {}x{}, im0.png is {}x{}",
                gt.width, gt.height, left.width, left.height
            ),
        ));
    }
    Ok(Scene {
        left,
        right,
        gt,
        calib,
    })
}

#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct MiddleburyMetrics {
    /// % of pixels with ground truth whose error is > 2 px, pixels without disparity counted bad.
    pub bad2_pct: f64,
    /// The same over the pixels that have a disparity.
    pub bad2_valid_pct: f64,
    /// Fraction of ground-truth pixels with a disparity.
    pub density: f64,
    /// Mean absolute error (px) over pixels with both.
    pub mae_px: f64,
}

pub fn metrics(disp: &[f32], gt: &[f32]) -> MiddleburyMetrics {
    let (mut n_gt, mut n_valid, mut bad_valid, mut abs_sum) = (0usize, 0usize, 0usize, 0f64);
    for (&d, &g) in disp.iter().zip(gt) {
        if !g.is_finite() {
            continue;
        }
        n_gt += 1;
        if d.is_finite() {
            n_valid += 1;
            let e = (d - g).abs() as f64;
            abs_sum += e;
            if e > 2.0 {
                bad_valid += 1;
            }
        }
    }
    let pct = |a: usize, b: usize| {
        if b > 0 {
            100.0 * a as f64 / b as f64
        } else {
            f64::NAN
        }
    };
    MiddleburyMetrics {
        bad2_pct: pct(bad_valid + (n_gt - n_valid), n_gt),
        bad2_valid_pct: pct(bad_valid, n_valid),
        density: if n_gt > 0 {
            n_valid as f64 / n_gt as f64
        } else {
            f64::NAN
        },
        mae_px: if n_valid > 0 {
            abs_sum / n_valid as f64
        } else {
            f64::NAN
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pfm_round_trip_flips_rows() {
        let dir = std::env::temp_dir().join(format!("solvr-pfm-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("a.pfm");
        let mut bytes = b"Pf\n2 2\n-1\n".to_vec();
        // File rows are bottom first: bottom row (3, 4), top row (1, inf).
        for v in [3.0f32, 4.0, 1.0, f32::INFINITY] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        std::fs::write(&p, &bytes).unwrap();
        let pfm = read_pfm(&p).unwrap();
        assert_eq!((pfm.width, pfm.height), (2, 2));
        assert_eq!(pfm.data[0], 1.0);
        assert!(pfm.data[1].is_infinite());
        assert_eq!(pfm.data[2], 3.0);
        assert_eq!(pfm.data[3], 4.0);
        std::fs::write(&p, &bytes[..bytes.len() - 2]).unwrap();
        let err = read_pfm(&p).err().unwrap().to_string();
        assert!(err.contains("a.pfm") && err.contains("byte"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn metrics_count_missing_as_bad() {
        let gt = [10.0, 10.0, 10.0, f32::INFINITY];
        let d = [10.5, 13.0, f32::NAN, 1.0];
        let m = metrics(&d, &gt);
        assert!((m.bad2_pct - 200.0 / 3.0).abs() < 1e-9);
        assert!((m.bad2_valid_pct - 50.0).abs() < 1e-9);
        assert!((m.density - 2.0 / 3.0).abs() < 1e-9);
        assert!((m.mae_px - 1.75).abs() < 1e-9);
    }
}
