//! The lifelong-learning algorithms as hooks over the one training loop (LIBERO's
//! `libero/lifelong/algos/*.py` shape; reference_spec.md §4): each is a small type that says what
//! happens at a task's start, in each optimiser step, after the task's main phase, at its end,
//! and through which weights an earlier task is evaluated.
//!
//! * [`sequential`]: plain fine-tuning (§4.1);
//! * [`er`]: experience replay, both buffer semantics (§4.2, §7.19);
//! * [`packnet`]: PackNet and TaskSpecificParameter (§4.3, §4.4, §7.10, §7.27);
//! * [`ewc`]: elastic weight consolidation with a diagonal Fisher (§4.5, §7.23);
//! * Multitask (§4.6) is Sequential over one stage holding every task's data: the trainer's
//!   stage plan, not a hook.

pub mod er;
pub mod ewc;
pub mod packnet;
pub mod sequential;

use super::demos::SuiteData;
use super::learner::{Learner, StepRule};
use super::protocol::Protocol;
use super::windows::WindowRef;
use super::LifelongError;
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

/// The algorithm `kind` for a run of `learner`.
pub fn new_algorithm(kind: AlgoKind, learner: &dyn Learner, protocol: &Protocol) -> Box<dyn Algorithm> {
    match kind {
        AlgoKind::Sequential | AlgoKind::Multitask => Box::new(sequential::Sequential { kind }),
        AlgoKind::Er => Box::new(er::Er::new(learner.cfg())),
        AlgoKind::Packnet => Box::new(packnet::PackNet::new(learner, protocol, false)),
        AlgoKind::Tsp => Box::new(packnet::PackNet::new(learner, protocol, true)),
        AlgoKind::Ewc => Box::new(ewc::Ewc::new(protocol)),
    }
}
