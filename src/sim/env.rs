//! The environment API: LIBERO's `OffScreenRenderEnv` contract
//! (`libero/libero/envs/env_wrapper.py`) over the Rapier world, plus lockstep batches.
//!
//! - [`Env::reset`] builds the task's scene, samples the seed's layout (`Scene::sample_layout`),
//!   builds the physics world and puts the open gripper at [`home_ee_pose`].
//! - [`Env::step`] takes a 7-D action (see [`super::interface`]), runs
//!   [`super::physics::SUBSTEPS_PER_CONTROL`] physics steps of 2 ms (20 Hz control), and returns the
//!   observation, `success` (the BDDL goal on the physics state, LIBERO's `_check_success`)
//!   and `done` (success or `max_steps` reached, LIBERO's evaluation horizon).
//! - Cameras are optional: without a [`FrameRenderer`] the images are empty (0 x 0), which
//!   makes physics-only stepping cheap. Camera poses follow LIBERO's problem classes
//!   (`set_camera("agentview", ...)` in `libero/libero/envs/problems/*.py`) and robosuite's
//!   Panda hand camera (`eye_in_hand`, 75 degree field of view, looking along the fingers).
//! - [`Proprioception`], [`render_cameras`], [`goal_holds`] and [`step_result`] are the parts
//!   every backend shares (the MuJoCo one in `mujoco_backend.rs` too), so both fill the
//!   observation and decide success and `done` the same way.
//! - [`VecEnv`] steps N environments in lockstep on rayon's pool for batched evaluation.
//!
//! Same task, seed and actions give bit-identical observations: every stage is deterministic
//! and single-threaded per environment.

use super::arm::{base_pose, PandaIk};
use super::interface::{home_ee_pose, FrameRenderer, Image, Observation, ACTION_DIM, DEFAULT_IMAGE_SIZE};
use super::physics::{quat_of, PhysicsConfig, PhysicsError, SimWorld};
use super::predicates::{Pose, PredicateError, WorldState};
use super::robot::{Gripper, GripperConfig};
use super::scene::{Scene, SceneError, VisualPrim, Workspace};
use super::suites::{ProblemClass, Task};
use rayon::prelude::*;

/// LIBERO's evaluation horizon (`eval.max_steps` in SPECI's configs).
pub const DEFAULT_MAX_STEPS: usize = 600;

