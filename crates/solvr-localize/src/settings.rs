//! The settings file: every stage's configuration a localising command uses, one TOML table
//! per stage. `solvr config dump` writes the defaults; `index`, `localize` and `eval` read one
//! with `--config`. A missing table or key keeps its default; an unknown one is an error, so a
//! typo never silently leaves a default in place.

use crate::describer::Classical;
use crate::registration::{MAX_CANDIDATES, RegistrationConfig};
use serde::{Deserialize, Serialize};
use solvr_core::{Error, Result};
use solvr_stereo::SgmConfig;
use solvr_submap::SubmapConfig;
use std::path::Path;

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct Settings {
    /// Stereo matching (depth of the query run).
    pub stereo: SgmConfig,
    /// Fusion into submaps. Learned weights bring their own window and fusion voxel (the
    /// recipe they were trained on), which win over this table's; `--window` wins over both.
    pub submap: SubmapConfig,
    /// ScanContext and FPFH keypoints (`--descriptors scancontext`). A map and its queries must
    /// be described alike: give `index` and `localize` the same file.
    pub classical: Classical,
    /// The registration solver and the verification of its pose.
    pub registration: RegistrationConfig,
    /// The dotted keys the file gave (`registration.method`): a command's own default for a
    /// setting yields to the file only where the file gives it.
    #[serde(skip)]
    given: Vec<String>,
}

impl Settings {
    /// The defaults, or the file's settings over them.
    pub fn load_or_default(path: Option<&Path>) -> Result<Self> {
        match path {
            Some(p) => Self::load(p),
            None => Ok(Self::default()),
        }
    }

    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| Error::invalid(format!("{}: {e}", path.display())))?;
        Self::parse(&text).map_err(|e| Error::invalid(format!("{}: {e}", path.display())))
    }

    /// Parses a settings document; errors name the line.
    pub fn parse(text: &str) -> std::result::Result<Self, String> {
        let table: toml::Table = toml::from_str(text).map_err(|e| one_line(&e.to_string()))?;
        let mut settings: Settings = toml::from_str(text).map_err(|e| one_line(&e.to_string()))?;
        // A key the settings do not have is dropped by parsing (also through flattened
        // tables, which serde cannot refuse unknown keys of): it is absent when they are
        // written back.
        let back = toml::Table::try_from(&settings).map_err(|e| e.to_string())?;
        let (mut given, mut known) = (Vec::new(), Vec::new());
        dotted_keys(&table, "", &mut given);
        dotted_keys(&back, "", &mut known);
        if let Some(key) = given.iter().find(|k| !known.contains(k)) {
            return Err(format!(
                "line {}: unknown setting {key:?}",
                line_of(text, key)
            ));
        }
        let a = &settings.registration.agreement;
        for (name, v) in [("max_m", a.max_m), ("max_deg", a.max_deg)] {
            if !(v.is_finite() && v >= 0.0) {
                let key = format!("registration.agreement.{name}");
                return Err(format!(
                    "line {}: {key} must be a finite distance ≥ 0, not {v}",
                    line_of(text, &key)
                ));
            }
        }
        let d = settings.registration.learned.d_thr;
        if !(d.is_finite() && d > 0.0) {
            let key = "registration.learned.d_thr";
            return Err(format!(
                "line {}: {key} must be a finite distance > 0, not {d}",
                line_of(text, key)
            ));
        }
        let n = settings.registration.candidates;
        if !(1..=MAX_CANDIDATES).contains(&n) {
            let key = "registration.candidates";
            return Err(format!(
                "line {}: {key} must be 1..={MAX_CANDIDATES} map entries, not {n}",
                line_of(text, key)
            ));
        }
        settings.given = given;
        Ok(settings)
    }

    /// Whether the file gave this setting (a dotted key such as `submap.mode`).
    pub fn gives(&self, key: &str) -> bool {
        self.given.iter().any(|k| k == key)
    }

    /// The document `solvr config dump` prints.
    pub fn to_toml(&self) -> Result<String> {
        toml::to_string(self).map_err(|e| Error::invalid(e.to_string()))
    }
}

fn dotted_keys(t: &toml::Table, prefix: &str, out: &mut Vec<String>) {
    for (k, v) in t {
        let key = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        if let toml::Value::Table(sub) = v {
            dotted_keys(sub, &key, out);
        }
        out.push(key);
    }
}

