//! Wall time per pipeline stage, kept as samples so a report can give means and medians.

use serde::Serialize;
use std::collections::BTreeMap;

/// Wall time per pipeline stage.
#[derive(Clone, Debug, Default)]
pub struct Timings {
    samples: BTreeMap<String, Vec<f64>>,
}

#[derive(Clone, Debug, Serialize)]
pub struct StageTime {
    pub count: usize,
    pub mean_ms: f64,
    pub median_ms: f64,
    pub total_s: f64,
}

impl Timings {
    pub fn add(&mut self, stage: &str, ms: f64) {
        self.samples.entry(stage.to_string()).or_default().push(ms);
    }
    /// Runs `f`, recording its wall time under `stage`.
    pub fn time<T>(&mut self, stage: &str, f: impl FnOnce() -> T) -> T {
        let t = std::time::Instant::now();
        let out = f();
        self.add(stage, t.elapsed().as_secs_f64() * 1e3);
        out
    }
    pub fn merge(&mut self, other: &Timings) {
        for (k, v) in &other.samples {
            self.samples.entry(k.clone()).or_default().extend(v);
        }
    }
    pub fn summary(&self) -> BTreeMap<String, StageTime> {
        self.samples
            .iter()
            .map(|(k, v)| {
                let mut s = v.clone();
                s.sort_by(f64::total_cmp);
                let total: f64 = s.iter().sum();
                let median = if s.is_empty() { 0.0 } else { s[s.len() / 2] };
                (
                    k.clone(),
                    StageTime {
                        count: s.len(),
                        mean_ms: if s.is_empty() {
                            0.0
                        } else {
                            total / s.len() as f64
                        },
                        median_ms: median,
                        total_s: total / 1e3,
                    },
                )
            })
            .collect()
    }
}
