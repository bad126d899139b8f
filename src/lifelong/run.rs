//! Runs that survive anything: a run directory holds the resolved configuration (`run.json`),
//! one checkpoint (`checkpoint.safetensors`: the weights, the phase's best weights, the
//! optimiser, the algorithm's state and the loop's progress in its metadata, written atomically
//! at every epoch boundary), and once finished the results (`results.parquet`, a shard of the
//! results table), every episode (`episodes.jsonl`), every epoch (`epochs.csv`) and the
//! learning curves (`curves.png`, `curves.svg`).
//!
//! `--resume` continues from the checkpoint; since every draw is seeded by the position in the
//! run, a run killed at any point and resumed ends with bit-identical results. A resume with
//! another configuration is refused, naming the fields that differ.

use super::algorithms::{new_algorithm, AlgoKind, AlgoState, Context};
use super::demos::{cache_dir, dataset_dir, ensure_dataset, load_suite, SuiteData};
use super::eval::Evaluator;
use super::learner::new_learner;
use super::protocol::Protocol;
use super::trainer::{stage_plan, Progress, RunLog, Trainer};
use super::LifelongError;
use crate::config::{Ablation, ResolvedConfig};
use crate::model::state::{HostData, HostTensor, StateDict};
use crate::report::table::{ablation_label, Measured, ResultsTable, RunInfo, RunResults, SuccessRate};
use crate::sim::suites::{LiberoFiles, SuiteId, Task};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Version of the run directory's files.
pub const RUN_FORMAT: &str = "speci-run-1";

/// What a run is: everything that decides its results. Recorded in `run.json`; a resume must
/// ask for the same.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunSpec {
    pub suite: String,
    pub algo: AlgoKind,
    pub ablation: Ablation,
    /// Positions in the suite's task order, trained in this order (default: all ten).
    pub tasks: Vec<usize>,
    pub seed: u64,
    pub protocol: Protocol,
    pub config: ResolvedConfig,
}

/// `run.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub format: String,
    pub run_id: String,
    pub spec: RunSpec,
    pub git_commit: String,
    pub command: String,
}

impl RunSpec {
    /// The run's stable id: suite, policy, algorithm, variant, ablation, protocol, seed (and
    /// the tasks when not the whole suite).
    pub fn run_id(&self) -> String {
        let c = &self.config;
        let ablation = if c.policy == "speci" { ablation_label(&self.ablation) } else { "-".into() };
        let mut id = format!(
            "{}-{}-{}-{}-{}-{}-s{}",
            self.suite,
            c.policy,
            self.algo.name(),
            c.variant,
            ablation,
            self.protocol.protocol,
            self.seed
        );
        if self.tasks != (0..10).collect::<Vec<_>>() {
            id.push_str(&format!("-t{}", self.tasks.iter().map(|t| t.to_string()).collect::<Vec<_>>().join(".")));
        }
        id
    }

    /// sha256 of the resolved config and protocol (the results table's `config_hash`).
    pub fn config_hash(&self) -> String {
        use sha2::Digest;
        let text = serde_json::to_string(&(&self.config, &self.protocol, &self.tasks)).expect("serialisable");
        let digest = sha2::Sha256::digest(text.as_bytes());
        digest.iter().take(8).map(|b| format!("{b:02x}")).collect()
    }
}

/// Fields where two JSON values differ, as dotted paths.
pub fn differing_fields(a: &serde_json::Value, b: &serde_json::Value, path: &str, out: &mut Vec<String>) {
    use serde_json::Value::Object;
    match (a, b) {
        (Object(x), Object(y)) => {
            let keys: std::collections::BTreeSet<&String> = x.keys().chain(y.keys()).collect();
            for k in keys {
                let p = if path.is_empty() { k.clone() } else { format!("{path}.{k}") };
                match (x.get(k), y.get(k)) {
                    (Some(u), Some(v)) => differing_fields(u, v, &p, out),
                    _ => out.push(p),
                }
            }
        }
        _ if a != b => out.push(format!("{path} ({a} -> {b})")),
        _ => {}
    }
}

