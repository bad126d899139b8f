//! The hooks an algorithm implements over the training loop, and what the loop hands them: the
//! algorithm kinds, the phases of a task, the context of a hook call and an algorithm's saved state.

use crate::lifelong::demos::SuiteData;
use crate::lifelong::learner::{Learner, StepRule};
use crate::lifelong::protocol::Protocol;
use crate::lifelong::windows::WindowRef;
use crate::lifelong::LifelongError;
use crate::model::state::StateDict;
use serde::{Deserialize, Serialize};

/// The algorithms `speci train --algo` knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum AlgoKind {
    Sequential,
    Er,
    Packnet,
    /// TaskSpecificParameter: the authors' default (PackNet without the CP weights, per-task CP snapshots).
    Tsp,
    Ewc,
    Multitask,
}

impl AlgoKind {
    pub fn name(self) -> &'static str {
        match self {
            AlgoKind::Sequential => "sequential",
            AlgoKind::Er => "er",
            AlgoKind::Packnet => "packnet",
            AlgoKind::Tsp => "tsp",
            AlgoKind::Ewc => "ewc",
            AlgoKind::Multitask => "multitask",
        }
    }
}

/// Which part of a task's training is running.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    Main,
    /// PackNet / TSP: fine-tuning after pruning.
    PostPrune,
}

/// What an algorithm may read while it runs its hooks.
pub struct Context<'a> {
    pub data: &'a SuiteData,
    pub protocol: &'a Protocol,
    /// Seed for the hook's own draws (TSP's re-initialisation).
    pub seed: u64,
}

/// An algorithm's persisted state: tensors and a JSON part.
#[derive(Debug, Clone, Default)]
pub struct AlgoState {
    pub tensors: StateDict,
    pub json: serde_json::Value,
}

/// The hooks. Every method has a do-nothing default: Sequential is the empty algorithm.
pub trait Algorithm {
    fn kind(&self) -> AlgoKind;

    /// Task `task` begins; the learner is already set up for it (SPECI's codebook grown) and its
    /// optimiser is built after this returns.
    fn start_task(&mut self, _learner: &mut dyn Learner, _task: usize, _ctx: &Context) -> Result<(), LifelongError> {
        Ok(())
    }

    /// Windows of earlier tasks that replay batches are drawn from (ER).
    fn replay_buffer(&self) -> &[WindowRef] {
        &[]
    }

    /// How each optimiser step of `phase` is changed.
    fn step_rule(&self, _phase: Phase) -> StepRule<'_> {
        StepRule::default()
    }

    /// The best checkpoint of the main phase is loaded: whether a post-prune phase follows
    /// (PackNet prunes here).
    fn after_main(&mut self, _learner: &mut dyn Learner, _task: usize) -> Result<bool, LifelongError> {
        Ok(false)
    }

    /// The post-prune phase's early-stopping threshold.
    fn post_prune_threshold(&self, protocol: &Protocol) -> f64 {
        protocol.packnet.packnet_post_threshold
    }

    /// A within-task evaluation improved on the best (TSP snapshots its CP weights).
    fn on_improvement(&mut self, _learner: &dyn Learner, _task: usize) {}

    /// The task is learned (its best checkpoint loaded): ER keeps its windows, EWC its Fisher.
    fn end_task(&mut self, _learner: &mut dyn Learner, _task: usize, _ctx: &Context) -> Result<(), LifelongError> {
        Ok(())
    }

    /// The weights task `j` is evaluated with after the current task ended (PackNet: its masks;
    /// TSP: its CP snapshot).
    fn eval_view(&self, state: StateDict, _j: usize) -> Result<StateDict, LifelongError> {
        Ok(state)
    }

    fn save(&self) -> AlgoState {
        AlgoState::default()
    }

    /// Restore [`save`](Self::save)'s output (the learner holds the checkpoint's weights).
    fn restore(&mut self, _state: AlgoState, _learner: &dyn Learner, _ctx: &Context) -> Result<(), LifelongError> {
        Ok(())
    }
}
