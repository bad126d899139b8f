//! MJCF export of a task scene: the same scene description the Rapier world is
//! built from ([`super::scene`]), written as a MuJoCo model so the MuJoCo backend
//! (`mujoco_backend.rs`, cargo feature `mujoco`) can cross-check the default physics. Pure
//! string generation: no MuJoCo needed to build or test the text itself.
//!
//! What is written (MuJoCo XML reference, <https://mujoco.readthedocs.io/en/3.17.0/XMLreference.html>):
//! - the workspace's primitives ([`Workspace::prims`](super::scene::Workspace::prims): floor, table top, legs) as static geoms,
//!   and each of its BDDL regions as a site (LIBERO's `TargetZone`, [`Workspace::zone`](super::scene::Workspace::zone));
//! - every object (a `freejoint` body) and fixture (welded to the world) with its parts as
//!   box/cylinder geoms in its category colour; articulated links as child bodies with LIBERO's
//!   slide/hinge joint, range and damping (`articulated_objects/*.xml`: cabinet drawers 50,
//!   microwave door 0.5; the stove knob's LIBERO damping of 1 is replaced by the Rapier knob's
//!   resistance, see [`joint_damping`]); model sites for the regions they provide;
//! - a floating parallel gripper (see [`GRIPPER`]): a dynamic palm on a free joint with gravity
//!   compensation, which the backend servoes to its goal pose with a force- and torque-limited
//!   Cartesian PD (no mocap weld: MuJoCo gives mocap bodies zero velocity, so friction could not
//!   carry a grasped object, and a weld cannot be force-limited), and two slide fingers driven
//!   by force-limited position actuators (robosuite's `PandaGripper`: +-20 N, 0.04 m stroke);
//! - `<visual><quality shadowsize="0" offsamples="0"/>` (research/sim_scope.md §1: MuJoCo's
//!   default 4096 shadow map makes CPU rendering 40-60x slower), timestep 0.002 with the
//!   `implicitfast` integrator (the drawers' damping of 50 needs it), elliptic friction cones;
//! - LIBERO's `agentview` camera for the problem class and an `eye_in_hand` camera on the palm;
//! - a keyframe `layout` holding the layout's poses and joint values, so the file alone
//!   reproduces the initial state (`mj_resetDataKeyframe`).
//!
//! Names: a body is called by its scene name (`wooden_cabinet_1`), its links `<body>/<link>`,
//! joints by their [`joint_key`] (`wooden_cabinet_1/top_level`), geoms `<body>/<link>/<part>`,
//! model sites `<body>_<site>` and workspace regions by their full BDDL name, exactly the names
//! [`WorldState`](super::predicates::WorldState) uses. Output is deterministic: bodies in name
//! order, numbers rounded to 1e-9.

use super::interface::home_ee_pose;
use super::predicates::{ArticulationModel, Mat3, Pose, Vec3};
use super::robot::GRIPPER_BODY;
use super::scene::{joint_key, JointKind, Layout, Model, Primitive, Rgb, Scene, VisualPrim};
use super::suites::ProblemClass;
use std::fmt::Write;

/// Physics timestep (s): 25 substeps per 20 Hz control step.
pub const TIMESTEP: f64 = 0.002;
/// Density of every object and articulated link (kg/m^3), as in the Rapier scenes of
/// research/sim_scope.md §3.
pub const DENSITY: f64 = 500.0;
/// Sliding friction of objects and fixtures (MuJoCo's default, as in `physics.rs`).
pub const FRICTION: f64 = 1.0;
/// Sliding friction of the table and floor (LIBERO's `table_friction`). MuJoCo combines two
/// geoms' frictions by their maximum, so objects slide on the table with [`FRICTION`].
pub const WORKSPACE_FRICTION: f64 = 0.6;