/// Errors from [`Env`] calls.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EnvError {
    #[error("action has {got} entries, expected {ACTION_DIM} (dx, dy, dz, droll, dpitch, dyaw, gripper)")]
    ActionLength { got: usize },
    #[error("action[{index}] is {value}, expected a finite number (entries are clipped to [-1, 1])")]
    ActionNotFinite { index: usize, value: f64 },
    #[error("step called before reset")]
    NotReset,
    #[error(transparent)]
    Scene(#[from] SceneError),
    #[error(transparent)]
    Physics(#[from] PhysicsError),
    #[error("task {task}: goal check failed: {source}")]
    Goal { task: String, source: PredicateError },
    #[error("VecEnv: {what} has {got} entries for {envs} environments")]
    BatchSize { what: &'static str, got: usize, envs: usize },
    /// A failure of the MuJoCo backend (compiling the exported model, a missing name), as text.
    #[error("MuJoCo backend: {0}")]
    Mujoco(String),
    #[error("{backend}: {setting} is not supported by this backend")]
    Unsupported { backend: &'static str, setting: &'static str },
}

/// What a step returns besides the observation.
#[derive(Debug, Clone, PartialEq)]
pub struct StepInfo {
    /// Control steps taken in this episode, this one included.
    pub step: usize,
    /// `done` because `max_steps` was reached without success.
    pub timed_out: bool,
    /// The object tied to the palm by the attach-on-grasp rule, if that rule is on.
    pub attached: Option<String>,
    /// Position error (m) of the arm's IK for `joint_states`.
    pub ik_error: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct StepResult {
    pub obs: Observation,
    pub done: bool,
    pub success: bool,
    pub info: StepInfo,
}

/// A LIBERO-like environment: [`RapierEnv`], or `mujoco_backend::MujocoEnv` (feature `mujoco`).
pub trait Env {
    /// Starts an episode of `task` with the layout of `seed`.
    fn reset(&mut self, task: &Task, seed: u64) -> Result<Observation, EnvError>;
    /// One 20 Hz control step; `action` must have 7 finite entries.
    fn step(&mut self, action: &[f64]) -> Result<StepResult, EnvError>;
    /// The running episode's scene description (the part geometry a scripted expert plans with).
    fn scene(&self) -> Result<&Scene, EnvError>;
    /// The predicates' view of the current state (poses, joints, contacts): what success is
    /// decided on and what the scripted expert observes besides the observation.
    fn world_state(&self) -> Result<WorldState, EnvError>;
}

/// Settings of an environment. `image_size` and `max_steps` apply to every backend; `physics`
/// and `gripper` are the Rapier backend's (MuJoCo's are in its exported model, `mjcf.rs`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct EnvConfig {
    /// Camera height and width (pixels).
    pub image_size: usize,
    pub max_steps: usize,
    pub physics: PhysicsConfig,
    pub gripper: GripperConfig,
}

impl Default for EnvConfig {
    fn default() -> Self {
        EnvConfig {
            image_size: DEFAULT_IMAGE_SIZE,
            max_steps: DEFAULT_MAX_STEPS,
            physics: PhysicsConfig::default(),
            gripper: GripperConfig::default(),
        }
    }
}

/// The state of one running episode.
pub struct RunningEpisode {
    pub task: Task,
    pub scene: Scene,
    pub world: SimWorld,
    pub gripper: Gripper,
    proprio: Proprioception,
    steps: usize,
}

/// The Rapier-backed environment.
pub struct RapierEnv {
    pub config: EnvConfig,
    renderer: Option<Box<dyn FrameRenderer>>,
    episode: Option<RunningEpisode>,
}

/// Checks an action: 7 finite entries.
pub fn validate_action(action: &[f64]) -> Result<[f64; 7], EnvError> {
    let a: [f64; 7] = action.try_into().map_err(|_| EnvError::ActionLength { got: action.len() })?;
    if let Some((index, &value)) = a.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(EnvError::ActionNotFinite { index, value });
    }
    Ok(a)
}

// The cameras are the renderer's (`sim::cameras`), so `speci render`, the contact sheet and the
// observations all see the scene from the same poses.
pub use super::cameras::{agentview as agentview_camera, eye_in_hand as eye_in_hand_camera};

impl RapierEnv {
    pub fn new(config: EnvConfig, renderer: Option<Box<dyn FrameRenderer>>) -> Self {
        RapierEnv { config, renderer, episode: None }
    }

    /// The running episode, if `reset` was called.
    pub fn episode(&self) -> Option<&RunningEpisode> {
        self.episode.as_ref()
    }

    pub fn episode_mut(&mut self) -> Option<&mut RunningEpisode> {
        self.episode.as_mut()
    }

    /// Whether the goal holds now.
    pub fn success(&self) -> Result<bool, EnvError> {
        let ep = self.episode.as_ref().ok_or(EnvError::NotReset)?;
        ep.success()
    }

    /// Everything to draw: the scene's parts and the gripper at their current poses.
    pub fn visual_prims(&self) -> Result<Vec<VisualPrim>, EnvError> {
        Ok(self.episode.as_ref().ok_or(EnvError::NotReset)?.world.visual_prims())
    }

    /// Moves a body (with its articulated links) to `pose` and zeroes its velocity: for tests
    /// and scripted set-ups. Returns whether the body exists.
    pub fn teleport(&mut self, body: &str, pose: Pose) -> Result<bool, EnvError> {
        Ok(self.episode.as_mut().ok_or(EnvError::NotReset)?.world.teleport(body, pose))
    }

    fn observe(&mut self) -> (Observation, f64) {
        let size = self.config.image_size;
        let ep = self.episode.as_mut().expect("observe after reset");
        let ee = ep.gripper.ee_pose();
        let gripper_states = ep.gripper.gripper_states(&ep.world);
        let world = &ep.world;
        let cameras =
            render_cameras(self.renderer.as_deref_mut(), || world.visual_prims(), ep.task.problem_class, &ee, size);
        ep.proprio.observe(ep.steps == 0, &ee, gripper_states, cameras)
    }
}

impl RunningEpisode {
    fn success(&self) -> Result<bool, EnvError> {
        goal_holds(&self.task, &self.world.world_state(&self.scene))
    }

    /// Control steps taken so far.
    pub fn steps(&self) -> usize {
        self.steps
    }
}

// ---------------------------------------------------------------------------------------------
// Shared by every backend: observation, success and step bookkeeping

/// The proprioceptive part of LIBERO's observation, kept across an episode so that both
/// backends fill it the same way from their end-effector pose:
/// - `joint_states`: the 7 joint angles of a Panda arm ([`PandaIk`] on the problem class's
///   [`base_pose`]) reaching the end effector, warm-started from the last solution; the first
///   observation of an episode places the arm ([`PandaIk::place`]), later ones move it within
///   one control step's joint travel ([`PandaIk::solve`]);
/// - `ee_states`: position and robosuite's `quat2axisangle` of the quaternion whose sign is
///   closest to the last observation's (no flips near a half turn), the first one canonical.
#[derive(Debug, Clone)]
pub struct Proprioception {
    ik: PandaIk,
    last_quat: [f64; 4],
}

impl Proprioception {
    /// The state at the start of an episode of `class` whose end effector starts at `home`.
    pub fn new(class: ProblemClass, home: &Pose) -> Self {
        let mut ik = PandaIk::new(base_pose(class));
        ik.reset();
        Proprioception { ik, last_quat: canonical_quat(quat_of(&home.rot)) }
    }

    /// The observation of an end effector at `ee` with fingers at `gripper_states` (left
    /// opening, minus the right one) and the two camera images; `first` for an episode's
    /// first observation. Returns it with the IK's position error (m).
    pub fn observe(
        &mut self,
        first: bool,
        ee: &Pose,
        gripper_states: [f64; 2],
        (agentview_rgb, eye_in_hand_rgb): (Image, Image),
    ) -> (Observation, f64) {
        let (joint_states, ik_error) = if first { self.ik.place(ee) } else { self.ik.solve(ee) };
        let q = continuous_quat(quat_of(&ee.rot), self.last_quat);
        self.last_quat = q;
        let aa = axis_angle_of_quat(q);
        let ee_states = [ee.pos[0], ee.pos[1], ee.pos[2], aa[0], aa[1], aa[2]];
        (Observation { agentview_rgb, eye_in_hand_rgb, joint_states, gripper_states, ee_states }, ik_error)
    }
}

/// Both cameras ([`agentview_camera`] of the problem class, [`eye_in_hand_camera`] at `ee`)
/// drawn from `prims` (asked for only when there is a renderer), or two empty (0 x 0) images
/// without one.
pub fn render_cameras(
    renderer: Option<&mut (dyn FrameRenderer + 'static)>,
    prims: impl FnOnce() -> Vec<VisualPrim>,
    class: ProblemClass,
    ee: &Pose,
    size: usize,
) -> (Image, Image) {
    match renderer {
        None => (Image::new(0, 0), Image::new(0, 0)),
        Some(r) => {
            let prims = prims();
            let agent = r.render(&prims, &agentview_camera(class, size));
            let wrist = r.render(&prims, &eye_in_hand_camera(ee, size));
            (agent, wrist)
        }
    }
}

/// Whether `task`'s goal holds in `state` (LIBERO's `_check_success`).
pub fn goal_holds(task: &Task, state: &WorldState) -> Result<bool, EnvError> {
    state.satisfies(&task.goal).map_err(|source| EnvError::Goal { task: task.name.clone(), source })
}

/// A step's result: `done` on success or once `max_steps` control steps are taken.
pub fn step_result(
    obs: Observation,
    success: bool,
    steps: usize,
    max_steps: usize,
    attached: Option<String>,
    ik_error: f64,
) -> StepResult {
    let timed_out = !success && steps >= max_steps;
    StepResult {
        obs,
        done: success || timed_out,
        success,
        info: StepInfo { step: steps, timed_out, attached, ik_error },
    }
}

/// The quaternion sign closest to `previous` (q and -q are the same rotation).
fn continuous_quat(q: [f64; 4], previous: [f64; 4]) -> [f64; 4] {
    let d: f64 = (0..4).map(|i| q[i] * previous[i]).sum();
    if d < 0.0 {
        q.map(|x| -x)
    } else {
        q
    }
}

/// robosuite's `quat2axisangle`: angle `2 acos(w)` in [0, 2 pi] about the quaternion's axis.
fn axis_angle_of_quat(q: [f64; 4]) -> [f64; 3] {
    let w = q[0].clamp(-1.0, 1.0);
    let den = (1.0 - w * w).sqrt();
    if den < 1e-12 {
        return [0.0; 3];
    }
    let angle = 2.0 * w.acos();
    [q[1], q[2], q[3]].map(|v| v * angle / den)
}

/// A canonical sign for the first quaternion of an episode: w > 0, or else the first
/// non-zero component positive.
fn canonical_quat(q: [f64; 4]) -> [f64; 4] {
    let first = q.iter().copied().find(|x| x.abs() > 1e-9).unwrap_or(1.0);
    if first < 0.0 {
        q.map(|x| -x)
    } else {
        q
    }
}

impl Env for RapierEnv {
    fn reset(&mut self, task: &Task, seed: u64) -> Result<Observation, EnvError> {
        let scene = Scene::for_task(task)?;
        let layout = scene.sample_layout(seed)?;
        let mut world = SimWorld::build(&scene, &layout, self.config.physics)?;
        let home = home_ee_pose(&scene.workspace);
        let gripper = Gripper::new(&mut world, home, surface_height(&scene.workspace), self.config.gripper);
        let proprio = Proprioception::new(task.problem_class, &home);
        self.episode = Some(RunningEpisode { task: task.clone(), scene, world, gripper, proprio, steps: 0 });
        Ok(self.observe().0)
    }

    fn step(&mut self, action: &[f64]) -> Result<StepResult, EnvError> {
        let action = validate_action(action)?;
        let max_steps = self.config.max_steps;
        let ep = self.episode.as_mut().ok_or(EnvError::NotReset)?;
        ep.gripper.control_step(&mut ep.world, &action);
        ep.steps += 1;
        let steps = ep.steps;
        let success = ep.success()?;
        let attached = ep.gripper.attached().map(str::to_owned);
        let (obs, ik_error) = self.observe();
        Ok(step_result(obs, success, steps, max_steps, attached, ik_error))
    }

    fn scene(&self) -> Result<&Scene, EnvError> {
        Ok(&self.episode.as_ref().ok_or(EnvError::NotReset)?.scene)
    }

    fn world_state(&self) -> Result<WorldState, EnvError> {
        let ep = self.episode.as_ref().ok_or(EnvError::NotReset)?;
        Ok(ep.world.world_state(&ep.scene))
    }
}

/// Height of the surface the gripper must stay above.
fn surface_height(ws: &Workspace) -> f64 {
    ws.offset[2]
}

/// N environments stepped in lockstep, in parallel on rayon's pool. Each environment is
/// deterministic on its own, so results do not depend on the number of threads.
pub struct VecEnv<E: Env + Send> {
    pub envs: Vec<E>,
}

impl<E: Env + Send> VecEnv<E> {
    pub fn new(envs: Vec<E>) -> Self {
        VecEnv { envs }
    }

    pub fn len(&self) -> usize {
        self.envs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    /// Resets environment i to `(tasks[i], seeds[i])`.
    pub fn reset(&mut self, tasks: &[Task], seeds: &[u64]) -> Result<Vec<Result<Observation, EnvError>>, EnvError> {
        self.check("tasks", tasks.len())?;
        self.check("seeds", seeds.len())?;
        Ok(self
            .envs
            .par_iter_mut()
            .zip(tasks.par_iter().zip(seeds.par_iter()))
            .map(|(env, (task, &seed))| env.reset(task, seed))
            .collect())
    }

    /// Steps environment i with `actions[i]`.
    pub fn step(&mut self, actions: &[[f64; 7]]) -> Result<Vec<Result<StepResult, EnvError>>, EnvError> {
        self.check("actions", actions.len())?;
        Ok(self.envs.par_iter_mut().zip(actions.par_iter()).map(|(env, a)| env.step(a)).collect())
    }

    fn check(&self, what: &'static str, got: usize) -> Result<(), EnvError> {
        if got != self.envs.len() {
            return Err(EnvError::BatchSize { what, got, envs: self.envs.len() });
        }
        Ok(())
    }
}
