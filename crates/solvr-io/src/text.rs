//! Parsing helpers for the whitespace-separated text files of the KITTI family.

use solvr_core::{Error, Result};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

pub(crate) fn read_to_string(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|e| Error::io(path, e))
}

/// Parses whitespace-separated numbers; `line` is 1-based, for the message.
pub(crate) fn numbers(path: &Path, line: usize, text: &str) -> Result<Vec<f64>> {
    text.split_whitespace()
        .map(|t| {
            t.parse::<f64>()
                .map_err(|_| Error::parse(path, line, format!("`{t}` is not a number")))
        })
        .collect()
}

/// One line of a byte buffer: its 1-based number, the offset of its first byte, the offset
/// just past its line ending, and its content without `\n` or `\r\n`.
pub(crate) struct ByteLine<'a> {
    pub no: usize,
    pub start: usize,
    pub next: usize,
    pub text: &'a [u8],
}

/// The lines of `bytes` from offset `start`, numbered from `first_no`. Binary formats with a
/// text header are split here, on bytes, so a body that is not text never has to be decoded.
pub(crate) fn byte_lines(
    bytes: &[u8],
    start: usize,
    first_no: usize,
) -> impl Iterator<Item = ByteLine<'_>> {
    let (mut pos, mut no) = (start, first_no);
    std::iter::from_fn(move || {
        let rest = bytes.get(pos..).filter(|r| !r.is_empty())?;
        let (end, next) = match rest.iter().position(|&b| b == b'\n') {
            Some(k) => (pos + k, pos + k + 1),
            None => (bytes.len(), bytes.len()),
        };
        let mut text = &bytes[pos..end];
        if let [head @ .., b'\r'] = text {
            text = head;
        }
        let line = ByteLine {
            no,
            start: pos,
            next,
            text,
        };
        (pos, no) = (next, no + 1);
        Some(line)
    })
}

/// The line as text, or an error naming it.
pub(crate) fn line_text<'a>(path: &Path, l: &ByteLine<'a>) -> Result<&'a str> {
    std::str::from_utf8(l.text).map_err(|e| {
        Error::parse(
            path,
            l.no,
            format!(
                "byte {}: not text (invalid UTF-8)",
                l.start + e.valid_up_to()
            ),
        )
    })
}

/// A `KEY: values` file (KITTI calibration files). Values stay text until asked for, because
/// some keys (`calib_time`) are not numbers and must not make the file unreadable.
pub(crate) struct KeyFile {
    pub path: PathBuf,
    entries: HashMap<String, (usize, String)>,
}

impl KeyFile {
    pub fn read(path: &Path) -> Result<Self> {
        let text = read_to_string(path)?;
        let mut entries = HashMap::new();
        for (i, raw) in text.lines().enumerate() {
            let line = raw.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let Some((key, value)) = line.split_once(':') else {
                return Err(Error::parse(
                    path,
                    i + 1,
                    format!("expected `KEY: values`, got `{}`", clip(line)),
                ));
            };
            entries.insert(key.trim().to_string(), (i + 1, value.trim().to_string()));
        }
        Ok(Self {
            path: path.to_path_buf(),
            entries,
        })
    }

    pub fn has(&self, key: &str) -> bool {
        self.entries.contains_key(key)
    }

    pub fn line_of(&self, key: &str) -> usize {
        self.entries.get(key).map_or(0, |e| e.0)
    }

    /// The numbers of `key`, exactly `n` of them.
    pub fn get(&self, key: &str, n: usize) -> Result<Vec<f64>> {
        let (line, text) = self
            .entries
            .get(key)
            .ok_or_else(|| Error::file(&self.path, format!("no `{key}:` line")))?;
        self.numbers_of(key, *line, text, n)
    }

    /// Checks every entry parses as numbers (files where all keys are numeric, like KITTI's
    /// odometry `calib.txt`), so a malformed line is reported even when it is not used.
    pub fn all_numeric(&self) -> Result<()> {
        let mut lines: Vec<_> = self.entries.values().collect();
        lines.sort();
        for (line, text) in lines {
            numbers(&self.path, *line, text)?;
        }
        Ok(())
    }

    // `nan` and `inf` parse as numbers; no calibration value may be either.
    fn numbers_of(&self, key: &str, line: usize, text: &str, n: usize) -> Result<Vec<f64>> {
        let v = numbers(&self.path, line, text)?;
        if v.len() != n {
            return Err(Error::parse(
                &self.path,
                line,
                format!("`{key}:` needs {n} numbers, got {}", v.len()),
            ));
        }
        if let Some(k) = v.iter().position(|x| !x.is_finite()) {
            return Err(Error::parse(
                &self.path,
                line,
                format!("`{key}:` number {} is {}, not finite", k + 1, v[k]),
            ));
        }
        Ok(v)
    }