/// Joint and finger names of the gripper in the exported model; its body is [`GRIPPER_BODY`], the
/// Rapier gripper's name, so both backends' world states name it alike.
pub const GRIPPER_FREE_JOINT: &str = "gripper/free";
pub const FINGER_BODIES: [&str; 2] = ["gripper/finger_left", "gripper/finger_right"];
pub const FINGER_JOINTS: [&str; 2] = ["gripper/finger_left", "gripper/finger_right"];
pub const AGENTVIEW_CAMERA: &str = "agentview";
pub const EYE_IN_HAND_CAMERA: &str = "eye_in_hand";
/// The name of the keyframe holding the layout.
pub const LAYOUT_KEY: &str = "layout";

/// The floating gripper, in its own frame, which is the end-effector (TCP) frame of
/// [`home_ee_pose`]: the origin is the grasp point between the finger pads, local +z points
/// from the palm towards the fingertips (the approach direction), the fingers open along
/// local y. Each finger slides outwards from the centre plane by its joint value
/// (0 = closed, pads touching; [`GripperSpec::finger_travel`] = fully open). Sizes, finger
/// servo and masses are the Rapier gripper's (`robot.rs`), so both backends grasp alike; the pads'
/// torsional friction ([`GripperSpec::pad_torsional_friction`]) makes up for MuJoCo's point contacts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GripperSpec {
    pub palm_half: Vec3,
    pub palm_centre: Vec3,
    pub palm_mass: f64,
    pub finger_half: Vec3,
    /// Centre height (local z) of both finger pads.
    pub finger_z: f64,
    pub finger_mass: f64,
    pub finger_travel: f64,
    /// Position-servo gain (N/m) and velocity gain (N s/m) of each finger actuator.
    pub finger_kp: f64,
    pub finger_kv: f64,
    /// Largest force (N) each finger actuator exerts.
    pub finger_force: f64,
    /// Change of the gripper command per physics step (robosuite `PandaGripper.speed`).
    pub command_speed: f64,
    /// Natural frequency (rad/s, critically damped) of the palm's pose servo.
    pub palm_omega: f64,
    /// Largest force (N) and torque (N m) the palm servo applies: what the palm can push with
    /// against a drawer at its stop or the table (a Panda under OSC pushes with tens of N).
    pub palm_force: f64,
    pub palm_torque: f64,
    /// Eye-in-hand camera pose in the gripper frame (MuJoCo convention: looks along its -z).
    pub eye_in_hand: Pose,
    pub eye_in_hand_fovy_deg: f64,
    pub colour: Rgb,
    /// Sliding friction of the palm and the finger pads (the Rapier pads' 1.0).
    pub friction: f64,
    /// Torsional friction (m) of the pads (`condim` 4): MuJoCo's default 0.005 lets a handle
    /// pinched by the 2 x 4.8 cm pads pivot in them under its object's weight (the mug tasks:
    /// libero_10 6 at 2/4 episodes), where Rapier's multi-point contact patches hold it; 0.02,
    /// about the pads' half width, gives 5/5 and leaves the bowl grasps unchanged (5/5 on
    /// libero_goal 1, libero_spatial 2/6/7). Raising the sliding friction to 2 instead also
    /// fixes libero_10 4 (4/4; it stays at 1/5 here) but makes the closing pads lift bowls by
    /// their rim stave out of the grasp (4/5 on each of those four); measured 2026-12-17, seeds 0-4.
    pub pad_torsional_friction: f64,
}

