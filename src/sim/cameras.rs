//! The benchmark's two cameras, the stand-in gripper both of them see, and everything they see
//! at the start of an episode ([`initial_prims`]).
//!
//! - `agentview`: LIBERO's fixed camera, pose copied per problem class from
//!   `libero/libero/envs/problems/libero_*_manipulation.py::_setup_camera` (MuJoCo quaternion
//!   w, x, y, z), field of view MuJoCo's default 45 degrees (the scene XMLs give none). It
//!   stands on the far side of the workspace from the robot (+x), raised, and looks back at it
//!   and down (39 degrees below horizontal over the 0.9 m tables, 32 over the floor and the
//!   living-room table), image right = world +y. LIBERO's stored frames are upside down
//!   (OpenGL rows); ours are upright.
//! - `eye_in_hand`: robosuite's Panda `eye_in_hand` camera (fovy 75) on the hand,
//!   [`EYE_IN_HAND_OFFSET`] from the grasp point in the end-effector frame, looking along the
//!   approach direction (end-effector +z) with image up = end-effector +x, so the fingers show
//!   at the bottom of the image as in LIBERO.
//!
//! The end-effector frame (`interface::home_ee_pose`): origin at the grasp point between the
//! fingertips, +z the approach direction, fingers opening along +-y.

use super::interface::{home_ee_pose, CameraSpec};
use super::predicates::{Mat3, Pose, Vec3};
use super::scene::{compose, Primitive, Scene, SceneError, VisualPrim};
use super::suites::ProblemClass;

/// MuJoCo's default vertical field of view, which LIBERO's agentview keeps.
pub const AGENTVIEW_FOVY_DEG: f64 = 45.0;
/// robosuite's `eye_in_hand` camera (`robots/panda/robot.xml`).
pub const EYE_IN_HAND_FOVY_DEG: f64 = 75.0;
/// Eye-in-hand camera position in the end-effector frame: robosuite's 5 cm off the hand's
/// axis (beside the palm, outside the gripper), level with the hand's flange, about 10 cm
/// behind the grasp point.
pub const EYE_IN_HAND_OFFSET: Vec3 = [0.05, 0.0, -0.103];
/// Widest finger opening (the Panda's 8 cm stroke).
pub const MAX_FINGER_OPENING: f64 = 0.08;

/// Gripper stand-in, in the end-effector frame: (name, half extents, centre). Sizes follow the
/// Panda hand roughly: a 20 cm wide palm from the flange down to the finger roots, fingers
/// 5.4 cm long whose pads end at the grasp point.
const PALM_HALF: Vec3 = [0.02, 0.1, 0.027];
const PALM_CENTRE_Z: f64 = -0.076;
const FINGER_HALF: Vec3 = [0.01, 0.008, 0.027];
const FINGER_CENTRE_Z: f64 = -0.022;
const PALM_COLOUR: [u8; 3] = [235, 235, 238];
const FINGER_COLOUR: [u8; 3] = [60, 60, 66];

/// LIBERO's agentview pose for a problem class: position and MuJoCo quaternion (w, x, y, z).
fn agentview_pose_libero(class: ProblemClass) -> (Vec3, [f64; 4]) {
    const TABLE_QUAT: [f64; 4] = [0.6380177736282349, 0.3048497438430786, 0.30484986305236816, 0.6380177736282349];
    const LOW_QUAT: [f64; 4] = [0.6182166934013367, 0.3432307541370392, 0.3432314395904541, 0.6182177066802979];
    match class {
        ProblemClass::Floor => ([0.8965773716836134, 5.216182733499864e-07, 0.65], LOW_QUAT),
        ProblemClass::Tabletop | ProblemClass::KitchenTabletop => {
            ([0.6586131746834771, 0.0, 1.6103500240372423], TABLE_QUAT)
        }
        ProblemClass::LivingRoomTabletop => ([0.6065773716836134, 0.0, 0.96], LOW_QUAT),
        ProblemClass::StudyTabletop => ([0.4586131746834771, 0.0, 1.6103500240372423], TABLE_QUAT),
    }
}

/// The agentview camera of a problem class at `size` x `size` pixels.
pub fn agentview(class: ProblemClass, size: usize) -> CameraSpec {
    let (pos, quat) = agentview_pose_libero(class);
    CameraSpec { pose: Pose { pos, rot: quat_to_mat(quat) }, fovy_deg: AGENTVIEW_FOVY_DEG, height: size, width: size }
}

/// The eye-in-hand camera for an end-effector pose, at `size` x `size` pixels.
pub fn eye_in_hand(ee: &Pose, size: usize) -> CameraSpec {
    // Camera axes in the end-effector frame: x = ee y, y (up) = ee x, z (backwards) = -ee z.
    const CAMERA_IN_EE: Mat3 = [[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]];
    let pose = compose(ee, &Pose { pos: EYE_IN_HAND_OFFSET, rot: CAMERA_IN_EE });
    CameraSpec { pose, fovy_deg: EYE_IN_HAND_FOVY_DEG, height: size, width: size }
}

/// The gripper stand-in at an end-effector pose: palm and two fingers as boxes, the fingers'
/// inner faces `opening` metres apart (clamped to [0, MAX_FINGER_OPENING]; NaN counts as 0).
pub fn gripper_prims(ee: &Pose, opening: f64) -> Vec<VisualPrim> {
    let opening = if opening.is_nan() { 0.0 } else { opening.clamp(0.0, MAX_FINGER_OPENING) };
    let finger_y = opening / 2.0 + FINGER_HALF[1];
    let local = [
        ("gripper_palm", PALM_HALF, [0.0, 0.0, PALM_CENTRE_Z], PALM_COLOUR),
        ("gripper_finger_left", FINGER_HALF, [0.0, finger_y, FINGER_CENTRE_Z], FINGER_COLOUR),
        ("gripper_finger_right", FINGER_HALF, [0.0, -finger_y, FINGER_CENTRE_Z], FINGER_COLOUR),
    ];
    local
        .into_iter()
        .map(|(name, half, centre, colour)| VisualPrim {
            body: name.to_owned(),
            primitive: Primitive::Box { half },
            pose: compose(ee, &Pose::at(centre)),
            colour,
        })
        .collect()
}

/// Everything drawn for a task's initial layout (`seed`): workspace, bodies, open gripper at
/// the home pose.
pub fn initial_prims(scene: &Scene, seed: u64) -> Result<Vec<VisualPrim>, SceneError> {
    let layout = scene.sample_layout(seed)?;
    let mut prims = scene.workspace.prims();
    prims.extend(scene.visual_prims(&layout));
    prims.extend(gripper_prims(&home_ee_pose(&scene.workspace), MAX_FINGER_OPENING));
    Ok(prims)
}

/// Whether a world point lies inside the gripper stand-in (for checking camera placement).
pub fn inside_gripper(ee: &Pose, opening: f64, p: Vec3) -> bool {
    gripper_prims(ee, opening).iter().any(|g| {
        let Primitive::Box { half } = g.primitive else { return false };
        let l = g.pose.to_local(p);
        (0..3).all(|k| l[k].abs() <= half[k])
    })
}

/// Rotation matrix of a MuJoCo quaternion (w, x, y, z), normalised first.
pub fn quat_to_mat(q: [f64; 4]) -> Mat3 {
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    let [w, x, y, z] = q.map(|v| v / n);
    [
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
        [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
        [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)],
    ]
}