/// The git commit of the source tree (with `-dirty` when it has changes), or `unknown`.
pub fn git_commit() -> String {
    let dir = env!("CARGO_MANIFEST_DIR");
    let run = |args: &[&str]| {
        std::process::Command::new("git").args(args).current_dir(dir).output().ok().filter(|o| o.status.success())
    };
    let Some(head) = run(&["rev-parse", "HEAD"]) else { return "unknown".into() };
    let mut commit = String::from_utf8_lossy(&head.stdout).trim().to_owned();
    if run(&["status", "--porcelain", "--untracked-files=no"]).is_some_and(|o| !o.stdout.is_empty()) {
        commit.push_str("-dirty");
    }
    commit
}

/// The suite's tasks at `positions`, checked.
pub fn suite_tasks(suite: &str, positions: &[usize]) -> Result<Vec<Task>, LifelongError> {
    let id: SuiteId = suite.parse().map_err(|e: crate::sim::suites::TaskError| LifelongError::Config(e.to_string()))?;
    let files = LiberoFiles::locate().map_err(|e| LifelongError::Config(e.to_string()))?;
    let all = files.load_suite(id).map_err(|e| LifelongError::Config(e.to_string()))?;
    positions
        .iter()
        .map(|&p| {
            all.get(p)
                .cloned()
                .ok_or_else(|| LifelongError::Config(format!("--tasks {p}: {suite} has tasks 0-{}", all.len() - 1)))
        })
        .collect()
}

/// What `train` returns.
#[derive(Debug, Clone)]
pub struct RunSummary {
    pub dir: PathBuf,
    pub run_id: String,
    pub results: RunResults,
    pub log: RunLog,
}

/// Options that do not change results.
#[derive(Debug, Clone, Default)]
pub struct TrainOptions {
    pub resume: bool,
    /// Also append the results to this table.
    pub results: Option<PathBuf>,
    /// Stop (as if killed) after this many epoch boundaries of this invocation (tests).
    pub max_boundaries: Option<usize>,
    /// The command line, for the manifest and the results rows.
    pub command: String,
    /// Hide progress bars.
    pub quiet: bool,
}

/// Train and evaluate `spec` in `dir` (created), or continue it with `opts.resume`.
pub fn train(spec: RunSpec, dir: &Path, opts: &TrainOptions) -> Result<Option<RunSummary>, LifelongError> {
    let tasks = suite_tasks(&spec.suite, &spec.tasks)?;
    let manifest_path = dir.join("run.json");
    let manifest = prepare_dir(&spec, dir, &manifest_path, opts)?;
    let t0 = Instant::now();
    let data = load_data(&spec, &tasks)?;
    let data_s = t0.elapsed().as_secs_f64();
    let mut trainer = build_trainer(&spec, &data, opts)?;
    let ckpt = dir.join("checkpoint.safetensors");
    if ckpt.exists() {
        restore(&mut trainer, &ckpt)?;
        tracing::info!(dir = %dir.display(), stage = trainer.progress.stage, epoch = trainer.progress.epoch, "resumed");
    }
    trainer.progress.log.timing.data_s += data_s;
    let mut boundaries = 0;
    while !trainer.progress.finished {
        if opts.max_boundaries.is_some_and(|m| boundaries >= m) {
            return Ok(None);
        }
        let stage = trainer.progress.stage;
        trainer.step()?;
        save(&trainer, &ckpt)?;
        boundaries += 1;
        if trainer.progress.stage != stage {
            write_curves(dir, &manifest.run_id, &trainer.progress.log);
        }
    }
    trainer.progress_bar.finish_and_clear();
    finish(dir, &manifest, &trainer.progress.log, opts).map(Some)
}

