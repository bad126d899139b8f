//! The results table: one row per measured success rate and one per derived metric, in polars,
//! persisted as parquet (architecture.md: "the results table and every report aggregation are
//! polars queries").
//!
//! Columns (all rows): `run_id, suite, policy, algorithm, ablation, variant, preset, seed, epochs,
//! eval_every, git_commit, config_hash, command, kind, stage, task, epoch, episodes, successes,
//! metric, definition, value`.
//! * `kind = "curve"`: success on `task` after learning tasks before `stage` and `epoch` epochs of
//!   the task learned at `stage` (c[i][j][e], paper Sec. IV-A "Metrics").
//! * `kind = "end_of_task"`: the fresh evaluation of `task` after stage `stage` ended (`epoch` null;
//!   reference_spec.md §5.5). A Multitask run has one stage, 0, evaluated on every task.
//! * `kind = "post_prune"`: PackNet / TSP, success on the stage's task after `epoch` epochs of
//!   fine-tuning after pruning (kept for the record; no metric reads it).
//! * `kind = "metric"`: `metric` (FWT, NBT, AUC, or SR for Multitask) under `definition` (`paper`:
//!   c_kk = curve max; `code`: c_kk re-evaluated), computed by [`crate::metrics`] when the run is
//!   appended; `stage`, `task`, `epoch`, `episodes`, `successes` null.
//!
//! `value` is `successes / episodes` for measured rows. Writes are atomic: the new table goes to a
//! temporary file in the same directory, is synced, then renamed over the old one
//! ([`crate::util::fs::write_atomic`]), under an exclusive lock on `<file>.lock`; re-appending a
//! run id replaces that run's rows.

use super::ReportError;
use crate::metrics::{self, CKk, LifelongEvals};
use crate::util::fs::{parent_dir, temp_prefix, write_atomic};
use polars::prelude::*;
use std::collections::BTreeMap;
use std::fs::{self, File};
use std::path::{Path, PathBuf};

/// Where `speci` keeps results unless told otherwise (ignored by git).
pub const DEFAULT_RESULTS_PATH: &str = "results/results.parquet";

/// What identifies a run and how to reproduce it; repeated on every row of the run.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub struct RunInfo {
    pub run_id: String,
    /// Suite id, e.g. `libero_object` (see [`super::paper::SUITES`]).
    pub suite: String,
    /// Policy id: `speci`, `resnet_t`, `resnet_rnn`, `vit_t`.
    pub policy: String,
    /// Lifelong algorithm id: `sequential`, `er`, `packnet`, `multitask`.
    pub algorithm: String,
    /// Enabled SPECI modules (Table III), from [`ablation_label`]; empty for other policies.
    pub ablation: String,
    /// Model variant: `paper` or `official`.
    pub variant: String,
    /// Size preset: `tiny`, `quick`, `paper`.
    pub preset: String,
    pub seed: u64,
    /// Training epochs per task and the evaluation interval; the grid has epochs/eval_every + 1 points.
    pub epochs: u32,
    pub eval_every: u32,
    pub git_commit: String,
    /// Hash of the resolved configuration (`speci config` prints it in full).
    pub config_hash: String,
    /// The command line that produced the run.
    pub command: String,
}

/// When a success rate was measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Measured {
    /// During training of the task learned at this stage, after `epoch` epochs.
    Curve { epoch: u32 },
    /// After the stage ended (best checkpoint reloaded, `end_task` done).
    EndOfTask,
    /// PackNet / TSP: during the fine-tuning after pruning, after `epoch` epochs of it (not used
    /// by the metrics, §4.3).
    PostPrune { epoch: u32 },
}

/// One measured success rate: `successes` out of `episodes` rollouts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct SuccessRate {
    pub stage: u32,
    pub task: u32,
    pub measured: Measured,
    pub episodes: u32,
    pub successes: u32,
}

