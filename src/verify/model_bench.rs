//! `speci bench model`: the speed of the Rust SPECI against the PyTorch reference, measured in the
//! same process.
//!
//! Three cases, with the same config, seed, weights and inputs on both sides:
//!
//! * `forward`: the training-mode forward over a window (B, T) and the loss, no gradient
//!   recorded (BatchNorm on batch statistics, dropout on, as in training);
//! * `train step`: forward, loss, backward, global-norm clipping and one AdamW step
//!   (`speci_ref.train.train_step` / [`crate::model::train::AdamW`]);
//! * `inference`: one batch-1 control step in eval mode through the latent queue (encode the step,
//!   push it, decode the window of T steps, GMM head of the newest step), queue already full.
//!
//! Weights: the Rust policy is initialised from `seed`, its state dict is loaded into the torch
//! policy. Inputs: drawn once on the host from `seed` ([`BenchInputs::draw`]) and handed to both.
//! Repetitions are interleaved (Rust and torch alternate which runs first), after warm-up runs that
//! are not timed; each side's median is reported and the ratio is torch median / Rust median
//! (> 1: Rust is faster). Both sides run on the same number of threads (rayon's global pool for
//! burn's Flex backend, `torch.set_num_threads` for PyTorch). The load average before and after
//! is recorded, because the numbers mean little on a busy machine.

use crate::config::{Ablation, ResolvedConfig};
use crate::model::layers::perception::Observation;
use crate::model::speci::{LatentQueue, SpeciPolicy};
use crate::model::state::{HostTensor, StateDict};
use crate::model::train::{AdamW, AdamWConfig, Membership};
use crate::model::ParamTable;
use crate::util::rng::SplitMix64;
#[cfg(feature = "python")]
use crate::verify::python;
use burn::tensor::{Device, Tensor, TensorData};
use std::fmt::Write as _;
use std::time::Instant;

/// What one benchmark run measures.
#[derive(Debug, Clone, PartialEq)]
pub struct BenchConfig {
    /// `tiny`, `quick` or `paper` (configs/model/).
    pub size: String,
    /// `paper` or `official` (configs/variants/).
    pub variant: String,
    /// Training batch B of the forward and train-step cases (inference is always batch 1).
    pub batch: usize,
    /// Timed repetitions of each case and side.
    pub reps: usize,
    /// Untimed runs of each case and side before the first timed one.
    pub warmup: usize,
    /// Timed inference steps per repetition (each step is one sample).
    pub infer_steps: usize,
    /// Threads of both sides.
    pub threads: usize,
    pub seed: u64,
    /// The cases to measure, in [`BenchCase::ALL`]'s order (all three by default).
    pub cases: Vec<BenchCase>,
    /// The Rust side's device ([`crate::model::device::parse`]: `flex`, or `cuda` with the
    /// `cuda` feature); PyTorch always runs on the CPU.
    pub device: String,
    /// Every layer on burn's own ops, also on Flex (`--kernels burn`: what our kernels gain).
    pub burn_ops_only: bool,
}

impl BenchConfig {
    /// Defaults per size, chosen to fit a few minutes on a 2-core machine: the batch is the
    /// paper's 32 at `tiny`, 16 at `quick` and 4 at `paper` (one paper-size step of B = 32 takes
    /// minutes on two cores).
    pub fn for_size(size: &str) -> Self {
        let (batch, reps, infer_steps) = match size {
            "tiny" => (32, 10, 20),
            "quick" => (16, 3, 10),
            _ => (4, 2, 5),
        };
        BenchConfig {
            size: size.to_owned(),
            variant: "paper".into(),
            batch,
            reps,
            warmup: 1,
            infer_steps,
            threads: 2,
            seed: 0,
            cases: BenchCase::ALL.to_vec(),
            device: "flex".into(),
            burn_ops_only: false,
        }
    }
}

/// The choices of one `speci bench model` run, for every size it measures; a `None` keeps the
/// size's default ([`BenchConfig::for_size`]).
#[derive(Debug, Clone, PartialEq)]
pub struct BenchOptions {
    /// `paper` or `official` (configs/variants/).
    pub variant: String,
    pub batch: Option<usize>,
    pub reps: Option<usize>,
    pub warmup: usize,
    pub infer_steps: Option<usize>,
    pub threads: usize,
    pub seed: u64,
    pub cases: Vec<BenchCase>,
    /// The Rust side's device (see [`BenchConfig::device`]).
    pub device: String,
    pub burn_ops_only: bool,
    /// Also measure PyTorch (the embedded reference, feature `python`); without it, or without
    /// the feature, the report has no PyTorch column and says why.
    pub torch: bool,
}

