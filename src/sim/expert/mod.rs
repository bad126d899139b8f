//! Scripted experts for the 40 tasks: a task plan derived from the BDDL goal atoms, each step
//! a skill made of the motion primitives of [`crate::sim::primitives`], with seeded noise so
//! that demonstrations vary while the same seed gives the same demonstration.
//!
//! Plan ([`plan`]): for each goal atom, in this order:
//! 1. drawers that an `In` goal needs open and are not (`open the top drawer and put the bowl
//!    inside`) are opened;
//! 2. `Turnon`/`Turnoff` turn the stove knob (before pots go on the stove, which hides nothing
//!    but keeps the hand away from full burners);
//! 3. `On`/`In` move objects in goal order: pick and place when the object has a grasp (a
//!    thin side, a bowl's rim stave, a mug's or moka pot's handle), else a push (the plate);
//! 4. `Open`/`Close` of drawers and the microwave door, after the objects are in.
//!
//! Skills become primitives when they start ([`Skill::plan_motions`]), from the world state at
//! that moment (object poses, joint values), so every skill sees what the previous ones did.
//! Grasp geometry comes from the stand-in models of `scene.rs` (part sizes, handle and stave
//! parts, drawer handles and joint axes, the microwave hinge); the release height from the
//! surface under the object's footprint at the target.
//!
//! Noise ([`NoiseConfig`]): per episode a speed factor; per skill small offsets of approach
//! heights and place points (within the target's slack); per step Gaussian action noise on the
//! translation. All draws come from one [`SplitMix64`] seeded by the task and the seed.
//!
//! The modules, in the order a plan is made and run:
//! - `planner`: goal atoms to skills, with the moves that clear the way (a staging spot before
//!   a drawer opens over an object, a neighbour under the palm moved aside);
//! - `geometry`: the scene's parts as boxes at their current poses, and what the palm and the
//!   fingers of a hand at some pose would hit;
//! - `grasp`: where and how an object can be pinched ([`Grasp`]);
//! - `place`: where a picked object goes down (the place point and the support under it);
//! - the skills' motions: `pick_place`, `microwave` ([`Skill::Insert`]),
//!   `push` ([`Skill::PushTo`], with its detours), `articulated` (drawers, the door, the knob);
//! - `rollout`: the [`Expert`] stepping through its plan, replanning for unmet goal atoms, and
//!   episodes of it in an environment ([`run_episode`], [`trace_episode`]);
//! - `trace`: one line per primitive change ([`trace_line`], `speci experts --trace`);
//! - [`survey`]: every (task, seed) episode of a list, aggregated per task ([`TaskSuccess`]).

mod articulated;
mod context;
mod geometry;
mod grasp;
mod microwave;
mod pick_place;
mod place;
mod planner;
mod push;
mod rollout;
mod skill;
pub mod survey;
mod trace;

pub use context::PlanContext;
pub use geometry::Grasp;
pub use grasp::{grasp_candidates, grasp_for, MAX_PINCH_WIDTH};
pub use planner::{plan, plan_atoms};
pub use rollout::{ee_pose_of, run_episode, trace_episode, Demo, Expert, RolloutError};
pub use skill::Skill;
pub use survey::TaskSuccess;
pub use trace::trace_line;

/// Errors from planning.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ExpertError {
    #[error("task {task}: goal {atom}: {message}")]
    Plan { task: String, atom: String, message: String },
    #[error("task {task}: `{name}` is not in the world state")]
    Missing { task: String, name: String },
}

/// Seeded variation of the demonstrations.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct NoiseConfig {
    /// Per-episode speed factor, uniform in [min_speed, 1] (action units of 5 cm per step).
    pub min_speed: f64,
    /// Standard deviation of the Gaussian noise added to the translation action (action units).
    pub action_std: f64,
    /// Approach heights vary by up to this much (m).
    pub approach_jitter: f64,
    /// Place points vary by this fraction of the target's slack.
    pub place_jitter: f64,
    /// DART-style recovery data (Laskey et al. 2017): the standard deviation of the Gaussian
    /// perturbation added to the *executed* translation and rotation (action units) while the
    /// recorded action stays the expert's own, so a demonstration shows how the expert corrects
    /// a drift. 0 turns it off: then the recorded action is the executed one.
    pub dart_std: f64,
}

impl Default for NoiseConfig {
    fn default() -> Self {
        NoiseConfig { min_speed: 0.6, action_std: 0.03, approach_jitter: 0.02, place_jitter: 0.3, dart_std: 0.0 }
    }
}

impl NoiseConfig {
    /// No variation at all (for tests of the geometry).
    pub fn none() -> Self {
        NoiseConfig { min_speed: 1.0, action_std: 0.0, approach_jitter: 0.0, place_jitter: 0.0, dart_std: 0.0 }
    }
}

/// Settings of an expert.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ExpertConfig {
    pub noise: NoiseConfig,
    /// Steps to wait for success after the plan is done before giving up.
    pub settle_steps: usize,
    /// Times a plan may be made again, from the state then, for the goal atoms that still do
    /// not hold (a drawer pull whose pinch slipped off the handle is tried once more).
    pub max_replans: usize,
}

impl Default for ExpertConfig {
    fn default() -> Self {
        ExpertConfig { noise: NoiseConfig::default(), settle_steps: 15, max_replans: 2 }
    }
}

/// Where a picked object goes.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub enum PlaceTarget {
    /// On another body (`On A B`): centred on it.
    OnBody(String),
    /// On a region (`On A R`): on the surface inside it.
    OnRegion(String),
    /// In a region (`In A R`): inside a container's, drawer's or microwave's region.
    InRegion(String),
    /// On the workspace surface at this point (x, y): a staging spot, to move an object out of
    /// the way of a drawer that is about to be opened over it.
    Point([f64; 2]),
}
