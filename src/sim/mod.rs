//! speci-sim: a LIBERO-like benchmark. The simulator is a pipeline, one stage per module
//! (docs/architecture.md):
//!
//! BDDL file ([`bddl`]) -> task registry ([`suites`]) -> scene description ([`scene`])
//! -> physics ([`physics`], or MuJoCo: [`mjcf`]) -> controller ([`robot`], [`arm`]) -> renderer ([`render`], [`cameras`])
//! -> success predicates ([`predicates`]); [`env`] runs the pipeline as LIBERO's env API.
//! [`interface`] is the action/observation/camera contract between those stages, [`math`] the
//! vector and rotation helpers they share; [`primitives`] and [`expert`] are the scripted
//! experts, [`initial_view`] what `speci render` draws.

pub mod arm;
pub mod bddl;
pub mod cameras;
pub mod env;
pub mod expert;
pub mod initial_view;
pub mod interface;
pub mod math;
pub mod mjcf;
#[cfg(feature = "mujoco")]
pub mod mujoco_backend;
pub mod physics;
pub mod predicates;
pub mod primitives;
pub mod render;
pub mod robot;
pub mod scene;
pub mod suites;

/// The seeded generator under the name the experts' skills (expert.rs) import it by; it is
/// [`crate::util::rng`], not a second generator.
pub use crate::util::rng;
