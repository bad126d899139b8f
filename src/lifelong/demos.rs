//! The training data of a run: the scripted-expert demonstrations of a suite as a LeRobot v3
//! dataset (`speci demo`), recorded once per (suite, protocol) into the user's cache and read
//! back into memory, with each task's frozen instruction embedding.
//!
//! Data path (docs/architecture.md): Expert -> Episode -> LeRobot dataset -> here -> windows.

use super::protocol::Protocol;
use super::LifelongError;
use crate::config::InstructionText;
use crate::data::lerobot::{DatasetReader, FeatureNames};
use crate::sim::suites::Task;
use std::path::{Path, PathBuf};

/// Bump when the simulator or the experts change what a recorded demonstration holds: it is part
/// of the cached datasets' folder names, so stale recordings are never reused.
pub const DEMO_VERSION: u32 = 1;

/// Demonstration seeds are below this; evaluation seeds start here (disjoint by construction).
pub const DEMO_SEED_LIMIT: u64 = 1_000_000;

/// The user's cache for runs and datasets: `$SPECI_CACHE`, else `$XDG_CACHE_HOME/speci-rs`,
/// else `~/.cache/speci-rs`.
pub fn cache_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os("SPECI_CACHE") {
        return PathBuf::from(dir);
    }
    let base = std::env::var_os("XDG_CACHE_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache")))
        .unwrap_or_else(|| PathBuf::from(".cache"));
    base.join("speci-rs")
}

/// One demonstration in memory: images HWC u8 frame after frame, proprio and actions per step.
#[derive(Debug, Clone, PartialEq)]
pub struct Demo {
    pub len: usize,
    pub agentview: Vec<u8>,
    pub eye_in_hand: Vec<u8>,
    pub joint_states: Vec<[f32; 7]>,
    pub gripper_states: Vec<[f32; 2]>,
    pub actions: Vec<[f32; 7]>,
}

/// One task's demonstrations and its instruction embedding.
#[derive(Debug, Clone)]
pub struct TaskDemos {
    pub task: Task,
    /// The text the model embeds (switch `instruction_text`).
    pub text: String,
    pub embedding: Vec<f32>,
    pub demos: Vec<Demo>,
}

/// A suite's training data.
#[derive(Debug, Clone)]
pub struct SuiteData {
    pub image_size: usize,
    pub tasks: Vec<TaskDemos>,
}

impl SuiteData {
    /// Windows (frames) of every demonstration of `task`.
    pub fn frames(&self, task: usize) -> usize {
        self.tasks[task].demos.iter().map(|d| d.len).sum()
    }
}

/// Where the dataset of `suite` under `protocol` lives in the cache.
pub fn dataset_dir(
    cache: &Path,
    suite: &str,
    protocol: &Protocol,
    image_size: usize,
    text: InstructionText,
) -> PathBuf {
    let d = &protocol.data;
    let text = match text {
        InstructionText::Filename => "filename",
        InstructionText::Bddl => "bddl",
    };
    // DART data get their own folder; the default's name is the one it always had.
    let dart = if d.dart_std > 0.0 { format!("-dart{}", d.dart_std) } else { String::new() };
    cache.join("datasets").join(format!(
        "{suite}-{image_size}px-{}demos-seed{}{dart}-{text}-v{DEMO_VERSION}",
        d.demos_per_task, d.first_demo_seed
    ))
}