impl BenchConfig {
    /// What `options` measure at `size`.
    pub fn new(size: &str, options: &BenchOptions) -> Self {
        let defaults = BenchConfig::for_size(size);
        BenchConfig {
            size: size.to_owned(),
            variant: options.variant.clone(),
            batch: options.batch.unwrap_or(defaults.batch),
            reps: options.reps.unwrap_or(defaults.reps),
            warmup: options.warmup,
            infer_steps: options.infer_steps.unwrap_or(defaults.infer_steps),
            threads: options.threads,
            seed: options.seed,
            cases: options.cases.clone(),
            device: options.device.clone(),
            burn_ops_only: options.burn_ops_only,
        }
    }
}

/// The three measured cases, in the order they run within a repetition.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BenchCase {
    Forward,
    TrainStep,
    Inference,
}

impl BenchCase {
    pub const ALL: [BenchCase; 3] = [BenchCase::Forward, BenchCase::TrainStep, BenchCase::Inference];

    pub fn label(self) -> &'static str {
        match self {
            BenchCase::Forward => "forward (train mode, no grad)",
            BenchCase::TrainStep => "train step (fwd + bwd + AdamW)",
            BenchCase::Inference => "batch-1 inference (latent queue)",
        }
    }

    /// The command-line name (`--cases forward,train,inference`).
    pub fn key(self) -> &'static str {
        match self {
            BenchCase::Forward => "forward",
            BenchCase::TrainStep => "train",
            BenchCase::Inference => "inference",
        }
    }

    /// Parse a command-line name, naming the accepted ones on error.
    pub fn parse(key: &str) -> Result<BenchCase, BenchError> {
        BenchCase::ALL.into_iter().find(|c| c.key() == key).ok_or_else(|| {
            let known: Vec<_> = BenchCase::ALL.iter().map(|c| c.key()).collect();
            BenchError::Config(format!("unknown case `{key}`: expected one of {}", known.join(", ")))
        })
    }
}

/// `--cases` on the command line: the values are the cases' [`BenchCase::key`]s.
impl clap::ValueEnum for BenchCase {
    fn value_variants<'a>() -> &'a [Self] {
        &Self::ALL
    }

    fn to_possible_value(&self) -> Option<clap::builder::PossibleValue> {
        Some(clap::builder::PossibleValue::new(self.key()).help(self.label()))
    }
}

/// One implementation under test: each call runs the case once and returns its wall time (s).
pub trait Contender {
    fn name(&self) -> &'static str;
    fn run(&mut self, case: BenchCase) -> Result<f64, BenchError>;
}

