//! The one training loop (LIBERO's `main.py` + `Sequential.learn_one_task`; reference_spec.md
//! §4-§5), with the algorithms as hooks over it.
//!
//! Per stage (a task, or every task at once for Multitask): the learner moves to the task, the
//! algorithm's `start_task` runs, a new AdamW and cosine schedule are built; epoch 0 only
//! evaluates, each later epoch trains on the stage's windows in a seeded order (ER adds a replay
//! batch to every step); every `eval_every` epochs the stage's task is rolled out, the earliest
//! best checkpoint is kept and the variant's early-stopping rule may end the phase. The best is
//! reloaded; PackNet / TSP prune and fine-tune (a second phase with its own optimiser and early
//! stop); `end_task` runs; then tasks 0..=i are evaluated through the algorithm's view of each,
//! which fills row i of the success matrix.
//!
//! Everything random is drawn from seeds derived from the run's seed and the position in the
//! run (stage, phase, epoch): a run resumed from any epoch boundary continues bit-identically.

use super::algorithms::{AlgoKind, Algorithm, Context, Phase};
use super::demos::SuiteData;
use super::eval::{EpisodeRecord, Evaluator};
use super::learner::{Learner, ModeMean};
use super::protocol::{EvalActions, Protocol};
use super::windows::{assemble, epoch_order, task_windows, WindowRef};
use super::LifelongError;
use crate::config::EarlyStop;
use crate::model::state::{with_seed, StateDict};
use crate::model::train::{cosine_lr, AdamW, AdamWConfig};
use crate::util::rng::{hash_name, SplitMix64};
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// The best evaluation of a phase so far (earliest maximum).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Best {
    pub success: f64,
    pub epoch: usize,
}

/// One measured success rate (the results table's rows, before they get the run's info).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RateRow {
    pub stage: u32,
    pub task: u32,
    /// `curve`, `post_prune` or `end_of_task`.
    pub kind: String,
    pub epoch: Option<u32>,
    pub episodes: u32,
    pub successes: u32,
}

/// One evaluation episode with where it was measured.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct EpisodeRow {
    pub stage: u32,
    pub task: u32,
    pub kind: String,
    pub epoch: Option<u32>,
    #[serde(flatten)]
    pub episode: EpisodeRecord,
}

/// One epoch of one phase.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpochRow {
    pub stage: u32,
    pub phase: Phase,
    pub epoch: u32,
    /// Mean training loss over the epoch's steps (None: epoch 0 of the main phase, no training).
    pub loss: Option<f64>,
    pub lr: Option<f64>,
    pub windows: u64,
    /// Success of the stage's evaluation at this epoch, if there was one.
    pub success: Option<f64>,
    pub train_s: f64,
    pub eval_s: f64,
}

/// Where a run's wall time went (seconds), summed over the run (resumed parts included).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Timing {
    pub data_s: f64,
    pub train_s: f64,
    pub eval_policy_s: f64,
    pub eval_env_s: f64,
    pub train_windows: u64,
    pub env_steps: u64,
}

/// Everything a run has measured so far.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RunLog {
    pub rates: Vec<RateRow>,
    pub episodes: Vec<EpisodeRow>,
    pub epochs: Vec<EpochRow>,
    pub timing: Timing,
}

/// Where the run is: the loop's state at an epoch boundary (what a checkpoint stores besides
/// tensors).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Progress {
    pub stage: usize,
    pub phase: Phase,
    /// The next epoch of the phase to run.
    pub epoch: usize,
    /// Whether the stage's set-up (begin_task, start_task) has run.
    pub started: bool,
    pub best: Option<Best>,
    /// Early stopping: the code's counter, or the paper's run of declines.
    pub stop_counter: usize,
    pub last_success: Option<f64>,
    pub stopped: bool,
    pub finished: bool,
    pub log: RunLog,
}

impl Progress {
    pub fn new() -> Self {
        Progress {
            stage: 0,
            phase: Phase::Main,
            epoch: 0,
            started: false,
            best: None,
            stop_counter: 0,
            last_success: None,
            stopped: false,
            finished: false,
            log: RunLog::default(),
        }
    }
}

impl Default for Progress {
    fn default() -> Self {
        Self::new()
    }
}

/// One stage: the tasks (positions in the run's task order) whose windows it trains on and
/// whose success it measures; the model's task index is the stage number.
#[derive(Debug, Clone, PartialEq)]
pub struct Stage {
    pub learn: Vec<usize>,
}

