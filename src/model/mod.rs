//! The policies and their building blocks, on burn 0.22 (Flex CPU backend by default).
//!
//! Parameter names are the reference's state-dict keys (architecture.md, "Parity contract"):
//! every module is built through a [`state::VarBuilder`] that either loads a safetensors state
//! dict by those names (reporting every missing / extra / mis-shaped tensor) or draws a seeded
//! initialisation.

pub mod codebook;
pub mod layers;
pub mod mode_approx;
pub mod resnet_rnn;
pub mod resnet_t;
pub mod speci;
pub mod state;
pub mod topk;
pub mod train;
pub mod vit_t;

pub use state::{Init, LoadError, ModelError, ParamTable, StateDict, VarBuilder};
