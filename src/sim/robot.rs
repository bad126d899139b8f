//! The robot: a floating Panda-sized parallel gripper driven like LIBERO's
//! robosuite `OSC_POSE` controller at 20 Hz (`robosuite/controllers/osc.py`,
//! `robosuite/models/grippers/panda_gripper.py`).
//!
//! - Arm: each control step the action's first six entries, clipped to [-1, 1] and scaled by
//!   [`MAX_DELTA_POS`] and [`MAX_DELTA_ROT`], give a goal relative to the current end-effector
//!   pose (translation in the world frame, rotation as a world-frame axis-angle pre-multiplied,
//!   as `OSC_POSE` with `control_delta`), and a reference moves there in a straight line over
//!   the control step's physics substeps. Two palm models follow it ([`PalmModel`]):
//!   - `Servoed` (the default since 2026-12-17), a gravity-compensated dynamic body under a
//!     critically damped, force- and torque-limited Cartesian PD (the MuJoCo backend's servo,
//!     standing in for OSC torques on a Panda), stalls when blocked and pushes with at most
//!     [`GripperConfig::palm_force`]. With it (and 4 extra solver iterations on articulated
//!     islands, `PhysicsConfig::articulation_extra_iterations`) a drawer pushed shut stays at
//!     its stop as in MuJoCo (`tests/sim_crosscheck.rs`), and `speci experts --seeds 50`
//!     gives 1996/2000, every task >= 98%. What it took: a crowded object's neighbour moved
//!     out of the way first (`expert::clearing_move`), a plate against the cabinet pushed away
//!     from it first (`expert::push_detour`), and for the mug into the microwave (libero_10
//!     9, 0/50 before) hollow mugs: a solid 0.45 kg mug drooped 15-80 degrees in the handle
//!     pinch (a pinch across the handle's thin side resists the weight's torque about the
//!     finger axis only by Rapier's twist friction, about 20 N x 1.7 cm per pad), so it could
//!     not go in handle-out with the hand outside the 15.6 cm opening; the 0.13 kg hollow mug
//!     hangs within a degree. Its grasps creep a little more than the kinematic palm's (Rapier
//!     does not converge the closed palm-finger-object loop in 4 substeps; numbers in
//!     `tests/sim_physics.rs`). `--trace` lists what the hand and each goal body touch;
//!   - `Kinematic` sits exactly on the reference and pushes with unbounded force: it drives
//!     the fingertips through a drawer front held at its stop, which then hook and drag the
//!     drawer back out as they withdraw (to q = -0.026 against the stop's 0.01). The experts
//!     solve every task with it too (`--palm kinematic --articulation-extra-iterations 0`:
//!     2000/2000).
//!
//!   Goals are raised so that no part of the gripper goes below the workspace surface.
//! - Fingers: two dynamic bodies on prismatic impulse joints to the palm, each pulled toward
//!   its target opening by a force-limited position motor. Kinematic squeezing fingers cannot
//!   grasp in Rapier (research/sim_scope.md section 3). The gripper action follows
//!   `PandaGripper.format_action`: every physics step its internal command moves by
//!   `0.01 * sign(a)` within [-1, 1] (+1 closed), so a full stroke takes 8 control steps.
//! - Attach-on-grasp (switchable, [`GripperConfig::attach_on_grasp`]): while the gripper is
//!   closing and both fingers touch the same object, a fixed joint ties the object to the palm;
//!   it is released as soon as the gripper opens. It is off by default (see the tests in
//!   `tests/sim_physics.rs` for which shapes hold by friction alone).
//!
//! The end-effector frame is the Panda hand's TCP: z points from the hand to the fingertips,
//! the fingers slide along y (Franka's `panda_hand_tcp`, 0.1034 m past the flange).