/// The gripper: Panda-hand-sized palm and pads (the Rapier gripper's, `robot.rs`), robosuite's
/// `PandaGripper` stroke (0.04 m per finger), force range (+-20 N) and command speed (0.01 per
/// physics step); the eye-in-hand camera 5 cm beside the flange (0.1034 m behind the TCP),
/// looking along the fingers, as in `env.rs`.
pub const GRIPPER: GripperSpec = GripperSpec {
    palm_half: [0.02, 0.09, 0.028],
    palm_centre: [0.0, 0.0, -0.074],
    palm_mass: 0.5,
    finger_half: [0.01, 0.006, 0.024],
    finger_z: -0.018,
    finger_mass: 0.05,
    finger_travel: 0.04,
    finger_kp: 2000.0,
    finger_kv: 60.0,
    finger_force: 20.0,
    command_speed: 0.01,
    palm_omega: 100.0,
    palm_force: 40.0,
    palm_torque: 4.0,
    eye_in_hand: Pose { pos: [0.05, 0.0, -0.1034], rot: [[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]] },
    eye_in_hand_fovy_deg: 75.0,
    colour: [230, 230, 235],
    friction: 1.0,
    pad_torsional_friction: 0.02,
};

impl GripperSpec {
    /// The gripper's primitives in its own frame for finger joint values `q` (left, right).
    pub fn prims_local(&self, q: [f64; 2]) -> Vec<(&'static str, Primitive, Pose)> {
        let fy = self.finger_half[1];
        vec![
            ("palm", Primitive::Box { half: self.palm_half }, Pose::at(self.palm_centre)),
            ("finger_left", Primitive::Box { half: self.finger_half }, Pose::at([0.0, fy + q[0], self.finger_z])),
            ("finger_right", Primitive::Box { half: self.finger_half }, Pose::at([0.0, -fy - q[1], self.finger_z])),
        ]
    }

    /// The finger joint target for robosuite's gripper command in [-1, 1] (-1 open, +1
    /// closed), mapped linearly onto the actuators' control range.
    pub fn finger_target(&self, command: f64) -> f64 {
        (1.0 - command.clamp(-1.0, 1.0)) / 2.0 * self.finger_travel
    }
}

/// LIBERO's `agentview` camera of a problem class (`mujoco_arena.set_camera(camera_name=
/// "agentview", ...)` in `libero/libero/envs/problems/*.py`), as a world pose in MuJoCo's
/// convention (looking along local -z, local +y up), and its vertical field of view (robosuite's
/// default 45 degrees).
pub fn agentview_camera(class: ProblemClass) -> (Pose, f64) {
    let camera = super::cameras::agentview(class, 1);
    (camera.pose, camera.fovy_deg)
}

/// Errors of the export: the layout does not fit the scene.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MjcfError {
    #[error("{task}: the layout has no pose for `{body}` (expected one per object and fixture of the scene)")]
    MissingBody { task: String, body: String },
    #[error("{task}: the layout places `{body}`, which is not in the scene")]
    UnknownBody { task: String, body: String },
}

