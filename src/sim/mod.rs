//! speci-sim: a LIBERO-like benchmark (issue 3). The simulator is a pipeline, one stage per
//! module (architecture.md):
//!
//! BDDL file ([`bddl`]) -> task registry ([`suites`]) -> scene description ([`scene`])
//! -> physics, controller, renderer (later) -> success predicates ([`predicates`]).
//! [`interface`] is the action/observation/camera contract between those stages.

pub mod bddl;
pub mod interface;
pub mod predicates;
pub mod rng;
pub mod scene;
pub mod suites;
pub mod expert;
pub mod primitives;