/// Everything one run measured.
#[derive(Debug, Clone, PartialEq)]
pub struct RunResults {
    pub info: RunInfo,
    pub rates: Vec<SuccessRate>,
}

/// A derived metric of one run, as stored in the table.
#[derive(Debug, Clone, PartialEq)]
pub struct MetricValue {
    pub metric: &'static str,
    pub definition: &'static str,
    pub value: f64,
}

/// Mean, standard deviation (ddof 1, none for a single seed) and count over seeds of one metric.
#[derive(Debug, Clone, PartialEq)]
pub struct Aggregate {
    pub suite: String,
    pub algorithm: String,
    pub policy: String,
    pub ablation: String,
    pub variant: String,
    pub preset: String,
    pub metric: String,
    pub definition: String,
    pub mean: f64,
    pub std: Option<f64>,
    pub n: u32,
}

/// The canonical `ablation` label: enabled modules joined by `+`, or `none`.
pub fn ablation_label(ablation: &crate::config::Ablation) -> String {
    let enabled: Vec<&str> =
        [(ablation.hier, "hier"), (ablation.codebook, "codebook"), (ablation.mode_approx, "mode_approx")]
            .into_iter()
            .filter_map(|(on, name)| on.then_some(name))
            .collect();
    if enabled.is_empty() {
        "none".to_owned()
    } else {
        enabled.join("+")
    }
}

/// The definitions a metric row can carry, with the c_kk each one uses.
pub const DEFINITIONS: [(&str, CKk); 2] = [("paper", CKk::CurveMax), ("code", CKk::Reevaluated)];

/// The `definition` column's name for a c_kk choice.
pub fn definition_name(c_kk: CKk) -> &'static str {
    match c_kk {
        CKk::CurveMax => "paper",
        CKk::Reevaluated => "code",
    }
}

impl RunResults {
    fn grid_len(&self) -> Result<usize, ReportError> {
        let RunInfo { epochs, eval_every, .. } = self.info;
        if eval_every == 0 || epochs % eval_every != 0 {
            return Err(self.invalid(format!("epochs {epochs} / eval_every {eval_every}: expected a positive divisor")));
        }
        Ok((epochs / eval_every) as usize + 1)
    }

    fn invalid(&self, message: String) -> ReportError {
        ReportError::InvalidRun { run_id: self.info.run_id.clone(), message }
    }

    fn rate(&self, r: &SuccessRate) -> Result<f64, ReportError> {
        if r.episodes == 0 || r.successes > r.episodes {
            return Err(self.invalid(format!(
                "stage {} task {}: {} successes of {} episodes",
                r.stage, r.task, r.successes, r.episodes
            )));
        }
        Ok(f64::from(r.successes) / f64::from(r.episodes))
    }

