//! Results and reports: the paper's Tables I-III and Figures 3-5 regenerated from our runs, each of
//! our numbers beside the paper's and traceable to the command and config that produced it.
//!
//! * [`table`]: the results table (polars, parquet), appended by runs, aggregated over seeds.
//! * [`paper`]: the paper's numbers (`data/paper_tables.csv`) and the layout of its tables.
//! * [`skill_usage`]: the log of skill selections behind Fig. 4 (JSON lines).
//! * [`experts`]: the scripted experts' success table (`speci experts`), CSV and Markdown.
//! * [`plots`]: Fig. 3 (per-task success over the sequence), Fig. 4 (skill usage), Fig. 5 (FWT / AUC
//!   against the upper bounds), as PNG and SVG.
//! * [`paper_report`]: the report's content (tables, figures, references to the runs), and its LaTeX tables;
//! * [`contact_sheet`]: every task's initial layout in one labelled grid (`speci render --contact-sheet`);
//! * [`document`]: the Markdown and self-contained HTML it is written as.
//!
//! Entry point: [`paper_report::write_report`], behind `speci report`.

pub mod contact_sheet;
pub mod document;
pub mod experts;
pub mod paper;
pub mod paper_report;
pub mod plots;
pub mod skill_usage;
pub mod table;

use std::path::PathBuf;

/// Errors of the results table and the reports; each names the file, run or field at fault.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{context}: {source}")]
    Polars { context: String, source: polars::error::PolarsError },
    #[error("{path}: column `{column}`: expected type {expected}, found {found}")]
    Schema { path: PathBuf, column: String, expected: String, found: String },
    #[error(
        "{path}: not a results table (written by `speci train` or `speci sweep`): missing columns {}",
        missing.join(", ")
    )]
    NotResults { path: PathBuf, missing: Vec<String> },
    #[error("{0}: is a directory; expected the results table's parquet file (e.g. results/results.parquet)")]
    IsDirectory(PathBuf),
    #[error("run {run_id}: {message}")]
    InvalidRun { run_id: String, message: String },
    #[error("run {run_id}: {source}")]
    Metrics { run_id: String, source: crate::metrics::MetricsError },
    #[error("{path}:{line}: {message}")]
    Parse { path: PathBuf, line: usize, message: String },
    #[error("plot {name}: {message}")]
    Plot { name: String, message: String },
}