#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error("bench: {0}")]
    Config(String),
    #[error("bench: model: {0}")]
    Model(#[from] crate::model::ModelError),
    #[error("bench: PyTorch side: {0}")]
    Torch(String),
    #[error("bench: {0}")]
    Resolve(#[from] crate::config::ConfigError),
    #[error("benchmarking size {size}: {source}")]
    AtSize { size: String, source: Box<BenchError> },
}

/// Inputs shared by both sides, on the host: the training window and one control step.
#[derive(Debug, Clone)]
pub struct BenchInputs {
    /// `agentview_rgb`, `eye_in_hand_rgb` (B, T, 3, S, S) in [0, 1] (8-bit levels, as camera
    /// frames), `joint_states` (B, T, 7), `gripper_states` (B, T, 2), `task_emb` (B, text_dim),
    /// `actions` (B, T, 7) in (-1, 1); `step.*` the same observations for one step of batch 1
    /// ((1, 3, S, S), (1, 7), (1, 2), task_emb (1, text_dim)).
    pub tensors: StateDict,
}

impl BenchInputs {
    pub fn draw(cfg: &ResolvedConfig, batch: usize, seed: u64) -> Self {
        let s = &cfg.size;
        let (b, t, img) = (batch, s.seq_len, s.image_size);
        let mut rng = SplitMix64::new(seed ^ 0x5EED_BE4C);
        let mut tensors = StateDict::default();
        let mut put = |name: &str, shape: Vec<usize>, f: &mut dyn FnMut() -> f32| {
            let n = shape.iter().product();
            tensors.tensors.insert(name.to_owned(), HostTensor::f32(shape, (0..n).map(|_| f()).collect()));
        };
        let pixel = |r: &mut SplitMix64| (r.next_u64() % 256) as f32 / 255.0;
        for (prefix, lead) in [("", vec![b, t]), ("step.", vec![1])] {
            let shape = |rest: &[usize]| lead.iter().chain(rest).copied().collect::<Vec<_>>();
            put(&format!("{prefix}agentview_rgb"), shape(&[3, img, img]), &mut || pixel(&mut rng));
            put(&format!("{prefix}eye_in_hand_rgb"), shape(&[3, img, img]), &mut || pixel(&mut rng));
            put(&format!("{prefix}joint_states"), shape(&[7]), &mut || rng.normal() as f32);
            put(&format!("{prefix}gripper_states"), shape(&[2]), &mut || rng.normal() as f32);
            put(&format!("{prefix}task_emb"), vec![lead[0], s.text_dim], &mut || rng.normal() as f32);
        }
        put("actions", vec![b, t, 7], &mut || (2.0 * rng.next_f32() - 1.0) * 0.999);
        BenchInputs { tensors }
    }

    fn tensor<const D: usize>(&self, name: &str, device: &Device) -> Result<Tensor<D>, BenchError> {
        let host = self.tensors.get(name)?;
        Ok(host.to_tensor::<D>(name, device)?)
    }

    /// Observations with a time axis: the window (B, T, ...) or, for `step.`, (1, 1, ...).
    fn observation(&self, prefix: &str, device: &Device) -> Result<Observation, BenchError> {
        let with_time = |name: &str| -> Result<Vec<usize>, BenchError> {
            let shape = &self.tensors.get(&format!("{prefix}{name}"))?.shape;
            Ok(if prefix.is_empty() { shape.clone() } else { [&shape[..1], &[1], &shape[1..]].concat() })
        };
        let load = |name: &str, shape: Vec<usize>| -> Result<TensorData, BenchError> {
            Ok(TensorData::new(self.tensors.get(&format!("{prefix}{name}"))?.to_f32(), shape))
        };
        Ok(Observation {
            agentview: Tensor::from_data(load("agentview_rgb", with_time("agentview_rgb")?)?, device),
            eye_in_hand: Tensor::from_data(load("eye_in_hand_rgb", with_time("eye_in_hand_rgb")?)?, device),
            joint_states: Tensor::from_data(load("joint_states", with_time("joint_states")?)?, device),
            gripper_states: Tensor::from_data(load("gripper_states", with_time("gripper_states")?)?, device),
        })
    }
}

/// The Rust side: one policy on the autodiff device for the train step, one copy of the same
/// weights on the plain device for the forward and inference cases.
pub struct RustContender {
    device: Device,
    train_policy: Option<SpeciPolicy>,
    eval_policy: SpeciPolicy,
    opt: AdamW,
    queue: LatentQueue,
    window_train: (Observation, Tensor<2>, Tensor<3>),
    window_eval: (Observation, Tensor<2>, Tensor<3>),
    step_obs: (Observation, Tensor<2>),
}

impl RustContender {
    /// Build from a state dict (the exported initial weights) and the shared inputs.
    pub fn new(
        cfg: &ResolvedConfig,
        state: &StateDict,
        inputs: &BenchInputs,
        device: &Device,
    ) -> Result<Self, BenchError> {
        let (train_dev, eval_dev) = (device.clone().autodiff(), device.clone());
        let (train_policy, table) = SpeciPolicy::load(state.clone(), cfg, 0, &train_dev)?;
        let (eval_policy, _) = SpeciPolicy::load(state.clone(), cfg, 0, &eval_dev)?;
        let opt = AdamW::new(AdamWConfig::default(), membership(cfg, &table));
        let window = |d: &Device| -> Result<(Observation, Tensor<2>, Tensor<3>), BenchError> {
            Ok((inputs.observation("", d)?, inputs.tensor::<2>("task_emb", d)?, inputs.tensor::<3>("actions", d)?))
        };
        Ok(RustContender {
            device: device.clone(),
            train_policy: Some(train_policy),
            eval_policy,
            opt,
            queue: LatentQueue::new(cfg.size.seq_len, cfg.switches.queue_padding),
            window_train: window(&train_dev)?,
            window_eval: window(&eval_dev)?,
            step_obs: (inputs.observation("step.", &eval_dev)?, inputs.tensor::<2>("step.task_emb", &eval_dev)?),
        })
    }

    fn forward(&self) -> f32 {
        let (obs, emb, actions) = &self.window_eval;
        let out = self.eval_policy.forward(obs, emb.clone(), true);
        self.eval_policy.loss(&out, actions.clone()).0.into_scalar::<f32>()
    }

    fn train_step(&mut self) -> f32 {
        let policy = self.train_policy.take().expect("the train policy is put back after every step");
        let (obs, emb, actions) = &self.window_train;
        let out = policy.forward(obs, emb.clone(), true);
        let (loss, _) = policy.loss(&out, actions.clone());
        let value = loss.clone().into_scalar::<f32>();
        let grads = loss.backward();
        let (next, _) = self.opt.step(policy, &grads);
        self.train_policy = Some(next);
        // On a GPU the update is queued: the step ends when it has run (a no-op on Flex).
        self.device.sync().map(|_| value).unwrap_or(f32::NAN)
    }

    fn infer(&mut self) -> f32 {
        let (obs, emb) = &self.step_obs;
        let p = self.eval_policy.step(&mut self.queue, obs, emb.clone());
        // Reading the action parameters back is part of a control step (they are sampled on the host).
        p.means.into_data().try_to_vec::<f32>().map(|v| v[0]).unwrap_or(f32::NAN)
    }
}

/// The optimizer's membership for a fresh task-0 policy (the trainer's rule, nothing frozen).
fn membership(cfg: &ResolvedConfig, table: &ParamTable) -> Membership {
    let m = Membership::for_codebook(table, cfg.switches.optimize_prompts, 0);
    if cfg.switches.ma_task_specific {
        m.with_task_factors(table, 0)
    } else {
        m
    }
}

impl Contender for RustContender {
    fn name(&self) -> &'static str {
        if crate::model::device::is_flex(&self.device) {
            "Rust (burn Flex)"
        } else {
            "Rust (burn CUDA)"
        }
    }

    fn run(&mut self, case: BenchCase) -> Result<f64, BenchError> {
        let start = Instant::now();
        let value = match case {
            BenchCase::Forward => self.forward(),
            BenchCase::TrainStep => self.train_step(),
            BenchCase::Inference => self.infer(),
        };
        let elapsed = start.elapsed().as_secs_f64();
        if !value.is_finite() {
            return Err(BenchError::Config(format!("Rust {}: non-finite result {value}", case.label())));
        }
        Ok(elapsed)
    }
}