/// The MJCF text of `scene` with its bodies at `layout` (also stored as keyframe [`LAYOUT_KEY`]).
pub fn scene_mjcf(scene: &Scene, layout: &Layout) -> Result<String, MjcfError> {
    let task = &scene.task;
    let label = format!("{} task {}", task.suite, task.index);
    if let Some(body) = scene.models.keys().find(|n| !layout.bodies.contains_key(*n)) {
        return Err(MjcfError::MissingBody { task: label, body: body.clone() });
    }
    if let Some(body) = layout.bodies.keys().find(|n| !scene.models.contains_key(*n)) {
        return Err(MjcfError::UnknownBody { task: label, body: body.clone() });
    }
    let home = home_ee_pose(&scene.workspace);
    let mut x = String::new();
    let _ = writeln!(x, "<mujoco model=\"speci {label}: {}\">", task.name);
    x.push_str("  <compiler angle=\"radian\" autolimits=\"true\"/>\n");
    let _ = writeln!(
        x,
        "  <option timestep=\"{}\" integrator=\"implicitfast\" cone=\"elliptic\" impratio=\"10\"/>",
        num(TIMESTEP)
    );
    x.push_str("  <visual>\n    <quality shadowsize=\"0\" offsamples=\"0\"/>\n    <global offwidth=\"128\" offheight=\"128\"/>\n  </visual>\n");
    let _ = writeln!(x, "  <default>\n    <geom density=\"{}\" friction=\"{} 0.005 0.0001\"/>\n    <site type=\"box\" group=\"3\" rgba=\"0 0 0 0\"/>\n  </default>", num(DENSITY), num(FRICTION));
    x.push_str("  <worldbody>\n");
    x.push_str("    <light name=\"sun\" directional=\"true\" pos=\"0 0 4\" dir=\"0 0 -1\" castshadow=\"false\" diffuse=\"0.8 0.8 0.8\" ambient=\"0.3 0.3 0.3\"/>\n");
    let (agent, fovy) = agentview_camera(task.problem_class);
    let _ = writeln!(x, "    <camera name=\"{AGENTVIEW_CAMERA}\" {} fovy=\"{}\"/>", pose_attrs(&agent), num(fovy));
    write_workspace(&mut x, scene);
    write_gripper(&mut x, &home);
    for (name, model) in &scene.models {
        write_model(&mut x, name, model, &layout.bodies[name].pose, is_fixture(scene, name));
    }
    x.push_str("  </worldbody>\n");
    write_excludes(&mut x, scene);
    x.push_str("  <actuator>\n");
    for joint in FINGER_JOINTS {
        let g = &GRIPPER;
        let _ = writeln!(
            x,
            "    <position name=\"{joint}\" joint=\"{joint}\" kp=\"{}\" kv=\"{}\" ctrlrange=\"0 {}\" forcerange=\"{} {}\"/>",
            num(g.finger_kp),
            num(g.finger_kv),
            num(g.finger_travel),
            num(-g.finger_force),
            num(g.finger_force)
        );
    }
    x.push_str("  </actuator>\n");
    write_keyframe(&mut x, scene, layout, &home);
    x.push_str("</mujoco>\n");
    Ok(x)
}

/// Contacts MuJoCo must not compute: between the two fingers, and between each articulated
/// link and its base (the joint alone positions a drawer in its carcass, as in `physics.rs`,
/// whose joints have contacts disabled; our boxy carcasses would otherwise stop a drawer a few
/// millimetres before its LIBERO limit). MuJoCo's own parent filter does not apply here
/// because fixture bases are welded to the world.
fn write_excludes(x: &mut String, scene: &Scene) {
    x.push_str("  <contact>\n");
    let _ = writeln!(x, "    <exclude body1=\"{}\" body2=\"{}\"/>", FINGER_BODIES[0], FINGER_BODIES[1]);
    for (name, model) in &scene.models {
        for link in model.links.iter().filter(|l| l.joint.is_some()) {
            let _ = writeln!(x, "    <exclude body1=\"{name}\" body2=\"{name}/{}\"/>", link.name);
        }
    }
    x.push_str("  </contact>\n");
}

fn write_workspace(x: &mut String, scene: &Scene) {
    let mut counts = std::collections::BTreeMap::<String, usize>::new();
    for prim in scene.workspace.prims() {
        let k = counts.entry(prim.body.clone()).or_default();
        let name = format!("{}/{k}", prim.body);
        *k += 1;
        let _ = writeln!(
            x,
            "    <geom name=\"{name}\" {} {} friction=\"{} 0.005 0.0001\" rgba=\"{}\"/>",
            shape_attrs(&prim.primitive),
            pose_attrs(&prim.pose),
            num(WORKSPACE_FRICTION),
            rgba(prim.colour)
        );
    }
    for region in scene.task.regions.iter().filter(|r| r.target == scene.workspace.name) {
        if let Some(rect) = region.ranges.first() {
            let zone = scene.workspace.zone(rect);
            let _ = writeln!(
                x,
                "    <site name=\"{}\" {} size=\"{}\"/>",
                region.full_name(),
                pose_attrs(&zone.pose),
                vec3(zone.half_size)
            );
        }
    }
}