    /// Wraps an error from a value of `key` (e.g. "not a rotation") with the file and line.
    pub fn at(&self, key: &str, e: Error) -> Error {
        Error::parse(&self.path, self.line_of(key), format!("`{key}:` {e}"))
    }
}

/// Shortens a quoted input fragment so that an error stays one readable line.
pub(crate) fn clip(s: &str) -> String {
    if s.chars().count() > 60 {
        format!("{}…", s.chars().take(60).collect::<String>())
    } else {
        s.to_string()
    }
}

/// The names in a folder (files and folders), empty when it does not exist.
pub(crate) fn list_names(dir: &Path) -> Result<std::collections::HashSet<String>> {
    if !dir.is_dir() {
        return Ok(Default::default());
    }
    let rd = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut out = std::collections::HashSet::new();
    for entry in rd {
        let entry = entry.map_err(|e| Error::io(dir, e))?;
        out.insert(entry.file_name().to_string_lossy().into_owned());
    }
    Ok(out)
}

/// Refuses a dataset whose rectified stereo folders are missing, naming the first one absent.
pub(crate) fn require_stereo_dirs(dirs: [&Path; 2]) -> Result<()> {
    match dirs.into_iter().find(|d| !d.is_dir()) {
        Some(d) => Err(Error::file(
            d,
            "no such folder (the rectified stereo images)",
        )),
        None => Ok(()),
    }
}

/// Timestamps (s) indexed by frame number from `image_00/timestamps.txt` (KITTI raw and
/// KITTI-360 share the format), which must cover frame `last`; a missing file is said in `notes`
/// and stands in as 10 Hz, the rate of both datasets.
fn read_frame_stamps(path: &Path, last: usize, notes: &mut Vec<String>) -> Result<Vec<f64>> {
    if !path.is_file() {
        // `last` comes from file names; a stray huge number must not size an allocation.
        if last > MAX_FRAME {
            return Err(Error::file(
                path,
                format!(
                    "missing, and frame {last} is beyond the {MAX_FRAME} frames a drive can have"
                ),
            ));
        }
        notes.push("no image_00/timestamps.txt: timestamps assumed 0.1 s apart".into());
        return Ok((0..=last).map(|i| i as f64 * 0.1).collect());
    }
    let s = read_datetimes(path)?;
    if s.len() <= last {
        return Err(Error::parse(
            path,
            s.len() + 1,
            format!("file ends, frame {last} needs a timestamp"),
        ));
    }
    Ok(s)
}

/// [`read_frame_stamps`] up to the last of `frames` (sorted, not empty), checked to increase
/// over `frames`; indexed by frame number.
pub(crate) fn read_increasing_stamps(
    path: &Path,
    frames: &[usize],
    notes: &mut Vec<String>,
) -> Result<Vec<f64>> {
    let stamps = read_frame_stamps(path, *frames.last().expect("non-empty"), notes)?;
    check_increasing(path, frames.iter().map(|&id| (id + 1, stamps[id])))?;
    Ok(stamps)
}

/// Numbers in `{:e}` form (which reads back to the same bits), space-separated.
pub(crate) fn exact_numbers(v: &[f64]) -> String {
    v.iter()
        .map(|x| format!("{x:e}"))
        .collect::<Vec<_>>()
        .join(" ")
}

/// Frames' timestamps must increase: a pose file evo or a TUM tool reads is ascending, and a
/// velocity or a duration from equal times is meaningless. `stamps` are (line, seconds) in frame
/// order; the first line whose time does not exceed the one before is the error.
pub(crate) fn check_increasing(
    path: &Path,
    stamps: impl IntoIterator<Item = (usize, f64)>,
) -> Result<()> {
    let mut prev: Option<(usize, f64)> = None;
    for (line, t) in stamps {
        if let Some((pl, pt)) = prev
            && t <= pt
        {
            return Err(Error::parse(
                path,
                line,
                format!("timestamp {t} s is not after line {pl}'s {pt} s: times must increase"),
            ));
        }
        prev = Some((line, t));
    }
    Ok(())
}

/// Largest frame number taken from a file name when nothing else bounds it (a KITTI-360 drive
/// has under 20 000 frames).
const MAX_FRAME: usize = 10_000_000;

