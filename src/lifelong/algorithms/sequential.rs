//! Sequential fine-tuning (reference_spec.md §4.1): a new optimiser and schedule per task,
//! nothing frozen, nothing replayed. Also the hook set of Multitask (§4.6), whose difference is
//! the trainer's single stage over every task's data.

use super::hooks::{AlgoKind, Algorithm};

pub struct Sequential {
    pub kind: AlgoKind,
}

impl Algorithm for Sequential {
    fn kind(&self) -> AlgoKind {
        self.kind
    }
}
