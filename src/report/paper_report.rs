//! `speci report`: the paper's Tables I-III (Sec. IV-B, IV-C) and Figures 3-5 from the results
//! table, as Markdown, one self-contained HTML page (figures inlined as SVG, no external resource)
//! and LaTeX tables in the paper's layout.
//!
//! Every table cell reads "ours (paper)": our mean +- std over seeds, or "not run", then the paper's
//! value; the best of ours per column is bold, as is the paper's best (the paper's own marking), the
//! best being taken over the rows of the compared lifelong algorithm (Tables I, II) or all rows
//! (Table III). Each of our numbers carries a reference `[n]` to the runs behind it: run id, seed,
//! git commit, config hash and the command line. Same inputs, same bytes: nothing depends on the
//! clock unless a generation time is passed in.

use super::document::{cell, text, to_html, to_markdown, Block, Cell, Inline, Span};
use super::paper::{self, PaperCell, TableLayout, METRICS, SUITES};
use super::plots::{self, BoundBar, BoundPlot, Figure, Line, SequencePlot, SkillPlot};
use super::skill_usage::{self, SkillSelection};
use super::table::{definition_name, Aggregate, Measured, ResultsTable, RunResults};
use super::ReportError;
use crate::metrics::CKk;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The benchmark statement every report starts with.
pub const BENCHMARK: &str = "Benchmark: our simulated LIBERO-like suites (Rapier physics, scripted demonstrations, \
frozen MiniLM text encoder), not LIBERO itself. Our numbers are not LIBERO numbers; the paper's are given \
in parentheses for orientation only.";

/// What `speci report` was asked to do.
#[derive(Debug, Clone)]
pub struct ReportOptions {
    /// The results table (named in the header).
    pub results: PathBuf,
    pub out_dir: PathBuf,
    /// Skill-selection log for Fig. 4 (format: [`super::skill_usage`]).
    pub skill_log: Option<PathBuf>,
    /// TrueType font for the figures.
    pub font: PathBuf,
    /// Which c_kk the NBT columns use (both are listed under "All metrics").
    pub nbt: CKk,
    /// The command line that produced the report, printed in the header.
    pub command: String,
    /// Printed in the header if given; nothing else depends on the time.
    pub generated_at: Option<String>,
    /// A note under the header (e.g. that the data are synthetic).
    pub note: Option<String>,
}

/// The files a report consists of.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportFiles {
    pub markdown: PathBuf,
    pub html: PathBuf,
    pub latex: Vec<PathBuf>,
    pub figures: Vec<PathBuf>,
}

/// One (variant, preset) combination: tables and figures are rendered per setting.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
struct Setting {
    variant: String,
    preset: String,
}

/// Which runs a cell or a line stands for.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
struct GroupKey {
    setting: Setting,
    suite: String,
    algorithm: String,
    policy: String,
    ablation: String,
}

struct Context<'a> {
    aggregates: Vec<Aggregate>,
    runs: Vec<RunResults>,
    cells: Vec<PaperCell>,
    opts: &'a ReportOptions,
    /// Reference numbers of the run groups cited so far, in order of first citation.
    refs: BTreeMap<GroupKey, usize>,
}