fn prepare_dir(
    spec: &RunSpec,
    dir: &Path,
    manifest_path: &Path,
    opts: &TrainOptions,
) -> Result<Manifest, LifelongError> {
    let fresh = Manifest {
        format: RUN_FORMAT.into(),
        run_id: spec.run_id(),
        spec: spec.clone(),
        git_commit: git_commit(),
        command: opts.command.clone(),
    };
    if manifest_path.exists() {
        if !opts.resume {
            return Err(LifelongError::Resume {
                dir: dir.to_owned(),
                message: "a run is already here; pass --resume to continue it, or choose another --out".into(),
            });
        }
        let text = std::fs::read_to_string(manifest_path).map_err(|e| LifelongError::io(manifest_path, e))?;
        let old: Manifest = serde_json::from_str(&text)
            .map_err(|e| LifelongError::Resume { dir: dir.to_owned(), message: format!("run.json: {e}") })?;
        let (a, b) = (serde_json::to_value(&old.spec).expect("json"), serde_json::to_value(spec).expect("json"));
        let mut fields = Vec::new();
        differing_fields(&a, &b, "", &mut fields);
        if !fields.is_empty() {
            return Err(LifelongError::Resume {
                dir: dir.to_owned(),
                message: format!(
                    "the run was started with another configuration; differing fields: {}",
                    fields.join(", ")
                ),
            });
        }
        return Ok(old);
    }
    std::fs::create_dir_all(dir).map_err(|e| LifelongError::io(dir, e))?;
    let text = serde_json::to_string_pretty(&fresh).expect("json");
    crate::util::fs::write_atomic(manifest_path, text).map_err(|e| LifelongError::io(manifest_path, e))?;
    Ok(fresh)
}

fn load_data(spec: &RunSpec, tasks: &[Task]) -> Result<SuiteData, LifelongError> {
    let text = spec.config.switches.instruction_text;
    let image = spec.config.size.image_size;
    let all = suite_tasks(&spec.suite, &(0..10).collect::<Vec<_>>())?;
    let dir = dataset_dir(&cache_dir(), &spec.suite, &spec.protocol, image, text);
    ensure_dataset(&dir, &all, &spec.protocol, image, text)?;
    let data = load_suite(&dir, tasks, text, image, &crate::model::text::default_cache_path())?;
    let width = data.tasks.first().map_or(spec.config.size.text_dim, |t| t.embedding.len());
    if width != spec.config.size.text_dim {
        return Err(LifelongError::Config(format!(
            "model size `{}`: text_dim = {} but the frozen text encoder's instruction embeddings have {width} \
             dimensions (a size with random embeddings, such as `tiny`, cannot train on a suite)",
            spec.config.size.size, spec.config.size.text_dim
        )));
    }
    Ok(data)
}

fn build_trainer<'a>(
    spec: &'a RunSpec,
    data: &'a SuiteData,
    opts: &TrainOptions,
) -> Result<Trainer<'a>, LifelongError> {
    let learner = new_learner(&spec.config, spec.seed, &burn::tensor::Device::flex())?;
    let algorithm = new_algorithm(spec.algo, learner.as_ref(), &spec.protocol);
    let evaluator = Evaluator::new(&spec.protocol.eval, spec.config.size.image_size)?;
    let bar = if opts.quiet { indicatif::ProgressBar::hidden() } else { indicatif::ProgressBar::new(0) };
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{msg} [{bar:30}] {pos}/{len} batches [{elapsed_precise} < {eta_precise}]",
        )
        .expect("static template")
        .progress_chars("=> "),
    );
    Ok(Trainer {
        protocol: &spec.protocol,
        data,
        algo: spec.algo,
        seed: spec.seed,
        stages: stage_plan(spec.algo, data.tasks.len()),
        learner,
        algorithm,
        scorer: super::trainer::Scorer::Simulator(evaluator),
        optimizer: None,
        best_state: None,
        progress: Progress::new(),
        progress_bar: bar,
        window_log: None,
    })
}

/// Tensors under `prefix.` of `dict`, prefix removed.
fn section(dict: &StateDict, prefix: &str) -> StateDict {
    dict.strip_prefix(&format!("{prefix}."))
}

fn put(out: &mut BTreeMap<String, HostTensor>, prefix: &str, dict: StateDict) {
    out.extend(dict.tensors.into_iter().map(|(k, v)| (format!("{prefix}.{k}"), v)));
}

