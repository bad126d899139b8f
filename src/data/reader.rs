//! Reading LeRobot v3.0 datasets (ours and the hub's LIBERO conversions) through a
//! [`FeatureNames`] mapping. Everything is checked against `meta/info.json` before use: the
//! version (v2.x is refused with the converter to run), that each mapped feature exists with the
//! expected dtype and shape, and that the episode index agrees with the data files. Errors name
//! the file, the field and what was expected.

use super::lerobot::{decode_png, format_path, FeatureNames, STATE_DIM};
use super::parquet_io::{footer_metadata, read_parquet, Table};
use super::writer::PANDAS_INDEX;
use super::{DataError, Result};
use crate::sim::interface::{Image, Observation, ACTION_DIM, JOINT_DIM};
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// One row of meta/episodes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EpisodeMeta {
    pub episode_index: usize,
    pub tasks: Vec<String>,
    pub length: usize,
    pub chunk_index: usize,
    pub file_index: usize,
    /// Global frame range `[from, to)`.
    pub from: usize,
    pub to: usize,
}

/// One episode's frames, column by column (float32 as stored).
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    pub episode_index: usize,
    /// The task (language instruction) of the episode's first frame.
    pub task: String,
    pub agentview: Vec<Image>,
    pub eye_in_hand: Vec<Image>,
    pub state: Vec<[f32; STATE_DIM]>,
    /// Present when the mapping names a joint-state feature.
    pub joint_state: Option<Vec<[f32; JOINT_DIM]>>,
    pub action: Vec<[f32; ACTION_DIM]>,
    pub timestamp: Vec<f32>,
}

impl Episode {
    pub fn len(&self) -> usize {
        self.action.len()
    }

    pub fn is_empty(&self) -> bool {
        self.action.is_empty()
    }

    /// Frame `i` as a simulator observation (float32 widened to f64). Datasets without joint
    /// states give zeros there.
    pub fn observation(&self, i: usize) -> Observation {
        let s = &self.state[i];
        let widen = |v: &[f32]| v.iter().map(|&x| x as f64).collect::<Vec<_>>();
        let joints = self.joint_state.as_ref().map_or([0.0; JOINT_DIM], |j| widen(&j[i]).try_into().expect("7"));
        Observation {
            agentview_rgb: self.agentview[i].clone(),
            eye_in_hand_rgb: self.eye_in_hand[i].clone(),
            joint_states: joints,
            gripper_states: widen(&s[6..8]).try_into().expect("2"),
            ee_states: widen(&s[..6]).try_into().expect("6"),
        }
    }
}

/// An opened, validated dataset.
pub struct DatasetReader {
    root: PathBuf,
    names: FeatureNames,
    fps: u32,
    data_path: String,
    tasks: Vec<String>,
    episodes: Vec<EpisodeMeta>,
    /// `(height, width)` of the agentview and eye-in-hand features.
    image_sizes: [(usize, usize); 2],
}

impl DatasetReader {
    pub fn open(root: impl AsRef<Path>, names: FeatureNames) -> Result<Self> {
        let root = root.as_ref().to_path_buf();
        let info_path = root.join("meta/info.json");
        if !info_path.is_file() {
            return Err(DataError::NotADataset { path: root });
        }
        let text = std::fs::read_to_string(&info_path).map_err(|e| DataError::io(&info_path, e))?;
        let info: Value =
            serde_json::from_str(&text).map_err(|source| DataError::Json { path: info_path.clone(), source })?;
        check_version(&info_path, &info)?;
        let features = info.get("features").and_then(Value::as_object).ok_or_else(|| {
            DataError::mismatch(&info_path, "features", "nothing", "an object of feature definitions")
        })?;
        let image_sizes = [
            image_feature(&info_path, features, &names.agentview)?,
            image_feature(&info_path, features, &names.eye_in_hand)?,
        ];
        vector_feature(&info_path, features, &names.state, STATE_DIM)?;
        vector_feature(&info_path, features, &names.action, ACTION_DIM)?;
        if let Some(joint) = &names.joint_state {
            vector_feature(&info_path, features, joint, JOINT_DIM)?;
        }
        let fps = uint_field(&info_path, &info, "fps")? as u32;
        let data_path = info
            .get("data_path")
            .and_then(Value::as_str)
            .ok_or_else(|| DataError::mismatch(&info_path, "data_path", "nothing", "a path template string"))?
            .to_string();
        let tasks = read_tasks(&root.join("meta/tasks.parquet"))?;
        let episodes = read_episodes(&root.join("meta/episodes"))?;
        let reader = DatasetReader { root, names, fps, data_path, tasks, episodes, image_sizes };
        reader.check_totals(&info_path, &info)?;
        Ok(reader)
    }

