//! The environment API (issue 3 item 4): LIBERO's `OffScreenRenderEnv` contract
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
use super::suites::Task;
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

/// A LIBERO-like environment.
pub trait Env {
    /// Starts an episode of `task` with the layout of `seed`.
    fn reset(&mut self, task: &Task, seed: u64) -> Result<Observation, EnvError>;
    /// One 20 Hz control step; `action` must have 7 finite entries.
    fn step(&mut self, action: &[f64]) -> Result<StepResult, EnvError>;
}

/// Settings of a [`RapierEnv`].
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
        EnvConfig { image_size: DEFAULT_IMAGE_SIZE, max_steps: DEFAULT_MAX_STEPS, physics: PhysicsConfig::default(), gripper: GripperConfig::default() }
    }
}

/// The state of one running episode.
pub struct Episode {
    pub task: Task,
    pub scene: Scene,
    pub world: SimWorld,
    pub gripper: Gripper,
    ik: PandaIk,
    steps: usize,
    /// Last end-effector quaternion, for a sign-continuous axis-angle in `ee_states`.
    last_quat: [f64; 4],
}

/// The Rapier-backed environment.
pub struct RapierEnv {
    pub config: EnvConfig,
    renderer: Option<Box<dyn FrameRenderer>>,
    episode: Option<Episode>,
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
    pub fn episode(&self) -> Option<&Episode> {
        self.episode.as_ref()
    }

    pub fn episode_mut(&mut self) -> Option<&mut Episode> {
        self.episode.as_mut()
    }

    /// The predicates' view of the current state.
    pub fn world_state(&self) -> Result<WorldState, EnvError> {
        let ep = self.episode.as_ref().ok_or(EnvError::NotReset)?;
        Ok(ep.world.world_state(&ep.scene))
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
        let (joint_states, ik_error) = if ep.steps == 0 { ep.ik.place(&ee) } else { ep.ik.solve(&ee) };
        let q = continuous_quat(quat_of(&ee.rot), ep.last_quat);
        ep.last_quat = q;
        let aa = axis_angle_of_quat(q);
        let ee_states = [ee.pos[0], ee.pos[1], ee.pos[2], aa[0], aa[1], aa[2]];
        let gripper_states = ep.gripper.gripper_states(&ep.world);
        let (agentview_rgb, eye_in_hand_rgb) = match self.renderer.as_mut() {
            None => (Image::new(0, 0), Image::new(0, 0)),
            Some(r) => {
                let prims = ep.world.visual_prims();
                let agent = r.render(&prims, &agentview_camera(ep.task.problem_class, size));
                let wrist = r.render(&prims, &eye_in_hand_camera(&ee, size));
                (agent, wrist)
            }
        };
        (Observation { agentview_rgb, eye_in_hand_rgb, joint_states, gripper_states, ee_states }, ik_error)
    }
}

impl Episode {
    fn success(&self) -> Result<bool, EnvError> {
        let state = self.world.world_state(&self.scene);
        state.satisfies(&self.task.goal).map_err(|source| EnvError::Goal { task: self.task.name.clone(), source })
    }

    /// Control steps taken so far.
    pub fn steps(&self) -> usize {
        self.steps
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
        let mut ik = PandaIk::new(base_pose(task.problem_class));
        ik.reset();
        let last_quat = canonical_quat(quat_of(&home.rot));
        self.episode = Some(Episode { task: task.clone(), scene, world, gripper, ik, steps: 0, last_quat });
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
        let timed_out = !success && steps >= max_steps;
        Ok(StepResult { obs, done: success || timed_out, success, info: StepInfo { step: steps, timed_out, attached, ik_error } })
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
        Ok(self.envs.par_iter_mut().zip(tasks.par_iter().zip(seeds.par_iter())).map(|(env, (task, &seed))| env.reset(task, seed)).collect())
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