/// Wall times of one case, per side (seconds).
#[derive(Debug, Clone)]
pub struct CaseTimes {
    pub case: BenchCase,
    pub rust: Vec<f64>,
    pub torch: Vec<f64>,
}

pub fn median(xs: &[f64]) -> Option<f64> {
    if xs.is_empty() {
        return None;
    }
    let mut v = xs.to_vec();
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    Some(if n % 2 == 1 { v[n / 2] } else { (v[n / 2 - 1] + v[n / 2]) / 2.0 })
}

impl CaseTimes {
    /// torch median / Rust median: > 1 when Rust is faster.
    pub fn ratio(&self) -> Option<f64> {
        Some(median(&self.torch)? / median(&self.rust)?)
    }
}

/// The 1-minute load average (Linux `/proc/loadavg`), `None` elsewhere.
pub fn load_average() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg").ok()?.split_whitespace().next()?.parse().ok()
}

/// Everything a run measured, and how.
#[derive(Debug, Clone)]
pub struct BenchResult {
    pub config: BenchConfig,
    pub cases: Vec<CaseTimes>,
    pub parameters: usize,
    /// T, the window of the forward and train-step cases.
    pub steps: usize,
    pub cores: usize,
    pub load_before: Option<f64>,
    pub load_after: Option<f64>,
    pub torch_version: Option<String>,
    /// Why there is no PyTorch column, when there is none.
    pub torch_missing: Option<String>,
    pub wall_s: f64,
}