    fn check_totals(&self, info_path: &Path, info: &Value) -> Result<()> {
        let total_episodes = uint_field(info_path, info, "total_episodes")?;
        if total_episodes != self.episodes.len() {
            return Err(DataError::mismatch(
                info_path,
                "total_episodes",
                total_episodes,
                format!("{} (rows of meta/episodes)", self.episodes.len()),
            ));
        }
        let total_frames = uint_field(info_path, info, "total_frames")?;
        let frames: usize = self.episodes.iter().map(|e| e.length).sum();
        if total_frames != frames {
            return Err(DataError::mismatch(
                info_path,
                "total_frames",
                total_frames,
                format!("{frames} (sum of episode lengths)"),
            ));
        }
        for (i, e) in self.episodes.iter().enumerate() {
            if e.episode_index != i || e.to < e.from || e.to - e.from != e.length {
                let field = format!("meta/episodes row {i}");
                let found =
                    format!("episode_index {}, frames {}..{}, length {}", e.episode_index, e.from, e.to, e.length);
                return Err(DataError::mismatch(
                    self.root.join("meta/episodes"),
                    field,
                    found,
                    format!("episode_index {i} and to - from = length"),
                ));
            }
        }
        Ok(())
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn fps(&self) -> u32 {
        self.fps
    }

    /// Task strings by task_index.
    pub fn tasks(&self) -> &[String] {
        &self.tasks
    }

    pub fn episodes(&self) -> &[EpisodeMeta] {
        &self.episodes
    }

    pub fn num_episodes(&self) -> usize {
        self.episodes.len()
    }

    pub fn total_frames(&self) -> usize {
        self.episodes.iter().map(|e| e.length).sum()
    }

    /// Reads one episode.
    pub fn episode(&self, episode_index: usize) -> Result<Episode> {
        let meta = self.episodes.get(episode_index).ok_or_else(|| {
            DataError::Usage(format!(
                "{}: episode {episode_index} does not exist ({} episodes)",
                self.root.display(),
                self.episodes.len()
            ))
        })?;
        let table = self.read_data_file(meta.chunk_index, meta.file_index)?;
        self.extract(&table, meta)
    }

    /// Reads every episode, each data file once.
    pub fn read_all(&self) -> Result<Vec<Episode>> {
        let mut by_file: BTreeMap<(usize, usize), Vec<&EpisodeMeta>> = BTreeMap::new();
        for e in &self.episodes {
            by_file.entry((e.chunk_index, e.file_index)).or_default().push(e);
        }
        let mut out = Vec::with_capacity(self.episodes.len());
        for ((chunk, file), metas) in by_file {
            let table = self.read_data_file(chunk, file)?;
            for meta in metas {
                out.push(self.extract(&table, meta)?);
            }
        }
        out.sort_by_key(|e| e.episode_index);
        Ok(out)
    }

    fn read_data_file(&self, chunk: usize, file: usize) -> Result<Table> {
        let path = self.root.join(format_path(&self.data_path, chunk, file));
        let n = &self.names;
        let mut wanted = vec![n.agentview.as_str(), n.eye_in_hand.as_str(), n.state.as_str(), n.action.as_str()];
        wanted.extend(n.joint_state.as_deref());
        wanted.extend(["timestamp", "episode_index", "index", "task_index", "frame_index"]);
        let table = read_parquet(&path, Some(&wanted))?;
        for name in wanted {
            if !table.has(name) {
                return Err(DataError::MissingFeature {
                    path,
                    feature: name.into(),
                    expected: "a column (info.json lists it)".into(),
                });
            }
        }
        Ok(table)
    }

    /// The rows of `meta`'s episode from its data file.
    fn extract(&self, table: &Table, meta: &EpisodeMeta) -> Result<Episode> {
        let path = &table.path;
        let episode_index = table.i64s("episode_index")?;
        let rows: Vec<usize> = (0..table.rows).filter(|&r| episode_index[r] == meta.episode_index as i64).collect();
        if rows.len() != meta.length {
            let found = format!("{} rows with episode_index {}", rows.len(), meta.episode_index);
            return Err(DataError::mismatch(
                path,
                "episode_index",
                found,
                format!("{} (meta/episodes length)", meta.length),
            ));
        }
        let index = table.i64s("index")?;
        if let Some((k, &r)) = rows.iter().enumerate().find(|&(k, &r)| index[r] != (meta.from + k) as i64) {
            return Err(DataError::mismatch(path, "index", format!("{} at frame {k}", index[r]), meta.from + k));
        }
        let frame_index = table.i64s("frame_index")?;
        if let Some((k, &r)) = rows.iter().enumerate().find(|&(k, &r)| frame_index[r] != k as i64) {
            return Err(DataError::mismatch(path, "frame_index", format!("{} at row {r}", frame_index[r]), k));
        }
        let task_index = table.i64s("task_index")?[rows[0]];
        let task = usize::try_from(task_index).ok().and_then(|t| self.tasks.get(t)).ok_or_else(|| {
            DataError::mismatch(
                path,
                "task_index",
                task_index,
                format!("an index into meta/tasks.parquet ({} tasks)", self.tasks.len()),
            )
        })?;
        let n = &self.names;
        let timestamps = table.f32s("timestamp")?;
        Ok(Episode {
            episode_index: meta.episode_index,
            task: task.clone(),
            agentview: self.images(table, &n.agentview, &rows, self.image_sizes[0])?,
            eye_in_hand: self.images(table, &n.eye_in_hand, &rows, self.image_sizes[1])?,
            state: vectors::<STATE_DIM>(table, &n.state, &rows)?,
            joint_state: n.joint_state.as_ref().map(|j| vectors::<JOINT_DIM>(table, j, &rows)).transpose()?,
            action: vectors::<ACTION_DIM>(table, &n.action, &rows)?,
            timestamp: rows.iter().map(|&r| timestamps[r]).collect(),
        })
    }

    fn images(&self, table: &Table, name: &str, rows: &[usize], (h, w): (usize, usize)) -> Result<Vec<Image>> {
        let bytes = table.image_bytes(name)?;
        rows.iter()
            .map(|&r| {
                let field = format!("{name} (row {r})");
                let image = decode_png(&bytes[r], &table.path, &field)?;
                if (image.height, image.width) != (h, w) {
                    return Err(DataError::mismatch(
                        &table.path,
                        field,
                        format!("{}x{}", image.height, image.width),
                        format!("{h}x{w} (info.json shape)"),
                    ));
                }
                Ok(image)
            })
            .collect()
    }
}

fn vectors<const N: usize>(table: &Table, name: &str, rows: &[usize]) -> Result<Vec<[f32; N]>> {
    let flat = table.f32_vectors(name, N)?;
    Ok(rows.iter().map(|&r| flat[r * N..(r + 1) * N].try_into().expect("N values per row")).collect())
}

fn check_version(path: &Path, info: &Value) -> Result<()> {
    let found = info.get("codebase_version").and_then(Value::as_str).unwrap_or("").to_string();
    let major = found.strip_prefix('v').and_then(|v| v.split('.').next()).and_then(|m| m.parse::<u32>().ok());
    let hint = match major {
        Some(3) => return Ok(()),
        Some(2) => "LeRobot v2.x datasets (one file per episode) are not read here; convert it in place with \
                    lerobot's `python -m lerobot.datasets.v30.convert_dataset_v21_to_v30 --repo-id=NAME --root=DIR --push-to-hub=false` \
                    (v2.0 needs lerobot's v2.0 -> v2.1 step first)",
        _ => "expected \"v3.0\" (LeRobot codebase v3.0)",
    };
    Err(DataError::Version { path: path.to_path_buf(), found, hint: hint.to_string() })
}

fn uint_field(path: &Path, info: &Value, field: &str) -> Result<usize> {
    info.get(field).and_then(Value::as_u64).map(|v| v as usize).ok_or_else(|| {
        DataError::mismatch(
            path,
            field,
            info.get(field).map_or("nothing".into(), Value::to_string),
            "a non-negative integer",
        )
    })
}

fn feature<'a>(
    path: &Path,
    features: &'a serde_json::Map<String, Value>,
    name: &str,
    expected: &str,
) -> Result<(&'a str, Vec<usize>)> {
    let f = features.get(name).ok_or_else(|| DataError::MissingFeature {
        path: path.to_path_buf(),
        feature: name.into(),
        expected: format!("{expected}; features present: {}", features.keys().cloned().collect::<Vec<_>>().join(", ")),
    })?;
    let dtype = f.get("dtype").and_then(Value::as_str).unwrap_or("");
    let shape: Option<Vec<usize>> = f
        .get("shape")
        .and_then(Value::as_array)
        .and_then(|s| s.iter().map(|d| d.as_u64().map(|d| d as usize)).collect());
    let shape = shape.ok_or_else(|| {
        DataError::mismatch(
            path,
            format!("features.{name}.shape"),
            f.get("shape").map_or("nothing".into(), Value::to_string),
            "a list of sizes",
        )
    })?;
    Ok((dtype, shape))
}

