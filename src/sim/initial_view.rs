//! What `speci render` draws for one task: its initial layout ([`initial_prims`]: bodies placed
//! for a seed, the gripper at [`home_ee_pose`], open) from both cameras, written as PNG files,
//! and how fast it draws them ([`bench_initial`], `speci render --bench`).

use super::cameras::{agentview, eye_in_hand, initial_prims};
use super::interface::{home_ee_pose, FrameRenderer, Image};
use super::render::{bench, write_png, BenchResult, RenderError, Renderer};
use super::scene::{Scene, SceneError};
use super::suites::Task;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum InitialViewError {
    #[error(transparent)]
    Scene(#[from] SceneError),
    #[error(transparent)]
    Render(#[from] RenderError),
}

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

impl TaskFrames {
    /// Both frames into `dir` as `agentview.png` and `eye_in_hand.png`; their paths.
    pub fn write_pngs(&self, dir: &Path) -> Result<[PathBuf; 2], RenderError> {
        let paths = [dir.join("agentview.png"), dir.join("eye_in_hand.png")];
        write_png(&self.agentview, &paths[0])?;
        write_png(&self.eye_in_hand, &paths[1])?;
        Ok(paths)
    }
}

/// Renders both cameras of `task`'s initial layout `rounds` times on this thread and times it;
/// also the number of primitives drawn.
pub fn bench_initial(
    task: &Task,
    seed: u64,
    size: usize,
    renderer: &mut Renderer,
    rounds: usize,
) -> Result<(BenchResult, usize), InitialViewError> {
    let scene = Scene::for_task(task)?;
    let prims = initial_prims(&scene, seed)?;
    let cameras = [agentview(task.problem_class, size), eye_in_hand(&home_ee_pose(&scene.workspace), size)];
    Ok((bench(renderer, &prims, &cameras, rounds)?, prims.len()))
}