/// Run every case: `warmup` untimed runs, then `reps` interleaved timed repetitions (even
/// repetitions time Rust first, odd ones torch first, so a drift in machine load hits both).
pub fn measure(
    config: &BenchConfig,
    rust: &mut dyn Contender,
    mut torch: Option<&mut dyn Contender>,
    mut progress: impl FnMut(&str),
) -> Result<Vec<CaseTimes>, BenchError> {
    let mut out: Vec<CaseTimes> = BenchCase::ALL
        .iter()
        .filter(|c| config.cases.contains(c))
        .map(|&case| CaseTimes { case, rust: vec![], torch: vec![] })
        .collect();
    for times in &mut out {
        let runs =
            if times.case == BenchCase::Inference { config.warmup.max(1) * config.infer_steps } else { config.warmup };
        for _ in 0..runs {
            progress(&format!("warm-up {}", times.case.label()));
            rust.run(times.case)?;
            if let Some(t) = torch.as_deref_mut() {
                t.run(times.case)?;
            }
        }
    }
    for rep in 0..config.reps {
        for times in &mut out {
            let samples = if times.case == BenchCase::Inference { config.infer_steps } else { 1 };
            progress(&format!("rep {}/{} {}", rep + 1, config.reps, times.case.label()));
            for _ in 0..samples {
                let torch_first = rep % 2 == 1;
                if torch_first {
                    if let Some(t) = torch.as_deref_mut() {
                        times.torch.push(t.run(times.case)?);
                    }
                }
                times.rust.push(rust.run(times.case)?);
                if !torch_first {
                    if let Some(t) = torch.as_deref_mut() {
                        times.torch.push(t.run(times.case)?);
                    }
                }
            }
        }
    }
    Ok(out)
}

fn ms(x: Option<f64>) -> String {
    x.map(|s| format!("{:.1}", s * 1e3)).unwrap_or_else(|| "-".into())
}

/// The Markdown report (reports/bench.md): one section per size, with the command that made it.
pub fn render_report(results: &[BenchResult], command: &str, notes: &[String]) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# Speed: Rust SPECI against the PyTorch reference\n");
    let _ = writeln!(
        s,
        "Made by `{command}` (src/verify/model_bench.rs). Same process, same config, seed, weights and inputs on both"
    );
    let _ = writeln!(
        s,
        "sides; untimed warm-up, then interleaved repetitions (Rust and PyTorch alternate which goes first);"
    );
    let _ = writeln!(
        s,
        "medians; **ratio = PyTorch median / Rust median** (> 1: Rust is faster). Forward: training-mode forward"
    );
    let _ = writeln!(
        s,
        "and loss without gradient recording; train step: forward, backward, clipping, AdamW; inference: one"
    );
    let _ = writeln!(s, "batch-1 eval step through the full latent queue, each step one sample.\n");
    for note in notes {
        let _ = writeln!(s, "{note}\n");
    }
    s.push_str(&targets_table(results));
    for r in results {
        s.push_str(&r.section());
    }
    s
}

/// The target for the training step at the quick and paper sizes: at least PyTorch's speed.
pub const TRAIN_TARGET: f64 = 1.0;
/// The target for batch-1 inference: at least 3x PyTorch's speed.
pub const INFERENCE_TARGET: f64 = 3.0;

/// The summary table at the top of the report: one row per measured size and targeted case.
fn targets_table(results: &[BenchResult]) -> String {
    let mut rows = Vec::new();
    for r in results {
        for t in &r.cases {
            let target = match (t.case, r.config.size.as_str()) {
                (BenchCase::TrainStep, "quick" | "paper") => TRAIN_TARGET,
                (BenchCase::Inference, _) => INFERENCE_TARGET,
                _ => continue,
            };
            let (ratio, verdict) = match t.ratio() {
                Some(x) => (format!("{x:.2}x"), if x >= target { "met" } else { "not met" }),
                None => ("-".into(), "not measured (no PyTorch column)"),
            };
            rows.push(format!("| `{}` | {} | >= {target:.1}x | {ratio} | {verdict} |", r.config.size, t.case.label()));
        }
    }
    if rows.is_empty() {
        return String::new();
    }
    let mut s = String::from("## Targets\n\n| size | case | target | this run | verdict |\n|---|---|---:|---:|---|\n");
    for row in rows {
        s.push_str(&row);
        s.push('\n');
    }
    s.push_str("\nThe verdict is this run's: on a shared machine a ratio within a few percent of its target can land on either side from run to run (the notes say how far runs spread).\n\n");
    s
}

