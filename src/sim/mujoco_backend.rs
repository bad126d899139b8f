//! MuJoCo backend (cargo feature `mujoco`): the scene exported by [`mjcf`]
//! compiled by MuJoCo 3.17.0 (mujoco-rs 7.0.0, research/sim_scope.md §5), driven by the same
//! 7-D action as the default Rapier backend and read back as a [`WorldState`], so the same
//! predicates decide success on either physics.
//!
//! Control (interface.rs, LIBERO's `OSC_POSE` at 20 Hz): per control step the goal is the
//! end-effector pose (the servo's reference while the palm tracks it, else the measured pose:
//! see `goal_base`) moved by `action[0..3] * MAX_DELTA_POS` (world frame) and turned
//! by the axis-angle `action[3..6] * MAX_DELTA_ROT` (world frame, `R_goal = R_delta R`), as
//! robosuite's OSC sets its goal from the measured pose. A reference travels from the start
//! to the goal at constant speed over the [`SUBSTEPS`] physics steps (linear in position,
//! along the rotation's geodesic, like the Rapier palm in `robot.rs`), and the palm, a free
//! body with gravity compensation, is servoed onto it by a critically damped Cartesian PD with
//! the reference's velocity fed forward, applied as a force and torque at its centre of mass
//! and capped at [`GripperSpec::palm_force`](super::mjcf::GripperSpec::palm_force) /
//! `palm_torque`. So it tracks the Rapier palm's exact kinematic path to within millimetres in
//! free space and pushes with a bounded force when blocked (a drawer at its stop, the table).
//! `action[6]` drives robosuite's `PandaGripper.format_action` command: every physics step it
//! moves by 0.01 towards +1 (closed) or -1 (open) by the action's sign, and both fingers'
//! position targets follow it ([`GripperSpec::finger_target`](super::mjcf::GripperSpec::finger_target)).
//!
//! Read-back: body poses from `xpos`/`xmat`, joint values from `qpos`, contacts from
//! `data.contact` (pairs of owning scene bodies, like LIBERO's `check_contact`), sites and
//! articulations through [`Scene::world_state`] on the current poses; [`MujocoWorld::visual_prims`]
//! lists every MuJoCo geom at its current pose for the project's renderer.
//!
//! Two layers, like Rapier's `SimWorld` + `Gripper` under `RapierEnv`:
//! - [`MujocoWorld`]: the compiled model and its state, stepped by the 7-D action (the
//!   cross-checks drive it directly from any layout);
//! - [`MujocoEnv`]: the [`Env`] of `env.rs` over it, with the observation, success and `done`
//!   built by the same shared code as the Rapier env ([`Proprioception`]: `joint_states` from
//!   the Panda IK, `ee_states`; [`render_cameras`]: both cameras of `sim::cameras` drawn by the
//!   project's renderer from MuJoCo's geom poses; [`goal_holds`]: `sim::predicates` on
//!   MuJoCo's world state; [`step_result`]) and the same action checks ([`validate_action`]).
//!   Same task, seed and actions give bit-identical observations (MuJoCo is deterministic on
//!   one thread; `tests/sim_mujoco.rs`).

use super::env::{
    goal_holds, render_cameras, step_result, validate_action, Env, EnvConfig, EnvError, Proprioception, StepResult,
};
use super::interface::{
    home_ee_pose, CameraSpec, FrameRenderer, Observation, ACTION_DIM, MAX_DELTA_POS, MAX_DELTA_ROT,
};
use super::math::mat_mul;
use super::mjcf::{self, free_joint_name, is_fixture, MjcfError, GRIPPER};
use super::predicates::{Mat3, Pose, Vec3, WorldState};
use super::robot::{GRIPPER_BODY, TRACKING_SLACK_POS, TRACKING_SLACK_ROT};
use super::scene::{joint_key, Layout, PlacedBody, Primitive, Scene, SceneError, VisualPrim};
use super::suites::Task;
use mujoco_rs::prelude::*;
use std::collections::{BTreeMap, BTreeSet};