/// Write the trainer's state at this epoch boundary, atomically.
pub fn save(trainer: &Trainer, path: &Path) -> Result<(), LifelongError> {
    let mut tensors = BTreeMap::new();
    put(&mut tensors, "model", trainer.learner.state());
    if let Some(best) = &trainer.best_state {
        put(&mut tensors, "best", best.clone());
    }
    if let Some(opt) = &trainer.optimizer {
        put(&mut tensors, "opt", trainer.learner.export_optimizer(opt));
    }
    let algo = trainer.algorithm.save();
    put(&mut tensors, "algo", algo.tensors);
    let meta = BTreeMap::from([
        ("format".to_owned(), RUN_FORMAT.to_owned()),
        ("progress".to_owned(), serde_json::to_string(&trainer.progress).expect("json")),
        ("algo".to_owned(), algo.json.to_string()),
        ("task".to_owned(), trainer.learner.task().to_string()),
    ]);
    let bytes = safetensors_bytes(&tensors, meta).map_err(LifelongError::Checkpoint)?;
    crate::util::fs::write_atomic(path, bytes).map_err(|e| LifelongError::io(path, e))
}

fn restore(trainer: &mut Trainer, path: &Path) -> Result<(), LifelongError> {
    let bytes = std::fs::read(path).map_err(|e| LifelongError::io(path, e))?;
    let bad = |m: String| LifelongError::Checkpoint(format!("{}: {m}", path.display()));
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| bad(e.to_string()))?;
    let meta = header.metadata().clone().unwrap_or_default();
    let get = |k: &str| meta.get(k).cloned().ok_or_else(|| bad(format!("no `{k}` in the metadata")));
    if get("format")? != RUN_FORMAT {
        return Err(bad(format!("format {:?}, expected {RUN_FORMAT}", get("format")?)));
    }
    let progress: Progress = serde_json::from_str(&get("progress")?).map_err(|e| bad(format!("progress: {e}")))?;
    let task: usize = get("task")?.parse().map_err(|_| bad("task".into()))?;
    let algo_json: serde_json::Value = serde_json::from_str(&get("algo")?).map_err(|e| bad(format!("algo: {e}")))?;
    let dict = StateDict::from_safetensors_bytes(&bytes, path).map_err(|e| bad(e.to_string()))?;
    trainer.learner.set_task(task);
    if trainer.algo == AlgoKind::Multitask && (progress.started || progress.finished) {
        trainer.learner.set_multitask();
    }
    trainer.learner.set_state(section(&dict, "model"))?;
    let best = section(&dict, "best");
    trainer.best_state = (!best.tensors.is_empty()).then_some(best);
    trainer.progress = progress;
    let ctx = Context { data: trainer.data, protocol: trainer.protocol, seed: 0 };
    trainer.algorithm.restore(
        AlgoState { tensors: section(&dict, "algo"), json: algo_json },
        trainer.learner.as_ref(),
        &ctx,
    )?;
    let opt = section(&dict, "opt");
    trainer.optimizer = if trainer.progress.started && !trainer.progress.finished {
        let mut o = trainer.new_optimizer();
        trainer.learner.import_optimizer(&mut o, &opt)?;
        Some(o)
    } else {
        None
    };
    Ok(())
}

/// safetensors bytes of host tensors with string metadata.
pub fn safetensors_bytes(
    tensors: &BTreeMap<String, HostTensor>,
    meta: BTreeMap<String, String>,
) -> Result<Vec<u8>, String> {
    use safetensors::Dtype;
    let raw: Vec<(&String, Dtype, Vec<usize>, Vec<u8>)> = tensors
        .iter()
        .map(|(k, t)| {
            let (dtype, bytes) = match &t.data {
                HostData::F32(v) => (Dtype::F32, v.iter().flat_map(|x| x.to_le_bytes()).collect()),
                HostData::I64(v) => (Dtype::I64, v.iter().flat_map(|x| x.to_le_bytes()).collect()),
                HostData::U8(v) => (Dtype::U8, v.clone()),
            };
            (k, dtype, t.shape.clone(), bytes)
        })
        .collect();
    let views = raw
        .iter()
        .map(|(k, d, s, b)| {
            safetensors::tensor::TensorView::new(*d, s.clone(), b)
                .map(|v| ((*k).clone(), v))
                .map_err(|e| format!("{k}: {e}"))
        })
        .collect::<Result<Vec<_>, String>>()?;
    let meta: std::collections::HashMap<String, String> = meta.into_iter().collect();
    safetensors::serialize(views, &Some(meta)).map_err(|e| e.to_string())
}

