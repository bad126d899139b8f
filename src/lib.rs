//! speci-rs: SPECI (Skill Prompts based Hierarchical Continual Imitation Learning, Xu & Nie)
//! in Rust, checked layer by layer against the PyTorch reference in `reference_py/`.
//!
//! The modules are layers (docs/architecture.md, checked by tests/layers.rs): [`util`] at the
//! bottom, then [`config`]; [`model`], [`sim`] and [`metrics`]; [`data`] and [`report`]; [`verify`].

pub mod config;
pub mod data;
pub mod lifelong;
pub mod metrics;
pub mod model;
pub mod report;
pub mod sim;
pub mod util;
pub mod verify;