fn write_gripper(x: &mut String, home: &Pose) {
    let g = &GRIPPER;
    let colour = rgba(g.colour);
    let _ = writeln!(x, "    <body name=\"{GRIPPER_BODY}\" {} gravcomp=\"1\">", pose_attrs(home));
    let _ = writeln!(x, "      <freejoint name=\"{GRIPPER_FREE_JOINT}\"/>");
    let _ = writeln!(
        x,
        "      <geom name=\"gripper/palm\" type=\"box\" size=\"{}\" pos=\"{}\" mass=\"{}\" friction=\"{} 0.005 0.0001\" rgba=\"{colour}\"/>",
        vec3(g.palm_half),
        vec3(g.palm_centre),
        num(g.palm_mass),
        num(g.friction)
    );
    let _ = writeln!(
        x,
        "      <camera name=\"{EYE_IN_HAND_CAMERA}\" {} fovy=\"{}\"/>",
        pose_attrs(&g.eye_in_hand),
        num(g.eye_in_hand_fovy_deg)
    );
    for (i, side) in [1.0, -1.0].into_iter().enumerate() {
        let _ = writeln!(x, "      <body name=\"{}\" gravcomp=\"1\">", FINGER_BODIES[i]);
        let _ = writeln!(
            x,
            "        <joint name=\"{}\" type=\"slide\" axis=\"0 {} 0\" range=\"0 {}\"/>",
            FINGER_JOINTS[i],
            num(side),
            num(g.finger_travel)
        );
        let _ = writeln!(
            x,
            "        <geom name=\"{}\" type=\"box\" size=\"{}\" pos=\"0 {} {}\" mass=\"{}\" friction=\"{} {} 0.0001\" condim=\"4\" rgba=\"{colour}\"/>",
            FINGER_BODIES[i],
            vec3(g.finger_half),
            num(side * g.finger_half[1]),
            num(g.finger_z),
            num(g.finger_mass),
            num(g.friction),
            num(g.pad_torsional_friction)
        );
        x.push_str("      </body>\n");
    }
    x.push_str("    </body>\n");
}

/// Joint damping (N s/m, N m s/rad) per articulated model: LIBERO's (`articulated_objects/*.xml`)
/// for the drawers (50) and the microwave door (0.5). Not for the stove knob: LIBERO's damping
/// of 1 N m s/rad resists the expert's turn (about 2.4 rad/s) with 2.4 N m, but the stand-in's
/// 12 mm grip bar between two 2 cm wide pads pressed with 20 N each holds about 0.4 N m, so
/// the knob slipped through the fingers and stopped at 0.46 rad, short of "on" (0.5): 0/6
/// `turn on the stove` episodes (measured 2026-12-17). The knob resists like the Rapier one
/// instead (`physics.rs`: a velocity motor capped at `knob_friction` 0.02 N m): damping 0.1
/// plus [`joint_frictionloss`] 0.02 N m, with which the expert turns it (10/10).
pub fn joint_damping(model: Option<ArticulationModel>) -> f64 {
    match model {
        Some(ArticulationModel::CabinetDrawers) => 50.0,
        Some(ArticulationModel::MicrowaveDoor) => 0.5,
        Some(ArticulationModel::StoveKnob) => 0.1,
        None => 0.0,
    }
}

/// Dry friction (N or N m) of a joint: the stove knob's 0.02 N m (the Rapier knob's
/// `knob_friction`, see [`joint_damping`]); none elsewhere.
pub fn joint_frictionloss(model: Option<ArticulationModel>) -> f64 {
    match model {
        Some(ArticulationModel::StoveKnob) => 0.02,
        _ => 0.0,
    }
}

