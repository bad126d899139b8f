//! speci-sim: a LIBERO-like benchmark (issue 3). The simulator is a pipeline, one stage per
//! module (architecture.md):
//!
//! BDDL file ([`bddl`]) -> task registry ([`suites`]) -> scene description ([`scene`])
//! -> physics ([`physics`], or MuJoCo: [`mjcf`]) -> controller ([`robot`], [`arm`]) -> renderer ([`render`], [`cameras`])
//! -> success predicates ([`predicates`]); [`env`] runs the pipeline as LIBERO's env API.
//! [`interface`] is the action/observation/camera contract between those stages.

pub mod arm;
pub mod bddl;
pub mod bench;
pub mod cameras;
pub mod contact_sheet;
pub mod env;
pub mod interface;
pub mod mjcf;
#[cfg(feature = "mujoco")]
pub mod mujoco_backend;
pub mod physics;
pub mod predicates;
pub mod render;
pub mod rng;
pub mod robot;
pub mod scene;
pub mod suites;
pub mod expert;
pub mod primitives;
