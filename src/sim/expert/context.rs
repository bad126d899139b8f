//! What every skill plans with: the task's scene ([`PlanContext`]), the per-skill noise draws and
//! the hand-down waypoint.

use super::{ExpertError, NoiseConfig};
use crate::sim::bddl::Atom;
use crate::sim::predicates::{ArticulationModel, Vec3};
use crate::sim::primitives::Waypoint;
use crate::sim::scene::{joint_key, JointSpec, Model, Scene, SiteSpec};
use crate::sim::suites::Task;
use crate::util::rng::SplitMix64;

/// Per-skill draws: speed and jitter.
pub(super) struct Draw<'r> {
    pub(super) rng: &'r mut SplitMix64,
    pub(super) noise: NoiseConfig,
    pub(super) speed: f64,
}

impl Draw<'_> {
    pub(super) fn up(&mut self) -> f64 {
        self.rng.uniform(0.0, self.noise.approach_jitter)
    }

    /// A symmetric offset within `slack` scaled by the place jitter.
    pub(super) fn within(&mut self, slack: f64) -> f64 {
        let s = (slack * self.noise.place_jitter).max(0.0);
        self.rng.uniform(-s, s)
    }
}

/// A waypoint with the hand pointing down, at `yaw`.
pub(super) fn wp(pos: Vec3, yaw: f64) -> Waypoint {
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
    pub(super) fn model(&self, body: &str) -> Result<&Model, ExpertError> {
        self.scene.models.get(body).ok_or_else(|| self.missing(body))
    }

    pub(super) fn missing(&self, name: &str) -> ExpertError {
        ExpertError::Missing { task: self.task.name.clone(), name: name.to_owned() }
    }

    pub(super) fn fail(&self, atom: &Atom, message: impl Into<String>) -> ExpertError {
        ExpertError::Plan { task: self.task.name.clone(), atom: atom.to_string(), message: message.into() }
    }

    /// The body and the model site behind a region name (`wooden_cabinet_1_top_region`).
    pub(super) fn site_of(&self, region: &str) -> Option<(&str, &SiteSpec)> {
        let r = self.task.region(region)?;
        let model = self.scene.models.get(&r.target)?;
        model.sites.iter().find(|s| s.name == r.name).map(|s| (r.target.as_str(), s))
    }

    /// Whether a drawer's handle is too low to pinch with the hand horizontal
    /// ([`LOW_HANDLE_HEIGHT`]).
    pub(super) fn drawer_handle_is_low(&self, region: &str) -> bool {
        let Some((body, site)) = self.site_of(region) else { return false };
        let handle = self.scene.models[body].links[site.link].parts.iter().find(|p| p.name == "handle");
        handle.is_some_and(|h| h.centre[2] < LOW_HANDLE_HEIGHT)
    }

    /// The joint moving a region's link (a drawer's slide), if any.
    pub(super) fn region_joint(&self, region: &str) -> Option<(String, JointSpec)> {
        let (body, site) = self.site_of(region)?;
        let joint = self.scene.models[body].links[site.link].joint.clone()?;
        Some((joint_key(body, joint.name), joint))
    }

    /// Whether `region` is the inside of the microwave.
    pub(super) fn is_microwave_region(&self, region: &str) -> bool {
        self.site_of(region)
            .is_some_and(|(body, _)| self.scene.models[body].articulation == Some(ArticulationModel::MicrowaveDoor))
    }
}
