//! The result of one evaluation, the paper's tables built from it, and the files written.

use crate::plot::{self, Outcome};
use crate::protocol::{AcceptanceSummary, DistanceBin, PairResult, Recall, RegSummary};
use crate::table::{Table, num, pct};
use serde::Serialize;
use solvr_core::{Error, Result};
use solvr_localize::StageTime;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The `recall` object of `solvr eval --json`.
#[derive(Clone, Debug, Serialize)]
pub struct RecallReport {
    pub r1_5m: Option<f64>,
    pub r5_5m: Option<f64>,
    pub r1_20m: Option<f64>,
    pub r5_20m: Option<f64>,
    pub evaluated_5m: usize,
    pub evaluated_20m: usize,
    pub curve_5m: Vec<Option<f64>>,
    pub curve_20m: Vec<Option<f64>>,
    /// Recall@1 of a random pick from the map, for comparison.
    pub chance_r1_5m: Option<f64>,
    pub chance_r1_20m: Option<f64>,
    /// Recall@1 of the localiser's answer: the best-fitting of the `candidates` nearest by
    /// descriptor once each is registered and verified (equal to `r1_*` with one candidate).
    pub answer_r1_5m: Option<f64>,
    pub answer_r1_20m: Option<f64>,
    pub candidates: usize,
}

impl RecallReport {
    pub fn new(r5: &Recall, r20: &Recall) -> Self {
        Self {
            r1_5m: r5.at_n(1),
            r5_5m: r5.at_n(5),
            r1_20m: r20.at_n(1),
            r5_20m: r20.at_n(5),
            evaluated_5m: r5.evaluated,
            evaluated_20m: r20.evaluated,
            curve_5m: r5.at.clone(),
            curve_20m: r20.at.clone(),
            chance_r1_5m: None,
            chance_r1_20m: None,
            answer_r1_5m: None,
            answer_r1_20m: None,
            candidates: 1,
        }
    }
    fn curve(&self, radius_m: f64) -> Recall {
        let (at, evaluated) = if radius_m < 10.0 {
            (self.curve_5m.clone(), self.evaluated_5m)
        } else {
            (self.curve_20m.clone(), self.evaluated_20m)
        };
        Recall {
            radius_m,
            evaluated,
            at,
        }
    }
}

/// Per query: where it is (ground plane), what was retrieved, what happened.
#[derive(Clone, Debug, Serialize)]
pub struct QueryRow {
    pub query: usize,
    pub ref_frame: usize,
    pub ground_xy: [f64; 2],
    pub top1_db: Option<usize>,
    pub top1_distance_m: Option<f64>,
    pub outcome: Outcome,
    /// Verification of the query's top-1 registration.
    pub confidence: Option<f64>,
    pub localized: bool,
}

/// Everything one run of the protocol produced. Serialises to the object `solvr eval --json` prints.
#[derive(Clone, Debug, Serialize)]
pub struct EvalReport {
    pub map: String,
    pub query: String,
    pub descriptors: String,
    pub registration: String,
    pub mode: String,
    pub window: usize,
    /// Query submaps evaluated.
    pub queries: usize,
    /// Map scans (retrieval candidates) in the database.
    pub candidates: usize,
    pub recall: RecallReport,
    pub top1: RegSummary,
    pub comprehensive: RegSummary,
    /// The Comprehensive pairs up to [`crate::protocol::NEAR_PAIR_M`] apart.
    pub comprehensive_10m: RegSummary,
    /// Each query registered to its top-1 and verified: how many wrong results are accepted.
    pub localisation: AcceptanceSummary,
    pub by_distance: Vec<DistanceBin>,
    pub timing_ms: BTreeMap<String, StageTime>,
    pub notes: Vec<String>,
    #[serde(skip)]
    pub map_xy: Vec<[f64; 2]>,
    #[serde(skip)]
    pub query_rows: Vec<QueryRow>,
    #[serde(skip)]
    pub top1_pairs: Vec<PairResult>,
    #[serde(skip)]
    pub comprehensive_pairs: Vec<PairResult>,
    /// Each query's top-1 registration with its verification (what the acceptance threshold is
    /// chosen from).
    pub localisation_pairs: Vec<PairResult>,
}