impl BenchResult {
    /// This size's section of the report: settings, then one row per case.
    pub fn section(&self) -> String {
        let mut out = String::new();
        let s = &mut out;
        let c = &self.config;
        let _ = writeln!(s, "## `{}` size\n", c.size);
        let _ = writeln!(s, "| setting | value |\n|---|---|");
        let _ = writeln!(s, "| model | SPECI, `{}` variant, {} parameters |", c.variant, self.parameters);
        let _ = writeln!(s, "| batch (forward, train step) | B = {} x T = {} steps |", c.batch, self.steps);
        let _ = writeln!(
            s,
            "| repetitions | {} warm-up, {} timed (inference: {} steps each) |",
            c.warmup, c.reps, c.infer_steps
        );
        let kernels = if c.burn_ops_only { " with burn's own ops only (`--kernels burn`)" } else { "" };
        let _ = writeln!(s, "| Rust device | `{}`{kernels} |", c.device);
        let _ = writeln!(s, "| threads | {} on each side (burn Flex: the rayon pool the run is on; PyTorch: `torch.set_num_threads`), {} cores |", c.threads, self.cores);
        let load = |x: Option<f64>| x.map(|v| format!("{v:.2}")).unwrap_or_else(|| "unknown".into());
        let _ = writeln!(
            s,
            "| load average (1 min) | {} before, {} after |",
            load(self.load_before),
            load(self.load_after)
        );
        let _ = writeln!(s, "| PyTorch | {} |", self.torch_version.clone().unwrap_or_else(|| "not run".into()));
        let _ = writeln!(s, "| wall time | {:.0} s |\n", self.wall_s);
        if let Some(why) = &self.torch_missing {
            let _ = writeln!(s, "No PyTorch column: {why}.\n");
        }
        let _ = writeln!(
            s,
            "| case | Rust median (ms) | PyTorch median (ms) | ratio | Rust samples (ms) | PyTorch samples (ms) |"
        );
        let _ = writeln!(s, "|---|---:|---:|---:|---|---|");
        let list = |xs: &[f64]| xs.iter().map(|x| format!("{:.0}", x * 1e3)).collect::<Vec<_>>().join(", ");
        for t in &self.cases {
            let ratio = t.ratio().map(|r| format!("**{r:.2}x**")).unwrap_or_else(|| "-".into());
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} |",
                t.case.label(),
                ms(median(&t.rust)),
                ms(median(&t.torch)),
                ratio,
                list(&t.rust),
                list(&t.torch)
            );
        }
        let _ = writeln!(s);
        out
    }
}

/// Build both sides and measure. `torch` builds the PyTorch side from the config, the initial
/// state dict and the inputs (or says why it cannot).
pub fn run(
    config: &BenchConfig,
    cfg: &ResolvedConfig,
    torch: impl FnOnce(
        &BenchConfig,
        &ResolvedConfig,
        &StateDict,
        &BenchInputs,
    ) -> Result<(Box<dyn Contender>, String), String>,
    progress: impl FnMut(&str),
) -> Result<BenchResult, BenchError> {
    if config.reps == 0 || config.batch == 0 || config.infer_steps == 0 {
        return Err(BenchError::Config("reps, batch and infer steps must be at least 1".into()));
    }
    if config.cases.is_empty() {
        return Err(BenchError::Config("no case to measure: `cases` is empty".into()));
    }
    crate::model::device::set_burn_ops_only(config.burn_ops_only);
    let start = Instant::now();
    let load_before = load_average();
    let (policy, table) = SpeciPolicy::init(cfg, config.seed, &Device::flex())?;
    let state = table.export(&policy);
    let parameters = table.params.values().map(|t| t.shape().iter().product::<usize>()).sum();
    let inputs = BenchInputs::draw(cfg, config.batch, config.seed);
    let device = crate::model::device::parse(&config.device).map_err(BenchError::Config)?;
    let mut rust = RustContender::new(cfg, &state, &inputs, &device)?;
    let (mut torch_side, torch_version, torch_missing) = match torch(config, cfg, &state, &inputs) {
        Ok((side, version)) => (Some(side), Some(version), None),
        Err(why) => (None, None, Some(why)),
    };
    let torch_ref: Option<&mut dyn Contender> = match torch_side.as_mut() {
        Some(side) => Some(side.as_mut()),
        None => None,
    };
    let cases = measure(config, &mut rust, torch_ref, progress)?;
    Ok(BenchResult {
        config: config.clone(),
        cases,
        parameters,
        steps: cfg.size.seq_len,
        cores: std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
        load_before,
        load_after: load_average(),
        torch_version,
        torch_missing,
        wall_s: start.elapsed().as_secs_f64(),
    })
}