/// An `image` feature of 3 channels; returns (height, width). Accepts HWC and CHW shapes.
fn image_feature(path: &Path, features: &serde_json::Map<String, Value>, name: &str) -> Result<(usize, usize)> {
    let expected = "dtype \"image\", shape [H, W, 3]";
    let (dtype, shape) = feature(path, features, name, expected)?;
    match dtype {
        "image" => {}
        "video" => {
            return Err(DataError::mismatch(
                path,
                format!("features.{name}.dtype"),
                "\"video\" (mp4 frames)",
                "\"image\" (embedded PNG): decode video datasets with lerobot",
            ));
        }
        other => {
            return Err(DataError::mismatch(path, format!("features.{name}.dtype"), format!("{other:?}"), expected))
        }
    }
    match shape[..] {
        [h, w, 3] => Ok((h, w)),
        [3, h, w] => Ok((h, w)),
        _ => Err(DataError::mismatch(path, format!("features.{name}.shape"), format!("{shape:?}"), "[H, W, 3]")),
    }
}

fn vector_feature(path: &Path, features: &serde_json::Map<String, Value>, name: &str, width: usize) -> Result<()> {
    let expected = format!("dtype float32 or float64, shape [{width}]");
    let (dtype, shape) = feature(path, features, name, &expected)?;
    if dtype != "float32" && dtype != "float64" {
        return Err(DataError::mismatch(
            path,
            format!("features.{name}.dtype"),
            format!("{dtype:?}"),
            "\"float32\" or \"float64\"",
        ));
    }
    if shape != [width] {
        return Err(DataError::mismatch(
            path,
            format!("features.{name}.shape"),
            format!("{shape:?}"),
            format!("[{width}]"),
        ));
    }
    Ok(())
}