impl EvalReport {
    fn label(&self) -> String {
        format!(
            "{} / {} / {}",
            self.mode, self.descriptors, self.registration
        )
    }
}

pub fn place_table(reports: &[&EvalReport]) -> Table {
    let mut t = Table::new(
        "Place recognition (recall %, positives within 5 m / 20 m in the ground plane)",
        &[
            "mode / descriptors / registration",
            "queries",
            "map",
            "R@1 5m",
            "R@5 5m",
            "R@1 20m",
            "R@5 20m",
            "chance R@1 5m/20m",
            "answer R@1 5m/20m",
        ],
    );
    for r in reports {
        t.row(vec![
            r.label(),
            r.queries.to_string(),
            r.candidates.to_string(),
            pct(r.recall.r1_5m),
            pct(r.recall.r5_5m),
            pct(r.recall.r1_20m),
            pct(r.recall.r5_20m),
            format!(
                "{}/{}",
                pct(r.recall.chance_r1_5m),
                pct(r.recall.chance_r1_20m)
            ),
            answer_cell(&r.recall),
        ]);
    }
    t
}

/// The answer's R@1 at 5 m / 20 m and how many candidates it was chosen from.
fn answer_cell(r: &RecallReport) -> String {
    format!(
        "{}/{} (of {})",
        pct(r.answer_r1_5m),
        pct(r.answer_r1_20m),
        r.candidates
    )
}

fn reg_table(title: &str, reports: &[&EvalReport], pick: fn(&EvalReport) -> &RegSummary) -> Table {
    let mut t = Table::new(
        title,
        &[
            "mode / descriptors / registration",
            "pairs",
            "success %",
            "RRE °",
            "RTE m",
            "reg ms",
        ],
    );
    for r in reports {
        let s = pick(r);
        t.row(vec![
            r.label(),
            s.pairs.to_string(),
            pct(s.acc),
            num(s.rre_deg, 2),
            num(s.rte_m, 2),
            num(s.ms, 2),
        ]);
    }
    t
}

pub fn top1_table(reports: &[&EvalReport]) -> Table {
    reg_table(
        "Registration, Top-1 setup (queries whose top-1 is within 20 m; RRE/RTE over successes)",
        reports,
        |r| &r.top1,
    )
}

pub fn comprehensive_table(reports: &[&EvalReport]) -> Table {
    reg_table(
        "Registration, Comprehensive setup (every map scan within 20 m; RRE/RTE over all pairs)",
        reports,
        |r| &r.comprehensive,
    )
}

pub fn localisation_table(reports: &[&EvalReport]) -> Table {
    let mut t = Table::new(
        "Localisation (each query registered to its best-fitting candidate, near or not, then verified along the run)",
        &localisation_columns("mode / descriptors / registration"),
    );
    for r in reports {
        t.row(acceptance_cells(r.label(), &r.localisation));
    }
    t
}

fn localisation_columns(label: &str) -> [&str; 7] {
    [
        label,
        "queries",
        "correct",
        "accepted",
        "accepted wrong",
        "wrong among accepted %",
        "correct accepted %",
    ]
}

/// One row of a localisation table.
pub fn acceptance_cells(label: String, a: &AcceptanceSummary) -> Vec<String> {
    vec![
        label,
        a.queries.to_string(),
        a.correct.to_string(),
        a.accepted.to_string(),
        a.accepted_wrong.to_string(),
        pct(a.wrong_acceptance),
        pct(a.correct_acceptance),
    ]
}

pub fn ablation_table(reports: &[&EvalReport]) -> Table {
    let mut t = Table::new(
        "Ablation (submap mode × registration)",
        &[
            "mode",
            "descriptors",
            "registration",
            "R@1 5m",
            "R@1 20m",
            "Top-1 %",
            "Compr. %",
            "RRE °",
            "RTE m",
        ],
    );
    for r in reports {
        t.row(vec![
            r.mode.clone(),
            r.descriptors.clone(),
            r.registration.clone(),
            pct(r.recall.r1_5m),
            pct(r.recall.r1_20m),
            pct(r.top1.acc),
            pct(r.comprehensive.acc),
            num(r.comprehensive.rre_deg, 2),
            num(r.comprehensive.rte_m, 2),
        ]);
    }
    t
}