    /// The success rates as [`LifelongEvals`]: stage i's curve is that of the task learned at stage
    /// i (the task its curve rows name), and task ids map to positions by that order.
    pub fn lifelong_evals(&self) -> Result<LifelongEvals, ReportError> {
        let grid_len = self.grid_len()?;
        let eval_every = self.info.eval_every;
        let mut curves: BTreeMap<u32, (u32, BTreeMap<u32, f64>)> = BTreeMap::new();
        let mut ends: BTreeMap<(u32, u32), f64> = BTreeMap::new();
        for r in &self.rates {
            let value = self.rate(r)?;
            match r.measured {
                Measured::Curve { epoch } => {
                    let (task, points) = curves.entry(r.stage).or_insert((r.task, BTreeMap::new()));
                    if *task != r.task {
                        return Err(self.invalid(format!("stage {}: curves of tasks {} and {}", r.stage, task, r.task)));
                    }
                    if epoch % eval_every != 0 || points.insert(epoch / eval_every, value).is_some() {
                        return Err(self.invalid(format!("stage {} epoch {epoch}: off the grid or repeated", r.stage)));
                    }
                }
                Measured::EndOfTask => {
                    if ends.insert((r.stage, r.task), value).is_some() {
                        return Err(self.invalid(format!("stage {} task {}: two end-of-task rows", r.stage, r.task)));
                    }
                }
                Measured::PostPrune { .. } => {}
            }
        }
        let n_stages = curves.len() as u32;
        if curves.keys().copied().ne(0..n_stages) {
            return Err(
                self.invalid(format!("curve stages {:?}: expected 0..{n_stages}", curves.keys().collect::<Vec<_>>()))
            );
        }
        let order: Vec<u32> = curves.values().map(|(task, _)| *task).collect();
        let mut curve_values = Vec::with_capacity(order.len());
        for (stage, (_, points)) in &curves {
            if points.keys().copied().ne(0..points.len() as u32) {
                return Err(self.invalid(format!("stage {stage}: curve has gaps on the grid")));
            }
            curve_values.push(points.values().copied().collect());
        }
        let mut after_task = Vec::with_capacity(order.len());
        for stage in 0..n_stages {
            let row = order[..=stage as usize]
                .iter()
                .map(|task| {
                    ends.get(&(stage, *task))
                        .copied()
                        .ok_or_else(|| self.invalid(format!("stage {stage}: no end-of-task evaluation of task {task}")))
                })
                .collect::<Result<Vec<f64>, _>>()?;
            after_task.push(row);
        }
        LifelongEvals::new(grid_len, curve_values, after_task)
            .map_err(|source| ReportError::Metrics { run_id: self.info.run_id.clone(), source })
    }

    /// The metrics stored with the run: FWT, NBT, AUC under both definitions, or SR for Multitask.
    pub fn derived_metrics(&self) -> Result<Vec<MetricValue>, ReportError> {
        if self.info.algorithm == "multitask" {
            let rates = self
                .rates
                .iter()
                .filter(|r| r.measured == Measured::EndOfTask)
                .map(|r| self.rate(r))
                .collect::<Result<Vec<f64>, _>>()?;
            let sr = metrics::average_success(&rates)
                .map_err(|source| ReportError::Metrics { run_id: self.info.run_id.clone(), source })?;
            return Ok(DEFINITIONS
                .iter()
                .map(|(def, _)| MetricValue { metric: "SR", definition: def, value: sr })
                .collect());
        }
        let evals = self.lifelong_evals()?;
        let mut out = Vec::with_capacity(6);
        for (definition, c_kk) in DEFINITIONS {
            let m = evals.metrics(c_kk);
            for (metric, value) in [("FWT", m.fwt), ("NBT", m.nbt), ("AUC", m.auc)] {
                out.push(MetricValue { metric, definition, value });
            }
        }
        Ok(out)
    }
}

/// One table row before it becomes columns.
struct Row<'a> {
    info: &'a RunInfo,
    kind: &'static str,
    rate: Option<SuccessRate>,
    metric: Option<&'static str>,
    definition: Option<&'static str>,
    value: f64,
}

const STR_COLUMNS: [&str; 11] = [
    "run_id",
    "suite",
    "policy",
    "algorithm",
    "ablation",
    "variant",
    "preset",
    "git_commit",
    "config_hash",
    "command",
    "kind",
];
const U32_COLUMNS: [&str; 7] = ["epochs", "eval_every", "stage", "task", "epoch", "episodes", "successes"];

/// The results table (a polars `DataFrame` with the columns of the module doc).
#[derive(Debug, Clone)]
pub struct ResultsTable {
    df: DataFrame,
}

