//! The physics stage of the simulator: a Rapier 0.36 world built from a
//! [`Scene`] and a sampled [`Layout`], and the read-back of its state for the success
//! predicates and the renderer.
//!
//! - The workspace (table top, legs, floor; [`Workspace::prims`]) is one fixed body.
//! - A fixture's base link is fixed where the layout puts it; each articulated link (cabinet
//!   drawers, the microwave door, the stove knob) is a dynamic body on a prismatic or revolute
//!   impulse joint with LIBERO's joint range as its limits (`articulated_objects/*.xml`, copied
//!   into `scene.rs`). A zero-velocity motor with a force cap stands in for MuJoCo's joint
//!   damping and friction loss, so a drawer or door stays where the gripper leaves it.
//! - Objects are dynamic compound bodies, one collider per part, at a uniform density (500
//!   kg/m^3 gives LIBERO-like masses: a soup can 0.11 kg, a milk carton 0.18 kg, a plate 0.14 kg).
//! - Rapier's cylinders stand along their local y axis, ours along z: every cylinder collider
//!   carries an extra +90 degree rotation about x.
//!
//! Read-back: [`SimWorld::layout`] turns the current link poses into a [`Layout`] (base poses
//! and joint values measured from the link poses), so [`Scene::world_state`] places every site
//! exactly as for a sampled layout; contacts are then replaced by Rapier's contact graph
//! (a pair touches when a manifold point is closer than [`PhysicsConfig::contact_distance`]).
//!
//! Determinism: bodies, colliders and joints are inserted in `BTreeMap` order, Rapier runs on
//! one thread without its `parallel` feature, so the same scene, layout and inputs give
//! bit-identical states.

use super::math::{dot, mat_vec, transpose};
use super::predicates::{Mat3, Pose, Vec3, WorldState};
use super::scene::{joint_key, JointKind, JointSpec, Layout, PlacedBody, Primitive, Rgb, Scene, VisualPrim};
use rapier3d::math::{Pose as RPose, Rotation, Vector};
use rapier3d::prelude::*;
use std::collections::{BTreeMap, BTreeSet};

/// Physics time step (s): robosuite's 2 ms MuJoCo step.
pub const PHYSICS_DT: f64 = 1.0 / 500.0;
/// Physics steps per 20 Hz control step.
pub const SUBSTEPS_PER_CONTROL: usize = 25;
/// Body name of the workspace's fixed body for the floor class, and of the floor slab.
pub const FLOOR_BODY: &str = "floor";

/// Collision group of the scene (workspace, fixtures, objects).
pub const SCENE_GROUP: Group = Group::GROUP_1;
/// Collision group of the gripper: it collides with the scene, never with itself.
pub const GRIPPER_GROUP: Group = Group::GROUP_2;

/// Material and articulation parameters of the world.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct PhysicsConfig {
    pub dt: f64,
    /// Density of objects and articulated links (kg/m^3).
    pub object_density: f64,
    /// Friction of objects and fixtures (MuJoCo's default sliding friction).
    pub object_friction: f64,
    /// Friction of the table and floor (LIBERO's `table_friction` 0.6).
    pub workspace_friction: f64,
    /// Largest resisting force of a drawer slide (N) and torque of the door hinge and the
    /// stove knob (N m): a zero-velocity motor, LIBERO's joint damping/frictionloss stand-in.
    pub drawer_friction: f64,
    pub door_friction: f64,
    pub knob_friction: f64,
    /// Damping gain of those motors (N s/m or N m s/rad) below their caps.
    pub joint_damping: f64,
    /// Two colliders touch (for the predicates) when closer than this (m).
    pub contact_distance: f64,
    /// Natural frequency (Hz) of Rapier's soft contacts between movable bodies. Rapier's
    /// default (30 Hz) scales stiffness with the bodies' masses: a 20 N squeeze then sinks the
    /// fingers 15 mm into a 70 g box, which tilts and slips.
    pub contact_frequency: f64,
    /// Rapier's exact per-point Coulomb friction instead of its simplified patch model.
    pub coulomb_friction: bool,
    /// Solver iterations added to Rapier's 4 for the islands that hold an articulated link
    /// (a drawer, door or knob: Rapier's per-body `additional_solver_iterations`). A hand
    /// pressing a drawer against its stop couples a soft contact to the stiff limit, which 4
    /// iterations do not converge: the drawer chatters at the stop and leaves it with the
    /// chatter's velocity when the hand withdraws (the servoed palm's drawer ends 0.84 mm back
    /// out, `tests/sim_crosscheck.rs`; with 4 more, 0.12-0.18 mm). 4 by default, with the
    /// default servoed palm. Its cost is within this VM's noise: `speci bench sim`,
    /// libero_goal 0 (a cabinet) without cameras, 1,868 and 1,894 control steps/s with 4
    /// against 1,782, 1,937 and 1,963 with 0, taken in turn on 2026-12-17 (kinematic palm;
    /// with 4, the servoed palm gave 1,634 there against the kinematic one's 1,883).
    pub articulation_extra_iterations: usize,
}

