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
//! - the skills' motions: `pick_place` (with the place point), `microwave` ([`Skill::Insert`]),
//!   `push` ([`Skill::PushTo`], with its detours), `articulated` (drawers, the door, the knob);
//! - `rollout`: the [`Expert`] stepping through its plan, replanning for unmet goal atoms, and
//!   episodes of it in an environment ([`run_episode`], [`trace_episode`]);
//! - `trace`: one line per primitive change ([`trace_line`], `speci experts --trace`);
//! - [`survey`]: every (task, seed) episode of a list, aggregated per task ([`TaskSuccess`]).

mod articulated;
mod geometry;
mod grasp;
mod microwave;
mod pick_place;
mod planner;
mod push;
mod rollout;
pub mod survey;
mod trace;

pub use grasp::{grasp_candidates, grasp_for, Grasp, MAX_PINCH_WIDTH};
pub use planner::{plan, plan_atoms};
pub use rollout::{ee_pose_of, run_episode, trace_episode, Demo, Expert, RolloutError};
pub use survey::TaskSuccess;
pub use trace::trace_line;

use crate::sim::bddl::Atom;
use crate::sim::predicates::{ArticulationModel, Vec3};
use crate::sim::primitives::{Motion, Observed, PrimitiveKind, Waypoint};
use crate::sim::rng::SplitMix64;
use crate::sim::scene::{joint_key, JointSpec, Model, Scene, SiteSpec};
use crate::sim::suites::Task;
use PrimitiveKind::*;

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
}

impl Default for NoiseConfig {
    fn default() -> Self {
        NoiseConfig { min_speed: 0.6, action_std: 0.03, approach_jitter: 0.02, place_jitter: 0.3 }
    }
}

impl NoiseConfig {
    /// No variation at all (for tests of the geometry).
    pub fn none() -> Self {
        NoiseConfig { min_speed: 1.0, action_std: 0.0, approach_jitter: 0.0, place_jitter: 0.0 }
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

/// One step of a task plan.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub enum Skill {
    PickPlace { object: String, target: PlaceTarget },
    /// Slide the held object into the microwave's region through its front, ahead of the hand,
    /// let go, back off, then push it to the region's middle with the level fingertips (after
    /// a `PickPlace` into that region, which ends in front of the opening).
    Insert { object: String, region: String },
    /// Push a body too wide to grasp onto a region (`push the plate to the front of the stove`),
    /// or to a point on the way there ([`PlaceTarget::OnRegion`] or [`PlaceTarget::Point`]).
    PushTo { object: String, target: PlaceTarget },
    /// Pull the drawer carrying `region` fully out, or push it shut.
    OpenDrawer { region: String },
    CloseDrawer { region: String },
    /// Swing the microwave door shut, or open.
    CloseDoor { body: String },
    OpenDoor { body: String },
    /// Turn the stove knob on or off.
    TurnKnob { body: String, on: bool },
}

impl Skill {
    /// The primitive kinds this skill runs, in order (for plans and tests).
    pub fn kinds(&self, ctx: &PlanContext) -> Vec<PrimitiveKind> {
        match self {
            Skill::PickPlace { target, .. } => {
                if matches!(target, PlaceTarget::InRegion(r) if ctx.is_microwave_region(r)) {
                    vec![Reach, Descend, Grasp, Lift, Turn, Carry]
                } else {
                    vec![Reach, Descend, Grasp, Lift, Carry, Lower, Release, Retreat]
                }
            }
            Skill::Insert { .. } => vec![Lower, Carry, Lower, Release, Retreat, Reach, Descend, Push, Retreat],
            Skill::PushTo { .. } => vec![Reach, Descend, Push, Retreat],
            Skill::OpenDrawer { region } if ctx.drawer_handle_is_low(region) => vec![Reach, Descend, Grasp, Pull, Release, Retreat],
            Skill::OpenDrawer { .. } => vec![Grasp, Preshape, Reach, Descend, Grasp, Pull, Release, Retreat],
            Skill::CloseDrawer { .. } => vec![Reach, Descend, Push, Retreat],
            Skill::CloseDoor { .. } | Skill::OpenDoor { .. } => vec![Reach, Descend, Swing, Retreat],
            Skill::TurnKnob { .. } => vec![Reach, Descend, Grasp, Turn, Release, Retreat],
        }
    }

    /// This skill's motions when it starts from `obs`, with the noise draws of `rng`.
    pub fn plan_motions(&self, ctx: &PlanContext, obs: &Observed, rng: &mut SplitMix64, noise: NoiseConfig, speed: f64) -> Result<Vec<Motion>, ExpertError> {
        self.motions(ctx, obs, &mut Draw { rng, noise, speed })
    }