impl ResultsTable {
    /// A table of the given runs, with their derived metrics computed now.
    pub fn from_runs(runs: &[RunResults]) -> Result<Self, ReportError> {
        let mut ids = std::collections::BTreeSet::new();
        if let Some(dup) = runs.iter().find(|r| !ids.insert(r.info.run_id.as_str())) {
            return Err(dup.invalid("the run id appears twice in one table".into()));
        }
        let mut rows = Vec::new();
        let mut metric_values = Vec::new();
        for run in runs {
            metric_values.push(run.derived_metrics()?);
        }
        for (run, derived) in runs.iter().zip(&metric_values) {
            for r in &run.rates {
                let kind = match r.measured {
                    Measured::Curve { .. } => "curve",
                    Measured::EndOfTask => "end_of_task",
                    Measured::PostPrune { .. } => "post_prune",
                };
                let value = run.rate(r)?;
                rows.push(Row { info: &run.info, kind, rate: Some(*r), metric: None, definition: None, value });
            }
            for m in derived {
                rows.push(Row {
                    info: &run.info,
                    kind: "metric",
                    rate: None,
                    metric: Some(m.metric),
                    definition: Some(m.definition),
                    value: m.value,
                });
            }
        }
        Ok(ResultsTable {
            df: rows_to_frame(&rows)
                .map_err(|source| ReportError::Polars { context: "building the table".into(), source })?,
        })
    }

    /// An empty table with the full schema.
    pub fn empty() -> Self {
        ResultsTable { df: rows_to_frame(&[]).expect("an empty frame of fixed columns always builds") }
    }

    pub fn frame(&self) -> &DataFrame {
        &self.df
    }

    pub fn height(&self) -> usize {
        self.df.height()
    }

    /// Reads a table written by [`ResultsTable::append`], checking every column and its type.
    pub fn read(path: &Path) -> Result<Self, ReportError> {
        if path.is_dir() {
            return Err(ReportError::IsDirectory(path.to_owned()));
        }
        let file = File::open(path).map_err(|source| ReportError::Io { path: path.to_owned(), source })?;
        let expected = rows_to_frame(&[]).expect("fixed columns");
        let names: Vec<String> = expected.get_column_names().iter().map(|n| n.to_string()).collect();
        let mut reader = ParquetReader::new(file);
        // Names first, from the footer alone: a parquet file of another schema (a dataset's
        // episodes, say) may hold column types the full read cannot even decode.
        let schema = reader
            .schema()
            .map_err(|source| ReportError::Polars { context: format!("reading {}", path.display()), source })?;
        let missing: Vec<String> = names.iter().filter(|n| schema.get(n.as_str()).is_none()).cloned().collect();
        if !missing.is_empty() {
            return Err(ReportError::NotResults { path: path.to_owned(), missing });
        }
        let df = reader
            .with_columns(Some(names))
            .finish()
            .map_err(|source| ReportError::Polars { context: format!("reading {}", path.display()), source })?;
        for field in expected.schema().iter_fields() {
            let found = df.schema().get(field.name()).cloned();
            if found.as_ref() != Some(field.dtype()) {
                return Err(ReportError::Schema {
                    path: path.to_owned(),
                    column: field.name().to_string(),
                    expected: field.dtype().to_string(),
                    found: found.map_or("no such column".to_owned(), |d| d.to_string()),
                });
            }
        }
        let df = df.select(expected.get_column_names().into_iter().cloned()).map_err(|source| ReportError::Polars {
            context: format!("selecting columns of {}", path.display()),
            source,
        })?;
        Ok(ResultsTable { df })
    }

    /// Reads `path` if it exists, else an empty table.
    pub fn read_or_empty(path: &Path) -> Result<Self, ReportError> {
        if path.exists() {
            Self::read(path)
        } else {
            Ok(Self::empty())
        }
    }

