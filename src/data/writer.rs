//! Writing a LeRobot v3.0 dataset, episode by episode (the layout is in [`super::lerobot`]).
//!
//! Atomic: everything is written into a hidden sibling folder `.NAME.partial-PID-N` and renamed to
//! `NAME` by [`DatasetWriter::finish`] after every file has been synced, so a crash or kill
//! mid-write never leaves anything at the final path (and no `meta/info.json` anywhere a reader
//! looks). Dropping an unfinished writer deletes its partial folder; a crashed writer's folder is
//! removed by the next [`DatasetWriter::create`] next to it once its process is gone.

use super::lerobot::{
    encode_png, format_path, next_file, DatasetSpec, CHUNK_SIZE, CODEBASE_VERSION, DATA_PATH, EPISODES_PATH, STATE_DIM,
    VIDEO_FILE_SIZE_MB,
};
use super::parquet_io::{write_parquet, Column};
use super::stats::{ImageStats, VectorStats};
use super::{DataError, Result};
use crate::sim::interface::{Image, Observation, ACTION_DIM, JOINT_DIM};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Frames of one episode or one data file, column by column.
#[derive(Default)]
struct Frames {
    agentview: Vec<Vec<u8>>,
    eye_in_hand: Vec<Vec<u8>>,
    state: Vec<f32>,
    joint_state: Vec<f32>,
    action: Vec<f32>,
    timestamp: Vec<f32>,
    frame_index: Vec<i64>,
    episode_index: Vec<i64>,
    index: Vec<i64>,
    task_index: Vec<i64>,
    /// Encoded size, for closing data files near `data_file_size_mb`.
    bytes: usize,
}

impl Frames {
    fn len(&self) -> usize {
        self.index.len()
    }

    fn append(&mut self, other: Frames) {
        self.agentview.extend(other.agentview);
        self.eye_in_hand.extend(other.eye_in_hand);
        self.state.extend(other.state);
        self.joint_state.extend(other.joint_state);
        self.action.extend(other.action);
        self.timestamp.extend(other.timestamp);
        self.frame_index.extend(other.frame_index);
        self.episode_index.extend(other.episode_index);
        self.index.extend(other.index);
        self.task_index.extend(other.task_index);
        self.bytes += other.bytes;
    }
}

/// Running stats of every feature (stats.json).
struct FeatureStats {
    agentview: ImageStats,
    eye_in_hand: ImageStats,
    state: VectorStats,
    joint_state: VectorStats,
    action: VectorStats,
}

impl FeatureStats {
    fn new() -> Self {
        FeatureStats {
            agentview: ImageStats::default(),
            eye_in_hand: ImageStats::default(),
            state: VectorStats::new(STATE_DIM),
            joint_state: VectorStats::new(JOINT_DIM),
            action: VectorStats::new(ACTION_DIM),
        }
    }

    fn merge(&mut self, other: FeatureStats) {
        self.agentview.merge(&other.agentview);
        self.eye_in_hand.merge(&other.eye_in_hand);
        self.state.merge(other.state);
        self.joint_state.merge(other.joint_state);
        self.action.merge(other.action);
    }
}

/// The episode being recorded.
struct OpenEpisode {
    task_index: i64,
    frames: Frames,
    stats: FeatureStats,
}

/// One row of meta/episodes.
struct EpisodeRow {
    length: usize,
    task: String,
    chunk_index: usize,
    file_index: usize,
    from: usize,
    to: usize,
}

/// What [`DatasetWriter::end_episode`] recorded.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EpisodeSummary {
    pub episode_index: usize,
    pub length: usize,
    pub task_index: usize,
}

/// Records episodes into a new LeRobot v3.0 dataset:
/// `create` -> (`begin_episode` -> `push_frame`* -> `end_episode` | `discard_episode`)* -> `finish`.
pub struct DatasetWriter {
    root: PathBuf,
    staging: PathBuf,
    spec: DatasetSpec,
    tasks: Vec<String>,
    task_lookup: HashMap<String, i64>,
    episodes: Vec<EpisodeRow>,
    /// Finished episodes not yet in a data file.
    pending: Frames,
    file: (usize, usize),
    open: Option<OpenEpisode>,
    stats: FeatureStats,
    total_frames: usize,
    finished: bool,
    failed: bool,
}