/// Renders the full report into `opts.out_dir`.
pub fn write_report(table: &ResultsTable, opts: &ReportOptions) -> Result<ReportFiles, ReportError> {
    let fig_dir = opts.out_dir.join("figures");
    std::fs::create_dir_all(&fig_dir).map_err(|source| ReportError::Io { path: fig_dir.clone(), source })?;
    plots::use_font(&opts.font)?;
    let skill_log = match &opts.skill_log {
        Some(path) => skill_usage::read_log(path)?,
        None => Vec::new(),
    };
    let mut ctx = Context {
        aggregates: table.aggregate()?,
        runs: table.runs()?,
        cells: paper::paper_cells()?,
        opts,
        refs: BTreeMap::new(),
    };
    let mut doc = header(&ctx);
    let mut latex = Vec::new();
    let mut figures = Vec::new();
    let mut add_figures = |doc: &mut Vec<Block>, title: String, found: Vec<(Figure, String)>| {
        if !found.is_empty() {
            doc.push(Block::Heading(3, title));
        }
        for (figure, caption) in found {
            figures.extend(["png", "svg"].map(|ext| fig_dir.join(format!("{}.{ext}", figure.stem))));
            doc.push(Block::Figure { figure, caption });
        }
    };
    for setting in ctx.settings() {
        let heading = if ctx.runs.is_empty() {
            "No runs in the results table: every cell reads \"not run\"".to_owned()
        } else {
            format!("Variant `{}`, preset `{}`", setting.variant, setting.preset)
        };
        doc.push(Block::Heading(2, heading));
        for layout in paper::layouts(&ctx.cells.clone()) {
            doc.extend(ctx.markdown_table(&layout, &setting));
            let path = opts.out_dir.join(format!("table_{}_{}_{}.tex", layout.table, setting.variant, setting.preset));
            write_file(&path, &ctx.latex_table(&layout, &setting))?;
            latex.push(path);
        }
        let found = ctx.figures(&setting, &fig_dir)?;
        add_figures(
            &mut doc,
            format!("Figures 3 and 5 (variant `{}`, preset `{}`)", setting.variant, setting.preset),
            found,
        );
    }
    let found = ctx.skill_figures(&skill_log, &fig_dir)?;
    add_figures(&mut doc, "Figure 4: skill usage".into(), found);
    doc.extend(ctx.all_metrics());
    doc.extend(ctx.provenance());
    let markdown = opts.out_dir.join("report.md");
    write_file(&markdown, &to_markdown(&doc))?;
    let html = opts.out_dir.join("report.html");
    write_file(&html, &to_html(&doc))?;
    Ok(ReportFiles { markdown, html, latex, figures })
}

fn write_file(path: &Path, contents: &str) -> Result<(), ReportError> {
    std::fs::write(path, contents).map_err(|source| ReportError::Io { path: path.to_owned(), source })
}

fn header(ctx: &Context) -> Vec<Block> {
    let o = ctx.opts;
    let mut doc = vec![
        Block::Heading(1, "speci-rs: the paper's tables and figures, regenerated".into()),
        Block::Paragraph(vec![Span::Bold(BENCHMARK.into())]),
        Block::Paragraph(vec![
            text("Results table: "),
            Span::Code(o.results.display().to_string()),
            text(format!(" ({} runs). Regenerate this report with: ", ctx.runs.len())),
            Span::Code(o.command.clone()),
            text(format!(
                ". NBT columns use the {} definition of c_kk ({}); both definitions are listed under \"All metrics\".",
                definition_name(o.nbt),
                match o.nbt {
                    CKk::CurveMax => "the maximum of the training curve",
                    CKk::Reevaluated => "re-evaluated after the task ends",
                }
            )),
        ]),
    ];
    if let Some(at) = &o.generated_at {
        doc.push(Block::Paragraph(vec![text(format!("Generated at {at}."))]));
    }
    if let Some(note) = &o.note {
        doc.push(Block::Paragraph(vec![Span::Bold(format!("Note: {note}"))]));
    }
    doc
}

fn fmt_mean_std(mean: f64, std: Option<f64>) -> String {
    match std {
        Some(s) => format!("{mean:.2} ± {s:.2}"),
        None => format!("{mean:.2} ± –"),
    }
}

fn latex_mean_std(mean: f64, std: Option<f64>, bold: bool) -> String {
    let s = std.map_or("\\text{--}".to_owned(), |s| format!("{s:.2}"));
    if bold {
        format!("\\textbf{{{mean:.2}}} $\\pm$ \\textbf{{{s}}}")
    } else {
        format!("${mean:.2} \\pm {s}$")
    }
}

/// Whether `row` of a block competes for "best in column": the compared algorithm's rows, not the
/// Sequential / Multitask bounds (Table III has only compared rows).
fn competes(algorithm: &str) -> bool {
    algorithm != "sequential" && algorithm != "multitask"
}