    /// Adds `runs` to the table at `path` (created if missing), replacing earlier rows of the same
    /// run ids. Atomic: readers see the old table or the new one, never a partial file.
    pub fn append(path: &Path, runs: &[RunResults]) -> Result<Self, ReportError> {
        let new = ResultsTable::from_runs(runs)?;
        let dir = parent_dir(path);
        fs::create_dir_all(&dir).map_err(|source| ReportError::Io { path: dir.clone(), source })?;
        let _lock = lock_exclusive(path)?;
        remove_stale_temporaries(path)?;
        let old = Self::read_or_empty(path)?;
        let ids: Vec<&str> = runs.iter().map(|r| r.info.run_id.as_str()).collect();
        let merged = old
            .without_runs(&ids)?
            .df
            .vstack(&new.df)
            .map_err(|source| ReportError::Polars { context: "appending rows".into(), source })?;
        write_parquet(path, merged.clone())?;
        Ok(ResultsTable { df: merged })
    }

    /// The table without the rows of the given run ids.
    pub fn without_runs(&self, run_ids: &[&str]) -> Result<Self, ReportError> {
        let ids = self.str_column("run_id")?;
        let keep: BooleanChunked =
            (0..ids.len()).map(|i| Some(!ids.get(i).is_some_and(|id| run_ids.contains(&id)))).collect();
        let df = self
            .df
            .filter(&keep)
            .map_err(|source| ReportError::Polars { context: "dropping replaced runs".into(), source })?;
        Ok(ResultsTable { df })
    }

    fn str_column(&self, name: &str) -> Result<&StringChunked, ReportError> {
        self.df
            .column(name)
            .and_then(|c| c.str())
            .map_err(|source| ReportError::Polars { context: format!("column `{name}`"), source })
    }

    fn u32_column(&self, name: &str) -> Result<&UInt32Chunked, ReportError> {
        self.df
            .column(name)
            .and_then(|c| c.u32())
            .map_err(|source| ReportError::Polars { context: format!("column `{name}`"), source })
    }

    /// Every run with its measured success rates, sorted by run id (rows in stored order).
    pub fn runs(&self) -> Result<Vec<RunResults>, ReportError> {
        let s = |name| self.str_column(name);
        let (run_id, suite, policy, algorithm, ablation) =
            (s("run_id")?, s("suite")?, s("policy")?, s("algorithm")?, s("ablation")?);
        let (variant, preset, git_commit, config_hash, command, kind) =
            (s("variant")?, s("preset")?, s("git_commit")?, s("config_hash")?, s("command")?, s("kind")?);
        let u = |name| self.u32_column(name);
        let (epochs, eval_every, stage, task, epoch, episodes, successes) =
            (u("epochs")?, u("eval_every")?, u("stage")?, u("task")?, u("epoch")?, u("episodes")?, u("successes")?);
        let seed = self
            .df
            .column("seed")
            .and_then(|c| c.u64())
            .map_err(|source| ReportError::Polars { context: "column `seed`".into(), source })?;
        let text = |c: &StringChunked, i: usize| c.get(i).unwrap_or_default().to_owned();
        let mut runs: BTreeMap<String, RunResults> = BTreeMap::new();
        for i in 0..self.df.height() {
            let id = text(run_id, i);
            let run = runs.entry(id.clone()).or_insert_with(|| RunResults {
                info: RunInfo {
                    run_id: id,
                    suite: text(suite, i),
                    policy: text(policy, i),
                    algorithm: text(algorithm, i),
                    ablation: text(ablation, i),
                    variant: text(variant, i),
                    preset: text(preset, i),
                    seed: seed.get(i).unwrap_or_default(),
                    epochs: epochs.get(i).unwrap_or_default(),
                    eval_every: eval_every.get(i).unwrap_or_default(),
                    git_commit: text(git_commit, i),
                    config_hash: text(config_hash, i),
                    command: text(command, i),
                },
                rates: Vec::new(),
            });
            let measured = match kind.get(i) {
                Some("curve") => Measured::Curve { epoch: epoch.get(i).unwrap_or_default() },
                Some("end_of_task") => Measured::EndOfTask,
                Some("post_prune") => Measured::PostPrune { epoch: epoch.get(i).unwrap_or_default() },
                _ => continue,
            };
            run.rates.push(SuccessRate {
                stage: stage.get(i).unwrap_or_default(),
                task: task.get(i).unwrap_or_default(),
                measured,
                episodes: episodes.get(i).unwrap_or_default(),
                successes: successes.get(i).unwrap_or_default(),
            });
        }
        Ok(runs.into_values().collect())
    }