/// Task strings by task_index: the pandas index column (ours and lerobot's), or a `task` column.
fn read_tasks(path: &Path) -> Result<Vec<String>> {
    if !path.is_file() {
        return Err(DataError::NotADataset {
            path: path.parent().and_then(Path::parent).unwrap_or(path).to_path_buf(),
        });
    }
    let table = read_parquet(path, None)?;
    let index_column = footer_metadata(path)?
        .get("pandas")
        .and_then(|p| serde_json::from_str::<Value>(p).ok())
        .and_then(|p| p["index_columns"][0].as_str().map(str::to_string))
        .unwrap_or_else(|| PANDAS_INDEX.to_string());
    let names = if table.has(&index_column) {
        table.strings(&index_column)?
    } else if table.has("task") {
        table.strings("task")?
    } else {
        return Err(DataError::MissingFeature {
            path: path.into(),
            feature: index_column,
            expected: "the task strings (pandas index or a `task` column)".into(),
        });
    };
    let indices = table.i64s("task_index")?;
    let mut tasks = vec![None; names.len()];
    for (name, &i) in names.into_iter().zip(&indices) {
        let slot = usize::try_from(i).ok().and_then(|i| tasks.get_mut(i));
        match slot {
            Some(slot @ None) => *slot = Some(name),
            _ => return Err(DataError::mismatch(path, "task_index", i, format!("each of 0..{} once", indices.len()))),
        }
    }
    Ok(tasks.into_iter().map(|t| t.expect("every slot filled: n distinct indices in 0..n")).collect())
}

