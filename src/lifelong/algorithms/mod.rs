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
mod hooks;
pub mod packnet;
pub mod sequential;

pub use hooks::{AlgoKind, AlgoState, Algorithm, Context, Phase};

use crate::lifelong::learner::Learner;
use crate::lifelong::protocol::Protocol;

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