impl DatasetWriter {
    /// Starts a dataset that will appear at `root` when [`finish`](Self::finish) succeeds.
    /// `root` must not exist yet; its parent is created if needed.
    pub fn create(root: impl AsRef<Path>, spec: DatasetSpec) -> Result<Self> {
        spec.validate()?;
        let root = root.as_ref().to_path_buf();
        if root.exists() {
            return Err(DataError::Exists { path: root });
        }
        let name = root
            .file_name()
            .and_then(|n| n.to_str())
            .ok_or_else(|| {
                DataError::Usage(format!("{}: a dataset path needs a UTF-8 final component", root.display()))
            })?
            .to_string();
        let parent = root.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new(".")).to_path_buf();
        std::fs::create_dir_all(&parent).map_err(|e| DataError::io(&parent, e))?;
        remove_stale_partials(&parent, &name);
        // PID (for stale-folder clean-up) and a per-process counter (two writers in one process).
        static WRITERS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
        let n = WRITERS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let staging = parent.join(format!(".{name}.partial-{}-{n}", std::process::id()));
        std::fs::create_dir(&staging)
            .and_then(|_| std::fs::create_dir(staging.join("meta")))
            .map_err(|e| DataError::io(&staging, e))?;
        Ok(DatasetWriter {
            root,
            staging,
            spec,
            tasks: Vec::new(),
            task_lookup: HashMap::new(),
            episodes: Vec::new(),
            pending: Frames::default(),
            file: (0, 0),
            open: None,
            stats: FeatureStats::new(),
            total_frames: 0,
            finished: false,
            failed: false,
        })
    }

    /// The folder being written (hidden until `finish`).
    pub fn staging_dir(&self) -> &Path {
        &self.staging
    }

    pub fn num_episodes(&self) -> usize {
        self.episodes.len()
    }

    pub fn total_frames(&self) -> usize {
        self.total_frames
    }

    /// Opens a new episode for the language instruction `task`.
    pub fn begin_episode(&mut self, task: &str) -> Result<()> {
        self.check_usable()?;
        if self.open.is_some() {
            return Err(DataError::Usage(
                "begin_episode: the previous episode is still open (end_episode or discard_episode first)".into(),
            ));
        }
        if task.is_empty() {
            return Err(DataError::Usage("begin_episode: the task string is empty".into()));
        }
        let next = self.tasks.len() as i64;
        let task_index = *self.task_lookup.entry(task.to_string()).or_insert(next);
        if task_index == next {
            self.tasks.push(task.to_string());
        }
        self.open = Some(OpenEpisode { task_index, frames: Frames::default(), stats: FeatureStats::new() });
        Ok(())
    }

    /// Appends one frame: the observation the action was chosen from, and the action.
    pub fn push_frame(&mut self, obs: &Observation, action: &[f64; ACTION_DIM]) -> Result<()> {
        let episode_index = self.episodes.len() as i64;
        let global_index = self.total_frames + self.open.as_ref().map_or(0, |e| e.frames.len());
        let (h, w) = (self.spec.image_height, self.spec.image_width);
        let fps = self.spec.fps as f64;
        let open = self
            .open
            .as_mut()
            .ok_or_else(|| DataError::Usage("push_frame: no open episode (begin_episode first)".into()))?;
        let frame = open.frames.len();
        let at = |what: &str| format!("episode {episode_index}, frame {frame}: {what}");
        for (name, image) in [("agentview_rgb", &obs.agentview_rgb), ("eye_in_hand_rgb", &obs.eye_in_hand_rgb)] {
            check_image(image, h, w).map_err(|e| DataError::Usage(at(&format!("{name} {e}"))))?;
        }
        let state: Vec<f32> = obs.ee_states.iter().chain(&obs.gripper_states).map(|&v| v as f32).collect();
        let joints: Vec<f32> = obs.joint_states.iter().map(|&v| v as f32).collect();
        let act: Vec<f32> = action.iter().map(|&v| v as f32).collect();
        let sources: [(&str, Vec<f64>, &[f32]); 3] = [
            ("state", obs.ee_states.iter().chain(&obs.gripper_states).copied().collect(), &state),
            ("joint_states", obs.joint_states.to_vec(), &joints),
            ("action", action.to_vec(), &act),
        ];
        for (name, source, stored) in sources {
            if let Some(i) = stored.iter().position(|v| !v.is_finite()) {
                return Err(DataError::Usage(at(&format!("{name}[{i}] = {:e} is not a finite float32", source[i]))));
            }
        }
        let pngs = [encode_png(&obs.agentview_rgb), encode_png(&obs.eye_in_hand_rgb)];
        let f = &mut open.frames;
        f.bytes += pngs.iter().map(Vec::len).sum::<usize>() + 4 * (state.len() + joints.len() + act.len()) + 36;
        let [agentview, eye_in_hand] = pngs;
        f.agentview.push(agentview);
        f.eye_in_hand.push(eye_in_hand);
        open.stats.agentview.push(&obs.agentview_rgb);
        open.stats.eye_in_hand.push(&obs.eye_in_hand_rgb);
        open.stats.state.push(&state);
        open.stats.joint_state.push(&joints);
        open.stats.action.push(&act);
        f.state.extend(state);
        f.joint_state.extend(joints);
        f.action.extend(act);
        f.timestamp.push((frame as f64 / fps) as f32);
        f.frame_index.push(frame as i64);
        f.episode_index.push(episode_index);
        f.index.push(global_index as i64);
        f.task_index.push(open.task_index);
        Ok(())
    }

    /// Closes the open episode; it becomes part of the dataset.
    pub fn end_episode(&mut self) -> Result<EpisodeSummary> {
        self.check_usable()?;
        let open = self.open.take().ok_or_else(|| DataError::Usage("end_episode: no open episode".into()))?;
        let length = open.frames.len();
        if length == 0 {
            self.open = Some(open);
            return Err(DataError::Usage("end_episode: the episode has no frames (discard_episode drops it)".into()));
        }
        let limit = (self.spec.data_file_size_mb * 1e6) as usize;
        if self.pending.len() > 0 && self.pending.bytes + open.frames.bytes > limit {
            self.flush_data_file()?;
        }
        let from = self.total_frames;
        let episode_index = self.episodes.len();
        self.episodes.push(EpisodeRow {
            length,
            task: self.tasks[open.task_index as usize].clone(),
            chunk_index: self.file.0,
            file_index: self.file.1,
            from,
            to: from + length,
        });
        self.total_frames += length;
        self.pending.append(open.frames);
        self.stats.merge(open.stats);
        Ok(EpisodeSummary { episode_index, length, task_index: open.task_index as usize })
    }

    /// Drops the open episode (e.g. an expert that failed); its task stays in tasks.parquet only
    /// if another episode uses it.
    pub fn discard_episode(&mut self) -> Result<()> {
        let open = self.open.take().ok_or_else(|| DataError::Usage("discard_episode: no open episode".into()))?;
        let idx = open.task_index as usize;
        if idx + 1 == self.tasks.len() && !self.episodes.iter().any(|e| e.task == self.tasks[idx]) {
            let task = self.tasks.pop().expect("idx < len");
            self.task_lookup.remove(&task);
        }
        Ok(())
    }

    /// After an I/O error the buffered frames are gone: the writer refuses everything but drop.
    fn check_usable(&self) -> Result<()> {
        if self.failed {
            return Err(DataError::Usage(
                "an earlier write failed; this dataset cannot be completed (drop the writer)".into(),
            ));
        }
        Ok(())
    }

    fn flush_data_file(&mut self) -> Result<()> {
        self.failed = true; // until the file is written
        let frames = std::mem::take(&mut self.pending);
        let path = self.staging.join(format_path(DATA_PATH, self.file.0, self.file.1));
        create_parent(&path)?;
        let n = &self.spec.names;
        let mut columns = vec![
            (n.agentview.clone(), Column::Image(frames.agentview)),
            (n.eye_in_hand.clone(), Column::Image(frames.eye_in_hand)),
            (n.state.clone(), Column::F32Vector { values: frames.state, width: STATE_DIM }),
        ];
        if let Some(joint) = &n.joint_state {
            columns.push((joint.clone(), Column::F32Vector { values: frames.joint_state, width: JOINT_DIM }));
        }
        columns.extend([
            (n.action.clone(), Column::F32Vector { values: frames.action, width: ACTION_DIM }),
            ("timestamp".into(), Column::F32(frames.timestamp)),
            ("frame_index".into(), Column::I64(frames.frame_index)),
            ("episode_index".into(), Column::I64(frames.episode_index)),
            ("index".into(), Column::I64(frames.index)),
            ("task_index".into(), Column::I64(frames.task_index)),
        ]);
        write_parquet(&path, columns, &[])?;
        self.file = next_file(self.file.0, self.file.1);
        self.failed = false;
        Ok(())
    }

    /// Writes the metadata and moves the dataset into place; returns its path.
    pub fn finish(mut self) -> Result<PathBuf> {
        self.check_usable()?;
        if self.open.is_some() {
            return Err(DataError::Usage(
                "finish: an episode is still open (end_episode or discard_episode first)".into(),
            ));
        }
        if self.episodes.is_empty() {
            return Err(DataError::Usage("finish: no episodes recorded".into()));
        }
        if self.pending.len() > 0 {
            self.flush_data_file()?;
        }
        self.write_episodes()?;
        self.write_tasks()?;
        self.write_json("meta/stats.json", &self.stats_json())?;
        // info.json last: a dataset folder without it never reads as complete.
        self.write_json("meta/info.json", &self.info_json())?;
        sync_dir(&self.staging.join("meta"))?;
        if self.root.exists() {
            return Err(DataError::Exists { path: self.root.clone() });
        }
        std::fs::rename(&self.staging, &self.root).map_err(|e| DataError::io(&self.root, e))?;
        if let Some(parent) = self.root.parent() {
            sync_dir(if parent.as_os_str().is_empty() { Path::new(".") } else { parent })?;
        }
        self.finished = true;
        Ok(self.root.clone())
    }

    fn write_episodes(&self) -> Result<()> {
        let path = self.staging.join(format_path(EPISODES_PATH, 0, 0));
        create_parent(&path)?;
        let e = &self.episodes;
        let ints = |f: &dyn Fn(&EpisodeRow) -> usize| Column::I64(e.iter().map(|r| f(r) as i64).collect());
        let columns = vec![
            ("episode_index".into(), Column::I64((0..e.len() as i64).collect())),
            ("tasks".into(), Column::StrList(e.iter().map(|r| vec![r.task.clone()]).collect())),
            ("length".into(), ints(&|r| r.length)),
            ("data/chunk_index".into(), ints(&|r| r.chunk_index)),
            ("data/file_index".into(), ints(&|r| r.file_index)),
            ("dataset_from_index".into(), ints(&|r| r.from)),
            ("dataset_to_index".into(), ints(&|r| r.to)),
            ("meta/episodes/chunk_index".into(), Column::I64(vec![0; e.len()])),
            ("meta/episodes/file_index".into(), Column::I64(vec![0; e.len()])),
        ];
        write_parquet(&path, columns, &[])
    }

    /// tasks.parquet as `pd.DataFrame({"task_index": ...}, index=tasks).to_parquet()` writes it.
    fn write_tasks(&self) -> Result<()> {
        let path = self.staging.join("meta/tasks.parquet");
        let columns = vec![
            ("task_index".into(), Column::I64((0..self.tasks.len() as i64).collect())),
            (PANDAS_INDEX.into(), Column::Str(self.tasks.clone())),
        ];
        write_parquet(&path, columns, &[("pandas", pandas_metadata())])
    }

    fn stats_json(&self) -> serde_json::Value {
        let n = &self.spec.names;
        let s = &self.stats;
        let mut out = serde_json::Map::new();
        let mut put = |name: &str, stats: Option<super::stats::FeatureStats>, image: bool| {
            if let Some(stats) = stats {
                out.insert(name.to_string(), stats.to_json(image));
            }
        };
        put(&n.agentview, s.agentview.finish(), true);
        put(&n.eye_in_hand, s.eye_in_hand.finish(), true);
        put(&n.state, s.state.finish(), false);
        if let Some(joint) = &n.joint_state {
            put(joint, s.joint_state.finish(), false);
        }
        put(&n.action, s.action.finish(), false);
        // The five default columns, from the episode lengths alone.
        let mut scalar = |name: &str, values: &mut dyn Iterator<Item = f64>| {
            let mut v = VectorStats::new(1);
            values.for_each(|x| v.push(&[x as f32]));
            put(name, v.finish(), false);
        };
        let fps = self.spec.fps as f64;
        let frames = || self.episodes.iter().enumerate().flat_map(|(i, e)| (0..e.length).map(move |f| (i, f)));
        scalar("timestamp", &mut frames().map(|(_, f)| (f as f64 / fps) as f32 as f64));
        scalar("frame_index", &mut frames().map(|(_, f)| f as f64));
        scalar("episode_index", &mut frames().map(|(i, _)| i as f64));
        scalar("index", &mut (0..self.total_frames).map(|i| i as f64));
        let task_of = |i: usize| self.task_lookup[&self.episodes[i].task] as f64;
        scalar("task_index", &mut frames().map(|(i, _)| task_of(i)));
        serde_json::Value::Object(out)
    }

    fn info_json(&self) -> serde_json::Value {
        serde_json::json!({
            "codebase_version": CODEBASE_VERSION,
            "robot_type": self.spec.robot_type,
            "total_episodes": self.episodes.len(),
            "total_frames": self.total_frames,
            "total_tasks": self.tasks.len(),
            "chunks_size": CHUNK_SIZE,
            "data_files_size_in_mb": whole_if_integral(self.spec.data_file_size_mb),
            "video_files_size_in_mb": whole_if_integral(VIDEO_FILE_SIZE_MB),
            "fps": self.spec.fps,
            "splits": {"train": format!("0:{}", self.episodes.len())},
            "data_path": DATA_PATH,
            "video_path": null,
            "features": self.spec.features_json(),
        })
    }

    fn write_json(&self, rel: &str, value: &serde_json::Value) -> Result<()> {
        use std::io::Write;
        let path = self.staging.join(rel);
        let text = serde_json::to_string_pretty(value).expect("JSON values always serialise");
        let mut file = std::fs::File::create(&path).map_err(|e| DataError::io(&path, e))?;
        file.write_all(text.as_bytes()).and_then(|_| file.sync_all()).map_err(|e| DataError::io(&path, e))
    }
}