/// The stages of a run over `n` tasks: one per task, or one over all (Multitask).
pub fn stage_plan(algo: AlgoKind, n: usize) -> Vec<Stage> {
    match algo {
        AlgoKind::Multitask => vec![Stage { learn: (0..n).collect() }],
        _ => (0..n).map(|i| Stage { learn: vec![i] }).collect(),
    }
}

/// A seed for the draws of `what` at a position of the run.
pub fn derive_seed(run_seed: u64, what: &str, stage: usize, phase: Phase, epoch: usize) -> u64 {
    let phase = match phase {
        Phase::Main => 0u64,
        Phase::PostPrune => 1,
    };
    let mut rng = SplitMix64::new(run_seed ^ hash_name(what) ^ ((stage as u64) << 40) ^ (phase << 32) ^ epoch as u64);
    rng.next_u64()
}

/// The early-stopping rule (§5.3, §7.20) after an evaluation `success` with `best` updated.
/// Returns whether to stop; `counter` and `last` carry the rule's state.
pub fn early_stop(
    rule: EarlyStop,
    threshold: f64,
    best: f64,
    success: f64,
    last: Option<f64>,
    counter: &mut usize,
) -> bool {
    match rule {
        EarlyStop::Code => {
            if best >= threshold && success <= best {
                *counter += 1;
            }
            *counter > 2
        }
        EarlyStop::Paper => {
            let declined = last.is_some_and(|l| success < l);
            *counter = if best >= threshold && declined { *counter + 1 } else { 0 };
            *counter >= 2
        }
    }
}

/// The main phase's early-stopping threshold (§5.3).
pub const MAIN_STOP_THRESHOLD: f64 = 0.95;

/// How the loop measures success: rollouts in the simulator, or (differential checks, tests of
/// the loop itself) a given sequence of success counts, one per evaluation, cycled.
pub enum Scorer {
    Simulator(Evaluator),
    Scripted { successes: Vec<usize>, next: usize },
}

/// What the loop runs on.
pub struct Trainer<'a> {
    pub protocol: &'a Protocol,
    pub data: &'a SuiteData,
    pub algo: AlgoKind,
    pub seed: u64,
    pub stages: Vec<Stage>,
    pub learner: Box<dyn Learner>,
    pub algorithm: Box<dyn Algorithm>,
    pub scorer: Scorer,
    pub optimizer: Option<AdamW>,
    /// The best weights of the current phase.
    pub best_state: Option<StateDict>,
    pub progress: Progress,
    /// Called after every epoch boundary with the trainer (checkpointing, plots).
    pub progress_bar: indicatif::ProgressBar,
    /// When set, every step's windows are appended here (differential checks).
    pub window_log: Option<Vec<Vec<WindowRef>>>,
}