impl Default for PhysicsConfig {
    fn default() -> Self {
        PhysicsConfig {
            dt: PHYSICS_DT,
            object_density: 500.0,
            object_friction: 1.0,
            workspace_friction: 0.6,
            drawer_friction: 2.0,
            door_friction: 0.3,
            knob_friction: 0.02,
            joint_damping: 20.0,
            contact_distance: 0.002,
            contact_frequency: 120.0,
            coulomb_friction: false,
            articulation_extra_iterations: 4,
        }
    }
}

/// Errors building a world.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PhysicsError {
    #[error("task {task}: layout body `{name}` has no model in the scene")]
    UnknownBody { task: String, name: String },
    #[error("task {task}: body `{name}` has a non-finite pose {pose:?}")]
    BadPose { task: String, name: String, pose: Pose },
}

/// One drawn part: the body it belongs to, the Rapier body carrying it and its pose there.
#[derive(Debug, Clone)]
struct PartRecord {
    body: String,
    carrier: RigidBodyHandle,
    local: Pose,
    primitive: Primitive,
    colour: Rgb,
}

/// A link of a scene body: its Rapier body and the joint tying it to the base (link 0).
#[derive(Debug, Clone)]
struct LinkRecord {
    handle: RigidBodyHandle,
    joint: Option<JointSpec>,
}

/// The physics world of one episode.
pub struct SimWorld {
    pub physics: PhysicsWorld,
    pub config: PhysicsConfig,
    bodies: BTreeMap<String, Vec<LinkRecord>>,
    parts: Vec<PartRecord>,
    /// The fixed body carrying the workspace prims, and the workspace's name.
    workspace: Option<(String, RigidBodyHandle)>,
}

// ---------------------------------------------------------------------------------------------
// Conversions between the scene's f64 poses and Rapier's f32 glam poses.