use super::interface::{MAX_DELTA_POS, MAX_DELTA_ROT};
use super::math::mat_vec;
use super::math::{mat_mul, rotation_log};
use super::physics::{axis_angle_mat, from_rapier, inverse, to_rapier, SimWorld, GRIPPER_GROUP, SUBSTEPS_PER_CONTROL};
use super::predicates::{Pose, Vec3};
use super::scene::{compose, Primitive};
use rapier3d::math::Vector;
use rapier3d::prelude::*;

/// Body name of the gripper's colliders (in contacts and visual prims).
pub const GRIPPER_BODY: &str = "gripper";
/// Largest opening of each finger (m): the Panda's 8 cm stroke.
pub const FINGER_STROKE: f64 = 0.04;
/// Change of the gripper command per physics step (`PandaGripper.speed`).
pub const GRIPPER_SPEED: f64 = 0.01;

/// Palm box (half extents, centre in the TCP frame): the hand body between flange and fingers.
const PALM_HALF: Vec3 = [0.02, 0.09, 0.028];
const PALM_CENTRE: Vec3 = [0.0, 0.0, -0.074];
/// Finger pad (half extents); its inner face is at the finger's joint position.
const FINGER_HALF: Vec3 = [0.01, 0.006, 0.024];
/// Pad centre height in the TCP frame: the pads reach 6 mm past the TCP.
const FINGER_CENTRE_Z: f64 = -0.018;
const GRIPPER_COLOUR: [u8; 3] = [230, 230, 235];

/// How the palm follows the action's goal (`speci experts --palm`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, clap::ValueEnum)]
pub enum PalmModel {
    /// A kinematic body on the exact straight-line path: it pushes with unbounded force, so
    /// whatever blocks it (a drawer at its stop) is penetrated.
    Kinematic,
    /// The default. A dynamic body with gravity compensation servoed onto that path by a critically
    /// damped Cartesian PD, force- and torque-limited: robosuite's OSC on a Panda, and the
    /// MuJoCo backend's palm (`mujoco_backend.rs`, `mjcf::GRIPPER`), so a blocked hand
    /// stalls and pushes with a bounded force.
    Servoed,
}

/// Gripper parameters.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct GripperConfig {
    /// Largest squeezing force of each finger motor (N).
    pub finger_force: f64,
    /// Position-motor stiffness (N/m) and damping (N s/m) of the fingers.
    pub finger_stiffness: f64,
    pub finger_damping: f64,
    /// Mass of each finger (kg).
    pub finger_mass: f64,
    pub finger_friction: f64,
    /// Tie a grasped object to the palm while the gripper stays closed (see the module doc).
    pub attach_on_grasp: bool,
    pub palm: PalmModel,
    /// Mass of the palm (kg; the servoed palm only).
    pub palm_mass: f64,
    /// Natural frequency (rad/s) of the palm servo, and its largest force (N) and torque
    /// (N m): `mjcf::GRIPPER`'s `palm_omega`, `palm_force`, `palm_torque`.
    pub palm_omega: f64,
    pub palm_force: f64,
    pub palm_torque: f64,
}

impl Default for GripperConfig {
    fn default() -> Self {
        GripperConfig {
            finger_force: 20.0,
            finger_stiffness: 2000.0,
            finger_damping: 60.0,
            finger_mass: 0.2,
            finger_friction: 1.0,
            attach_on_grasp: false,
            palm: PalmModel::Servoed,
            palm_mass: 0.5,
            palm_omega: 100.0,
            palm_force: 40.0,
            palm_torque: 4.0,
        }
    }
}

/// The floating gripper in a [`SimWorld`].
pub struct Gripper {
    pub config: GripperConfig,
    palm: RigidBodyHandle,
    fingers: [RigidBodyHandle; 2],
    finger_colliders: [ColliderHandle; 2],
    finger_joints: [ImpulseJointHandle; 2],
    /// The commanded end-effector pose (exact, f64); the kinematic palm follows it.
    pose: Pose,
    /// The palm's pose at the end of the last control step (its body's pose).
    measured: Pose,
    /// Start and goal of the current control step.
    from: Pose,
    goal: Pose,
    /// Rotation of the current step (world-frame axis-angle), applied progressively.
    step_rotation: Vec3,
    /// robosuite's gripper command in [-1, 1]: -1 open, +1 closed.
    command: f64,
    /// Sign of the current gripper action.
    direction: f64,
    /// Lowest allowed height of any gripper point (the workspace surface).
    floor_z: f64,
    attached: Option<(String, ImpulseJointHandle)>,
}

