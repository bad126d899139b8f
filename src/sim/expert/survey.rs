//! The experts' survey (`speci experts`): every (task, seed) episode of a list, run in parallel
//! on rayon's pool with a progress bar, aggregated per task into the rows of the success table
//! ([`TaskSuccess`], in the order of the tasks; the table's text is `report::experts`).

use super::rollout::{run_episode, trace_episode, Demo, RolloutError};
use super::ExpertConfig;
use crate::sim::env::{Env, EnvConfig, RapierEnv};
use crate::sim::robot::PalmModel;
use crate::sim::suites::Task;
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;

/// Which simulator runs the episodes (`speci experts --backend`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, clap::ValueEnum)]
pub enum Backend {
    Rapier,
    /// Needs the `mujoco` feature (on in scripts/cargo.sh).
    Mujoco,
}

/// What a survey runs: the simulator, its settings, and the experts'.
#[derive(Debug, Clone, Copy)]
pub struct SurveyConfig {
    pub backend: Backend,
    pub env: EnvConfig,
    pub expert: ExpertConfig,
}

/// The settings `speci experts` can change: the environment's defaults otherwise.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SurveySwitches {
    pub backend: Backend,
    /// Tie grasped objects to the palm ([`crate::sim::robot::GripperConfig::attach_on_grasp`];
    /// Rapier only).
    pub attach_on_grasp: bool,
    pub palm: PalmModel,
    /// [`crate::sim::physics::PhysicsConfig::articulation_extra_iterations`] (Rapier only).
    pub articulation_extra_iterations: usize,
    /// [`ExpertConfig::max_replans`].
    pub max_replans: usize,
}

/// A switch that the chosen backend does not have.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("the attach-on-grasp rule exists only in the Rapier backend")]
pub struct AttachNeedsRapier;

impl SurveyConfig {
    /// The environment's and the experts' defaults with `switches` applied.
    pub fn new(switches: SurveySwitches) -> Result<Self, AttachNeedsRapier> {
        if switches.attach_on_grasp && switches.backend == Backend::Mujoco {
            return Err(AttachNeedsRapier);
        }
        let mut env = EnvConfig::default();
        env.gripper.attach_on_grasp = switches.attach_on_grasp;
        env.gripper.palm = switches.palm;
        env.physics.articulation_extra_iterations = switches.articulation_extra_iterations;
        Ok(SurveyConfig {
            backend: switches.backend,
            env,
            expert: ExpertConfig { max_replans: switches.max_replans, ..Default::default() },
        })
    }
}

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
        if self.episodes == 0 {
            0.0
        } else {
            self.successes as f64 / self.episodes as f64
        }
    }
}

/// An episode that could not be run (an env or planning error; an expert that fails its task
/// is a row's failure instead).
#[derive(Debug, thiserror::Error)]
#[error("{suite} task {index} seed {seed}")]
pub struct EpisodeError {
    pub suite: String,
    pub index: usize,
    pub seed: u64,
    #[source]
    pub source: RolloutError,
}

/// Every episode of `tasks` x `seeds` under `config`, one row per task in the order of
/// `tasks`. The first episode (in task, then seed order) that cannot be run is the error.
pub fn run(tasks: &[Task], seeds: &[u64], config: &SurveyConfig) -> Result<Vec<TaskSuccess>, EpisodeError> {
    let jobs: Vec<(usize, u64)> = (0..tasks.len()).flat_map(|t| seeds.iter().map(move |&s| (t, s))).collect();
    let bar = ProgressBar::new(jobs.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} episodes [{elapsed_precise} < {eta_precise}] {msg}")
            .expect("static template"),
    );
    let outcomes: Vec<Result<(usize, u64, Demo), EpisodeError>> = jobs
        .par_iter()
        .map(|&(t, seed)| {
            let task = &tasks[t];
            let demo = episode(config, task, seed, None).map_err(|source| EpisodeError {
                suite: task.suite.to_string(),
                index: task.index,
                seed,
                source,
            })?;
            bar.inc(1);
            Ok((t, seed, demo))
        })
        .collect();
    bar.finish();
    let mut rows: Vec<TaskSuccess> = tasks
        .iter()
        .map(|t| TaskSuccess {
            suite: t.suite.to_string(),
            index: t.index,
            task: t.instruction.clone(),
            episodes: 0,
            successes: 0,
            replanned: 0,
            mean_steps: 0.0,
            failures: vec![],
        })
        .collect();
    for outcome in outcomes {
        let (t, seed, demo) = outcome?;
        let row = &mut rows[t];
        row.episodes += 1;
        row.successes += demo.success as usize;
        row.replanned += (demo.success && demo.replans > 0) as usize;
        // The sum of the steps until every episode is in, then the mean.
        row.mean_steps += demo.steps as f64;
        if let Some(why) = demo.failure {
            row.failures.push(format!("seed {seed}: {why}"));
        }
    }
    for row in &mut rows {
        row.mean_steps /= row.episodes.max(1) as f64;
    }
    Ok(rows)
}

/// The episodes of `task` at `seeds`, one after another, each traced into `out`
/// (`speci experts --trace`: [`trace_episode`]) between a header and how it ended; like the
/// trace lines, these are best effort (a failed write is not an error of the episode).
pub fn trace(
    config: &SurveyConfig,
    task: &Task,
    seeds: &[u64],
    out: &mut dyn std::io::Write,
) -> Result<(), EpisodeError> {
    for &seed in seeds {
        let _ = writeln!(out, "== {} task {} seed {seed}: {}", task.suite, task.index, task.instruction);
        let demo = episode(config, task, seed, Some(&mut *out)).map_err(|source| EpisodeError {
            suite: task.suite.to_string(),
            index: task.index,
            seed,
            source,
        })?;
        let _ = writeln!(
            out,
            "== {} after {} steps, {} replans{}",
            if demo.success { "success" } else { "failure" },
            demo.steps,
            demo.replans,
            demo.failure.map(|f| format!(": {f}")).unwrap_or_default()
        );
    }
    Ok(())
}

/// One expert episode of `task` at `seed` under `config`, without cameras; with `trace`, the
/// episode's trace goes there ([`trace_episode`]).
pub fn episode(
    config: &SurveyConfig,
    task: &Task,
    seed: u64,
    trace: Option<&mut dyn std::io::Write>,
) -> Result<Demo, RolloutError> {
    let run = |env: &mut dyn Env| match trace {
        Some(mut out) => trace_episode(env, task, seed, config.expert, &mut out),
        None => run_episode(env, task, seed, config.expert, |_, _, _| {}),
    };
    match config.backend {
        Backend::Rapier => run(&mut RapierEnv::new(config.env, None)),
        #[cfg(feature = "mujoco")]
        Backend::Mujoco => run(&mut crate::sim::mujoco_backend::MujocoEnv::for_task(task, seed)
            .map_err(crate::sim::env::EnvError::from)?
            .with_renderer(config.env, None)),
        #[cfg(not(feature = "mujoco"))]
        Backend::Mujoco => Err(RolloutError::NoMujoco),
    }
}