    fn motions(&self, ctx: &PlanContext, obs: &Observed, draw: &mut Draw) -> Result<Vec<Motion>, ExpertError> {
        match self {
            Skill::PickPlace { object, target } => pick_place::pick_place(ctx, obs, draw, object, target),
            Skill::Insert { object, region } => microwave::insert(ctx, obs, draw, object, region),
            Skill::PushTo { object, target } => push::push_to(ctx, obs, draw, object, target),
            Skill::OpenDrawer { region } => articulated::drawer(ctx, obs, draw, region, true),
            Skill::CloseDrawer { region } => articulated::drawer(ctx, obs, draw, region, false),
            Skill::CloseDoor { body } => articulated::door(ctx, obs, draw, body, false),
            Skill::OpenDoor { body } => articulated::door(ctx, obs, draw, body, true),
            Skill::TurnKnob { body, on } => articulated::knob(ctx, obs, draw, body, *on),
        }
    }
}

/// Per-skill draws: speed and jitter.
struct Draw<'r> {
    rng: &'r mut SplitMix64,
    noise: NoiseConfig,
    speed: f64,
}

impl Draw<'_> {
    fn up(&mut self) -> f64 {
        self.rng.uniform(0.0, self.noise.approach_jitter)
    }

    /// A symmetric offset within `slack` scaled by the place jitter.
    fn within(&mut self, slack: f64) -> f64 {
        let s = (slack * self.noise.place_jitter).max(0.0);
        self.rng.uniform(-s, s)
    }
}

/// A waypoint with the hand pointing down, at `yaw`.
fn wp(pos: Vec3, yaw: f64) -> Waypoint {
    Waypoint::down(pos, yaw)
}

/// Height of a drawer handle's centre above its cabinet's origin (m; the cabinet stands on the
/// workspace surface) under which the handle is too low to pinch with the hand horizontal:
/// that hand's palm reaches 9 cm below the TCP, and would meet the surface (5 mm to spare).
const LOW_HANDLE_HEIGHT: f64 = 0.095;

/// The geometry the skills need: the task's scene models and the workspace surface.
pub struct PlanContext<'a> {
    pub task: &'a Task,
    pub scene: &'a Scene,
}

impl PlanContext<'_> {
    fn model(&self, body: &str) -> Result<&Model, ExpertError> {
        self.scene.models.get(body).ok_or_else(|| self.missing(body))
    }

    fn missing(&self, name: &str) -> ExpertError {
        ExpertError::Missing { task: self.task.name.clone(), name: name.to_owned() }
    }

    fn fail(&self, atom: &Atom, message: impl Into<String>) -> ExpertError {
        ExpertError::Plan { task: self.task.name.clone(), atom: atom.to_string(), message: message.into() }
    }

    /// The body and the model site behind a region name (`wooden_cabinet_1_top_region`).
    fn site_of(&self, region: &str) -> Option<(&str, &SiteSpec)> {
        let r = self.task.region(region)?;
        let model = self.scene.models.get(&r.target)?;
        model.sites.iter().find(|s| s.name == r.name).map(|s| (r.target.as_str(), s))
    }

    /// Whether a drawer's handle is too low to pinch with the hand horizontal
    /// ([`LOW_HANDLE_HEIGHT`]).
    fn drawer_handle_is_low(&self, region: &str) -> bool {
        let Some((body, site)) = self.site_of(region) else { return false };
        let handle = self.scene.models[body].links[site.link].parts.iter().find(|p| p.name == "handle");
        handle.is_some_and(|h| h.centre[2] < LOW_HANDLE_HEIGHT)
    }

    /// The joint moving a region's link (a drawer's slide), if any.
    fn region_joint(&self, region: &str) -> Option<(String, JointSpec)> {
        let (body, site) = self.site_of(region)?;
        let joint = self.scene.models[body].links[site.link].joint.clone()?;
        Some((joint_key(body, joint.name), joint))
    }

    /// Whether `region` is the inside of the microwave.
    fn is_microwave_region(&self, region: &str) -> bool {
        self.site_of(region).is_some_and(|(body, _)| self.scene.models[body].articulation == Some(ArticulationModel::MicrowaveDoor))
    }
}

/// Writes `text` to `path` atomically (a temporary file in the same folder, then a rename).
pub fn write_atomic(path: &std::path::Path, text: &str) -> std::io::Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    let tmp = path.with_extension(format!("{}.tmp", path.extension().and_then(|e| e.to_str()).unwrap_or("")));
    std::fs::write(&tmp, text)?;
    std::fs::rename(&tmp, path)
}