impl Gripper {
    /// Adds the gripper to `world`, open, with its TCP at `pose`.
    pub fn new(world: &mut SimWorld, pose: Pose, floor_z: f64, config: GripperConfig) -> Self {
        let servoed = config.palm == PalmModel::Servoed;
        // The servoed gripper is gravity-compensated (MuJoCo's `gravcomp`): the servo then
        // only carries what the fingers hold.
        let gravity = if servoed { 0.0 } else { 1.0 };
        let palm_body = if servoed {
            RigidBodyBuilder::dynamic().gravity_scale(0.0).can_sleep(false)
        } else {
            RigidBodyBuilder::kinematic_position_based()
        };
        let palm = world.physics.insert_body(palm_body.pose(to_rapier(&pose)));
        let palm_density = if servoed { config.palm_mass / (8.0 * PALM_HALF.iter().product::<f64>()) } else { 0.0 };
        world.add_part(
            GRIPPER_BODY,
            palm,
            Pose::at(PALM_CENTRE),
            Primitive::Box { half: PALM_HALF },
            GRIPPER_COLOUR,
            palm_density,
            config.finger_friction,
            GRIPPER_GROUP,
        );
        let volume = 8.0 * FINGER_HALF.iter().product::<f64>();
        let mut fingers = Vec::new();
        let mut colliders = Vec::new();
        let mut joints = Vec::new();
        for side in [1.0, -1.0] {
            let at = compose(&pose, &Pose::at([0.0, side * FINGER_STROKE, 0.0]));
            let finger = world
                .physics
                .insert_body(RigidBodyBuilder::dynamic().pose(to_rapier(&at)).gravity_scale(gravity).can_sleep(false));
            let pad = Pose::at([0.0, side * FINGER_HALF[1], FINGER_CENTRE_Z]);
            let density = config.finger_mass / volume;
            let collider = world.add_part(
                GRIPPER_BODY,
                finger,
                pad,
                Primitive::Box { half: FINGER_HALF },
                GRIPPER_COLOUR,
                density,
                config.finger_friction,
                GRIPPER_GROUP,
            );
            let axis = Vector::new(0.0, side as f32, 0.0);
            let joint = PrismaticJointBuilder::new(axis)
                .limits([0.0, FINGER_STROKE as f32])
                .motor_model(MotorModel::ForceBased)
                .motor_position(FINGER_STROKE as f32, config.finger_stiffness as f32, config.finger_damping as f32)
                .motor_max_force(config.finger_force as f32)
                .contacts_enabled(false);
            joints.push(world.physics.insert_impulse_joint(palm, finger, joint));
            fingers.push(finger);
            colliders.push(collider);
        }
        Gripper {
            config,
            palm,
            fingers: [fingers[0], fingers[1]],
            finger_colliders: [colliders[0], colliders[1]],
            finger_joints: [joints[0], joints[1]],
            pose,
            measured: pose,
            from: pose,
            goal: pose,
            step_rotation: [0.0; 3],
            command: -1.0,
            direction: 0.0,
            floor_z,
            attached: None,
        }
    }

