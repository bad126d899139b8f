//! `speci demo`: scripted-expert demonstrations of a suite, recorded as one
//! LeRobot v3.0 dataset. Each task gets `episodes` successful demonstrations from consecutive
//! seeds. Failed expert episodes are not recorded (LIBERO's datasets keep only successful
//! demonstrations); the seeds used and the seeds that failed are returned, so a run can be
//! repeated exactly.

use super::lerobot::{DatasetSpec, DatasetWriter};
use super::record::{episode_progress, record_episode};
use crate::config::InstructionText;
use crate::sim::env::{EnvConfig, RapierEnv};
use crate::sim::expert::{run_episode, ExpertConfig};
use crate::sim::render::{RenderOptions, Renderer};
use crate::sim::suites::Task;
use anyhow::{bail, Context};
use std::path::{Path, PathBuf};

/// Seeds tried per requested demonstration before a task is given up (by default; the expert
/// of the hardest task, the mug into the microwave, succeeds on about 40% of seeds).
pub const MAX_SEEDS_PER_DEMO: usize = 5;

/// What a recording run did.
#[derive(Debug, Clone, PartialEq)]
pub struct DemoSummary {
    pub root: PathBuf,
    /// Per task (its name): the seeds whose demonstrations were recorded.
    pub recorded: Vec<(String, Vec<u64>)>,
    /// (task name, seed) of expert episodes that failed and were skipped.
    pub failed: Vec<(String, u64)>,
}

/// How [`record_demos`] records: how many demonstrations, from which seeds, at what size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DemoRecording {
    /// Successful demonstrations per task.
    pub episodes: usize,
    /// The first layout seed tried.
    pub first_seed: u64,
    /// Camera height and width (pixels).
    pub image_size: usize,
    /// Seeds tried per requested demonstration before a task is given up.
    pub max_seeds_per_demo: usize,
    /// The task text stored with each episode (the one the model embeds).
    pub instruction_text: InstructionText,
    /// The experts' settings (their noise, DART perturbations included).
    pub expert: ExpertConfig,
}

impl DemoRecording {
    /// `episodes` demonstrations per task from seed 0 at `image_size`, the experts' defaults.
    pub fn new(episodes: usize, image_size: usize) -> Self {
        DemoRecording {
            episodes,
            first_seed: 0,
            image_size,
            max_seeds_per_demo: MAX_SEEDS_PER_DEMO,
            instruction_text: InstructionText::Filename,
            expert: ExpertConfig::default(),
        }
    }
}

/// Records `episodes` successful expert demonstrations of every task into a new dataset at
/// `root` (both cameras at `image_size`), trying at most `max_seeds_per_demo * episodes` seeds
/// per task; each episode's task text is the one switch `instruction_text` says the model embeds.
/// The dataset appears only when every task is done.
pub fn record_demos(root: &Path, tasks: &[Task], recording: DemoRecording) -> anyhow::Result<DemoSummary> {
    let DemoRecording { episodes, first_seed, image_size, max_seeds_per_demo, instruction_text, expert } = recording;
    if episodes == 0 || max_seeds_per_demo == 0 {
        bail!("episodes ({episodes}) and max_seeds_per_demo ({max_seeds_per_demo}) must be at least 1");
    }
    if !(expert.noise.dart_std.is_finite() && expert.noise.dart_std >= 0.0) {
        bail!("dart_std {}: expected a finite value >= 0", expert.noise.dart_std);
    }
    let mut writer = DatasetWriter::create(root, DatasetSpec::libero(image_size))?;
    let bar = episode_progress((tasks.len() * episodes) as u64);
    let renderer = Renderer::new(RenderOptions::default())?;
    let mut env = RapierEnv::new(EnvConfig { image_size, ..EnvConfig::default() }, Some(Box::new(renderer)));
    let mut summary = DemoSummary { root: root.to_path_buf(), recorded: Vec::new(), failed: Vec::new() };
    for task in tasks {
        let mut seeds = Vec::new();
        let last_seed = first_seed + (max_seeds_per_demo * episodes) as u64;
        let mut seed = first_seed;
        while seeds.len() < episodes {
            if seed >= last_seed {
                bail!(
                    "{}: only {} of {episodes} expert episodes succeeded with seeds {first_seed}..{last_seed}",
                    task.name,
                    seeds.len()
                );
            }
            let mut frames = Vec::new();
            let demo = run_episode(&mut env, task, seed, expert, |obs, action, _| frames.push((obs.clone(), *action)))
                .with_context(|| format!("{}, seed {seed}", task.name))?;
            if demo.success {
                let mut frames = frames.into_iter();
                record_episode(&mut writer, task.model_text(instruction_text), || frames.next(), &bar)?;
                seeds.push(seed);
            } else {
                summary.failed.push((task.name.clone(), seed));
            }
            seed += 1;
        }
        summary.recorded.push((task.name.clone(), seeds));
    }
    bar.finish_and_clear();
    summary.root = writer.finish()?;
    Ok(summary)
}