fn write_model(x: &mut String, name: &str, model: &Model, pose: &Pose, fixed: bool) {
    let _ = writeln!(x, "    <body name=\"{name}\" {}>", pose_attrs(pose));
    if !fixed {
        let _ = writeln!(x, "      <freejoint name=\"{}\"/>", free_joint_name(name));
    }
    for (k, link) in model.links.iter().enumerate() {
        let indent = if k == 0 { "      " } else { "        " };
        if let Some(j) = &link.joint {
            let _ = writeln!(x, "      <body name=\"{name}/{}\">", link.name);
            let kind = match j.kind {
                JointKind::Slide => "slide",
                JointKind::Hinge => "hinge",
            };
            let _ = writeln!(
                x,
                "        <joint name=\"{}\" type=\"{kind}\" pos=\"{}\" axis=\"{}\" range=\"{} {}\" damping=\"{}\" frictionloss=\"{}\"/>",
                joint_key(name, j.name),
                vec3(j.anchor),
                vec3(j.axis),
                num(j.range[0]),
                num(j.range[1]),
                num(joint_damping(model.articulation)),
                num(joint_frictionloss(model.articulation))
            );
        }
        for p in &link.parts {
            let _ = writeln!(
                x,
                "{indent}<geom name=\"{name}/{}/{}\" {} {} rgba=\"{}\"/>",
                link.name,
                p.name,
                shape_attrs(&p.primitive),
                pose_attrs(&Pose::with_yaw(p.centre, p.yaw)),
                rgba(p.colour)
            );
        }
        for s in model.sites.iter().filter(|s| s.link == k) {
            let _ = writeln!(
                x,
                "{indent}<site name=\"{name}_{}\" pos=\"{}\" size=\"{}\"/>",
                s.name,
                vec3(s.centre),
                vec3(s.half_size)
            );
        }
        if link.joint.is_some() {
            x.push_str("      </body>\n");
        }
    }
    x.push_str("    </body>\n");
}

/// Fixtures are welded to the world; objects float on a free joint.
pub fn is_fixture(scene: &Scene, name: &str) -> bool {
    scene.task.fixtures.iter().any(|d| d.name == name)
}

/// The free joint of an object.
pub fn free_joint_name(body: &str) -> String {
    format!("{body}/free")
}

/// qpos in MuJoCo's order (bodies depth-first in document order, each body's joints in order):
/// the gripper's free joint and fingers, then every model in name order with its free joint
/// (objects only) and its link joints.
fn write_keyframe(x: &mut String, scene: &Scene, layout: &Layout, home: &Pose) {
    let mut qpos: Vec<f64> = free_qpos(home).to_vec();
    qpos.extend([GRIPPER.finger_travel; 2]);
    for (name, model) in &scene.models {
        if !is_fixture(scene, name) {
            qpos.extend(free_qpos(&layout.bodies[name].pose));
        }
        for j in model.joints() {
            qpos.push(layout.joints.get(&joint_key(name, j.name)).copied().unwrap_or(0.0));
        }
    }
    let list = |v: &[f64]| v.iter().map(|&q| num(q)).collect::<Vec<_>>().join(" ");
    let _ = writeln!(
        x,
        "  <keyframe>\n    <key name=\"{LAYOUT_KEY}\" qpos=\"{}\" ctrl=\"{}\"/>\n  </keyframe>",
        list(&qpos),
        list(&[GRIPPER.finger_travel; 2])
    );
}

fn free_qpos(pose: &Pose) -> [f64; 7] {
    let q = mat_to_quat(&pose.rot);
    [pose.pos[0], pose.pos[1], pose.pos[2], q[0], q[1], q[2], q[3]]
}

fn shape_attrs(p: &Primitive) -> String {
    match *p {
        Primitive::Box { half } => format!("type=\"box\" size=\"{}\"", vec3(half)),
        Primitive::Cylinder { radius, half_height } => {
            format!("type=\"cylinder\" size=\"{} {}\"", num(radius), num(half_height))
        }
    }
}

fn pose_attrs(p: &Pose) -> String {
    let q = mat_to_quat(&p.rot);
    format!("pos=\"{}\" quat=\"{} {} {} {}\"", vec3(p.pos), num(q[0]), num(q[1]), num(q[2]), num(q[3]))
}

