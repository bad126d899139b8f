//! `speci report`: the paper's Tables I-III and Figures 3-5 rendered from a results table
//! (`speci::report::paper_report`).

use crate::choices::NbtDefinition;
use crate::invocation::command_line;
use anyhow::{Context, Result};
use speci::report::paper_report::{write_report, ReportOptions};
use speci::report::table::ResultsTable;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct ReportArgs {
    /// The results table (parquet) written by the runs.
    #[arg(long, default_value = speci::report::table::DEFAULT_RESULTS_PATH)]
    results: PathBuf,
    /// Output directory (report.md, report.html, table_*.tex, figures/).
    #[arg(long, default_value = "reports/latest")]
    out: PathBuf,
    /// Skill-selection log (JSON lines, see src/report/skill_usage.rs) for Fig. 4.
    #[arg(long)]
    skill_log: Option<PathBuf>,
    /// TrueType font for the figures' text.
    #[arg(long, default_value = speci::report::plots::DEFAULT_FONT)]
    font: PathBuf,
    /// Which c_kk the tables' NBT columns use: `paper` (curve maximum) or `code` (re-evaluated).
    #[arg(long, value_enum, default_value_t = NbtDefinition::Paper)]
    nbt: NbtDefinition,
    /// A generation time to print in the header (omitted by default, so reports are reproducible).
    #[arg(long)]
    generated_at: Option<String>,
    /// A note printed under the header.
    #[arg(long)]
    note: Option<String>,
}

/// `speci report`: read the table, write the report, print the files written.
pub fn report(args: ReportArgs) -> Result<()> {
    let table = ResultsTable::read(&args.results)
        .with_context(|| format!("reading the results table {}", args.results.display()))?;
    let opts = ReportOptions {
        results: args.results,
        out_dir: args.out,
        skill_log: args.skill_log,
        font: args.font,
        nbt: args.nbt.into(),
        command: command_line(),
        generated_at: args.generated_at,
        note: args.note,
    };
    let files =
        write_report(&table, &opts).with_context(|| format!("rendering the report into {}", opts.out_dir.display()))?;
    println!("{}", files.markdown.display());
    println!("{}", files.html.display());
    for path in files.latex.iter().chain(&files.figures) {
        println!("{}", path.display());
    }
    Ok(())
}