    /// The stored metric rows of one run.
    pub fn metrics_of(&self, run_id: &str) -> Result<Vec<(String, String, f64)>, ReportError> {
        let metric_rows = self
            .df
            .clone()
            .lazy()
            .filter(col("kind").eq(lit("metric")).and(col("run_id").eq(lit(run_id))))
            .select([col("metric"), col("definition"), col("value")])
            .collect()
            .map_err(|source| ReportError::Polars { context: format!("metrics of run {run_id}"), source })?;
        let table = ResultsTable { df: metric_rows };
        let (metric, definition) = (table.str_column("metric")?, table.str_column("definition")?);
        let value = table
            .df
            .column("value")
            .and_then(|c| c.f64())
            .map_err(|source| ReportError::Polars { context: "column `value`".into(), source })?;
        Ok((0..table.df.height())
            .map(|i| {
                (
                    metric.get(i).unwrap_or_default().to_owned(),
                    definition.get(i).unwrap_or_default().to_owned(),
                    value.get(i).unwrap_or(f64::NAN),
                )
            })
            .collect())
    }

    /// Mean +- std (ddof 1) and n over seeds of every metric, one row per suite, algorithm, policy,
    /// ablation, variant, preset, metric and definition, sorted by those keys.
    pub fn aggregate_frame(&self) -> Result<DataFrame, ReportError> {
        let keys = ["suite", "algorithm", "policy", "ablation", "variant", "preset", "metric", "definition"];
        self.df
            .clone()
            .lazy()
            .filter(col("kind").eq(lit("metric")))
            .group_by(keys.map(col))
            .agg([
                col("value").mean().alias("mean"),
                col("value").std(1).alias("std"),
                col("value").count().cast(DataType::UInt32).alias("n"),
            ])
            .sort(keys, SortMultipleOptions::default())
            .collect()
            .map_err(|source| ReportError::Polars { context: "aggregating over seeds".into(), source })
    }

    /// [`ResultsTable::aggregate_frame`] as structs.
    pub fn aggregate(&self) -> Result<Vec<Aggregate>, ReportError> {
        let agg = ResultsTable { df: self.aggregate_frame()? };
        let s = |name| agg.str_column(name);
        let (suite, algorithm, policy, ablation, variant, preset, metric, definition) = (
            s("suite")?,
            s("algorithm")?,
            s("policy")?,
            s("ablation")?,
            s("variant")?,
            s("preset")?,
            s("metric")?,
            s("definition")?,
        );
        let f = |name: &str| {
            agg.df
                .column(name)
                .and_then(|c| c.f64())
                .map_err(|source| ReportError::Polars { context: format!("column `{name}`"), source })
        };
        let (mean, std) = (f("mean")?, f("std")?);
        let n = agg.u32_column("n")?;
        let text = |c: &StringChunked, i: usize| c.get(i).unwrap_or_default().to_owned();
        Ok((0..agg.df.height())
            .map(|i| Aggregate {
                suite: text(suite, i),
                algorithm: text(algorithm, i),
                policy: text(policy, i),
                ablation: text(ablation, i),
                variant: text(variant, i),
                preset: text(preset, i),
                metric: text(metric, i),
                definition: text(definition, i),
                mean: mean.get(i).unwrap_or(f64::NAN),
                std: std.get(i),
                n: n.get(i).unwrap_or_default(),
            })
            .collect())
    }
}

