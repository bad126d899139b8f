//! The experts' success table (`speci experts`): one row per task, as CSV and Markdown.

/// One row of the expert table: a task's successes over its seeds.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TaskSuccess {
    pub suite: String,
    pub index: usize,
    pub task: String,
    pub episodes: usize,
    pub successes: usize,
    /// Successful episodes that needed a plan made again (a second try at a skill).
    pub replanned: usize,
    /// Mean episode length (control steps) over all episodes.
    pub mean_steps: f64,
    /// `seed: where it ended` for each failed episode.
    pub failures: Vec<String>,
}

impl TaskSuccess {
    pub fn rate(&self) -> f64 {
        if self.episodes == 0 { 0.0 } else { self.successes as f64 / self.episodes as f64 }
    }
}

/// The table as CSV (one row per task, failures `;`-separated).
pub fn table_csv(rows: &[TaskSuccess]) -> String {
    let mut out = String::from("suite,index,task,successes,episodes,success_rate,replanned,mean_steps,failures\n");
    for r in rows {
        let failures = r.failures.join("; ").replace('"', "'");
        out += &format!("{},{},{},{},{},{:.4},{},{:.1},\"{}\"\n", r.suite, r.index, r.task, r.successes, r.episodes, r.rate(), r.replanned, r.mean_steps, failures);
    }
    out
}

/// The table as Markdown, with a total line and the command that made it.
pub fn table_markdown(rows: &[TaskSuccess], command: &str) -> String {
    let mut out = format!("# Scripted expert success\n\n`{command}`\n\nSuccess counts every episode that reached the goal; \"replanned\" counts those of them that got there only after a plan was made again for the goal atoms still unmet (a second try).\n\n| suite | # | task | success | replanned | mean steps |\n|---|---:|---|---:|---:|---:|\n");
    for r in rows {
        out += &format!("| {} | {} | {} | {}/{} | {} | {:.1} |\n", r.suite, r.index, r.task, r.successes, r.episodes, r.replanned, r.mean_steps);
    }
    let (s, n): (usize, usize) = rows.iter().fold((0, 0), |(s, n), r| (s + r.successes, n + r.episodes));
    let replanned: usize = rows.iter().map(|r| r.replanned).sum();
    let below = rows.iter().filter(|r| r.rate() < 0.98).count();
    out += &format!("\nTotal: {s}/{n} ({:.1}%), {replanned} of them replanned; tasks below 98%: {below} of {}.\n", 100.0 * s as f64 / n.max(1) as f64, rows.len());
    let failed: Vec<&TaskSuccess> = rows.iter().filter(|r| !r.failures.is_empty()).collect();
    if !failed.is_empty() {
        out += "\n## Failed episodes\n\n";
        for r in failed {
            out += &format!("- {} {} ({}): {}\n", r.suite, r.index, r.task, r.failures.join("; "));
        }
    }
    out
}
