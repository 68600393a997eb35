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

    fn numbers_of(&self, key: &str, line: usize, text: &str, n: usize) -> Result<Vec<f64>> {
        let v = numbers(&self.path, line, text)?;
        if v.len() != n {
            return Err(Error::parse(
                &self.path,
                line,
                format!("`{key}:` needs {n} numbers, got {}", v.len()),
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
pub(crate) fn read_frame_stamps(
    path: &Path,
    last: usize,
    notes: &mut Vec<String>,
) -> Result<Vec<f64>> {
    if !path.is_file() {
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
    if !(1..=12).contains(&mo) || !(1..=31).contains(&da) || h > 24 || mi > 59 {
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

    #[test]
    fn datetime() {
        let a = parse_datetime("2011-09-26 13:04:32.351950336").unwrap();
        let b = parse_datetime("2011-09-26 13:04:32.455323904").unwrap();
        assert!((b - a - 0.103373568).abs() < 1e-6);
        // 2011-09-26 is day 15243 since 1970.
        assert_eq!((a / 86400.0).floor() as i64, 15243);
        assert!(parse_datetime("2011-13-26 13:04:32").is_none());
        assert!(parse_datetime("garbage").is_none());
    }
}