/// The run's results as the results table's rows.
pub fn run_results(manifest: &Manifest, log: &RunLog) -> RunResults {
    let s = &manifest.spec;
    let info = RunInfo {
        run_id: manifest.run_id.clone(),
        suite: s.suite.clone(),
        policy: s.config.policy.clone(),
        algorithm: s.algo.name().into(),
        ablation: if s.config.policy == "speci" { ablation_label(&s.ablation) } else { String::new() },
        variant: s.config.variant.clone(),
        preset: s.config.size.size.clone(),
        seed: s.seed,
        epochs: s.protocol.train.epochs as u32,
        eval_every: s.protocol.train.eval_every as u32,
        git_commit: manifest.git_commit.clone(),
        config_hash: s.config_hash(),
        command: manifest.command.clone(),
    };
    let rates = log
        .rates
        .iter()
        .map(|r| SuccessRate {
            stage: r.stage,
            task: r.task,
            measured: match (r.kind.as_str(), r.epoch) {
                ("curve", Some(e)) => Measured::Curve { epoch: e },
                ("post_prune", Some(e)) => Measured::PostPrune { epoch: e },
                _ => Measured::EndOfTask,
            },
            episodes: r.episodes,
            successes: r.successes,
        })
        .collect();
    RunResults { info, rates }
}

fn finish(dir: &Path, manifest: &Manifest, log: &RunLog, opts: &TrainOptions) -> Result<RunSummary, LifelongError> {
    let results = run_results(manifest, log);
    let shard = dir.join("results.parquet");
    let _ = std::fs::remove_file(&shard);
    ResultsTable::append(&shard, std::slice::from_ref(&results))?;
    if let Some(path) = &opts.results {
        ResultsTable::append(path, std::slice::from_ref(&results))?;
    }
    let write = |name: &str, text: String| {
        let p = dir.join(name);
        crate::util::fs::write_atomic(&p, text).map_err(|e| LifelongError::io(&p, e))
    };
    write("episodes.jsonl", log.episodes.iter().map(|e| serde_json::to_string(e).expect("json") + "\n").collect())?;
    let mut csv = String::from("stage,phase,epoch,loss,lr,windows,success,train_s,eval_s\n");
    for e in &log.epochs {
        let opt = |x: Option<f64>| x.map_or(String::new(), |v| format!("{v}"));
        csv.push_str(&format!(
            "{},{:?},{},{},{},{},{},{:.3},{:.3}\n",
            e.stage,
            e.phase,
            e.epoch,
            opt(e.loss),
            opt(e.lr),
            e.windows,
            opt(e.success),
            e.train_s,
            e.eval_s
        ));
    }
    write("epochs.csv", csv)?;
    write("timing.json", serde_json::to_string_pretty(&log.timing).expect("json"))?;
    write_curves(dir, &manifest.run_id, log);
    Ok(RunSummary { dir: dir.to_owned(), run_id: manifest.run_id.clone(), results, log: log.clone() })
}

/// `curves.png` / `.svg`: loss and success against epochs, one line per stage. A plot that
/// cannot be drawn (no font) is logged, never fatal.
fn write_curves(dir: &Path, run_id: &str, log: &RunLog) {
    use crate::report::plots::{curve_figure, use_font, CurvePlot, Line, DEFAULT_FONT};
    let mut loss: BTreeMap<u32, Vec<(f64, f64)>> = BTreeMap::new();
    let mut success: BTreeMap<u32, Vec<(f64, f64)>> = BTreeMap::new();
    let mut offset = 0.0;
    let mut last_stage = None;
    let mut x = 0.0;
    for e in &log.epochs {
        if last_stage != Some(e.stage) {
            offset = if last_stage.is_some() { x + 1.0 } else { 0.0 };
            last_stage = Some(e.stage);
        }
        x = offset + e.epoch as f64 + if e.phase == super::algorithms::Phase::PostPrune { 0.5 } else { 0.0 };
        if let Some(l) = e.loss {
            loss.entry(e.stage).or_default().push((x, l));
        }
        if let Some(s) = e.success {
            success.entry(e.stage).or_default().push((x, s));
        }
    }
    let lines = |m: BTreeMap<u32, Vec<(f64, f64)>>| {
        m.into_iter().map(|(s, points)| Line { label: format!("stage {s}"), colour: s as usize, points }).collect()
    };
    let plot = CurvePlot { title: run_id.to_owned(), loss: lines(loss), success: lines(success) };
    if let Err(e) = use_font(Path::new(DEFAULT_FONT)).and_then(|_| curve_figure(dir, "curves", &plot)) {
        tracing::warn!("learning curves not drawn: {e}");
    }
}