/// The line (1-based) of a dotted key: its table's header, or its `key =` line inside its
/// table; else 1.
fn line_of(text: &str, key: &str) -> usize {
    let mut table = String::new();
    for (i, line) in text.lines().enumerate() {
        let l = line.trim();
        if let Some(h) = l.strip_prefix('[') {
            table = h.trim_matches(|c| c == '[' || c == ']').trim().to_string();
            if table == key {
                return i + 1;
            }
        } else if let Some((k, _)) = l.split_once('=') {
            let k = k.trim().trim_matches('"');
            let full = if table.is_empty() {
                k.to_string()
            } else {
                format!("{table}.{k}")
            };
            if full == key {
                return i + 1;
            }
        }
    }
    1
}

fn one_line(e: &str) -> String {
    e.split_whitespace().collect::<Vec<_>>().join(" ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_dump_parses_back_to_the_defaults() {
        let text = Settings::default().to_toml().unwrap();
        let back = Settings::parse(&text).unwrap();
        assert_eq!(back.stereo, SgmConfig::default());
        assert_eq!(back.submap, SubmapConfig::default());
        assert_eq!(back.registration.solver, solvr_reg::Solver::default());
        assert_eq!(back.registration.verify, solvr_reg::VerifyConfig::default());
        assert_eq!(back.registration.agreement, crate::Agreement::default());
    }

    #[test]
    fn a_file_sets_what_it_names_and_keeps_the_rest() {
        let s = Settings::parse(
            "[stereo]\nmax_disparity = 96\n[registration]\nmethod = \"csm\"\n[registration.verify]\nmin_fit = 0.5\n",
        )
        .unwrap();
        assert_eq!(s.stereo.max_disparity, 96);
        assert_eq!(s.registration.solver.method, solvr_reg::Method::Csm);
        assert_eq!(s.registration.verify.min_fit, 0.5);
        assert_eq!(s.submap, SubmapConfig::default());
        assert!(s.gives("registration.method") && s.gives("registration.verify.min_fit"));
        assert!(!s.gives("submap.mode"));
        let s =
            Settings::parse("[registration.learned]\nneighbours = 0\nhypotheses = 0\n").unwrap();
        assert_eq!(s.registration.learned.neighbours, 0);
        assert_eq!(s.registration.learned.hypotheses, 0);
        assert_eq!(s.registration.learned.d_thr, 1.0);
        assert_eq!(Settings::default().registration.learned.hypotheses, 10);
        let e = Settings::parse("[registration.learned]\nd_thr = -1.0\n").unwrap_err();
        assert!(e.contains("line 2") && e.contains("learned.d_thr"), "{e}");
    }

    #[test]
    fn unknown_keys_and_bad_values_name_their_line() {
        let e = Settings::parse("[stereo]\nmax_disparity = 96\nmax_disparty = 3\n").unwrap_err();
        assert!(
            e.contains("line 3") && e.contains("stereo.max_disparty"),
            "{e}"
        );
        let e = Settings::parse("[registration]\nmethd = \"csm\"\n").unwrap_err();
        assert!(
            e.contains("line 2") && e.contains("registration.methd"),
            "{e}"
        );
        let e =
            Settings::parse("[registration.agreement]\nwindow = 4\nmax_m = -1.0\n").unwrap_err();
        assert!(
            e.contains("line 3") && e.contains("registration.agreement.max_m"),
            "{e}"
        );
        let s = Settings::parse("[registration.agreement]\nmin_support = 0\n").unwrap();
        assert_eq!(s.registration.agreement.min_support, 0);
        for bad in ["0", "101"] {
            let text = format!("[registration]\nmethod = \"csm\"\ncandidates = {bad}\n");
            let e = Settings::parse(&text).unwrap_err();
            assert!(e.contains("line 3") && e.contains("candidates"), "{e}");
        }
        let s = Settings::parse("[registration]\ncandidates = 1\n").unwrap();
        assert_eq!(s.registration.candidates, 1);
        let e = Settings::parse("[stereoo]\n").unwrap_err();
        assert!(e.contains("line 1") && e.contains("stereoo"), "{e}");
        let e = Settings::parse("[stereo]\nmax_disparity = \"many\"\n").unwrap_err();
        assert!(e.contains("max_disparity"), "{e}");
        assert!(!e.contains('\n'), "{e}");
    }
}
