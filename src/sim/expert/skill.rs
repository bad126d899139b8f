//! One step of a task plan ([`Skill`]) and its motions: the dispatch to the skill files.

use super::context::{Draw, PlanContext};
use super::{articulated, microwave, pick_place, push, ExpertError, NoiseConfig, PlaceTarget};
use crate::sim::primitives::{Motion, Observed, PrimitiveKind};
use crate::util::rng::SplitMix64;
use PrimitiveKind::*;

/// One step of a task plan.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub enum Skill {
    PickPlace {
        object: String,
        target: PlaceTarget,
    },
    /// Slide the held object into the microwave's region through its front, ahead of the hand,
    /// let go, back off, then push it to the region's middle with the level fingertips (after
    /// a `PickPlace` into that region, which ends in front of the opening).
    Insert {
        object: String,
        region: String,
    },
    /// Push a body too wide to grasp onto a region (`push the plate to the front of the stove`),
    /// or to a point on the way there ([`PlaceTarget::OnRegion`] or [`PlaceTarget::Point`]).
    PushTo {
        object: String,
        target: PlaceTarget,
    },
    /// Pull the drawer carrying `region` fully out, or push it shut.
    OpenDrawer {
        region: String,
    },
    CloseDrawer {
        region: String,
    },
    /// Swing the microwave door shut, or open.
    CloseDoor {
        body: String,
    },
    OpenDoor {
        body: String,
    },
    /// Turn the stove knob on or off.
    TurnKnob {
        body: String,
        on: bool,
    },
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
            Skill::OpenDrawer { region } if ctx.drawer_handle_is_low(region) => {
                vec![Reach, Descend, Grasp, Pull, Release, Retreat]
            }
            Skill::OpenDrawer { .. } => vec![Grasp, Preshape, Reach, Descend, Grasp, Pull, Release, Retreat],
            Skill::CloseDrawer { .. } => vec![Reach, Descend, Push, Retreat],
            Skill::CloseDoor { .. } | Skill::OpenDoor { .. } => vec![Reach, Descend, Swing, Retreat],
            Skill::TurnKnob { .. } => vec![Reach, Descend, Grasp, Turn, Release, Retreat],
        }
    }

    /// This skill's motions when it starts from `obs`, with the noise draws of `rng`.
    pub fn plan_motions(
        &self,
        ctx: &PlanContext,
        obs: &Observed,
        rng: &mut SplitMix64,
        noise: NoiseConfig,
        speed: f64,
    ) -> Result<Vec<Motion>, ExpertError> {
        self.motions(ctx, obs, &mut Draw { rng, noise, speed })
    }

    pub(super) fn motions(
        &self,
        ctx: &PlanContext,
        obs: &Observed,
        draw: &mut Draw,
    ) -> Result<Vec<Motion>, ExpertError> {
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
