//! What `speci render` draws for one task: its initial layout ([`initial_prims`]: bodies placed
//! for a seed, the gripper at [`home_ee_pose`], open) from both cameras.

use super::cameras::{agentview, eye_in_hand, initial_prims};
use super::interface::{home_ee_pose, FrameRenderer, Image};
use super::render::Renderer;
use super::scene::{Scene, SceneError};
use super::suites::Task;

/// Both camera frames of one scene.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskFrames {
    pub agentview: Image,
    pub eye_in_hand: Image,
}

/// A task's initial layout from both cameras at `size` x `size`.
pub fn render_initial(task: &Task, seed: u64, size: usize, renderer: &mut Renderer) -> Result<TaskFrames, SceneError> {
    let scene = Scene::for_task(task)?;
    let prims = initial_prims(&scene, seed)?;
    let ee = home_ee_pose(&scene.workspace);
    Ok(TaskFrames {
        agentview: renderer.render(&prims, &agentview(task.problem_class, size)),
        eye_in_hand: renderer.render(&prims, &eye_in_hand(&ee, size)),
    })
}
