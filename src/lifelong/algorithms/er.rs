//! Experience replay (reference_spec.md §4.2, §7.19): after each task its windows join a buffer;
//! every step of a later task concatenates one batch of current windows and one batch drawn from
//! the buffer, one mean loss over both.
//!
//! Buffer semantics (switch `er_buffer`): `windows` (the code) keeps the first `er_memories`
//! length-T windows of each earlier task in file order; `trajectories` (the paper's "1000
//! trajectories") keeps every window of the first `er_memories` demonstrations of each.

use super::hooks::{AlgoKind, AlgoState, Algorithm, Context};
use crate::config::{ErBuffer, ResolvedConfig};
use crate::lifelong::learner::Learner;
use crate::lifelong::windows::{first_windows, trajectory_windows, WindowRef};
use crate::lifelong::LifelongError;

pub struct Er {
    semantics: ErBuffer,
    memories: usize,
    /// Tasks whose windows are in the buffer, in the order they ended.
    tasks: Vec<usize>,
    buffer: Vec<WindowRef>,
}

impl Er {
    pub fn new(cfg: &ResolvedConfig) -> Self {
        Er {
            semantics: cfg.lifelong.er_buffer,
            memories: cfg.lifelong.er_memories,
            tasks: Vec::new(),
            buffer: Vec::new(),
        }
    }

    fn add(&mut self, task: usize, ctx: &Context) {
        let windows = match self.semantics {
            ErBuffer::Windows => first_windows(ctx.data, task, self.memories),
            ErBuffer::Trajectories => trajectory_windows(ctx.data, task, self.memories),
        };
        self.buffer.extend(windows);
        self.tasks.push(task);
    }
}

impl Algorithm for Er {
    fn kind(&self) -> AlgoKind {
        AlgoKind::Er
    }

    fn replay_buffer(&self) -> &[WindowRef] {
        &self.buffer
    }

    fn end_task(&mut self, _learner: &mut dyn Learner, task: usize, ctx: &Context) -> Result<(), LifelongError> {
        self.add(task, ctx);
        Ok(())
    }

    fn save(&self) -> AlgoState {
        AlgoState { json: serde_json::json!({ "tasks": self.tasks }), ..Default::default() }
    }

    fn restore(&mut self, state: AlgoState, _learner: &dyn Learner, ctx: &Context) -> Result<(), LifelongError> {
        let tasks: Vec<usize> = serde_json::from_value(state.json["tasks"].clone())
            .map_err(|e| LifelongError::Checkpoint(format!("ER state: {e}")))?;
        self.tasks.clear();
        self.buffer.clear();
        for t in tasks {
            self.add(t, ctx);
        }
        Ok(())
    }
}
