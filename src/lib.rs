//! speci-rs: SPECI (Skill Prompts based Hierarchical Continual Imitation Learning, Xu & Nie)
//! in Rust, checked layer by layer against the PyTorch reference in `reference_py/`.
//!
//! Layout follows the paper's Figure 2; see `README.md` and `../shared/docs/architecture.md`.

pub mod config;
pub mod data;
pub mod metrics;
pub mod model;
#[cfg(feature = "python")]
pub mod python;
pub mod report;
pub mod sim;