impl<'a> Trainer<'a> {
    fn ctx(&self, what: &str) -> Context<'a> {
        let p = &self.progress;
        Context {
            data: self.data,
            protocol: self.protocol,
            seed: derive_seed(self.seed, what, p.stage, p.phase, p.epoch),
        }
    }

    /// A fresh optimiser for the current phase (official: the prompts are in it only after pruning).
    pub fn new_optimizer(&self) -> AdamW {
        let t = &self.protocol.train;
        let cfg = AdamWConfig {
            lr: t.lr,
            beta1: t.beta1,
            beta2: t.beta2,
            eps: t.eps,
            weight_decay: t.weight_decay,
            clip_norm: t.grad_clip_norm,
        };
        let optimize_prompts = self.learner.cfg().switches.optimize_prompts || self.progress.phase == Phase::PostPrune;
        AdamW::new(cfg, self.learner.membership(optimize_prompts))
    }

    fn phase_epochs(&self) -> (usize, usize) {
        match self.progress.phase {
            Phase::Main => (self.protocol.train.epochs, self.protocol.train.eval_every),
            Phase::PostPrune => (self.protocol.packnet.post_prune_epochs, self.protocol.packnet.post_eval_every),
        }
    }

    /// Runs one epoch boundary of work: the stage's set-up if due, one epoch (train and/or
    /// evaluate), and the phase's or stage's end when reached. Returns false once the run is done.
    pub fn step(&mut self) -> Result<bool, LifelongError> {
        if self.progress.finished {
            return Ok(false);
        }
        if !self.progress.started {
            self.start_stage()?;
        }
        self.run_epoch()?;
        let (epochs, _) = self.phase_epochs();
        if self.progress.stopped || self.progress.epoch > epochs {
            self.end_phase()?;
        }
        Ok(!self.progress.finished)
    }

    fn start_stage(&mut self) -> Result<(), LifelongError> {
        let stage = self.progress.stage;
        let seed = derive_seed(self.seed, "begin_task", stage, Phase::Main, 0);
        if self.algo == AlgoKind::Multitask {
            self.learner.begin_multitask(seed)?;
        } else {
            self.learner.begin_task(stage, seed)?;
        }
        let ctx = self.ctx("start_task");
        self.algorithm.start_task(self.learner.as_mut(), stage, &ctx)?;
        self.optimizer = Some(self.new_optimizer());
        self.progress.started = true;
        tracing::info!(stage, tasks = ?self.stages[stage].learn, "stage starts");
        Ok(())
    }

    fn run_epoch(&mut self) -> Result<(), LifelongError> {
        let (epochs, every) = self.phase_epochs();
        let e = self.progress.epoch;
        let phase = self.progress.phase;
        let trains = phase == Phase::PostPrune || e > 0;
        let t0 = Instant::now();
        let (loss, lr, windows) = if trains { self.train_epoch(e, epochs)? } else { (None, None, 0) };
        let train_s = t0.elapsed().as_secs_f64();
        let t1 = Instant::now();
        let success = if e.is_multiple_of(every) { Some(self.evaluate_stage(e)?) } else { None };
        let eval_s = t1.elapsed().as_secs_f64();
        let stage = self.progress.stage as u32;
        self.progress.log.epochs.push(EpochRow {
            stage,
            phase,
            epoch: e as u32,
            loss,
            lr,
            windows,
            success,
            train_s,
            eval_s,
        });
        self.progress.log.timing.train_s += train_s;
        self.progress.epoch += 1;
        Ok(())
    }

    /// One training epoch; returns (mean loss, lr, windows seen).
    fn train_epoch(&mut self, e: usize, epochs: usize) -> Result<(Option<f64>, Option<f64>, u64), LifelongError> {
        let t = &self.protocol.train;
        let p = &self.progress;
        let (stage, phase) = (p.stage, p.phase);
        let step_index = if phase == Phase::Main { e - 1 } else { e };
        let lr = cosine_lr(step_index, t.lr, epochs, t.eta_min);
        let windows: Vec<WindowRef> =
            self.stages[stage].learn.iter().flat_map(|&task| task_windows(self.data, task)).collect();
        let order = epoch_order(&windows, derive_seed(self.seed, "order", stage, phase, e), t.max_windows_per_epoch);
        let replay = epoch_order(self.algorithm.replay_buffer(), derive_seed(self.seed, "replay", stage, phase, e), 0);
        let mut augment_rng = SplitMix64::new(derive_seed(self.seed, "augment", stage, phase, e));
        let augment = self.protocol.augmentation.enabled.then_some(&self.protocol.augmentation);
        let seq_len = self.learner.cfg().size.seq_len;
        let device = self.learner.device().clone();
        let mut opt =
            self.optimizer.take().ok_or_else(|| LifelongError::Checkpoint("no optimizer for the phase".into()))?;
        opt.config.lr = lr;
        let rule = self.algorithm.step_rule(phase);
        let (mut sum, mut steps, mut seen) = (0.0, 0usize, 0u64);
        let mut replay_at = 0;
        let dropout_seed = derive_seed(self.seed, "dropout", stage, phase, e);
        let bar = &self.progress_bar;
        bar.set_length(order.len().div_ceil(t.batch_size) as u64);
        bar.set_position(0);
        bar.set_message(format!("stage {stage} {phase:?} epoch {e}/{epochs}"));
        with_seed(&device, dropout_seed, || {
            for chunk in order.chunks(t.batch_size) {
                let mut batch_windows = chunk.to_vec();
                if !replay.is_empty() {
                    for _ in 0..t.replay_batch_size {
                        batch_windows.push(replay[replay_at % replay.len()]);
                        replay_at += 1;
                    }
                }
                let batch =
                    assemble(self.data, &batch_windows, seq_len, augment.map(|a| (a, &mut augment_rng)), &device);
                if let Some(log) = self.window_log.as_mut() {
                    log.push(batch_windows.clone());
                }
                let stats = self.learner.train_step(&batch, &mut opt, &rule);
                sum += stats.loss;
                steps += 1;
                seen += batch_windows.len() as u64;
                bar.inc(1);
            }
        });
        self.optimizer = Some(opt);
        self.progress.log.timing.train_windows += seen;
        let loss = (steps > 0).then(|| sum / steps as f64);
        if let Some(l) = loss {
            if !l.is_finite() {
                return Err(LifelongError::Config(format!(
                    "stage {stage} epoch {e}: the training loss is {l} (diverged); lower train.lr or check the data"
                )));
            }
        }
        tracing::info!(stage, ?phase, epoch = e, loss, lr, windows = seen, "trained");
        Ok((loss, Some(lr), seen))
    }

    /// Roll out the stage's task(s) with the current weights; the mean success is the stage's
    /// measure (Multitask: mean over tasks). Updates the best and early stopping.
    fn evaluate_stage(&mut self, e: usize) -> Result<f64, LifelongError> {
        let stage = self.progress.stage;
        let state = self.learner.state();
        let kind = if self.progress.phase == Phase::Main { "curve" } else { "post_prune" };
        let mut rates = Vec::new();
        for &task in &self.stages[stage].learn.clone() {
            let model_task = if self.algo == AlgoKind::Multitask { 0 } else { stage };
            let seed = derive_seed(self.seed, &format!("eval{task}"), stage, self.progress.phase, e);
            let records = self.rollout(state.clone(), model_task, task, seed)?;
            rates.push(self.record(stage, task, kind, Some(e), records));
        }
        let success = rates.iter().sum::<f64>() / rates.len() as f64;
        self.update_best(success, e, state);
        Ok(success)
    }

    fn update_best(&mut self, success: f64, e: usize, state: StateDict) {
        let improved = self.progress.best.is_none_or(|b| success > b.success);
        if improved {
            self.progress.best = Some(Best { success, epoch: e });
            self.best_state = Some(state);
            self.algorithm.on_improvement(self.learner.as_ref(), self.progress.stage);
        }
        let best = self.progress.best.map_or(success, |b| b.success);
        if self.protocol.train.early_stopping {
            let (rule, threshold) = match self.progress.phase {
                Phase::Main => (self.learner.cfg().lifelong.early_stop, MAIN_STOP_THRESHOLD),
                Phase::PostPrune => (EarlyStop::Code, self.algorithm.post_prune_threshold(self.protocol)),
            };
            let last = self.progress.last_success;
            self.progress.stopped = early_stop(rule, threshold, best, success, last, &mut self.progress.stop_counter);
        }
        self.progress.last_success = Some(success);
    }

    fn rollout(
        &mut self,
        state: StateDict,
        model_task: usize,
        task: usize,
        seed: u64,
    ) -> Result<Vec<EpisodeRecord>, LifelongError> {
        let evaluator = match &mut self.scorer {
            Scorer::Simulator(e) => e,
            Scorer::Scripted { successes, next } => {
                let k = successes[*next % successes.len()];
                *next += 1;
                let n = self.protocol.eval.episodes;
                return Ok((0..n).map(|i| EpisodeRecord { seed: i as u64, success: i < k, steps: 1 }).collect());
            }
        };
        let mut policy = self.learner.rollout(state, model_task)?;
        let td = &self.data.tasks[task];
        let before = evaluator.timing;
        let records = match self.protocol.eval.actions {
            EvalActions::Sampled => evaluator.evaluate(policy.as_mut(), &td.task, &td.embedding, seed)?,
            EvalActions::ModeMean => {
                evaluator.evaluate(&mut ModeMean(policy.as_mut()), &td.task, &td.embedding, seed)?
            }
        };
        let after = evaluator.timing;
        let t = &mut self.progress.log.timing;
        t.eval_policy_s += after.policy_s - before.policy_s;
        t.eval_env_s += after.env_s - before.env_s;
        t.env_steps += after.env_steps - before.env_steps;
        Ok(records)
    }

    /// Log `records` of `task` and return the success rate.
    fn record(
        &mut self,
        stage: usize,
        task: usize,
        kind: &str,
        epoch: Option<usize>,
        records: Vec<EpisodeRecord>,
    ) -> f64 {
        let successes = records.iter().filter(|r| r.success).count();
        let task_id = self.data.tasks[task].task.index as u32;
        let log = &mut self.progress.log;
        log.rates.push(RateRow {
            stage: stage as u32,
            task: task_id,
            kind: kind.into(),
            epoch: epoch.map(|e| e as u32),
            episodes: records.len() as u32,
            successes: successes as u32,
        });
        for r in records {
            log.episodes.push(EpisodeRow {
                stage: stage as u32,
                task: task_id,
                kind: kind.into(),
                epoch: epoch.map(|e| e as u32),
                episode: r,
            });
        }
        tracing::info!(stage, task = task_id, kind, epoch, successes, "evaluated");
        successes as f64 / self.protocol.eval.episodes as f64
    }

    fn end_phase(&mut self) -> Result<(), LifelongError> {
        let best = self
            .best_state
            .take()
            .ok_or_else(|| LifelongError::Checkpoint("a phase ended without an evaluation".into()))?;
        self.learner.set_state(best)?;
        let stage = self.progress.stage;
        let post = self.progress.phase == Phase::Main && self.algorithm.after_main(self.learner.as_mut(), stage)?;
        let p = &mut self.progress;
        (p.epoch, p.best, p.stop_counter, p.last_success, p.stopped) = (0, None, 0, None, false);
        if post {
            p.phase = Phase::PostPrune;
            self.optimizer = Some(self.new_optimizer());
            return Ok(());
        }
        self.end_stage()
    }

    fn end_stage(&mut self) -> Result<(), LifelongError> {
        let stage = self.progress.stage;
        let ctx = self.ctx("end_task");
        self.algorithm.end_task(self.learner.as_mut(), stage, &ctx)?;
        let state = self.learner.state();
        let evaluated: Vec<(usize, usize)> = match self.algo {
            AlgoKind::Multitask => self.stages[0].learn.iter().map(|&t| (0, t)).collect(),
            _ => (0..=stage).map(|j| (j, self.stages[j].learn[0])).collect(),
        };
        for (model_task, task) in evaluated {
            let view = self.algorithm.eval_view(state.clone(), model_task)?;
            let seed = derive_seed(self.seed, &format!("end{task}"), stage, Phase::Main, 0);
            let records = self.rollout(view, model_task, task, seed)?;
            self.record(stage, task, "end_of_task", None, records);
        }
        let p = &mut self.progress;
        p.stage += 1;
        p.phase = Phase::Main;
        p.started = false;
        p.finished = p.stage >= self.stages.len();
        self.optimizer = None;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// §5.3: the code stops at the 3rd evaluation counting from the first with best >= 0.95,
    /// whatever happens after; the paper after two consecutive declines once 95% was reached.
    #[test]
    fn early_stopping_follows_each_rule() {
        let run = |rule, curve: &[f64]| {
            let (mut best, mut counter, mut last) = (-1.0f64, 0, None);
            for (i, &s) in curve.iter().enumerate() {
                best = best.max(s);
                if early_stop(rule, 0.95, best, s, last, &mut counter) {
                    return Some(i);
                }
                last = Some(s);
            }
            None
        };
        assert_eq!(run(EarlyStop::Code, &[0.1, 0.95, 1.0, 1.0, 1.0, 1.0]), Some(3));
        assert_eq!(run(EarlyStop::Code, &[0.1, 0.5, 0.9]), None);
        assert_eq!(run(EarlyStop::Paper, &[0.1, 0.95, 1.0, 1.0, 1.0, 1.0]), None);
        assert_eq!(run(EarlyStop::Paper, &[0.1, 0.96, 0.9, 0.8, 0.9]), Some(3));
        assert_eq!(run(EarlyStop::Paper, &[0.1, 0.96, 0.9, 0.95, 0.9, 0.8]), Some(5));
        assert_eq!(run(EarlyStop::Paper, &[0.9, 0.8, 0.7]), None, "declines before reaching 95% do not count");
    }

    #[test]
    fn derived_seeds_differ_by_position_and_purpose() {
        let a = derive_seed(1, "order", 0, Phase::Main, 1);
        assert_eq!(a, derive_seed(1, "order", 0, Phase::Main, 1));
        for b in [
            derive_seed(2, "order", 0, Phase::Main, 1),
            derive_seed(1, "replay", 0, Phase::Main, 1),
            derive_seed(1, "order", 1, Phase::Main, 1),
            derive_seed(1, "order", 0, Phase::PostPrune, 1),
            derive_seed(1, "order", 0, Phase::Main, 2),
        ] {
            assert_ne!(a, b);
        }
    }

    #[test]
    fn multitask_is_one_stage_over_every_task() {
        assert_eq!(stage_plan(AlgoKind::Multitask, 3), vec![Stage { learn: vec![0, 1, 2] }]);
        assert_eq!(stage_plan(AlgoKind::Er, 2), vec![Stage { learn: vec![0] }, Stage { learn: vec![1] }]);
    }
}