impl Drop for DatasetWriter {
    fn drop(&mut self) {
        if !self.finished {
            // Best effort: an unfinished dataset must not linger; nothing was at `root`.
            let _ = std::fs::remove_dir_all(&self.staging);
        }
    }
}

/// `100` rather than `100.0` where the value is a whole number, as lerobot writes its sizes.
fn whole_if_integral(v: f64) -> serde_json::Value {
    if v.fract() == 0.0 && v.abs() < 1e15 {
        serde_json::json!(v as i64)
    } else {
        serde_json::json!(v)
    }
}

/// The column pandas names an unnamed index.
pub(crate) const PANDAS_INDEX: &str = "__index_level_0__";

/// pandas' `to_parquet` metadata for a `task_index` column indexed by task strings.
fn pandas_metadata() -> String {
    serde_json::json!({
        "index_columns": [PANDAS_INDEX],
        "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode", "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": null},
            {"name": null, "field_name": PANDAS_INDEX, "pandas_type": "unicode", "numpy_type": "object", "metadata": null},
        ],
        "creator": {"library": "speci-rs", "version": env!("CARGO_PKG_VERSION")},
        "pandas_version": "2.2.3",
    })
    .to_string()
}

fn check_image(image: &Image, h: usize, w: usize) -> std::result::Result<(), String> {
    if image.height != h || image.width != w {
        return Err(format!("is {}x{}, the dataset's images are {h}x{w}", image.height, image.width));
    }
    if image.rgb.len() != h * w * 3 {
        return Err(format!("has {} bytes, expected {} (H x W x 3)", image.rgb.len(), h * w * 3));
    }
    Ok(())
}

fn create_parent(path: &Path) -> Result<()> {
    let parent = path.parent().expect("dataset files live in folders");
    std::fs::create_dir_all(parent).map_err(|e| DataError::io(parent, e))
}

fn sync_dir(dir: &Path) -> Result<()> {
    std::fs::File::open(dir).and_then(|d| d.sync_all()).map_err(|e| DataError::io(dir, e))
}

/// Removes `.NAME.partial-PID-N` folders beside `NAME` whose writer process no longer runs.
fn remove_stale_partials(parent: &Path, name: &str) {
    let prefix = format!(".{name}.partial-");
    let Ok(entries) = std::fs::read_dir(parent) else { return };
    for entry in entries.flatten() {
        let file_name = entry.file_name();
        let Some(rest) = file_name.to_str().and_then(|n| n.strip_prefix(&prefix)) else { continue };
        let Some(Ok(pid)) = rest.split('-').next().map(str::parse::<u32>) else { continue };
        let alive = pid == std::process::id() || Path::new(&format!("/proc/{pid}")).exists();
        // Without /proc (not Linux) we cannot tell: leave it.
        if !alive && Path::new("/proc/self").exists() {
            let _ = std::fs::remove_dir_all(entry.path());
        }
    }
}
