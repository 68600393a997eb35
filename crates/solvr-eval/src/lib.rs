//! solvr-eval: the evaluation protocol of docs/DESIGN.md, stage 6 (Recall@N at 5/20 m, Top-1 and Comprehensive
//! registration, success vs distance, ablation, timing) and the tables and plots, driving the
//! localisation pipeline of solvr-localize.
//!
//! - [`protocol`]: the rules as pure functions (hand-checked in tests).
//! - [`table`], [`report`], [`plot`]: what a user reads — aligned text, Markdown, CSV, JSON, PNG.

pub mod cleanliness;
pub mod plan;
pub mod plot;
pub mod pooled;
pub mod protocol;
pub mod report;
pub mod runner;
pub mod table;
pub mod towns;

pub use plan::{Evaluated, Observer, Plan, QuerySource, Quiet, Setup, run};
pub use plot::Outcome;
pub use protocol::{Geometry, PairResult, Recall, RegSummary};
pub use report::{EvalReport, write_outputs};
pub use table::Table;
pub use towns::{SimTowns, TownsEvaluated, run_towns};