pub fn distance_table(r: &EvalReport) -> Table {
    let mut t = Table::new(
        &format!("Success vs distance, Comprehensive ({})", r.label()),
        &["distance m", "pairs", "success %", "RRE °", "RTE m"],
    );
    for b in &r.by_distance {
        t.row(vec![
            format!("{:.0}–{:.0}", b.lo_m, b.hi_m),
            b.pairs.to_string(),
            pct(b.acc),
            num(b.rre_deg, 2),
            num(b.rte_m, 2),
        ]);
    }
    t
}

pub fn timing_table(r: &EvalReport) -> Table {
    let mut t = Table::new(
        &format!("Time per stage ({})", r.label()),
        &["stage", "count", "mean ms", "median ms", "total s"],
    );
    for (k, s) in &r.timing_ms {
        t.row(vec![
            k.clone(),
            s.count.to_string(),
            format!("{:.2}", s.mean_ms),
            format!("{:.2}", s.median_ms),
            format!("{:.2}", s.total_s),
        ]);
    }
    t
}

/// All tables for a set of runs (the first is the main one; several make an ablation).
pub fn tables(reports: &[EvalReport]) -> Vec<(&'static str, Table)> {
    let refs: Vec<&EvalReport> = reports.iter().collect();
    let mut out = vec![
        ("place_recognition", place_table(&refs)),
        ("top1", top1_table(&refs)),
        ("comprehensive", comprehensive_table(&refs)),
        ("localisation", localisation_table(&refs)),
    ];
    if reports.len() > 1 {
        out.push(("ablation", ablation_table(&refs)));
    }
    if let Some(main) = reports.first() {
        out.push(("success_vs_distance", distance_table(main)));
        out.push(("timing", timing_table(main)));
    }
    out
}

/// Writes tables (Markdown, CSV), the JSON report(s) and the plots into `dir`; returns the paths.
pub fn write_outputs(dir: &Path, reports: &[EvalReport]) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let mut written = Vec::new();
    let tabs = tables(reports);
    let mut md = String::from("# solvr evaluation\n\n");
    for (name, t) in &tabs {
        md += &t.to_markdown();
        md.push('\n');
        let p = dir.join(format!("{name}.csv"));
        solvr_core::atomic::write_atomic(&p, t.to_csv().as_bytes())?;
        written.push(p);
    }
    let p = dir.join("tables.md");
    solvr_core::atomic::write_atomic(&p, md.as_bytes())?;
    written.push(p);
    let json = if reports.len() == 1 {
        serde_json::to_string_pretty(&reports[0])
    } else {
        serde_json::to_string_pretty(reports)
    }
    .map_err(|e| Error::invalid(format!("report to JSON: {e}")))?;
    let p = dir.join("report.json");
    solvr_core::atomic::write_atomic(&p, json.as_bytes())?;
    written.push(p);
    let pairs_json = serde_json::to_string(
        &reports
            .iter()
            .map(|r| &r.comprehensive_pairs)
            .collect::<Vec<_>>(),
    )
    .map_err(|e| Error::invalid(format!("pairs to JSON: {e}")))?;
    let p = dir.join("pairs.json");
    solvr_core::atomic::write_atomic(&p, pairs_json.as_bytes())?;
    written.push(p);

    if let Some(main) = reports.first() {
        let labels: Vec<String> = reports.iter().map(|r| r.label()).collect();
        let series: Vec<(&str, &[DistanceBin])> = reports
            .iter()
            .zip(&labels)
            .map(|(r, l)| (l.as_str(), r.by_distance.as_slice()))
            .collect();
        let p = dir.join("success_vs_distance.png");
        plot::success_vs_distance(&p, &series)?;
        written.push(p);
        let (c5, c20) = (main.recall.curve(5.0), main.recall.curve(20.0));
        let p = dir.join("recall_at_n.png");
        plot::recall_curve(&p, &[("within 5 m", &c5), ("within 20 m", &c20)])?;
        written.push(p);
        let q: Vec<([f64; 2], Outcome)> = main
            .query_rows
            .iter()
            .map(|r| (r.ground_xy, r.outcome))
            .collect();
        let p = dir.join("top_view.png");
        let caption = format!("Map (grey) and queries by outcome: {}", main.label());
        plot::top_view(&p, &caption, &main.map_xy, &q)?;
        written.push(p);
    }
    Ok(written)
}