/// Physics steps per control step: (1 / CONTROL_HZ) / TIMESTEP = 25 (checked in the tests).
pub const SUBSTEPS: usize = 25;

#[derive(Debug, thiserror::Error)]
pub enum MujocoError {
    #[error(transparent)]
    Mjcf(#[from] MjcfError),
    #[error(transparent)]
    Scene(#[from] SceneError),
    #[error("{task}: MuJoCo rejected the exported model: {message}")]
    Compile { task: String, message: String },
    #[error("{task}: the compiled model has no {kind} `{name}` (the export and the backend disagree)")]
    MissingName { task: String, kind: &'static str, name: String },
    #[error("action: expected {ACTION_DIM} finite numbers in [-1, 1], got {got}")]
    Action { got: String },
}

/// Where each named thing of the exported model lives in MuJoCo's arrays.
#[derive(Debug, Clone)]
struct Index {
    /// Scene body -> MuJoCo body id of its base link.
    bodies: BTreeMap<String, usize>,
    /// Object -> qpos address of its free joint.
    free_qpos: BTreeMap<String, usize>,
    /// Joint key -> qpos address.
    joints: BTreeMap<String, usize>,
    gripper_body: usize,
    gripper_qpos: usize,
    gripper_dof: usize,
    finger_qpos: [usize; 2],
    finger_ctrl: [usize; 2],
    agentview: usize,
    eye_in_hand: usize,
    /// Geom id -> owning scene body (`gripper`, the workspace, `floor` or an object/fixture).
    geom_owner: Vec<String>,
}

/// One scene simulated by MuJoCo: the physics layer under [`MujocoEnv`].
pub struct MujocoWorld {
    scene: Scene,
    /// What each body was placed on (carried into the layouts read back).
    supports: BTreeMap<String, String>,
    data: MjData<Box<MjModel>>,
    index: Index,
    /// Control steps since the last reset.
    steps: u64,
    /// robosuite's gripper command in [-1, 1] (-1 open) and the sign of the last action.
    command: f64,
    direction: f64,
    /// The palm servo's current reference pose.
    reference: Pose,
}

impl MujocoWorld {
    /// Compiles `scene` (exported with [`mjcf::scene_mjcf`]) and puts it in `layout`.
    pub fn new(scene: &Scene, layout: &Layout) -> Result<Self, MujocoError> {
        Self::from_mjcf(scene, layout, &mjcf::scene_mjcf(scene, layout)?)
    }

    /// Compiles `xml`, an export of `scene` (possibly edited: a contact or joint parameter
    /// changed to study its effect), and puts it in `layout`.
    pub fn from_mjcf(scene: &Scene, layout: &Layout, xml: &str) -> Result<Self, MujocoError> {
        let label = format!("{} task {}", scene.task.suite, scene.task.index);
        let model = MjModel::from_xml_string(xml)
            .map_err(|e| MujocoError::Compile { task: label.clone(), message: e.to_string() })?;
        let index = Index::build(scene, &model, &label)?;
        let data = MjData::new(Box::new(model));
        let mut world = MujocoWorld {
            scene: scene.clone(),
            supports: BTreeMap::new(),
            data,
            index,
            steps: 0,
            command: -1.0,
            direction: 0.0,
            reference: home_ee_pose(&scene.workspace),
        };
        world.reset(layout);
        Ok(world)
    }

    /// The world of `task` at the layout of `seed`.
    pub fn for_task(task: &Task, seed: u64) -> Result<Self, MujocoError> {
        let scene = Scene::for_task(task)?;
        let layout = scene.sample_layout(seed)?;
        Self::new(&scene, &layout)
    }

    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// The compiled model (for inspection and tests).
    pub fn model(&self) -> &MjModel {
        self.data.model()
    }

    /// Simulated time since the last reset (s).
    pub fn time(&self) -> f64 {
        self.data.ffi().time
    }

    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Starts an episode at `layout` (same scene, any of its layouts): zero velocities, the
    /// gripper at [`home_ee_pose`] with its fingers open.
    pub fn reset(&mut self, layout: &Layout) {
        self.data.reset();
        let home = home_ee_pose(&self.scene.workspace);
        let ix = &self.index;
        let qpos = self.data.qpos_mut();
        write_free(qpos, ix.gripper_qpos, &home);
        for &adr in &ix.finger_qpos {
            qpos[adr] = GRIPPER.finger_travel;
        }
        for (name, &adr) in &ix.free_qpos {
            if let Some(body) = layout.bodies.get(name) {
                write_free(qpos, adr, &body.pose);
            }
        }
        for (key, &adr) in &ix.joints {
            qpos[adr] = layout.joints.get(key).copied().unwrap_or(0.0);
        }
        for &c in &ix.finger_ctrl {
            self.data.ctrl_mut()[c] = GRIPPER.finger_travel;
        }
        self.command = -1.0;
        self.direction = 0.0;
        self.reference = home;
        self.supports = layout.bodies.iter().map(|(n, b)| (n.clone(), b.support.clone())).collect();
        self.steps = 0;
        self.data.forward();
    }

    /// Resets to the keyframe stored in the exported model (the layout it was built with).
    pub fn reset_to_keyframe(&mut self) -> Result<(), MujocoError> {
        let missing = || MujocoError::MissingName {
            task: format!("{} task {}", self.scene.task.suite, self.scene.task.index),
            kind: "keyframe",
            name: mjcf::LAYOUT_KEY.into(),
        };
        self.data.reset_keyframe(0).map_err(|_| missing())?;
        self.steps = 0;
        self.command = -1.0;
        self.direction = 0.0;
        self.reference = home_ee_pose(&self.scene.workspace);
        self.data.forward();
        Ok(())
    }

    /// One 20 Hz control step: [`SUBSTEPS`] physics steps toward the action's goal.
    pub fn step(&mut self, action: &[f64]) -> Result<(), MujocoError> {
        if action.len() != ACTION_DIM || action.iter().any(|a| !a.is_finite()) {
            return Err(MujocoError::Action { got: format!("{action:?}") });
        }
        let a: Vec<f64> = action.iter().map(|v| v.clamp(-1.0, 1.0)).collect();
        let start = self.goal_base();
        let delta_pos = [a[0], a[1], a[2]].map(|v| v * MAX_DELTA_POS);
        let delta_rot = [a[3], a[4], a[5]].map(|v| v * MAX_DELTA_ROT);
        let duration = SUBSTEPS as f64 * mjcf::TIMESTEP;
        let velocity = Twist { linear: delta_pos.map(|v| v / duration), angular: delta_rot.map(|v| v / duration) };
        self.direction = if a[6] > 0.0 {
            1.0
        } else if a[6] < 0.0 {
            -1.0
        } else {
            0.0
        };
        for k in 1..=SUBSTEPS {
            let t = k as f64 / SUBSTEPS as f64;
            let reference = Pose {
                pos: [0, 1, 2].map(|i| start.pos[i] + t * delta_pos[i]),
                rot: mat_mul(&rotation_vector(delta_rot.map(|v| v * t)), &start.rot),
            };
            self.command = (self.command + GRIPPER.command_speed * self.direction).clamp(-1.0, 1.0);
            let target = GRIPPER.finger_target(self.command);
            for &c in &self.index.finger_ctrl {
                self.data.ctrl_mut()[c] = target;
            }
            self.servo_palm(&reference, &velocity);
            self.data.step();
            self.reference = reference;
        }
        // mj_step leaves xpos/contacts at the state before its last integration: recompute
        // them so every read-back sees the state the step ended in.
        self.data.forward();
        self.steps += 1;
        Ok(())
    }

    /// Where this step's goal is measured from: the last reference pose while the palm tracks
    /// it (within [`TRACKING_SLACK_POS`] / [`TRACKING_SLACK_ROT`]), so the servo's lag does not
    /// accumulate into a drift from the Rapier palm's exact path; the measured pose once the
    /// palm is held back (by a drawer at its stop, the table), as robosuite's OSC does, so the
    /// goal cannot run away from a blocked palm.
    fn goal_base(&self) -> Pose {
        let ee = self.ee_pose();
        let r = &self.reference;
        let off_pos = (0..3).map(|i| (ee.pos[i] - r.pos[i]).powi(2)).sum::<f64>().sqrt();
        let off_rot = axis_angle_of(&mat_mul(&r.rot, &transpose(&ee.rot)));
        let off_rot = (0..3).map(|i| off_rot[i].powi(2)).sum::<f64>().sqrt();
        if off_pos < TRACKING_SLACK_POS && off_rot < TRACKING_SLACK_ROT {
            *r
        } else {
            ee
        }
    }

    /// Sets the palm's applied force and torque: critically damped PD onto `reference` with
    /// `velocity` fed forward, scaled by the gripper's mass and inertia, capped.
    fn servo_palm(&mut self, reference: &Pose, velocity: &Twist) {
        let g = &GRIPPER;
        let (kp, kd) = (g.palm_omega * g.palm_omega, 2.0 * g.palm_omega);
        let (qa, va) = (self.index.gripper_qpos, self.index.gripper_dof);
        let qpos = self.data.qpos();
        let qvel = self.data.qvel();
        let pos = [qpos[qa], qpos[qa + 1], qpos[qa + 2]];
        let rot = mjcf::quat_to_mat([qpos[qa + 3], qpos[qa + 4], qpos[qa + 5], qpos[qa + 6]]);
        let linear = [qvel[va], qvel[va + 1], qvel[va + 2]];
        // A free joint's angular velocity is in the body frame.
        let angular = mat_vec(&rot, [qvel[va + 3], qvel[va + 4], qvel[va + 5]]);
        let rot_error = axis_angle_of(&mat_mul(&reference.rot, &transpose(&rot)));
        let (mass, inertia) = gripper_mass_and_inertia();
        let force = cap(
            [0, 1, 2].map(|i| mass * (kp * (reference.pos[i] - pos[i]) + kd * (velocity.linear[i] - linear[i]))),
            g.palm_force,
        );
        let torque = cap(
            [0, 1, 2].map(|i| inertia * (kp * rot_error[i] + kd * (velocity.angular[i] - angular[i]))),
            g.palm_torque,
        );
        let body = self.index.gripper_body;
        self.data.xfrc_applied_mut()[body] = [force[0], force[1], force[2], torque[0], torque[1], torque[2]];
    }

    /// The end-effector (gripper frame) pose.
    pub fn ee_pose(&self) -> Pose {
        self.body_pose(self.index.gripper_body)
    }

    /// Finger joint values (left, right), 0 closed to 0.04 open.
    pub fn finger_q(&self) -> [f64; 2] {
        self.index.finger_qpos.map(|adr| self.data.qpos()[adr])
    }

    /// LIBERO's `gripper_states`: the left finger's opening and minus the right one's (as
    /// the Rapier gripper's `gripper_states`).
    pub fn gripper_states(&self) -> [f64; 2] {
        let q = self.finger_q();
        [q[0], -q[1]]
    }

    fn body_pose(&self, id: usize) -> Pose {
        Pose { pos: self.data.xpos()[id], rot: mat3(&self.data.xmat()[id]) }
    }

    /// The current poses and joint values as a layout of the scene.
    pub fn current_layout(&self) -> Layout {
        let bodies = self
            .index
            .bodies
            .iter()
            .map(|(name, &id)| {
                let support = self.supports.get(name).cloned().unwrap_or_default();
                (name.clone(), PlacedBody { name: name.clone(), pose: self.body_pose(id), support })
            })
            .collect();
        let joints = self.index.joints.iter().map(|(k, &adr)| (k.clone(), self.data.qpos()[adr])).collect();
        Layout { bodies, joints }
    }

    /// Pairs of scene bodies (and `gripper`) MuJoCo reports in contact.
    pub fn contacts(&self) -> BTreeSet<(String, String)> {
        let owner = &self.index.geom_owner;
        let mut out = BTreeSet::new();
        for c in self.data.contact() {
            let [g1, g2] = c.geom;
            if g1 < 0 || g2 < 0 {
                continue;
            }
            let (a, b) = (&owner[g1 as usize], &owner[g2 as usize]);
            if a != b {
                out.insert(if a < b { (a.clone(), b.clone()) } else { (b.clone(), a.clone()) });
            }
        }
        out
    }

    /// The predicates' view of the current state, contacts from MuJoCo.
    pub fn world_state(&self) -> WorldState {
        let mut w = self.scene.world_state(&self.current_layout(), 0.0);
        w.contacts = self.contacts();
        w
    }

    /// Whether the task's goal holds now.
    pub fn success(&self) -> Result<bool, super::predicates::PredicateError> {
        self.world_state().satisfies(&self.scene.task.goal)
    }

    /// Every geom of the model (workspace, objects, fixtures, gripper) at its current pose,
    /// with its colour, for the project's renderer.
    pub fn visual_prims(&self) -> Vec<VisualPrim> {
        let model = self.data.model();
        let (types, sizes, rgba) = (model.geom_type(), model.geom_size(), model.geom_rgba());
        let (xpos, xmat) = (self.data.geom_xpos(), self.data.geom_xmat());
        (0..types.len())
            .filter_map(|g| {
                let s = sizes[g];
                let primitive = match types[g] {
                    MjtGeomBase::mjGEOM_BOX => Primitive::Box { half: s },
                    MjtGeomBase::mjGEOM_CYLINDER => Primitive::Cylinder { radius: s[0], half_height: s[1] },
                    _ => return None,
                };
                let colour = [0, 1, 2].map(|i| (rgba[g][i] * 255.0).round().clamp(0.0, 255.0) as u8);
                Some(VisualPrim {
                    body: self.index.geom_owner[g].clone(),
                    primitive,
                    pose: Pose { pos: xpos[g], rot: mat3(&xmat[g]) },
                    colour,
                })
            })
            .collect()
    }

    /// A camera of the model (`agentview` or `eye_in_hand`) at its current pose.
    pub fn camera(&self, name: &str, height: usize, width: usize) -> Option<CameraSpec> {
        let id = match name {
            mjcf::AGENTVIEW_CAMERA => self.index.agentview,
            mjcf::EYE_IN_HAND_CAMERA => self.index.eye_in_hand,
            _ => return None,
        };
        let pose = Pose { pos: self.data.cam_xpos()[id], rot: mat3(&self.data.cam_xmat()[id]) };
        Some(CameraSpec { pose, fovy_deg: self.data.model().cam_fovy()[id], height, width })
    }
}

/// The [`Env`] over MuJoCo. It always holds a compiled world: [`Self::new`] builds one at any
/// layout (the cross-checks), [`Self::for_task`] at a seed's layout, and [`Env::reset`] builds
/// the task's scene afresh (as `RapierEnv::reset` does), so every episode starts from a new
/// `MjData`. Cameras are off until [`Self::with_renderer`].
pub struct MujocoEnv {
    /// `image_size` and `max_steps` apply; `physics` is Rapier's, and `gripper` must not ask
    /// for the attach-on-grasp rule (MuJoCo grasps by friction only).
    pub config: EnvConfig,
    renderer: Option<Box<dyn FrameRenderer>>,
    world: MujocoWorld,
    proprio: Proprioception,
    /// Control steps taken in this episode.
    steps: usize,
}

impl MujocoEnv {
    /// An episode of `scene` starting at `layout`, with the default [`EnvConfig`] and no cameras.
    pub fn new(scene: &Scene, layout: &Layout) -> Result<Self, MujocoError> {
        let world = MujocoWorld::new(scene, layout)?;
        Ok(Self::start(EnvConfig::default(), None, world).0)
    }

    /// An episode of `task` at the layout of `seed` (what [`Env::reset`] starts).
    pub fn for_task(task: &Task, seed: u64) -> Result<Self, MujocoError> {
        let world = MujocoWorld::for_task(task, seed)?;
        Ok(Self::start(EnvConfig::default(), None, world).0)
    }

    /// The same episode observed with `config`'s settings and drawn by `renderer` (both
    /// cameras, `config.image_size` square) from the next observation on.
    pub fn with_renderer(mut self, config: EnvConfig, renderer: Option<Box<dyn FrameRenderer>>) -> Self {
        self.config = config;
        self.renderer = renderer;
        self
    }

    /// The physics under the episode.
    pub fn world(&self) -> &MujocoWorld {
        &self.world
    }

    /// The physics, for tests and scripted set-ups that act on it directly (stepping it
    /// bypasses the episode's step count and observation).
    pub fn world_mut(&mut self) -> &mut MujocoWorld {
        &mut self.world
    }

    /// Control steps taken in this episode.
    pub fn episode_steps(&self) -> usize {
        self.steps
    }

    /// An episode over `world` as it is (compiled from any export, at any layout), with its
    /// first observation: the arm placed at the end effector's pose.
    pub fn from_world(
        config: EnvConfig,
        renderer: Option<Box<dyn FrameRenderer>>,
        world: MujocoWorld,
    ) -> (Self, Observation) {
        Self::start(config, renderer, world)
    }

    fn start(config: EnvConfig, renderer: Option<Box<dyn FrameRenderer>>, world: MujocoWorld) -> (Self, Observation) {
        let scene = world.scene();
        let proprio = Proprioception::new(scene.task.problem_class, &world.ee_pose());
        let mut env = MujocoEnv { config, renderer, world, proprio, steps: 0 };
        let obs = env.observe().0;
        (env, obs)
    }

    fn observe(&mut self) -> (Observation, f64) {
        let ee = self.world.ee_pose();
        let world = &self.world;
        let cameras = render_cameras(
            self.renderer.as_deref_mut(),
            || world.visual_prims(),
            world.scene.task.problem_class,
            &ee,
            self.config.image_size,
        );
        self.proprio.observe(self.steps == 0, &ee, world.gripper_states(), cameras)
    }
}

impl From<MujocoError> for EnvError {
    fn from(e: MujocoError) -> Self {
        match e {
            MujocoError::Scene(e) => EnvError::Scene(e),
            other => EnvError::Mujoco(other.to_string()),
        }
    }
}

impl Env for MujocoEnv {
    fn reset(&mut self, task: &Task, seed: u64) -> Result<Observation, EnvError> {
        if self.config.gripper.attach_on_grasp {
            return Err(EnvError::Unsupported { backend: "MuJoCo", setting: "gripper.attach_on_grasp" });
        }
        let world = MujocoWorld::for_task(task, seed)?;
        let renderer = self.renderer.take();
        let (env, obs) = Self::start(self.config, renderer, world);
        *self = env;
        Ok(obs)
    }

    fn step(&mut self, action: &[f64]) -> Result<StepResult, EnvError> {
        let action = validate_action(action)?;
        self.world.step(&action)?;
        self.steps += 1;
        let success = goal_holds(&self.world.scene.task, &self.world.world_state())?;
        let (obs, ik_error) = self.observe();
        Ok(step_result(obs, success, self.steps, self.config.max_steps, None, ik_error))
    }

    fn scene(&self) -> Result<&Scene, EnvError> {
        Ok(self.world.scene())
    }

    fn world_state(&self) -> Result<WorldState, EnvError> {
        Ok(self.world.world_state())
    }
}

impl Index {
    fn build(scene: &Scene, model: &MjModel, label: &str) -> Result<Self, MujocoError> {
        let missing = |kind: &'static str, name: &str| MujocoError::MissingName {
            task: label.to_owned(),
            kind,
            name: name.to_owned(),
        };
        let id = |obj: MjtObjBase, kind: &'static str, name: &str| {
            model.name_to_id(obj, name).ok_or_else(|| missing(kind, name))
        };
        let qpos_of = |name: &str| -> Result<usize, MujocoError> {
            let j = id(MjtObjBase::mjOBJ_JOINT, "joint", name)?;
            Ok(model.jnt_qposadr()[j] as usize)
        };
        let mut bodies = BTreeMap::new();
        let mut free_qpos = BTreeMap::new();
        let mut joints = BTreeMap::new();
        for (name, m) in &scene.models {
            bodies.insert(name.clone(), id(MjtObjBase::mjOBJ_BODY, "body", name)?);
            if !is_fixture(scene, name) {
                free_qpos.insert(name.clone(), qpos_of(&free_joint_name(name))?);
            }
            for j in m.joints() {
                let key = joint_key(name, j.name);
                joints.insert(key.clone(), qpos_of(&key)?);
            }
        }
        let gripper_body = id(MjtObjBase::mjOBJ_BODY, "body", GRIPPER_BODY)?;
        let free = id(MjtObjBase::mjOBJ_JOINT, "joint", mjcf::GRIPPER_FREE_JOINT)?;
        let finger_qpos = [qpos_of(mjcf::FINGER_JOINTS[0])?, qpos_of(mjcf::FINGER_JOINTS[1])?];
        let finger_ctrl = [
            id(MjtObjBase::mjOBJ_ACTUATOR, "actuator", mjcf::FINGER_JOINTS[0])?,
            id(MjtObjBase::mjOBJ_ACTUATOR, "actuator", mjcf::FINGER_JOINTS[1])?,
        ];
        let ngeom = model.geom_type().len();
        let geom_owner = (0..ngeom)
            .map(|g| {
                let name = model.id_to_name(MjtObjBase::mjOBJ_GEOM, g).unwrap_or("");
                name.split('/').next().unwrap_or("").to_owned()
            })
            .collect();
        Ok(Index {
            bodies,
            free_qpos,
            joints,
            gripper_body,
            gripper_qpos: model.jnt_qposadr()[free] as usize,
            gripper_dof: model.jnt_dofadr()[free] as usize,
            finger_qpos,
            finger_ctrl,
            agentview: id(MjtObjBase::mjOBJ_CAMERA, "camera", mjcf::AGENTVIEW_CAMERA)?,
            eye_in_hand: id(MjtObjBase::mjOBJ_CAMERA, "camera", mjcf::EYE_IN_HAND_CAMERA)?,
            geom_owner,
        })
    }
}

fn write_free(qpos: &mut [f64], adr: usize, pose: &Pose) {
    let q = mjcf::mat_to_quat(&pose.rot);
    qpos[adr..adr + 3].copy_from_slice(&pose.pos);
    qpos[adr + 3..adr + 7].copy_from_slice(&q);
}

/// A linear and angular velocity (world frame).
#[derive(Debug, Clone, Copy)]
struct Twist {
    linear: Vec3,
    angular: Vec3,
}

/// The gripper's mass (palm and fingers) and a scalar moment of inertia about the palm's
/// centre (the palm box's largest principal moment plus the fingers as point masses at the
/// open stroke): the servo's gains are accelerations, these turn them into force and torque.
fn gripper_mass_and_inertia() -> (f64, f64) {
    let g = &GRIPPER;
    let full = g.palm_half.map(|h| 2.0 * h);
    let box_moment = |a: f64, b: f64| g.palm_mass / 12.0 * (a * a + b * b);
    let palm = box_moment(full[1], full[2]).max(box_moment(full[0], full[2])).max(box_moment(full[0], full[1]));
    let dz = g.finger_z - g.palm_centre[2];
    let dy = g.finger_travel + g.finger_half[1];
    (g.palm_mass + 2.0 * g.finger_mass, palm + 2.0 * g.finger_mass * (dz * dz + dy * dy))
}

/// `v` scaled down to length at most `limit`.
fn cap(v: Vec3, limit: f64) -> Vec3 {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    if n > limit {
        v.map(|x| x * limit / n)
    } else {
        v
    }
}

fn mat_vec(m: &Mat3, v: Vec3) -> Vec3 {
    [0, 1, 2].map(|i| m[i][0] * v[0] + m[i][1] * v[1] + m[i][2] * v[2])
}

fn transpose(m: &Mat3) -> Mat3 {
    [0, 1, 2].map(|i| [0, 1, 2].map(|j| m[j][i]))
}

fn mat3(m: &[f64; 9]) -> Mat3 {
    [[m[0], m[1], m[2]], [m[3], m[4], m[5]], [m[6], m[7], m[8]]]
}

/// The rotation by the rotation vector `v` (axis times angle, radians).
pub fn rotation_vector(v: Vec3) -> Mat3 {
    let angle = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    if angle < 1e-12 {
        return super::predicates::IDENTITY;
    }
    let half = angle / 2.0;
    let s = half.sin() / angle;
    mjcf::quat_to_mat([half.cos(), v[0] * s, v[1] * s, v[2] * s])
}

/// The rotation vector (axis times angle in [0, pi]) of a rotation matrix.
pub fn axis_angle_of(m: &Mat3) -> Vec3 {
    axis_angle_of_quat(mjcf::mat_to_quat(m))
}

/// robosuite's `quat2axisangle` of a quaternion (w, x, y, z): angle `2 acos(w)` in [0, 2 pi]
/// about the quaternion's axis.
pub fn axis_angle_of_quat(q: [f64; 4]) -> Vec3 {
    let w = q[0].clamp(-1.0, 1.0);
    let angle = 2.0 * w.acos();
    let s = (1.0 - w * w).sqrt();
    if s < 1e-12 {
        return [0.0; 3];
    }
    [q[1] / s * angle, q[2] / s * angle, q[3] / s * angle]
}

/// Control steps per second of wall time, one thread, no cameras: `steps` control steps of
/// `scene` from `layout` under a seeded random-walk action (every axis and the gripper
/// moving), excluding model compilation. The number `speci bench sim --backend mujoco` and
/// the `sim_mujoco` speed print report.
pub fn control_steps_per_second(scene: &Scene, layout: &Layout, steps: usize, seed: u64) -> Result<f64, MujocoError> {
    let mut env = MujocoWorld::new(scene, layout)?;
    let mut rng = crate::util::rng::SplitMix64::new(seed);
    let mut action = [0.0; ACTION_DIM];
    let start = std::time::Instant::now();
    for _ in 0..steps {
        for a in action.iter_mut() {
            *a = (0.8 * *a + rng.uniform(-0.5, 0.5)).clamp(-1.0, 1.0);
        }
        // Keep the gripper near home so it stays over the table.
        let home = home_ee_pose(&scene.workspace).pos;
        let ee = env.ee_pose().pos;
        for i in 0..3 {
            action[i] = (action[i] + 4.0 * (home[i] - ee[i])).clamp(-1.0, 1.0);
        }
        env.step(&action)?;
    }
    Ok(steps as f64 / start.elapsed().as_secs_f64())
}