    /// Starts a control step: `action` (7 finite entries, clipped here to [-1, 1]) sets the
    /// goal pose and the gripper direction.
    pub fn begin_step(&mut self, world: &mut SimWorld, action: &[f64; 7]) {
        let a = action.map(|x| x.clamp(-1.0, 1.0));
        let base = self.goal_base(world);
        let mut goal = base;
        for i in 0..3 {
            goal.pos[i] += a[i] * MAX_DELTA_POS;
        }
        let omega = [a[3], a[4], a[5]].map(|x| x * MAX_DELTA_ROT);
        goal.rot = mat_mul(&rotation_exp(omega), &base.rot);
        goal.pos[2] += self.lift_above_floor(&goal);
        self.from = base;
        self.goal = goal;
        self.step_rotation = omega;
        self.direction = if a[6] > 0.0 {
            1.0
        } else if a[6] < 0.0 {
            -1.0
        } else {
            0.0
        };
        if self.direction < 0.0 {
            self.detach(world);
        }
    }

    /// Where a step's goal is measured from: the kinematic palm's exact pose; for the servoed
    /// palm the last reference while the palm tracks it (within [`TRACKING_SLACK_POS`] and
    /// [`TRACKING_SLACK_ROT`], so the servo's lag does not accumulate), else the measured pose
    /// (a blocked palm: the goal cannot run away from it, as with robosuite's OSC). The MuJoCo
    /// backend's `goal_base`.
    fn goal_base(&self, world: &SimWorld) -> Pose {
        if self.config.palm == PalmModel::Kinematic {
            return self.pose;
        }
        let measured = world.body_pose(self.palm);
        let r = &self.pose;
        let off_pos = (0..3).map(|i| (measured.pos[i] - r.pos[i]).powi(2)).sum::<f64>().sqrt();
        let off_rot = rotation_angle(&mat_mul(&r.rot, &transpose(&measured.rot)));
        if off_pos < TRACKING_SLACK_POS && off_rot < TRACKING_SLACK_ROT {
            *r
        } else {
            measured
        }
    }

    /// The servoed palm's force and torque for this substep: critically damped PD onto
    /// `reference` with the step's velocity fed forward, scaled by the gripper's mass and
    /// inertia and capped (`mujoco_backend.rs`, `servo_palm`).
    fn servo_palm(&self, world: &mut SimWorld, reference: &Pose) {
        let c = &self.config;
        let (kp, kd) = (c.palm_omega * c.palm_omega, 2.0 * c.palm_omega);
        let duration = SUBSTEPS_PER_CONTROL as f64 * world.config.dt;
        let v_ref = [0, 1, 2].map(|i| (self.goal.pos[i] - self.from.pos[i]) / duration);
        let w_ref = self.step_rotation.map(|w| w / duration);
        let body = &mut world.physics.bodies[self.palm];
        let pose = from_rapier(body.position());
        let (v, w) = (body.linvel(), body.angvel());
        let (v, w) = ([v.x as f64, v.y as f64, v.z as f64], [w.x as f64, w.y as f64, w.z as f64]);
        let rot_error = rotation_log(&mat_mul(&reference.rot, &transpose(&pose.rot)));
        let (mass, inertia) = self.mass_and_inertia();
        let force = cap(
            [0, 1, 2].map(|i| mass * (kp * (reference.pos[i] - pose.pos[i]) + kd * (v_ref[i] - v[i]))),
            c.palm_force,
        );
        let torque = cap([0, 1, 2].map(|i| inertia * (kp * rot_error[i] + kd * (w_ref[i] - w[i]))), c.palm_torque);
        body.reset_forces(true);
        body.reset_torques(true);
        body.add_force(Vector::new(force[0] as f32, force[1] as f32, force[2] as f32), true);
        body.add_torque(Vector::new(torque[0] as f32, torque[1] as f32, torque[2] as f32), true);
    }

    /// The gripper's mass and a scalar moment of inertia about the palm's centre (the palm
    /// box's largest principal moment plus the fingers as point masses at the open stroke), as
    /// the MuJoCo backend's `gripper_mass_and_inertia`.
    fn mass_and_inertia(&self) -> (f64, f64) {
        let c = &self.config;
        let full = PALM_HALF.map(|h| 2.0 * h);
        let moment = |a: f64, b: f64| c.palm_mass / 12.0 * (a * a + b * b);
        let palm = moment(full[1], full[2]).max(moment(full[0], full[2])).max(moment(full[0], full[1]));
        let (dz, dy) = (FINGER_CENTRE_Z - PALM_CENTRE[2], FINGER_STROKE + FINGER_HALF[1]);
        (c.palm_mass + 2.0 * c.finger_mass, palm + 2.0 * c.finger_mass * (dz * dz + dy * dy))
    }