fn rgba(c: Rgb) -> String {
    format!("{} {} {} 1", num(c[0] as f64 / 255.0), num(c[1] as f64 / 255.0), num(c[2] as f64 / 255.0))
}

fn vec3(v: Vec3) -> String {
    format!("{} {} {}", num(v[0]), num(v[1]), num(v[2]))
}

/// A number rounded to 1e-9, shortest form, never `-0`.
fn num(v: f64) -> String {
    let r = (v * 1e9).round() / 1e9;
    if r == 0.0 {
        "0".into()
    } else {
        format!("{r}")
    }
}

/// Unit quaternion (w, x, y, z) of a rotation matrix, with w >= 0 (MuJoCo's convention for
/// text output): [`super::physics::quat_of`] with its sign fixed.
pub fn mat_to_quat(m: &Mat3) -> [f64; 4] {
    let q = super::physics::quat_of(m);
    let sign = if q[0] < 0.0 { -1.0 } else { 1.0 };
    q.map(|v| sign * v)
}

pub use super::cameras::quat_to_mat;

/// The gripper's primitives as world-posed [`VisualPrim`]s (body `gripper`), for a gripper
/// frame `pose` and finger joint values `q`.
pub fn gripper_prims(pose: &Pose, q: [f64; 2]) -> Vec<VisualPrim> {
    GRIPPER
        .prims_local(q)
        .into_iter()
        .map(|(_, primitive, local)| VisualPrim {
            body: GRIPPER_BODY.into(),
            primitive,
            pose: super::scene::compose(pose, &local),
            colour: GRIPPER.colour,
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::scene::Workspace;

    #[test]
    fn quaternions_round_trip() {
        for (axis, angle) in [
            ([1.0, 0.0, 0.0], std::f64::consts::PI - 1e-3),
            ([0.0, 0.0, 1.0], -2.0),
            ([0.0, 0.6, 0.8], 1.0),
            ([0.6, 0.0, 0.8], 3.1),
        ] {
            let half: f64 = angle / 2.0;
            let q = [half.cos(), axis[0] * half.sin(), axis[1] * half.sin(), axis[2] * half.sin()];
            let q = if q[0] < 0.0 { q.map(|v| -v) } else { q };
            let back = mat_to_quat(&quat_to_mat(q));
            for i in 0..4 {
                assert!((back[i] - q[i]).abs() < 1e-12, "{q:?} -> {back:?}");
            }
        }
    }

    #[test]
    fn numbers_are_short_and_never_negative_zero() {
        assert_eq!(num(0.1 + 0.2), "0.3");
        assert_eq!(num(-1e-12), "0");
        assert_eq!(num(-0.16), "-0.16");
        assert_eq!(num(500.0), "500");
    }

    #[test]
    fn gripper_command_maps_onto_the_finger_range() {
        assert_eq!(GRIPPER.finger_target(-1.0), GRIPPER.finger_travel);
        assert_eq!(GRIPPER.finger_target(1.0), 0.0);
        assert_eq!(GRIPPER.finger_target(5.0), 0.0);
        assert!((GRIPPER.finger_target(0.0) - GRIPPER.finger_travel / 2.0).abs() < 1e-15);
    }

    #[test]
    fn agentview_looks_down_at_the_workspace() {
        for class in ProblemClass::ALL {
            let (pose, _) = agentview_camera(class);
            let ws = Workspace::for_class(class);
            let look = pose.axis(2).map(|v| -v);
            // Towards -x (the robot side) and down onto the table; LIBERO's quaternions are
            // symmetric in x and y to about 1e-6 only, hence the small sideways component.
            assert!(look[0] < -0.3 && look[2] < -0.5 && look[1].abs() < 1e-5, "{class:?}: {look:?}");
            assert!(pose.pos[2] > ws.offset[2] + 0.3, "{class:?}");
        }
    }
}