impl Context<'_> {
    fn settings(&self) -> Vec<Setting> {
        let mut s: Vec<Setting> = self
            .runs
            .iter()
            .map(|r| Setting { variant: r.info.variant.clone(), preset: r.info.preset.clone() })
            .collect();
        s.sort();
        s.dedup();
        if s.is_empty() {
            // No runs: the tables are still shown, every cell "not run".
            s.push(Setting { variant: "none".into(), preset: "none".into() });
        }
        s
    }

    fn definition_for(&self, metric: &str) -> &str {
        // FWT and AUC are the same under both definitions; their rows are read from `paper`.
        if metric == "NBT" {
            definition_name(self.opts.nbt)
        } else {
            "paper"
        }
    }

    fn key(&self, setting: &Setting, suite: &str, algorithm: &str, row: &str) -> GroupKey {
        let (_, sel) = paper::row_spec(row).expect("row ids are checked when the paper's cells are parsed");
        GroupKey {
            setting: setting.clone(),
            suite: suite.into(),
            algorithm: algorithm.into(),
            policy: sel.policy.into(),
            ablation: sel.ablation.into(),
        }
    }

    fn ours(&self, key: &GroupKey, metric: &str) -> Option<&Aggregate> {
        let definition = self.definition_for(metric);
        self.aggregates.iter().find(|a| {
            a.variant == key.setting.variant
                && a.preset == key.setting.preset
                && a.suite == key.suite
                && a.algorithm == key.algorithm
                && a.policy == key.policy
                && a.ablation == key.ablation
                && a.metric == metric
                && a.definition == definition
        })
    }

    fn cite(&mut self, key: &GroupKey) -> usize {
        let next = self.refs.len() + 1;
        *self.refs.entry(key.clone()).or_insert(next)
    }

    fn paper_cell(&self, table: &str, suite: &str, algorithm: &str, row: &str, metric: &str) -> Option<&PaperCell> {
        self.cells.iter().find(|c| {
            c.table == table && c.suite == suite && c.algorithm == algorithm && c.row == row && c.metric == metric
        })
    }

    /// Whether our value of `row` is the best of its column (ties included).
    fn ours_is_best(
        &self,
        layout_rows: &[(String, String)],
        setting: &Setting,
        suite: &str,
        metric: &str,
        row: (&str, &str),
    ) -> bool {
        if !competes(row.0) {
            return false;
        }
        let higher_is_better = METRICS.iter().find(|(m, _)| *m == metric).is_some_and(|(_, h)| *h);
        let value = |alg: &str, r: &str| self.ours(&self.key(setting, suite, alg, r), metric).map(|a| a.mean);
        let Some(mine) = value(row.0, row.1) else { return false };
        layout_rows.iter().filter(|(alg, _)| competes(alg)).filter_map(|(alg, r)| value(alg, r)).all(|other| {
            if higher_is_better {
                mine >= other
            } else {
                mine <= other
            }
        })
    }

    fn markdown_table(&mut self, layout: &TableLayout, setting: &Setting) -> Vec<Block> {
        let mut out =
            vec![Block::Heading(3, format!("Table {}: {}", layout.table, paper::table_caption(&layout.table)))];
        for block in &layout.blocks {
            let mut header = vec![cell(vec![text("Algorithm")]), cell(vec![text("Policy")])];
            for suite in &block.suites {
                for (metric, higher) in METRICS {
                    let arrow = if higher { "↑" } else { "↓" };
                    header.push(cell(vec![text(format!("{} {metric} ({arrow})", paper::suite_label(suite)))]));
                }
            }
            let mut rows = Vec::new();
            for (algorithm, row) in &block.rows {
                let label = paper::row_spec(row).map_or(row.as_str(), |(l, _)| l);
                let mut cells = vec![cell(vec![text(paper::algorithm_label(algorithm))]), cell(vec![text(label)])];
                for suite in &block.suites {
                    if algorithm == "multitask" {
                        cells.push(Cell {
                            content: self.cell_inline(layout, setting, suite, (algorithm, row), "SR"),
                            span: 3,
                        });
                        continue;
                    }
                    for (metric, _) in METRICS {
                        let content = self.cell_inline(layout, setting, suite, (algorithm, row), metric);
                        cells.push(cell(content));
                    }
                }
                rows.push(cells);
            }
            out.push(Block::Table { header, rows });
        }
        out
    }

    fn cell_inline(
        &mut self,
        layout: &TableLayout,
        setting: &Setting,
        suite: &str,
        row: (&str, &str),
        metric: &str,
    ) -> Inline {
        let key = self.key(setting, suite, row.0, row.1);
        let block_rows =
            layout.blocks.iter().find(|b| b.suites.iter().any(|s| s == suite)).map_or(&[][..], |b| &b.rows[..]);
        let mut spans = Vec::new();
        match self.ours(&key, metric).cloned() {
            Some(a) => {
                let s = fmt_mean_std(a.mean, a.std);
                let best = metric != "SR" && self.ours_is_best(block_rows, setting, suite, metric, row);
                spans.push(if best { Span::Bold(s) } else { text(s) });
                let r = self.cite(&key);
                spans.push(text(format!(" [{r}]")));
            }
            None => spans.push(text("not run")),
        }
        if let Some(p) = self.paper_cell(&layout.table, suite, row.0, row.1, metric) {
            let s = fmt_mean_std(p.mean, Some(p.std));
            spans.push(text(" ("));
            spans.push(if p.bold { Span::Bold(s) } else { text(s) });
            spans.push(text(")"));
        }
        spans
    }

    fn latex_table(&mut self, layout: &TableLayout, setting: &Setting) -> String {
        let table = &layout.table;
        let has_algorithm_column = table != "III";
        let mut t = String::new();
        let _ = writeln!(t, "% Generated by `{}` from {}.", self.opts.command, self.opts.results.display());
        let _ = writeln!(t, "% {BENCHMARK}");
        let _ = writeln!(
            t,
            "% Variant `{}`, preset `{}`; NBT uses the {} definition of c_kk.",
            setting.variant,
            setting.preset,
            definition_name(self.opts.nbt)
        );
        let _ = writeln!(t, "% Each cell: ours (paper). Needs \\usepackage{{booktabs,multirow}}. [n] refers to the runs listed in report.md.");
        let _ = writeln!(t, "\\begin{{table*}}[htbp]\n    \\centering");
        let _ = writeln!(t, "    \\caption{{{} --- ours (paper), variant \\texttt{{{}}}, preset \\texttt{{{}}}; simulated LIBERO-like suites, not LIBERO.}}", paper::table_caption(table), tex_escape(&setting.variant), tex_escape(&setting.preset));
        let lead = if has_algorithm_column { "ll" } else { "l" };
        let first = if has_algorithm_column {
            "\\textbf{Algorithm} & \\textbf{Policy Architecture}"
        } else {
            "\\textbf{Methods}"
        };
        let offset = if has_algorithm_column { 2 } else { 1 };
        let _ = writeln!(t, "    \\begin{{tabular}}{{{lead}cccccc}}\n        \\toprule");
        let metric_head: Vec<String> = (0..2)
            .flat_map(|_| {
                METRICS.iter().map(|(m, h)| format!("\\textbf{{{m}($\\{}arrow$)}}", if *h { "up" } else { "down" }))
            })
            .collect();
        let _ = writeln!(t, "        {first} & {} \\\\", metric_head.join(" & "));
        for block in &layout.blocks {
            let _ = writeln!(t, "        \\midrule");
            let suites: Vec<String> = block
                .suites
                .iter()
                .map(|s| format!("\\multicolumn{{3}}{{c}}{{\\textbf{{{}}}}}", paper::suite_label(s)))
                .collect();
            let pad = if has_algorithm_column { "\\multicolumn{2}{c}{}" } else { "" };
            let _ = writeln!(t, "        {pad} & {} \\\\", suites.join(" & "));
            let _ = writeln!(
                t,
                "        \\cmidrule(lr){{{}-{}}} \\cmidrule(lr){{{}-{}}}",
                offset + 1,
                offset + 3,
                offset + 4,
                offset + 6
            );
            let mut previous_algorithm: Option<&str> = None;
            for (algorithm, row) in &block.rows {
                let label = paper::row_spec(row).map_or(row.as_str(), |(l, _)| l);
                let mut line = String::new();
                if has_algorithm_column {
                    if previous_algorithm != Some(algorithm.as_str()) {
                        if previous_algorithm.is_some() {
                            let _ = writeln!(t, "        \\cmidrule(lr){{2-8}}");
                        }
                        let n = block.rows.iter().filter(|(a, _)| a == algorithm).count();
                        let _ = write!(
                            line,
                            "\\multirow{{{n}}}{{*}}{{\\textsc{{{}}}}} ",
                            paper::algorithm_label(algorithm)
                        );
                    }
                    line.push_str("& ");
                }
                let _ = write!(line, "{label}");
                for suite in &block.suites {
                    if algorithm == "multitask" {
                        let _ = write!(
                            line,
                            " & \\multicolumn{{3}}{{r}}{{{}}}",
                            self.latex_cell(layout, setting, suite, (algorithm, row), "SR")
                        );
                        continue;
                    }
                    for (metric, _) in METRICS {
                        let _ =
                            write!(line, " & {}", self.latex_cell(layout, setting, suite, (algorithm, row), metric));
                    }
                }
                let _ = writeln!(t, "        {line} \\\\");
                previous_algorithm = Some(algorithm.as_str());
            }
        }
        let _ = writeln!(t, "        \\bottomrule\n    \\end{{tabular}}\n\\end{{table*}}");
        t
    }

    fn latex_cell(
        &mut self,
        layout: &TableLayout,
        setting: &Setting,
        suite: &str,
        row: (&str, &str),
        metric: &str,
    ) -> String {
        let key = self.key(setting, suite, row.0, row.1);
        let block_rows =
            layout.blocks.iter().find(|b| b.suites.iter().any(|s| s == suite)).map_or(&[][..], |b| &b.rows[..]);
        let ours = match self.ours(&key, metric).cloned() {
            Some(a) => {
                let best = metric != "SR" && self.ours_is_best(block_rows, setting, suite, metric, row);
                let r = self.cite(&key);
                format!("{}\\textsuperscript{{[{r}]}}", latex_mean_std(a.mean, a.std, best))
            }
            None => "not run".to_owned(),
        };
        match self.paper_cell(&layout.table, suite, row.0, row.1, metric) {
            Some(p) => format!("{ours} ({})", latex_mean_std(p.mean, Some(p.std), p.bold)),
            None => ours,
        }
    }

    fn runs_of(&self, setting: &Setting, suite: &str, algorithm: &str) -> Vec<&RunResults> {
        self.runs
            .iter()
            .filter(|r| {
                r.info.variant == setting.variant
                    && r.info.preset == setting.preset
                    && r.info.suite == suite
                    && r.info.algorithm == algorithm
            })
            .collect()
    }

    fn figures(&mut self, setting: &Setting, dir: &Path) -> Result<Vec<(Figure, String)>, ReportError> {
        let mut out = Vec::new();
        let suites: Vec<&str> = SUITES.iter().map(|(id, _)| *id).collect();
        for algorithm in ["sequential", "er", "packnet"] {
            for suite in &suites {
                let runs = self.runs_of(setting, suite, algorithm);
                if runs.is_empty() {
                    continue;
                }
                let plot = sequence_plot(
                    &runs,
                    format!(
                        "{} on {} ({}, {})",
                        paper::algorithm_label(algorithm),
                        paper::suite_label(suite),
                        setting.variant,
                        setting.preset
                    ),
                )?;
                let stem = format!("fig3_{}_{}_{}_{}", setting.variant, setting.preset, algorithm, suite);
                let figure = plots::sequence_figure(dir, &stem, &plot)?;
                let groups: Vec<(String, String)> = policy_groups(&runs).into_keys().collect();
                let refs: Vec<String> = groups
                    .into_iter()
                    .map(|(policy, ablation)| {
                        let key = GroupKey {
                            setting: setting.clone(),
                            suite: suite.to_string(),
                            algorithm: algorithm.into(),
                            policy,
                            ablation,
                        };
                        format!("[{}]", self.cite(&key))
                    })
                    .collect();
                let caption = format!(
                    "Fig. 3 analogue: success on each task (panel) after learning task x of the sequence (x = t-1: zero-shot, before training task t), mean over seeds. Runs {}.",
                    refs.join(" ")
                );
                out.push((figure, caption));
            }
        }
        for algorithm in ["er", "packnet"] {
            if let Some((plot, refs)) = self.bound_plot(setting, algorithm) {
                let stem = format!("fig5_{}_{}_{}", setting.variant, setting.preset, algorithm);
                let figure = plots::bound_figure(dir, &stem, &plot)?;
                let refs: Vec<String> = refs.iter().map(|k| format!("[{}]", self.cite(k))).collect();
                out.push((figure, format!("Fig. 5 analogue: FWT and AUC under {} (narrow bars) against Sequential FWT and Multitask success (wide bars). Runs {}.", paper::algorithm_label(algorithm), refs.join(" "))));
            }
        }
        Ok(out)
    }

    fn bound_plot(&self, setting: &Setting, algorithm: &str) -> Option<(BoundPlot, Vec<GroupKey>)> {
        let in_setting = |a: &&Aggregate| a.variant == setting.variant && a.preset == setting.preset;
        let mut policies: Vec<(String, String)> = self
            .aggregates
            .iter()
            .filter(in_setting)
            .filter(|a| a.algorithm == algorithm)
            .map(|a| (a.policy.clone(), a.ablation.clone()))
            .collect();
        policies.sort();
        policies.dedup();
        if policies.is_empty() {
            return None;
        }
        let suites: Vec<&str> = SUITES
            .iter()
            .map(|(id, _)| *id)
            .filter(|s| self.aggregates.iter().filter(in_setting).any(|a| a.suite == *s && a.algorithm == algorithm))
            .collect();
        let mut refs = Vec::new();
        let mut lookup = |suite: &str, alg: &str, (p, a): &(String, String), metric: &str| {
            let key = GroupKey {
                setting: setting.clone(),
                suite: suite.into(),
                algorithm: alg.into(),
                policy: p.clone(),
                ablation: a.clone(),
            };
            let v = self
                .aggregates
                .iter()
                .filter(in_setting)
                .find(|x| {
                    x.suite == suite
                        && x.algorithm == alg
                        && x.policy == *p
                        && x.ablation == *a
                        && x.metric == metric
                        && x.definition == "paper"
                })
                .map(|x| x.mean);
            if v.is_some() && !refs.contains(&key) {
                refs.push(key);
            }
            v
        };
        let mut values: [Vec<Vec<BoundBar>>; 2] = [Vec::new(), Vec::new()];
        for suite in &suites {
            values[0].push(
                policies
                    .iter()
                    .map(|p| BoundBar {
                        value: lookup(suite, algorithm, p, "FWT"),
                        bound: lookup(suite, "sequential", p, "FWT"),
                    })
                    .collect(),
            );
            values[1].push(
                policies
                    .iter()
                    .map(|p| BoundBar {
                        value: lookup(suite, algorithm, p, "AUC"),
                        bound: lookup(suite, "multitask", p, "SR"),
                    })
                    .collect(),
            );
        }
        let plot = BoundPlot {
            title: format!(
                "FWT / AUC vs upper bounds under {} ({}, {})",
                paper::algorithm_label(algorithm),
                setting.variant,
                setting.preset
            ),
            suites: suites.iter().map(|s| paper::suite_label(s).to_owned()).collect(),
            policies: policies.iter().map(|(p, a)| policy_label(p, a)).collect(),
            values,
        };
        Some((plot, refs))
    }

    fn skill_figures(&mut self, log: &[SkillSelection], dir: &Path) -> Result<Vec<(Figure, String)>, ReportError> {
        let mut stages: Vec<(String, u32)> = log.iter().map(|r| (r.run_id.clone(), r.after_task)).collect();
        stages.sort();
        stages.dedup();
        let mut out = Vec::new();
        for (run_id, after_task) in stages {
            let Some(run) = self.runs.iter().find(|r| r.info.run_id == run_id) else { continue };
            let info = run.info.clone();
            let mut tasks: Vec<u32> =
                log.iter().filter(|r| r.run_id == run_id && r.after_task == after_task).map(|r| r.eval_task).collect();
            tasks.sort_unstable();
            tasks.dedup();
            let panels = tasks
                .iter()
                .map(|&t| (format!("Task {}", t + 1), skill_usage::top_skills(log, &run_id, after_task, t, 10)))
                .collect();
            let plot = SkillPlot {
                title: format!(
                    "Top-10 selected skills after learning task {} ({}, {}, seed {})",
                    after_task + 1,
                    paper::suite_label(&info.suite),
                    paper::algorithm_label(&info.algorithm),
                    info.seed
                ),
                panels,
            };
            let stem = format!("fig4_{}_after{}", sanitize(&run_id), after_task + 1);
            let figure = plots::skill_figure(dir, &stem, &plot)?;
            let key = GroupKey {
                setting: Setting { variant: info.variant, preset: info.preset },
                suite: info.suite,
                algorithm: info.algorithm,
                policy: info.policy,
                ablation: info.ablation,
            };
            let r = self.cite(&key);
            out.push((figure, format!("Fig. 4 analogue: the ten most selected skill vectors per evaluated task, colour = source subset, label = codebook index; from the skill log of run {run_id} [{r}].")));
        }
        Ok(out)
    }

    fn all_metrics(&mut self) -> Vec<Block> {
        let header = [
            "Suite",
            "Algorithm",
            "Policy",
            "Ablation",
            "Variant",
            "Preset",
            "Metric",
            "Definition",
            "Mean ± std",
            "n",
            "Runs",
        ]
        .map(|h| cell(vec![text(h)]))
        .to_vec();
        let aggregates = self.aggregates.clone();
        let rows = aggregates
            .iter()
            .map(|a| {
                let key = GroupKey {
                    setting: Setting { variant: a.variant.clone(), preset: a.preset.clone() },
                    suite: a.suite.clone(),
                    algorithm: a.algorithm.clone(),
                    policy: a.policy.clone(),
                    ablation: a.ablation.clone(),
                };
                let r = self.cite(&key);
                [&a.suite, &a.algorithm, &a.policy, &a.ablation, &a.variant, &a.preset, &a.metric, &a.definition]
                    .iter()
                    .map(|s| cell(vec![text(s.as_str())]))
                    .chain([
                        cell(vec![text(format!(
                            "{:.4} ± {}",
                            a.mean,
                            a.std.map_or("–".into(), |s| format!("{s:.4}"))
                        ))]),
                        cell(vec![text(a.n.to_string())]),
                        cell(vec![text(format!("[{r}]"))]),
                    ])
                    .collect()
            })
            .collect();
        vec![
            Block::Heading(2, "All metrics (mean over seeds, both definitions)".into()),
            Block::Paragraph(vec![text("The polars aggregation of the results table's metric rows: mean, standard deviation (ddof 1) and number of seeds. `paper`: c_kk = max of the training curve; `code`: c_kk re-evaluated after the task (only NBT differs).")]),
            Block::Table { header, rows },
        ]
    }

    fn provenance(&self) -> Vec<Block> {
        let mut by_ref: Vec<(&usize, &GroupKey)> = self.refs.iter().map(|(k, n)| (n, k)).collect();
        by_ref.sort();
        let items = by_ref
            .into_iter()
            .map(|(n, key)| {
                let mut spans = vec![
                    Span::Bold(format!("[{n}]")),
                    text(format!(
                        " {} · {} · {} · variant {} · preset {}: ",
                        paper::suite_label(&key.suite),
                        paper::algorithm_label(&key.algorithm),
                        policy_label(&key.policy, &key.ablation),
                        key.setting.variant,
                        key.setting.preset
                    )),
                ];
                for (i, run) in self.group_runs(key).iter().enumerate() {
                    let info = &run.info;
                    spans.push(text(format!("{}run ", if i > 0 { "; " } else { "" })));
                    spans.push(Span::Code(info.run_id.clone()));
                    spans.push(text(format!(
                        " (seed {}, commit {}, config {}): ",
                        info.seed, info.git_commit, info.config_hash
                    )));
                    spans.push(Span::Code(info.command.clone()));
                }
                spans
            })
            .collect();
        vec![
            Block::Heading(2, "Where each number comes from".into()),
            Block::Paragraph(vec![text("Each reference lists the runs averaged into a number: run id, seed, git commit, hash of the resolved config (print it with "), Span::Code("speci config".into()), text("), and the command that produced the run.")]),
            Block::List(items),
        ]
    }

    fn group_runs(&self, key: &GroupKey) -> Vec<&RunResults> {
        self.runs_of(&key.setting, &key.suite, &key.algorithm)
            .into_iter()
            .filter(|r| r.info.policy == key.policy && r.info.ablation == key.ablation)
            .collect()
    }
}