    /// How far `pose` must rise so every gripper corner stays above the floor height.
    fn lift_above_floor(&self, pose: &Pose) -> f64 {
        let opening = self.target_opening();
        let mut lowest = f64::INFINITY;
        let mut visit = |centre: Vec3, half: Vec3| {
            for corner in 0..8 {
                let s = [corner & 1, corner & 2, corner & 4].map(|b| if b != 0 { 1.0 } else { -1.0 });
                let p = [0, 1, 2].map(|i| centre[i] + s[i] * half[i]);
                lowest = lowest.min(pose.pos[2] + mat_vec(&pose.rot, p)[2]);
            }
        };
        visit(PALM_CENTRE, PALM_HALF);
        for side in [1.0, -1.0] {
            visit([0.0, side * (opening.max(0.0) + FINGER_HALF[1]), FINGER_CENTRE_Z], FINGER_HALF);
        }
        (self.floor_z + 0.001 - lowest).max(0.0)
    }

    /// Finger opening (each finger, m) that the current command asks for.
    fn target_opening(&self) -> f64 {
        FINGER_STROKE * (1.0 - self.command) / 2.0
    }

    /// Before physics substep `k` (1-based) of `n`: moves the palm's kinematic target a
    /// fraction k/n of the way and advances the finger command.
    pub fn before_substep(&mut self, world: &mut SimWorld, k: usize, n: usize) {
        let t = k as f64 / n as f64;
        let mut pose = self.from;
        for i in 0..3 {
            pose.pos[i] = self.from.pos[i] + t * (self.goal.pos[i] - self.from.pos[i]);
        }
        pose.rot = if k == n {
            self.goal.rot
        } else {
            mat_mul(&rotation_exp(self.step_rotation.map(|w| w * t)), &self.from.rot)
        };
        self.pose = pose;
        match self.config.palm {
            PalmModel::Kinematic => world.physics.bodies[self.palm].set_next_kinematic_position(to_rapier(&pose)),
            PalmModel::Servoed => self.servo_palm(world, &pose),
        }
        self.command = (self.command + GRIPPER_SPEED * self.direction).clamp(-1.0, 1.0);
        let opening = self.target_opening() as f32;
        for j in self.finger_joints {
            if let Some(joint) = world.physics.impulse_joints.get_mut(j, true) {
                joint.data.set_motor_position(
                    JointAxis::LinX,
                    opening,
                    self.config.finger_stiffness as f32,
                    self.config.finger_damping as f32,
                );
            }
        }
    }

    /// One 20 Hz control step: the action's goal, [`SUBSTEPS_PER_CONTROL`] physics steps,
    /// then the attach rule.
    pub fn control_step(&mut self, world: &mut SimWorld, action: &[f64; 7]) {
        self.begin_step(world, action);
        for k in 1..=SUBSTEPS_PER_CONTROL {
            self.before_substep(world, k, SUBSTEPS_PER_CONTROL);
            world.step();
        }
        self.end_step(world);
    }

    /// After a control step: applies the attach-on-grasp rule if it is switched on.
    pub fn end_step(&mut self, world: &mut SimWorld) {
        self.measured = match self.config.palm {
            PalmModel::Kinematic => self.pose,
            PalmModel::Servoed => world.body_pose(self.palm),
        };
        if !self.config.attach_on_grasp || self.direction <= 0.0 || self.attached.is_some() {
            return;
        }
        let Some(object) = self.pinched_object(world) else { return };
        let Some(handle) = world.base_handle(&object) else { return };
        let palm = world.body_pose(self.palm);
        let rel = compose(&inverse(&palm), &world.body_pose(handle));
        let joint = FixedJointBuilder::new().local_frame1(to_rapier(&rel)).contacts_enabled(false);
        let j = world.physics.insert_impulse_joint(self.palm, handle, joint);
        self.attached = Some((object, j));
    }

