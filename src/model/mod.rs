//! The policies and their building blocks, on burn 0.22 (Flex CPU backend by default).
//!
//! Parameter names are the reference's state-dict keys (architecture.md, "Parity contract"):
//! every module is built through a [`state::VarBuilder`] that either loads a safetensors state
//! dict by those names (reporting every missing / extra / mis-shaped tensor) or draws a seeded
//! initialisation.
//!
//! * policies, one file each: [`speci`] (with the Table III ablation switches), [`resnet_t`],
//!   [`resnet_rnn`], [`vit_t`];
//! * [`policy`]: the interface they share (training loss, control steps with a rollout memory,
//!   actions sampled from the GMM head);
//! * [`layers`]: what they share (perception, decoders, attention, GMM head, ResNet trunk);
//! * [`codebook`] (Eq. 4-6), [`mode_approx`] (Eq. 10-11), [`topk`] (torch's tie-breaking);
//! * [`device`]: the backend by name (`flex`, `cuda` with the `cuda` feature);
//! * [`train`]: AdamW as torch computes it, global-norm clipping, exact freezing;
//! * [`state`]: state dicts, the builder, seeded sections;
//! * [`text`]: the frozen text encoder (BERT WordPiece + all-MiniLM-L6-v2) and the embedding cache.
//!
//! Parity with `reference_py` is checked by [`crate::verify::parity`] (golden/ in tests/golden_*.rs,
//! live cases in tests/parity_live.rs).

pub mod codebook;
pub mod device;
pub mod layers;
pub mod mode_approx;
pub mod policy;
pub mod resnet_rnn;
pub mod resnet_t;
pub mod speci;
pub mod state;
pub mod text;
pub mod topk;
pub mod train;
pub mod vit_t;

pub use state::{Init, LoadError, ModelError, ParamTable, StateDict, VarBuilder};