/// The outcome of `speci eval`.
#[derive(Debug, Clone)]
pub struct EvalSummary {
    pub run_id: String,
    pub task: Task,
    pub episodes: Vec<super::eval::EpisodeRecord>,
}

/// Roll out the run's latest checkpoint on task position `position` of its task order, through
/// the algorithm's evaluation view of that task, for `episodes` episodes (sampler seed `seed`).
pub fn evaluate_checkpoint(
    dir: &Path,
    position: usize,
    episodes: usize,
    seed: u64,
    mode_mean: bool,
) -> Result<EvalSummary, LifelongError> {
    let manifest = read_manifest(dir)?;
    let spec = &manifest.spec;
    let &suite_task = spec.tasks.get(position).ok_or_else(|| {
        LifelongError::Config(format!(
            "--task {position}: the run learned {} tasks (positions 0-{})",
            spec.tasks.len(),
            spec.tasks.len().saturating_sub(1)
        ))
    })?;
    let task = suite_tasks(&spec.suite, &[suite_task])?.remove(0);
    let path = dir.join("checkpoint.safetensors");
    let bytes = std::fs::read(&path).map_err(|e| LifelongError::io(&path, e))?;
    let dict =
        StateDict::from_safetensors_bytes(&bytes, &path).map_err(|e| LifelongError::Checkpoint(e.to_string()))?;
    let (_, header) =
        safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| LifelongError::Checkpoint(e.to_string()))?;
    let meta = header.metadata().clone().unwrap_or_default();
    let ckpt_task: usize = meta
        .get("task")
        .and_then(|t| t.parse().ok())
        .ok_or_else(|| LifelongError::Checkpoint(format!("{}: no task in the metadata", path.display())))?;
    let mut learner = new_learner(&spec.config, spec.seed, &burn::tensor::Device::flex())?;
    learner.set_task(ckpt_task);
    if spec.algo == AlgoKind::Multitask {
        learner.set_multitask();
    }
    learner.set_state(section(&dict, "model"))?;
    let mut algorithm = new_algorithm(spec.algo, learner.as_ref(), &spec.protocol);
    if matches!(spec.algo, AlgoKind::Packnet | AlgoKind::Tsp) {
        let json: serde_json::Value = meta.get("algo").and_then(|a| serde_json::from_str(a).ok()).unwrap_or_default();
        let empty = SuiteData { image_size: spec.config.size.image_size, tasks: Vec::new() };
        let ctx = Context { data: &empty, protocol: &spec.protocol, seed: 0 };
        algorithm.restore(AlgoState { tensors: section(&dict, "algo"), json }, learner.as_ref(), &ctx)?;
    }
    let model_task = if spec.algo == AlgoKind::Multitask { 0 } else { position };
    let view = algorithm.eval_view(learner.state(), model_task)?;
    let mut policy = learner.rollout(view, model_task)?;
    let text = task.model_text(spec.config.switches.instruction_text).to_owned();
    let cache = crate::model::text::load_embedding_cache(&crate::model::text::default_cache_path())
        .map_err(|e| LifelongError::Data(e.to_string()))?;
    let emb = cache.embeddings.get(&text).ok_or_else(|| LifelongError::Data(format!("no embedding of {text:?}")))?;
    let mut protocol = spec.protocol.eval.clone();
    protocol.episodes = episodes;
    let mut evaluator = Evaluator::new(&protocol, spec.config.size.image_size)?;
    let records = if mode_mean {
        evaluator.evaluate(&mut crate::lifelong::learner::ModeMean(policy.as_mut()), &task, emb, seed)?
    } else {
        evaluator.evaluate(policy.as_mut(), &task, emb, seed)?
    };
    Ok(EvalSummary { run_id: manifest.run_id, task, episodes: records })
}