/// A unit quaternion (w, x, y, z) from a rotation matrix (Shepperd's method, in f64).
pub fn quat_of(m: &Mat3) -> [f64; 4] {
    let t = m[0][0] + m[1][1] + m[2][2];
    let q = if t > 0.0 {
        let s = (t + 1.0).sqrt() * 2.0;
        [0.25 * s, (m[2][1] - m[1][2]) / s, (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s]
    } else if m[0][0] > m[1][1] && m[0][0] > m[2][2] {
        let s = (1.0 + m[0][0] - m[1][1] - m[2][2]).sqrt() * 2.0;
        [(m[2][1] - m[1][2]) / s, 0.25 * s, (m[0][1] + m[1][0]) / s, (m[0][2] + m[2][0]) / s]
    } else if m[1][1] > m[2][2] {
        let s = (1.0 + m[1][1] - m[0][0] - m[2][2]).sqrt() * 2.0;
        [(m[0][2] - m[2][0]) / s, (m[0][1] + m[1][0]) / s, 0.25 * s, (m[1][2] + m[2][1]) / s]
    } else {
        let s = (1.0 + m[2][2] - m[0][0] - m[1][1]).sqrt() * 2.0;
        [(m[1][0] - m[0][1]) / s, (m[0][2] + m[2][0]) / s, (m[1][2] + m[2][1]) / s, 0.25 * s]
    };
    let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
    q.map(|x| x / n)
}

/// The rotation matrix of a unit quaternion (w, x, y, z).
pub fn mat_of_quat(q: [f64; 4]) -> Mat3 {
    let [w, x, y, z] = q;
    [
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
        [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
        [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)],
    ]
}

pub fn to_rapier(p: &Pose) -> RPose {
    let [w, x, y, z] = quat_of(&p.rot);
    let rot = Rotation::from_xyzw(x as f32, y as f32, z as f32, w as f32).normalize();
    RPose::from_parts(Vector::new(p.pos[0] as f32, p.pos[1] as f32, p.pos[2] as f32), rot)
}

pub fn from_rapier(p: &RPose) -> Pose {
    let r = p.rotation;
    let t = p.translation;
    Pose {
        pos: [t.x as f64, t.y as f64, t.z as f64],
        rot: mat_of_quat([r.w as f64, r.x as f64, r.y as f64, r.z as f64]),
    }
}

/// The inverse of a rigid pose.
pub fn inverse(p: &Pose) -> Pose {
    let r = transpose(&p.rot);
    let t = mat_vec(&r, p.pos);
    Pose { pos: t.map(|x| -x), rot: r }
}

/// Rodrigues' rotation by `angle` about the unit `axis`.
pub fn axis_angle_mat(axis: Vec3, angle: f64) -> Mat3 {
    let (s, c) = angle.sin_cos();
    let [x, y, z] = axis;
    let t = 1.0 - c;
    [
        [t * x * x + c, t * x * y - s * z, t * x * z + s * y],
        [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
        [t * x * z - s * y, t * y * z + s * x, t * z * z + c],
    ]
}

/// A link's pose in its model's frame at joint value `q` (the scene's convention: at q = 0
/// every link coincides with the model frame).
pub fn joint_transform(j: &JointSpec, q: f64) -> Pose {
    match j.kind {
        JointKind::Slide => Pose::at(j.axis.map(|a| a * q)),
        JointKind::Hinge => {
            let rot = axis_angle_mat(j.axis, q);
            let ra = mat_vec(&rot, j.anchor);
            Pose { pos: [0, 1, 2].map(|i| j.anchor[i] - ra[i]), rot }
        }
    }
}

/// The joint value that puts a link at `rel` (its pose in the base frame): the slide's
/// displacement along its axis, or the hinge's rotation angle about its axis.
pub fn joint_value(j: &JointSpec, rel: &Pose) -> f64 {
    match j.kind {
        JointKind::Slide => dot(j.axis, rel.pos),
        JointKind::Hinge => {
            let r = &rel.rot;
            let vee = [r[2][1] - r[1][2], r[0][2] - r[2][0], r[1][0] - r[0][1]];
            let sin = dot(j.axis, vee) / 2.0;
            let cos = (r[0][0] + r[1][1] + r[2][2] - 1.0) / 2.0;
            sin.atan2(cos)
        }
    }
}

/// A part's rotation as a Rapier collider: cylinders turned from Rapier's y axis onto our z.
fn collider_pose(local: &Pose, primitive: &Primitive) -> RPose {
    let mut pose = to_rapier(local);
    if matches!(primitive, Primitive::Cylinder { .. }) {
        pose.rotation = (pose.rotation * Rotation::from_rotation_x(std::f32::consts::FRAC_PI_2)).normalize();
    }
    pose
}

fn shape_of(primitive: &Primitive) -> ColliderBuilder {
    match *primitive {
        Primitive::Box { half } => ColliderBuilder::cuboid(half[0] as f32, half[1] as f32, half[2] as f32),
        Primitive::Cylinder { radius, half_height } => ColliderBuilder::cylinder(half_height as f32, radius as f32),
    }
}

impl SimWorld {
    /// An empty world with z-up gravity and the project's integration parameters.
    pub fn empty(config: PhysicsConfig) -> Self {
        let mut physics = PhysicsWorld::new();
        physics.gravity = Vector::new(0.0, 0.0, -9.81);
        let ip = &mut physics.integration_parameters;
        ip.dt = config.dt as f32;
        // Lengths are decimetres for the solver's tolerances: 0.5 mm allowed penetration and
        // 2 mm speculative margin instead of 5 mm and 2 cm, which matter for 2 cm objects.
        ip.length_unit = 0.1;
        ip.contact_softness.natural_frequency = config.contact_frequency as f32;
        ip.static_contact_softness.natural_frequency = 2.0 * config.contact_frequency as f32;
        if config.coulomb_friction {
            ip.friction_model = FrictionModel::Coulomb;
        }
        SimWorld { physics, config, bodies: BTreeMap::new(), parts: Vec::new(), workspace: None }
    }

    /// The world of `layout`: the workspace, then every body in name order.
    pub fn build(scene: &Scene, layout: &Layout, config: PhysicsConfig) -> Result<Self, PhysicsError> {
        let mut world = Self::empty(config);
        world.add_workspace(scene);
        for (name, placed) in &layout.bodies {
            world.add_body(scene, layout, name, placed)?;
        }
        Ok(world)
    }

    fn add_workspace(&mut self, scene: &Scene) {
        let handle = self.physics.insert_body(RigidBodyBuilder::fixed());
        let friction = self.config.workspace_friction;
        for prim in scene.workspace.prims() {
            self.add_part(&prim.body, handle, prim.pose, prim.primitive, prim.colour, 0.0, friction, SCENE_GROUP);
        }
        self.workspace = Some((scene.workspace.name.to_owned(), handle));
    }

    fn add_body(
        &mut self,
        scene: &Scene,
        layout: &Layout,
        name: &str,
        placed: &PlacedBody,
    ) -> Result<(), PhysicsError> {
        let task = || scene.task.name.clone();
        let model =
            scene.models.get(name).ok_or_else(|| PhysicsError::UnknownBody { task: task(), name: name.to_owned() })?;
        let pose = placed.pose;
        if !pose.pos.iter().chain(pose.rot.iter().flatten()).all(|x| x.is_finite()) {
            return Err(PhysicsError::BadPose { task: task(), name: name.to_owned(), pose });
        }
        let is_fixture = scene.task.fixtures.iter().any(|d| d.name == name);
        let (density, friction) = (self.config.object_density, self.config.object_friction);
        let mut links = Vec::with_capacity(model.links.len());
        for link in &model.links {
            let (builder, world_pose) = match &link.joint {
                None if is_fixture => (RigidBodyBuilder::fixed(), pose),
                None => (RigidBodyBuilder::dynamic(), pose),
                Some(j) => {
                    let q = layout.joints.get(&joint_key(name, j.name)).copied().unwrap_or(0.0);
                    let builder = RigidBodyBuilder::dynamic()
                        .additional_solver_iterations(self.config.articulation_extra_iterations);
                    (builder, super::scene::compose(&pose, &joint_transform(j, q)))
                }
            };
            let handle = self.physics.insert_body(builder.pose(to_rapier(&world_pose)));
            for part in &link.parts {
                let local = Pose::with_yaw(part.centre, part.yaw);
                self.add_part(name, handle, local, part.primitive, part.colour, density, friction, SCENE_GROUP);
            }
            links.push(LinkRecord { handle, joint: link.joint.clone() });
        }
        let base = links[0].handle;
        for link in &links[1..] {
            let j = link.joint.as_ref().expect("links after the base have joints");
            let joint = self.articulation_joint(j);
            self.physics.insert_impulse_joint(base, link.handle, joint);
        }
        self.bodies.insert(name.to_owned(), links);
        Ok(())
    }

    /// A fixture joint: LIBERO's range as limits and a capped zero-velocity motor as friction.
    fn articulation_joint(&self, j: &JointSpec) -> GenericJoint {
        let axis = Vector::new(j.axis[0] as f32, j.axis[1] as f32, j.axis[2] as f32);
        let damping = self.config.joint_damping as f32;
        let limits = [j.range[0] as f32, j.range[1] as f32];
        match j.kind {
            JointKind::Slide => PrismaticJointBuilder::new(axis)
                .limits(limits)
                .motor_model(MotorModel::ForceBased)
                .motor_velocity(0.0, damping)
                .motor_max_force(self.config.drawer_friction as f32)
                .contacts_enabled(false)
                .build()
                .into(),
            JointKind::Hinge => {
                let anchor = Vector::new(j.anchor[0] as f32, j.anchor[1] as f32, j.anchor[2] as f32);
                let cap = if j.name == "button" { self.config.knob_friction } else { self.config.door_friction };
                RevoluteJointBuilder::new(axis)
                    .local_anchor1(anchor)
                    .local_anchor2(anchor)
                    .limits(limits)
                    .motor_model(MotorModel::ForceBased)
                    .motor_velocity(0.0, damping * 0.01)
                    .motor_max_force(cap as f32)
                    .contacts_enabled(false)
                    .build()
                    .into()
            }
        }
    }

    /// Attaches one primitive to `carrier` and records it for drawing and contact naming.
    #[allow(clippy::too_many_arguments)]
    pub fn add_part(
        &mut self,
        body: &str,
        carrier: RigidBodyHandle,
        local: Pose,
        primitive: Primitive,
        colour: Rgb,
        density: f64,
        friction: f64,
        group: Group,
    ) -> ColliderHandle {
        let index = self.parts.len();
        let filter = if group == GRIPPER_GROUP { Group::ALL ^ GRIPPER_GROUP } else { Group::ALL };
        let collider = shape_of(&primitive)
            .position(collider_pose(&local, &primitive))
            .density(density as f32)
            .friction(friction as f32)
            .collision_groups(InteractionGroups::new(group, filter, InteractionTestMode::And))
            .user_data(index as u128);
        let handle = self.physics.colliders.insert_with_parent(collider, carrier, &mut self.physics.bodies);
        self.parts.push(PartRecord { body: body.to_owned(), carrier, local, primitive, colour });
        handle
    }

    /// The scene body (or `gripper`, or the workspace) a collider belongs to.
    pub fn body_of_collider(&self, collider: ColliderHandle) -> Option<&str> {
        let c = self.physics.colliders.get(collider)?;
        self.parts.get(c.user_data as usize).map(|p| p.body.as_str())
    }

    /// The Rapier body of a scene body's base link (or of the workspace).
    pub fn base_handle(&self, name: &str) -> Option<RigidBodyHandle> {
        match &self.workspace {
            Some((ws, handle)) if ws == name => Some(*handle),
            _ => self.bodies.get(name).map(|links| links[0].handle),
        }
    }

    /// Whether a scene body's base is dynamic (an object, not a fixture or the workspace).
    pub fn is_movable(&self, name: &str) -> bool {
        self.base_handle(name).is_some_and(|h| self.physics.bodies[h].is_dynamic())
    }

    /// Names of all objects and fixtures, in name order.
    pub fn body_names(&self) -> impl Iterator<Item = &str> {
        self.bodies.keys().map(String::as_str)
    }

    pub fn body_pose(&self, handle: RigidBodyHandle) -> Pose {
        from_rapier(self.physics.bodies[handle].position())
    }

    /// Moves a body (and its articulated links rigidly with it) to `pose`, at rest.
    pub fn teleport(&mut self, name: &str, pose: Pose) -> bool {
        let Some(links) = self.bodies.get(name) else { return false };
        let base = from_rapier(self.physics.bodies[links[0].handle].position());
        let delta = super::scene::compose(&pose, &inverse(&base));
        for link in links {
            let b = &mut self.physics.bodies[link.handle];
            let now = from_rapier(b.position());
            b.set_position(to_rapier(&super::scene::compose(&delta, &now)), true);
            b.set_linvel(Vector::ZERO, true);
            b.set_angvel(Vector::ZERO, true);
        }
        true
    }

    /// One physics step of [`PhysicsConfig::dt`].
    pub fn step(&mut self) {
        self.physics.step();
    }

    /// Base poses and measured joint values of every object and fixture.
    pub fn layout(&self) -> Layout {
        let mut layout = Layout { bodies: BTreeMap::new(), joints: BTreeMap::new() };
        for (name, links) in &self.bodies {
            let Some(base) = links.first() else { continue };
            let base_pose = self.body_pose(base.handle);
            for link in &links[1..] {
                let Some(j) = &link.joint else { continue };
                let rel = super::scene::compose(&inverse(&base_pose), &self.body_pose(link.handle));
                layout.joints.insert(joint_key(name, j.name), joint_value(j, &rel));
            }
            layout
                .bodies
                .insert(name.clone(), PlacedBody { name: name.clone(), pose: base_pose, support: String::new() });
        }
        layout
    }

    /// Joint value of one articulated link, by `<body>/<joint>` key.
    pub fn joint_position(&self, key: &str) -> Option<f64> {
        let (body, joint) = key.split_once('/')?;
        let links = self.bodies.get(body)?;
        let base = self.body_pose(links[0].handle);
        let link = links.iter().find(|l| l.joint.as_ref().is_some_and(|j| j.name == joint))?;
        let rel = super::scene::compose(&inverse(&base), &self.body_pose(link.handle));
        Some(joint_value(link.joint.as_ref()?, &rel))
    }

    /// Pairs of distinct bodies with a contact point closer than `contact_distance`.
    pub fn contacts(&self) -> BTreeSet<(String, String)> {
        let mut out = BTreeSet::new();
        let limit = self.config.contact_distance as f32;
        for pair in self.physics.narrow_phase.contact_pairs() {
            let touching = pair.manifolds().iter().any(|m| m.points.iter().any(|p| p.dist <= limit));
            if !touching {
                continue;
            }
            let (Some(a), Some(b)) = (self.body_of_collider(pair.collider1), self.body_of_collider(pair.collider2))
            else {
                continue;
            };
            if a != b {
                out.insert(if a < b { (a.to_owned(), b.to_owned()) } else { (b.to_owned(), a.to_owned()) });
            }
        }
        out
    }

    /// The predicates' view of the current state: [`Scene::world_state`] of the measured
    /// layout, with Rapier's contacts.
    pub fn world_state(&self, scene: &Scene) -> WorldState {
        let mut state = scene.world_state_without_contacts(&self.layout());
        state.contacts = self.contacts();
        state
    }

    /// Every recorded part at its carrier's current pose (cylinders along the pose's z).
    pub fn visual_prims(&self) -> Vec<VisualPrim> {
        self.parts
            .iter()
            .map(|p| VisualPrim {
                body: p.body.clone(),
                primitive: p.primitive,
                pose: super::scene::compose(&self.body_pose(p.carrier), &p.local),
                colour: p.colour,
            })
            .collect()
    }
}
