//! The scripted experts' success table (`speci experts`, reports/experts/): one row per task
//! of a survey (`sim::expert::survey`), as CSV and as Markdown with a total line and the
//! failed episodes.

use super::ReportError;
use crate::sim::expert::TaskSuccess;
use std::path::{Path, PathBuf};

/// The per-task success rate the experts are held to (the simulator's target: every task at
/// 98% or more); the total line counts the tasks below it.
const TARGET_RATE: f64 = 0.98;

/// The table as CSV (one row per task, failures `;`-separated).
pub fn table_csv(rows: &[TaskSuccess]) -> String {
    let mut out = String::from("suite,index,task,successes,episodes,success_rate,replanned,mean_steps,failures\n");
    for r in rows {
        let failures = r.failures.join("; ").replace('"', "'");
        out += &format!(
            "{},{},{},{},{},{:.4},{},{:.1},\"{}\"\n",
            r.suite,
            r.index,
            r.task,
            r.successes,
            r.episodes,
            r.rate(),
            r.replanned,
            r.mean_steps,
            failures
        );
    }
    out
}

/// The table as Markdown, with a total line and the command that made it.
pub fn table_markdown(rows: &[TaskSuccess], command: &str) -> String {
    let mut out = format!("# Scripted expert success\n\n`{command}`\n\nSuccess counts every episode that reached the goal; \"replanned\" counts those of them that got there only after a plan was made again for the goal atoms still unmet (a second try).\n\n| suite | # | task | success | replanned | mean steps |\n|---|---:|---|---:|---:|---:|\n");
    for r in rows {
        out += &format!(
            "| {} | {} | {} | {}/{} | {} | {:.1} |\n",
            r.suite, r.index, r.task, r.successes, r.episodes, r.replanned, r.mean_steps
        );
    }
    let (s, n): (usize, usize) = rows.iter().fold((0, 0), |(s, n), r| (s + r.successes, n + r.episodes));
    let replanned: usize = rows.iter().map(|r| r.replanned).sum();
    let below = rows.iter().filter(|r| r.rate() < TARGET_RATE).count();
    out += &format!(
        "\nTotal: {s}/{n} ({:.1}%), {replanned} of them replanned; tasks below {:.0}%: {below} of {}.\n",
        100.0 * s as f64 / n.max(1) as f64,
        100.0 * TARGET_RATE,
        rows.len()
    );
    let failed: Vec<&TaskSuccess> = rows.iter().filter(|r| !r.failures.is_empty()).collect();
    if !failed.is_empty() {
        out += "\n## Failed episodes\n\n";
        for r in failed {
            out += &format!("- {} {} ({}): {}\n", r.suite, r.index, r.task, r.failures.join("; "));
        }
    }
    out
}

/// The table written into `dir` as `experts.csv` and `experts.md` (atomically): the Markdown
/// text and both paths.
pub fn write_tables(rows: &[TaskSuccess], command: &str, dir: &Path) -> Result<WrittenTables, ReportError> {
    let markdown = table_markdown(rows, command);
    let (csv_path, markdown_path) = (dir.join("experts.csv"), dir.join("experts.md"));
    for (path, text) in [(&csv_path, &table_csv(rows)), (&markdown_path, &markdown)] {
        crate::util::fs::write_atomic(path, text).map_err(|source| ReportError::Io { path: path.clone(), source })?;
    }
    Ok(WrittenTables { markdown, csv_path, markdown_path })
}

/// What [`write_tables`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct WrittenTables {
    pub markdown: String,
    pub csv_path: PathBuf,
    pub markdown_path: PathBuf,
}