fn read_episodes(dir: &Path) -> Result<Vec<EpisodeMeta>> {
    let mut files = Vec::new();
    let chunks = std::fs::read_dir(dir).map_err(|e| DataError::io(dir, e))?;
    for chunk in chunks {
        let chunk = chunk.map_err(|e| DataError::io(dir, e))?.path();
        if !chunk.is_dir() {
            continue;
        }
        for file in std::fs::read_dir(&chunk).map_err(|e| DataError::io(&chunk, e))? {
            let file = file.map_err(|e| DataError::io(&chunk, e))?.path();
            if file.extension().is_some_and(|x| x == "parquet") {
                files.push(file);
            }
        }
    }
    files.sort();
    if files.is_empty() {
        return Err(DataError::MissingFeature {
            path: dir.into(),
            feature: "chunk-*/file-*.parquet".into(),
            expected: "episode metadata files".into(),
        });
    }
    let mut out = Vec::new();
    for path in files {
        let t = read_parquet(&path, Some(&EPISODE_COLUMNS))?;
        let int = |name: &str| -> Result<Vec<usize>> {
            t.i64s(name)?
                .into_iter()
                .map(|v| usize::try_from(v).map_err(|_| DataError::mismatch(&path, name, v, "a non-negative integer")))
                .collect()
        };
        let (ep, len, chunk, file, from, to) = (
            int("episode_index")?,
            int("length")?,
            int("data/chunk_index")?,
            int("data/file_index")?,
            int("dataset_from_index")?,
            int("dataset_to_index")?,
        );
        let tasks = t.string_lists("tasks")?;
        for r in 0..t.rows {
            out.push(EpisodeMeta {
                episode_index: ep[r],
                tasks: tasks[r].clone(),
                length: len[r],
                chunk_index: chunk[r],
                file_index: file[r],
                from: from[r],
                to: to[r],
            });
        }
    }
    out.sort_by_key(|e| e.episode_index);
    Ok(out)
}

const EPISODE_COLUMNS: [&str; 7] = [
    "episode_index",
    "tasks",
    "length",
    "data/chunk_index",
    "data/file_index",
    "dataset_from_index",
    "dataset_to_index",
];