/// `speci bench model`: SPECI at each of `sizes` in turn (configs from `configs_dir`), with a
/// spinner saying what runs; `on_result` gets each size's result as it finishes.
pub fn run_sizes(
    sizes: &[&str],
    options: &BenchOptions,
    configs_dir: &std::path::Path,
    mut on_result: impl FnMut(&BenchResult),
) -> Result<Vec<BenchResult>, BenchError> {
    let mut results = Vec::new();
    for &size in sizes {
        let at_size = |source: BenchError| BenchError::AtSize { size: size.to_owned(), source: Box::new(source) };
        let config = BenchConfig::new(size, options);
        let cfg = ResolvedConfig::resolve(configs_dir, "speci", size, &options.variant, Ablation::default())
            .map_err(|e| at_size(e.into()))?;
        let bar = indicatif::ProgressBar::new_spinner().with_prefix(size.to_owned());
        bar.set_style(
            indicatif::ProgressStyle::with_template("{spinner} {prefix}: {msg} [{elapsed}]").expect("a valid template"),
        );
        bar.enable_steady_tick(std::time::Duration::from_millis(200));
        let torch = options.torch;
        let result = run(
            &config,
            &cfg,
            |b, cfg, state, inputs| torch_side(torch, b, cfg, state, inputs),
            |m| bar.set_message(m.to_owned()),
        )
        .map_err(at_size)?;
        bar.finish_and_clear();
        on_result(&result);
        results.push(result);
    }
    Ok(results)
}

/// The PyTorch side of [`run`], or why there is none.
#[cfg(feature = "python")]
fn torch_side(
    torch: bool,
    bench: &BenchConfig,
    cfg: &ResolvedConfig,
    state: &StateDict,
    inputs: &BenchInputs,
) -> Result<(Box<dyn Contender>, String), String> {
    if !torch {
        return Err("`--no-torch`".into());
    }
    let side = TorchContender::new(bench, cfg, state, inputs).map_err(|e| e.to_string())?;
    let version = side.version.clone();
    Ok((Box::new(side), version))
}

/// The PyTorch side (feature `python`): `model_bench_reference.py`'s `ModelBench` in the embedded
/// interpreter ([`crate::verify::python`]), built from the same state dict and inputs.
#[cfg(feature = "python")]
pub struct TorchContender {
    bench: pyo3::Py<pyo3::PyAny>,
    /// `torch.__version__`.
    pub version: String,
}

#[cfg(feature = "python")]
impl TorchContender {
    const SOURCE: &'static str = include_str!("model_bench_reference.py");

    pub fn new(
        bench: &BenchConfig,
        cfg: &ResolvedConfig,
        state: &StateDict,
        inputs: &BenchInputs,
    ) -> Result<Self, BenchError> {
        use pyo3::prelude::*;
        let torch_err = |e: python::PythonError| BenchError::Torch(e.to_string());
        python::with_python(|py| {
            let code = std::ffi::CString::new(Self::SOURCE).expect("no NUL in model_bench_reference.py");
            let module =
                pyo3::types::PyModule::from_code(py, &code, c"model_bench_reference.py", c"speci_bench_reference")
                    .map_err(|e| python::PythonError::from_py(py, "model_bench_reference.py", e))?;
            let mut tensors = StateDict::default();
            for (k, v) in &state.tensors {
                tensors.tensors.insert(format!("param.{k}"), v.clone());
            }
            for (k, v) in &inputs.tensors.tensors {
                tensors.tensors.insert(format!("input.{k}"), v.clone());
            }
            let py_tensors = python::to_torch(py, &tensors)?;
            let args = pyo3::types::PyDict::new(py);
            let set = |k: &str, v: Bound<'_, PyAny>| {
                args.set_item(k, v).map_err(|e| python::PythonError::from_py(py, "bench args", e))
            };
            set("size", cfg.size.size.clone().into_pyobject(py).expect("a str converts").into_any())?;
            set("variant", cfg.variant.clone().into_pyobject(py).expect("a str converts").into_any())?;
            set("seed", bench.seed.into_pyobject(py).expect("an int converts").into_any())?;
            set("threads", bench.threads.into_pyobject(py).expect("an int converts").into_any())?;
            let bench = module
                .getattr("ModelBench")
                .and_then(|c| c.call1((args, py_tensors)))
                .map_err(|e| python::PythonError::from_py(py, "ModelBench(...)", e))?;
            let version: String = module
                .getattr("version")
                .and_then(|f| f.call0())
                .and_then(|v| v.extract())
                .map_err(|e| python::PythonError::from_py(py, "torch.__version__", e))?;
            Ok(TorchContender { bench: bench.unbind(), version })
        })
        .map_err(torch_err)
    }
}