fn rows_to_frame(rows: &[Row]) -> PolarsResult<DataFrame> {
    let info_str = |name: &str, r: &Row| -> String {
        let i = r.info;
        let value = match name {
            "run_id" => i.run_id.as_str(),
            "suite" => i.suite.as_str(),
            "policy" => i.policy.as_str(),
            "algorithm" => i.algorithm.as_str(),
            "ablation" => i.ablation.as_str(),
            "variant" => i.variant.as_str(),
            "preset" => i.preset.as_str(),
            "git_commit" => i.git_commit.as_str(),
            "config_hash" => i.config_hash.as_str(),
            "command" => i.command.as_str(),
            _ => r.kind,
        };
        value.to_owned()
    };
    let info_u32 = |name: &str, r: &Row| -> Option<u32> {
        let rate = r.rate.as_ref();
        match name {
            "epochs" => Some(r.info.epochs),
            "eval_every" => Some(r.info.eval_every),
            "stage" => rate.map(|x| x.stage),
            "task" => rate.map(|x| x.task),
            "epoch" => rate.and_then(|x| match x.measured {
                Measured::Curve { epoch } | Measured::PostPrune { epoch } => Some(epoch),
                Measured::EndOfTask => None,
            }),
            "episodes" => rate.map(|x| x.episodes),
            _ => rate.map(|x| x.successes),
        }
    };
    let mut columns: Vec<Column> = Vec::new();
    for name in STR_COLUMNS {
        columns.push(Column::new(name.into(), rows.iter().map(|r| info_str(name, r)).collect::<Vec<String>>()));
    }
    columns.push(Column::new("seed".into(), rows.iter().map(|r| r.info.seed).collect::<Vec<u64>>()));
    for name in U32_COLUMNS {
        columns.push(Column::new(name.into(), rows.iter().map(|r| info_u32(name, r)).collect::<Vec<Option<u32>>>()));
    }
    columns.push(Column::new("metric".into(), rows.iter().map(|r| r.metric).collect::<Vec<Option<&str>>>()));
    columns.push(Column::new("definition".into(), rows.iter().map(|r| r.definition).collect::<Vec<Option<&str>>>()));
    columns.push(Column::new("value".into(), rows.iter().map(|r| r.value).collect::<Vec<f64>>()));
    DataFrame::new(rows.len(), columns)
}

/// Holds `<path>.lock` exclusively until dropped, so concurrent appenders do not lose rows.
fn lock_exclusive(path: &Path) -> Result<File, ReportError> {
    let mut lock_path = path.as_os_str().to_owned();
    lock_path.push(".lock");
    let lock_path = PathBuf::from(lock_path);
    let io = |source| ReportError::Io { path: lock_path.clone(), source };
    let file = File::options().create(true).truncate(false).write(true).open(&lock_path).map_err(io)?;
    file.lock().map_err(io)?;
    Ok(file)
}

/// Temporaries left by a writer that crashed before its rename. Called under the lock, so no live
/// writer owns them.
fn remove_stale_temporaries(path: &Path) -> Result<(), ReportError> {
    let dir = parent_dir(path);
    let prefix = temp_prefix(path);
    let entries = fs::read_dir(&dir).map_err(|source| ReportError::Io { path: dir.clone(), source })?;
    for entry in entries.flatten() {
        if entry.file_name().to_string_lossy().starts_with(&prefix) {
            let stale = entry.path();
            fs::remove_file(&stale).map_err(|source| ReportError::Io { path: stale, source })?;
        }
    }
    Ok(())
}

/// The table as parquet, written with [`crate::util::fs::write_atomic`].
fn write_parquet(path: &Path, mut df: DataFrame) -> Result<(), ReportError> {
    let mut bytes = Vec::new();
    ParquetWriter::new(&mut bytes)
        .finish(&mut df)
        .map_err(|source| ReportError::Polars { context: format!("writing {}", path.display()), source })?;
    write_atomic(path, bytes).map_err(|source| ReportError::Io { path: path.to_owned(), source })
}
