//! Demonstration datasets in the LeRobot v3.0 on-disk format (lerobot 0.4.4, `CODEBASE_VERSION =
//! "v3.0"`; see `../shared/docs/research/data_scope.md` §1), the step "Episode -> LeRobot dataset"
//! of the data path in `architecture.md`.
//!
//! - [`lerobot::DatasetWriter`] records scripted-expert episodes ([`crate::sim::interface::Observation`]
//!   plus 7-D actions at 20 Hz) into `meta/info.json`, `meta/stats.json`, `meta/tasks.parquet`,
//!   `meta/episodes/...parquet` and `data/chunk-XXX/file-XXX.parquet` with PNG-embedded images,
//!   atomically (built in a hidden sibling folder, renamed into place by `finish`).
//! - [`lerobot::DatasetReader`] reads those datasets and the hub's LIBERO conversions through a
//!   feature-name mapping ([`lerobot::FeatureNames`]).
//! - [`stats`] computes `stats.json` the way lerobot's `compute_stats.py` lays it out.
//! - [`record`] drives a writer from any step source, with a progress bar (`speci demo`).
//! - [`task_embeddings`]: the texts of the task-embedding cache, read from LIBERO's BDDL files.
//!
//! Parquet goes through polars' own Arrow layer (`polars-arrow`, `polars-parquet`) rather than
//! polars DataFrames, so that every column has the exact Arrow type `datasets` expects and
//! `tasks.parquet` keeps the pandas index metadata lerobot needs for task strings (data_scope.md §2).

pub mod demo;
pub mod lerobot;
mod parquet_io;
mod reader;
pub mod record;
pub mod stats;
pub mod task_embeddings;
mod writer;

use std::path::PathBuf;

// The model's action and proprio widths are the simulator's. Model and sim may not import each
// other (docs/architecture.md), so each keeps its own constant and they are held equal here, in
// the first layer that sees both: the build fails if one changes alone.
const _: () = assert!(crate::model::speci::ACTION_DIM == crate::sim::interface::ACTION_DIM);
const _: () = assert!(crate::model::layers::perception::PROPRIO[0].1 == crate::sim::interface::JOINT_DIM);
const _: () = assert!(crate::model::layers::perception::PROPRIO[1].1 == crate::sim::interface::GRIPPER_DIM);

/// Everything that can go wrong reading or writing a dataset. Messages name the file, the field
/// and what was expected.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: invalid JSON: {source}")]
    Json { path: PathBuf, source: serde_json::Error },
    #[error("{path}: parquet: {message}")]
    Parquet { path: PathBuf, message: String },
    #[error("{path}: not a complete LeRobot dataset (no meta/info.json); an interrupted write leaves only a hidden `.NAME.partial-PID-N` folder beside it")]
    NotADataset { path: PathBuf },
    #[error("{path}: codebase_version {found:?}: {hint}")]
    Version { path: PathBuf, found: String, hint: String },
    #[error("{path}: feature {feature:?} is missing; expected {expected}")]
    MissingFeature { path: PathBuf, feature: String, expected: String },
    #[error("{path}: field {field:?}: found {found}, expected {expected}")]
    Mismatch { path: PathBuf, field: String, found: String, expected: String },
    #[error("{path}: already exists; refusing to overwrite a dataset (remove it first)")]
    Exists { path: PathBuf },
    #[error("dataset writer: {0}")]
    Usage(String),
}

impl DataError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        DataError::Io { path: path.into(), source }
    }

    pub(crate) fn mismatch(
        path: impl Into<PathBuf>,
        field: impl Into<String>,
        found: impl std::fmt::Display,
        expected: impl std::fmt::Display,
    ) -> Self {
        DataError::Mismatch {
            path: path.into(),
            field: field.into(),
            found: found.to_string(),
            expected: expected.to_string(),
        }
    }
}

pub type Result<T> = std::result::Result<T, DataError>;