/// The dataset at `dir`, recorded first when it does not exist (atomically: a half-written
/// recording never appears under the final name).
pub fn ensure_dataset(
    dir: &Path,
    tasks: &[Task],
    protocol: &Protocol,
    image_size: usize,
    text: InstructionText,
) -> Result<(), LifelongError> {
    if dir.join("meta/info.json").is_file() {
        return Ok(());
    }
    // One recorder at a time (parallel runs and tests share the cache); the others wait, then
    // find the dataset.
    let parent = dir.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).map_err(|e| LifelongError::io(parent, e))?;
    let lock_path = dir.with_extension("lock");
    let lock = std::fs::File::create(&lock_path).map_err(|e| LifelongError::io(&lock_path, e))?;
    lock.lock().map_err(|e| LifelongError::io(&lock_path, e))?;
    if dir.join("meta/info.json").is_file() {
        return Ok(());
    }
    let d = &protocol.data;
    let last = d.first_demo_seed + (crate::data::demo::MAX_SEEDS_PER_DEMO * d.demos_per_task) as u64;
    if last > DEMO_SEED_LIMIT {
        return Err(LifelongError::Config(format!("data.first_demo_seed {}: demonstration seeds must stay below {DEMO_SEED_LIMIT} (evaluation seeds start there)", d.first_demo_seed)));
    }
    tracing::info!(dataset = %dir.display(), demos = d.demos_per_task, "recording expert demonstrations");
    let mut recording = crate::data::demo::DemoRecording {
        first_seed: d.first_demo_seed,
        instruction_text: text,
        ..crate::data::demo::DemoRecording::new(d.demos_per_task, image_size)
    };
    recording.expert.noise.dart_std = d.dart_std;
    crate::data::demo::record_demos(dir, tasks, recording)
        .map_err(|e| LifelongError::Data(format!("recording {}: {e:#}", dir.display())))?;
    Ok(())
}

/// Read `tasks`' demonstrations from the dataset at `dir` (episodes matched by task text, in
/// file order) with their embeddings from the cache at `embeddings`.
pub fn load_suite(
    dir: &Path,
    tasks: &[Task],
    text: InstructionText,
    image_size: usize,
    embeddings: &Path,
) -> Result<SuiteData, LifelongError> {
    let cache = crate::model::text::load_embedding_cache(embeddings).map_err(|e| LifelongError::Data(e.to_string()))?;
    let reader = DatasetReader::open(dir, FeatureNames::speci()).map_err(|e| LifelongError::Data(e.to_string()))?;
    let episodes = reader.read_all().map_err(|e| LifelongError::Data(e.to_string()))?;
    let mut out = Vec::new();
    for task in tasks {
        let text = task.model_text(text).to_owned();
        let embedding = cache.embeddings.get(&text).cloned().ok_or_else(|| {
            LifelongError::Data(format!(
                "{}: no embedding of {text:?} (rebuild it with `speci embed --write-cache`)",
                embeddings.display()
            ))
        })?;
        let demos = episodes
            .iter()
            .filter(|e| e.task == text)
            .map(|e| to_demo(e, image_size))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|m| LifelongError::Data(format!("{}: {m}", dir.display())))?;
        if demos.is_empty() {
            return Err(LifelongError::Data(format!("{}: no episode of task {text:?}", dir.display())));
        }
        out.push(TaskDemos { task: task.clone(), text, embedding, demos });
    }
    Ok(SuiteData { image_size, tasks: out })
}

fn to_demo(e: &crate::data::lerobot::Episode, image_size: usize) -> Result<Demo, String> {
    let images = |frames: &[crate::sim::interface::Image], name: &str| -> Result<Vec<u8>, String> {
        let mut out = Vec::with_capacity(frames.len() * image_size * image_size * 3);
        for (i, im) in frames.iter().enumerate() {
            if im.height != image_size || im.width != image_size {
                return Err(format!(
                    "episode {} frame {i}: {name} is {}x{}, the protocol's model expects {image_size}x{image_size}",
                    e.episode_index, im.height, im.width
                ));
            }
            out.extend_from_slice(&im.rgb);
        }
        Ok(out)
    };
    let joints = e.joint_state.clone().ok_or_else(|| format!("episode {}: no joint states", e.episode_index))?;
    Ok(Demo {
        len: e.len(),
        agentview: images(&e.agentview, "agentview")?,
        eye_in_hand: images(&e.eye_in_hand, "eye_in_hand")?,
        joint_states: joints,
        gripper_states: e.state.iter().map(|s| [s[6], s[7]]).collect(),
        actions: e.action.clone(),
    })
}