fn policy_label(policy: &str, ablation: &str) -> String {
    if ablation.is_empty() || ablation == paper::FULL_SPECI {
        policy.to_owned()
    } else {
        format!("{policy} [{ablation}]")
    }
}

fn policy_groups<'a>(runs: &[&'a RunResults]) -> BTreeMap<(String, String), Vec<&'a RunResults>> {
    let mut groups: BTreeMap<(String, String), Vec<&RunResults>> = BTreeMap::new();
    for r in runs {
        groups.entry((r.info.policy.clone(), r.info.ablation.clone())).or_default().push(r);
    }
    groups
}

/// Fig. 3's lines: for each policy, the mean over its seeds of c[x-1][t] (x >= t+1, end of task) and
/// the zero-shot c[t][t][epoch 0] at x = t.
fn sequence_plot(runs: &[&RunResults], title: String) -> Result<SequencePlot, ReportError> {
    let groups = policy_groups(runs);
    let mut n_tasks = 0;
    let mut panels: Vec<Vec<Line>> = Vec::new();
    for (g, ((policy, ablation), members)) in groups.iter().enumerate() {
        // points[task][x] = values over seeds
        let mut points: BTreeMap<(usize, usize), Vec<f64>> = BTreeMap::new();
        for run in members {
            let evals = run.lifelong_evals()?;
            n_tasks = n_tasks.max(evals.n_tasks());
            for t in 0..evals.n_tasks() {
                let zero_shot =
                    run.rates.iter().any(|r| r.stage as usize == t && r.measured == Measured::Curve { epoch: 0 });
                if zero_shot {
                    points.entry((t, t)).or_default().push(evals.curve(t)[0]);
                }
                for q in t..evals.n_tasks() {
                    points.entry((t, q + 1)).or_default().push(evals.after_task(q, t));
                }
            }
        }
        panels.resize(n_tasks, Vec::new());
        for (t, panel) in panels.iter_mut().enumerate() {
            let line: Vec<(f64, f64)> = points
                .range((t, 0)..(t + 1, 0))
                .map(|(&(_, x), v)| (x as f64, v.iter().sum::<f64>() / v.len() as f64))
                .collect();
            if !line.is_empty() {
                panel.push(Line { label: policy_label(policy, ablation), colour: g, points: line });
            }
        }
    }
    Ok(SequencePlot { title, n_tasks, panels })
}

fn sanitize(s: &str) -> String {
    s.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '_' { c } else { '_' }).collect()
}

fn tex_escape(s: &str) -> String {
    s.replace('\\', "\\textbackslash{}").replace('_', "\\_").replace('&', "\\&").replace('%', "\\%").replace('#', "\\#")
}