/// The tables of a pooled evaluation: one line per (descriptors, registration); then per
/// revisit type; then per town.
pub fn pooled_tables(pooled: &[crate::pooled::Pooled]) -> Vec<Table> {
    let mut main = Table::new(
        "Pooled over towns (recall and success %)",
        &[
            "queries",
            "source",
            "descriptors",
            "registration",
            "R@1 5 m",
            "R@5 5 m",
            "R@1 20 m",
            "R@5 20 m",
            "answer R@1 5/20 m",
            "at 5 m",
            "Top-1",
            "Comprehensive",
            "pairs",
            "≤ 10 m",
            "pairs ≤ 10 m",
        ],
    );
    let mut by_kind = Table::new(
        "Recall at 5 m by revisit type (%)",
        &[
            "descriptors",
            "revisit",
            "queries",
            "R@1 5 m",
            "R@5 5 m",
            "answer R@1 5 m",
        ],
    );
    let mut towns = Table::new(
        "Per town (%)",
        &[
            "descriptors",
            "registration",
            "town",
            "queries",
            "at 5 m",
            "R@1 5 m",
            "R@5 5 m",
            "Comprehensive",
        ],
    );
    for p in pooled {
        let r = &p.recall;
        main.row(vec![
            p.queries.to_string(),
            p.query_source.clone(),
            p.descriptors.clone(),
            p.registration.clone(),
            pct(r.r1_5m),
            pct(r.r5_5m),
            pct(r.r1_20m),
            pct(r.r5_20m),
            answer_cell(r),
            r.evaluated_5m.to_string(),
            pct(p.top1.acc),
            pct(p.comprehensive.acc),
            p.comprehensive.pairs.to_string(),
            pct(p.comprehensive_10m.acc),
            p.comprehensive_10m.pairs.to_string(),
        ]);
        for k in &p.by_revisit {
            by_kind.row(vec![
                p.descriptors.clone(),
                format!("{:?}", k.revisit).to_lowercase(),
                k.recall.evaluated.to_string(),
                pct(k.recall.r1_5m),
                pct(k.recall.r5_5m),
                pct(k.recall.answer_r1_5m),
            ]);
        }
        for t in &p.per_town {
            towns.row(vec![
                p.descriptors.clone(),
                p.registration.clone(),
                t.seed.to_string(),
                t.queries.to_string(),
                t.evaluated_5m.to_string(),
                pct(t.r1_5m),
                pct(t.r5_5m),
                pct(t.comprehensive_acc),
            ]);
        }
    }
    vec![
        main,
        by_kind,
        pooled_distance_table(pooled),
        pooled_localisation_table(pooled),
        towns,
    ]
}

/// Comprehensive success by query–scan distance, one row per (descriptors, registration).
fn pooled_distance_table(pooled: &[crate::pooled::Pooled]) -> Table {
    let bins = pooled.first().map_or(&[][..], |p| p.by_distance.as_slice());
    let heads: Vec<String> = (bins.iter())
        .map(|b| format!("{:.0}–{:.0} m", b.lo_m, b.hi_m))
        .collect();
    let mut cols = vec!["descriptors / registration"];
    cols.extend(heads.iter().map(String::as_str));
    let mut t = Table::new("Comprehensive success by distance, pooled (%)", &cols);
    for p in pooled {
        let mut row = vec![format!("{} / {}", p.descriptors, p.registration)];
        row.extend(p.by_distance.iter().map(|b| pct(b.acc)));
        t.row(row);
    }
    t
}

fn pooled_localisation_table(pooled: &[crate::pooled::Pooled]) -> Table {
    let mut t = Table::new(
        "Localisation, pooled (each query registered to its best-fitting candidate, then verified along the run)",
        &localisation_columns("descriptors / registration"),
    );
    for p in pooled {
        t.row(acceptance_cells(
            format!("{} / {}", p.descriptors, p.registration),
            &p.localisation,
        ));
    }
    t
}
