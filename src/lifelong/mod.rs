//! The lifelong engine: the layer above `model` and `sim` that trains a policy on a suite's
//! tasks in order and evaluates it in the simulator (reference_spec.md §4-§5; paper Sec. IV).
//!
//! * [`protocol`]: how much data, epochs, optimiser, augmentation, rollouts (configs/protocols/);
//! * [`demos`]: the suite's expert demonstrations (recorded once into the cache, read into memory);
//! * [`windows`], [`augment`]: training windows of T steps, batches, image augmentation;
//! * [`learner`]: every policy behind one object-safe interface;
//! * [`algorithms`]: Sequential, ER, PackNet, TSP, EWC (Multitask is a stage plan) as hooks;
//! * [`trainer`]: the one training loop, early stopping, the success matrix;
//! * [`eval`]: closed-loop evaluation, batched over lockstep environments;
//! * [`compare`]: paired comparison of two sets of episodes (Wilson intervals, exact McNemar);
//! * [`run`]: run directories, checkpoints, resume, results rows, learning curves.

pub mod algorithms;
pub mod augment;
pub mod compare;
pub mod demos;
pub mod eval;
pub mod learner;
pub mod protocol;
pub mod run;
pub mod trainer;
pub mod windows;

use std::path::{Path, PathBuf};

/// Everything that can go wrong in a run; messages name the file, field or run at fault.
#[derive(Debug, thiserror::Error)]
pub enum LifelongError {
    #[error("{0}")]
    Config(String),
    #[error(transparent)]
    ConfigFile(#[from] crate::config::ConfigError),
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("data: {0}")]
    Data(String),
    #[error("model: {0}")]
    Model(#[from] crate::model::ModelError),
    #[error("simulator: {0}")]
    Sim(String),
    #[error("checkpoint: {0}")]
    Checkpoint(String),
    #[error("{dir}: cannot resume: {message}")]
    Resume { dir: PathBuf, message: String },
    #[error("results: {0}")]
    Report(#[from] crate::report::ReportError),
}

impl LifelongError {
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        LifelongError::Io { path: path.to_owned(), source }
    }
}
