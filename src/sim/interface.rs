//! The agent-facing interface of the benchmark, shared by the physics backends, the renderer,
//! the scripted experts and the dataset writer. It follows LIBERO's defaults
//! (robosuite `OSC_POSE` controller at 20 Hz, `libero/libero/envs/env_wrapper.py`):
//!
//! - action: 7-D in [-1, 1]: delta position (3), delta axis-angle rotation (3), gripper
//!   (-1 open, +1 close), scaled by [`MAX_DELTA_POS`] and [`MAX_DELTA_ROT`] per control step
//!   (robosuite's `output_max` 0.05 m and 0.5 rad for `input_max` 1);
//! - observation: `agentview_rgb` and `eye_in_hand_rgb` (H x W x 3 u8, 128 by default),
//!   `joint_states` (7), `gripper_states` (2), `ee_states` (6: position and axis-angle).
//!
//! Cameras follow MuJoCo's convention: a camera looks along its local -z with local +y up.

use super::predicates::Pose;
use super::scene::{VisualPrim, Workspace};

/// Control frequency (Hz): one `Env::step` advances the world by 1/20 s.
pub const CONTROL_HZ: f64 = 20.0;
/// Default camera resolution (LIBERO's 128 x 128).
pub const DEFAULT_IMAGE_SIZE: usize = 128;
/// Largest end-effector translation per control step (metres), at |action| = 1.
pub const MAX_DELTA_POS: f64 = 0.05;
/// Largest end-effector rotation per control step (radians), at |action| = 1.
pub const MAX_DELTA_ROT: f64 = 0.5;
/// Length of an action vector (the model's `ACTION_DIM` too: `data` checks they agree).
pub const ACTION_DIM: usize = 7;
/// Robot joint positions in an observation (LIBERO's Panda `joint_states`).
pub const JOINT_DIM: usize = 7;
/// Gripper finger positions in an observation (`gripper_states`).
pub const GRIPPER_DIM: usize = 2;

/// An RGB image, row-major from the top-left pixel, 3 bytes per pixel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Image {
    pub height: usize,
    pub width: usize,
    pub rgb: Vec<u8>,
}

impl Image {
    pub fn new(height: usize, width: usize) -> Self {
        Image { height, width, rgb: vec![0; height * width * 3] }
    }
}

/// One observation, with LIBERO's names.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    pub agentview_rgb: Image,
    pub eye_in_hand_rgb: Image,
    pub joint_states: [f64; JOINT_DIM],
    pub gripper_states: [f64; GRIPPER_DIM],
    pub ee_states: [f64; 6],
}

/// A pinhole camera: its world pose (looking along local -z, local +y up), vertical field of
/// view and resolution.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct CameraSpec {
    pub pose: Pose,
    pub fovy_deg: f64,
    pub height: usize,
    pub width: usize,
}

/// Anything that can draw a list of world-posed primitives from a camera.
pub trait FrameRenderer: Send {
    fn render(&mut self, prims: &[VisualPrim], camera: &CameraSpec) -> Image;
}

/// Where the end effector starts an episode: 0.15 m behind and 0.25 m above the workspace
/// centre, pointing straight down (local z = world -z), fingers opening along world y. This is
/// roughly where LIBERO's Panda holds its gripper at `init_qpos` relative to the table.
pub fn home_ee_pose(workspace: &Workspace) -> Pose {
    let [ox, oy, oz] = workspace.offset;
    Pose { pos: [ox - 0.15, oy, oz + 0.25], rot: [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]] }
}