/// Seconds since 1970 of a KITTI raw / KITTI-360 timestamp `YYYY-MM-DD hh:mm:ss.fffffffff`.
pub(crate) fn parse_datetime(s: &str) -> Option<f64> {
    let (date, time) = s.trim().split_once(' ')?;
    let mut d = date.split('-').map(|x| x.parse::<i64>());
    let (y, mo, da) = (d.next()?.ok()?, d.next()?.ok()?, d.next()?.ok()?);
    let mut t = time.trim().split(':');
    let (h, mi) = (
        t.next()?.parse::<i64>().ok()?,
        t.next()?.parse::<i64>().ok()?,
    );
    let sec: f64 = t.next()?.parse().ok()?;
    // Bounded fields keep the day arithmetic far from overflow, and `nan` parses as an f64.
    if !(1..=9999).contains(&y)
        || !(1..=12).contains(&mo)
        || !(1..=31).contains(&da)
        || !(0..=24).contains(&h)
        || !(0..=59).contains(&mi)
        || !(0.0..61.0).contains(&sec)
        || t.next().is_some()
    {
        return None;
    }
    Some((days_from_civil(y, mo, da) * 86400 + h * 3600 + mi * 60) as f64 + sec)
}

/// Days since 1970-01-01 of a proleptic Gregorian date (H. Hinnant's algorithm).
fn days_from_civil(y: i64, m: i64, d: i64) -> i64 {
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let doy = (153 * (m + if m > 2 { -3 } else { 9 }) + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146097 + doe - 719468
}

/// Reads a timestamps file of `YYYY-MM-DD hh:mm:ss.f` lines, in seconds since 1970.
pub(crate) fn read_datetimes(path: &Path) -> Result<Vec<f64>> {
    let text = read_to_string(path)?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        out.push(parse_datetime(line).ok_or_else(|| {
            Error::parse(
                path,
                i + 1,
                format!(
                    "expected `YYYY-MM-DD hh:mm:ss.f`, got `{}`",
                    clip(line.trim())
                ),
            )
        })?);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig {
            cases: 300,
            failure_persistence: None,
            ..ProptestConfig::default()
        })]

        #[test]
        fn datetimes_parse_or_refuse(
            s in "[0-9]{1,20}-[0-9]{1,3}-[0-9]{1,3} [-0-9]{1,4}:[-0-9]{1,3}:[-0-9.naifNI]{1,12}",
        ) {
            if let Some(t) = parse_datetime(&s) {
                prop_assert!(t.is_finite());
            }
        }

        #[test]
        fn key_files_parse_or_refuse(s in "[ -~\n]{0,200}") {
            let dir = crate::testutil::tmpdir("keyfile-fuzz");
            let p = dir.join("calib.txt");
            std::fs::write(&p, &s).unwrap();
            if let Ok(kf) = KeyFile::read(&p) {
                let _ = kf.all_numeric();
                if let Ok(v) = kf.get("P0", 3) {
                    prop_assert!(v.iter().all(|x| x.is_finite()));
                }
            }
        }
    }

    #[test]
    fn datetime() {
        let a = parse_datetime("2011-09-26 13:04:32.351950336").unwrap();
        let b = parse_datetime("2011-09-26 13:04:32.455323904").unwrap();
        assert!((b - a - 0.103373568).abs() < 1e-6);
        // 2011-09-26 is day 15243 since 1970.
        assert_eq!((a / 86400.0).floor() as i64, 15243);
        assert!(parse_datetime("2011-13-26 13:04:32").is_none());
        assert!(parse_datetime("garbage").is_none());
        for bad in [
            "99999999999999-09-26 13:04:32",
            "2011-09-26 -1:04:32",
            "2011-09-26 13:04:nan",
            "2011-09-26 13:04:32:1",
        ] {
            assert!(parse_datetime(bad).is_none(), "{bad}");
        }
    }

    #[test]
    fn lines_of_bytes() {
        let b = b"ply\r\nab\n\xff\nlast";
        let v: Vec<_> = byte_lines(b, 0, 1).collect();
        assert_eq!(v.len(), 4);
        assert_eq!(
            (v[0].no, v[0].start, v[0].next, v[0].text),
            (1, 0, 5, &b"ply"[..])
        );
        assert_eq!((v[3].no, v[3].start, v[3].next), (4, 10, 14));
        let p = Path::new("h.pcd");
        let e = line_text(p, &v[2]).unwrap_err().to_string();
        assert!(e.contains("h.pcd:3:") && e.contains("byte 8"), "{e}");
        assert_eq!(byte_lines(b, 14, 1).count(), 0);
        assert_eq!(byte_lines(b, 99, 1).count(), 0);
    }
}