#[cfg(feature = "python")]
impl Contender for TorchContender {
    fn name(&self) -> &'static str {
        "PyTorch"
    }

    fn run(&mut self, case: BenchCase) -> Result<f64, BenchError> {
        let method = match case {
            BenchCase::Forward => "forward",
            BenchCase::TrainStep => "train_step",
            BenchCase::Inference => "inference",
        };
        use pyo3::prelude::*;
        let (elapsed, value): (f64, f64) = python::with_python(|py| {
            self.bench
                .bind(py)
                .call_method0(method)
                .and_then(|r| r.extract())
                .map_err(|e| python::PythonError::from_py(py, format!("ModelBench.{method}"), e))
        })
        .map_err(|e| BenchError::Torch(e.to_string()))?;
        if !value.is_finite() {
            return Err(BenchError::Torch(format!("{}: non-finite result {value}", case.label())));
        }
        Ok(elapsed)
    }
}

#[cfg(not(feature = "python"))]
fn torch_side(
    _: bool,
    _: &BenchConfig,
    _: &ResolvedConfig,
    _: &StateDict,
    _: &BenchInputs,
) -> Result<(Box<dyn Contender>, String), String> {
    Err("built without the `python` feature (build through scripts/cargo.sh)".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn case_names_round_trip_and_unknown_ones_are_named() {
        for case in BenchCase::ALL {
            assert_eq!(BenchCase::parse(case.key()).unwrap(), case);
        }
        let message = BenchCase::parse("backward").unwrap_err().to_string();
        assert!(message.contains("`backward`") && message.contains("forward, train, inference"), "{message}");
    }

    /// The targets table judges each targeted ratio (train step at quick / paper >= 1x, batch-1
    /// >= 3x everywhere), leaves tiny's train step and every forward out, and says when PyTorch
    /// > did not run.
    #[test]
    fn the_targets_table_gives_a_verdict_per_targeted_case() {
        let result = |size: &str, train: f64, inference: f64, torch: bool| BenchResult {
            config: BenchConfig::for_size(size),
            cases: [(BenchCase::Forward, 1.0), (BenchCase::TrainStep, train), (BenchCase::Inference, inference)]
                .into_iter()
                .map(|(case, ratio)| CaseTimes {
                    case,
                    rust: vec![1.0],
                    torch: if torch { vec![ratio] } else { vec![] },
                })
                .collect(),
            parameters: 1,
            steps: 1,
            cores: 2,
            load_before: None,
            load_after: None,
            torch_version: None,
            torch_missing: None,
            wall_s: 0.0,
        };
        let table = targets_table(&[
            result("tiny", 1.2, 7.0, true),
            result("quick", 1.05, 2.3, true),
            result("paper", 0.9, 1.5, false),
        ]);
        let rows: Vec<&str> = table.lines().filter(|l| l.starts_with("| `")).collect();
        assert_eq!(
            rows,
            vec![
                "| `tiny` | batch-1 inference (latent queue) | >= 3.0x | 7.00x | met |",
                "| `quick` | train step (fwd + bwd + AdamW) | >= 1.0x | 1.05x | met |",
                "| `quick` | batch-1 inference (latent queue) | >= 3.0x | 2.30x | not met |",
                "| `paper` | train step (fwd + bwd + AdamW) | >= 1.0x | - | not measured (no PyTorch column) |",
                "| `paper` | batch-1 inference (latent queue) | >= 3.0x | - | not measured (no PyTorch column) |",
            ]
        );
        assert!(render_report(&[], "speci bench model", &[]).find("## Targets").is_none());
    }

    #[test]
    fn median_of_odd_and_even_counts() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), Some(2.5));
        assert_eq!(median(&[]), None);
    }

    #[test]
    fn inputs_are_reproducible_and_in_range() {
        let cfg = ResolvedConfig::resolve(
            &crate::config::default_configs_dir(),
            "speci",
            "tiny",
            "paper",
            Default::default(),
        )
        .unwrap();
        let (a, b) = (BenchInputs::draw(&cfg, 2, 7), BenchInputs::draw(&cfg, 2, 7));
        assert_eq!(a.tensors, b.tensors);
        assert_ne!(a.tensors, BenchInputs::draw(&cfg, 2, 8).tensors);
        let img = a.tensors.get("agentview_rgb").unwrap();
        assert_eq!(img.shape, vec![2, cfg.size.seq_len, 3, cfg.size.image_size, cfg.size.image_size]);
        assert!(img.to_f32().iter().all(|&x| (0.0..=1.0).contains(&x)));
        assert!(a.tensors.get("actions").unwrap().to_f32().iter().all(|&x| x.abs() < 1.0));
        assert_eq!(a.tensors.get("step.joint_states").unwrap().shape, vec![1, 7]);
    }
}