/// Open-loop check of a checkpoint on its own demonstrations: each demonstration's observations
/// go through the rollout path (the same control steps as an evaluation, memory included) and the
/// sampled actions are compared with the recorded ones. Returns per demonstration the mean
/// absolute error of each action dimension and the fraction of steps whose gripper sign agrees.
pub fn open_loop_check(
    dir: &Path,
    position: usize,
    demos: usize,
    seed: u64,
) -> Result<Vec<([f64; 7], f64)>, LifelongError> {
    let manifest = read_manifest(dir)?;
    let spec = &manifest.spec;
    let &suite_task = spec
        .tasks
        .get(position)
        .ok_or_else(|| LifelongError::Config(format!("--task {position}: not a position of the run")))?;
    let tasks = suite_tasks(&spec.suite, &[suite_task])?;
    let data = load_data(spec, &tasks)?;
    let path = dir.join("checkpoint.safetensors");
    let bytes = std::fs::read(&path).map_err(|e| LifelongError::io(&path, e))?;
    let dict =
        StateDict::from_safetensors_bytes(&bytes, &path).map_err(|e| LifelongError::Checkpoint(e.to_string()))?;
    let (_, header) =
        safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| LifelongError::Checkpoint(e.to_string()))?;
    let ckpt_task: usize =
        header.metadata().as_ref().and_then(|m| m.get("task")).and_then(|t| t.parse().ok()).unwrap_or(0);
    let mut learner = new_learner(&spec.config, spec.seed, &burn::tensor::Device::flex())?;
    learner.set_task(ckpt_task);
    if spec.algo == AlgoKind::Multitask {
        learner.set_multitask();
    }
    learner.set_state(section(&dict, "model"))?;
    let model_task = if spec.algo == AlgoKind::Multitask { 0 } else { position };
    let mut policy = learner.rollout(learner.state(), model_task)?;
    let td = &data.tasks[0];
    let side = data.image_size;
    let device = burn::tensor::Device::flex();
    let emb = burn::tensor::Tensor::<2>::from_data(
        burn::tensor::TensorData::new(td.embedding.clone(), [1, td.embedding.len()]),
        &device,
    );
    let mut sampler = crate::model::layers::ActionSampler::new(seed);
    let mut out = Vec::new();
    for demo in td.demos.iter().take(demos) {
        policy.reset();
        let (mut err, mut agree) = ([0f64; 7], 0usize);
        let frame = side * side * 3;
        for t in 0..demo.len {
            let image = |buf: &[u8]| crate::sim::interface::Image {
                height: side,
                width: side,
                rgb: buf[t * frame..(t + 1) * frame].to_vec(),
            };
            let obs = crate::sim::interface::Observation {
                agentview_rgb: image(&demo.agentview),
                eye_in_hand_rgb: image(&demo.eye_in_hand),
                joint_states: demo.joint_states[t].map(|x| x as f64),
                gripper_states: demo.gripper_states[t].map(|x| x as f64),
                ee_states: [0.0; 6],
            };
            let a = policy.act(&super::eval::to_model_obs(&[obs], side, &device), emb.clone(), &mut sampler)[0];
            for d in 0..7 {
                err[d] += (a[d] - demo.actions[t][d]).abs() as f64;
            }
            agree += ((a[6] > 0.0) == (demo.actions[t][6] > 0.0)) as usize;
        }
        out.push((err.map(|e| e / demo.len as f64), agree as f64 / demo.len as f64));
    }
    Ok(out)
}

/// The manifest of the run in `dir`, or an error that says `dir` is not a run directory.
fn read_manifest(dir: &Path) -> Result<Manifest, LifelongError> {
    let path = dir.join("run.json");
    if !path.is_file() {
        return Err(LifelongError::Config(format!(
            "{}: not a run directory (no run.json; `speci train --out DIR` makes one)",
            dir.display()
        )));
    }
    let text = std::fs::read_to_string(&path).map_err(|e| LifelongError::io(&path, e))?;
    serde_json::from_str(&text).map_err(|e| LifelongError::Checkpoint(format!("{}: {e}", path.display())))
}