    /// Drops any attached object (the attach rule's release when the gripper opens).
    pub fn detach(&mut self, world: &mut SimWorld) {
        if let Some((_, j)) = self.attached.take() {
            world.physics.remove_impulse_joint(j);
        }
    }

    /// The movable object both fingers touch, if any.
    pub fn pinched_object(&self, world: &SimWorld) -> Option<String> {
        let touched = |finger: ColliderHandle| -> Vec<String> {
            let mut out = Vec::new();
            for pair in world.physics.narrow_phase.contact_pairs_with(finger) {
                if !pair
                    .manifolds()
                    .iter()
                    .any(|m| m.points.iter().any(|p| p.dist <= world.config.contact_distance as f32))
                {
                    continue;
                }
                let other = if pair.collider1 == finger { pair.collider2 } else { pair.collider1 };
                if let Some(name) = world.body_of_collider(other) {
                    if world.is_movable(name) && !out.iter().any(|n| n == name) {
                        out.push(name.to_owned());
                    }
                }
            }
            out.sort();
            out
        };
        let a = touched(self.finger_colliders[0]);
        let b = touched(self.finger_colliders[1]);
        a.into_iter().find(|n| b.contains(n))
    }

    /// The object tied to the palm by the attach rule, if any.
    pub fn attached(&self) -> Option<&str> {
        self.attached.as_ref().map(|(n, _)| n.as_str())
    }

    /// The end-effector (TCP) pose at the end of the last control step: the kinematic palm's
    /// exact pose, or the servoed palm's measured one.
    pub fn ee_pose(&self) -> Pose {
        self.measured
    }

    /// Each finger's opening (m), measured from the finger bodies.
    pub fn finger_openings(&self, world: &SimWorld) -> [f64; 2] {
        let palm = from_rapier(world.physics.bodies[self.palm].position());
        self.fingers.map(|f| {
            let rel = compose(&inverse(&palm), &world.body_pose(f));
            rel.pos[1].abs()
        })
    }

    /// LIBERO's `robot0_gripper_qpos`: finger_joint1 (+opening) and finger_joint2 (-opening).
    pub fn gripper_states(&self, world: &SimWorld) -> [f64; 2] {
        let [a, b] = self.finger_openings(world);
        [a, -b]
    }

    /// The gripper command in [-1, 1] (-1 open).
    pub fn command(&self) -> f64 {
        self.command
    }
}

/// How far (m, rad) the servoed palm may trail its reference and still count as tracking it, in
/// both physics backends (the MuJoCo backend uses these too).
pub const TRACKING_SLACK_POS: f64 = 0.01;
pub const TRACKING_SLACK_ROT: f64 = 0.1;

/// `v` scaled down to length at most `limit`.
fn cap(v: Vec3, limit: f64) -> Vec3 {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    if n > limit {
        v.map(|x| x * limit / n)
    } else {
        v
    }
}

fn transpose(m: &super::predicates::Mat3) -> super::predicates::Mat3 {
    [0, 1, 2].map(|i| [0, 1, 2].map(|j| m[j][i]))
}

fn rotation_angle(r: &super::predicates::Mat3) -> f64 {
    ((r[0][0] + r[1][1] + r[2][2] - 1.0) / 2.0).clamp(-1.0, 1.0).acos()
}

/// The rotation of a rotation vector (axis times angle).
pub fn rotation_exp(omega: Vec3) -> super::predicates::Mat3 {
    let angle = (omega[0] * omega[0] + omega[1] * omega[1] + omega[2] * omega[2]).sqrt();
    if angle < 1e-12 {
        return super::predicates::IDENTITY;
    }
    axis_angle_mat(omega.map(|w| w / angle), angle)
}
