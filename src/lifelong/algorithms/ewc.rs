//! Elastic weight consolidation (reference_spec.md §4.5): after each task, the diagonal Fisher
//! F_new = mean over the task's batches of the squared gradients of the training loss, folded in
//! as F <- gamma F + F_new, and the anchor theta* = the task's final weights; later steps add
//! lambda * sum_i F_i (theta_i - theta*_i)^2 to the loss.
//!
//! The authors' EWC cannot run with SPECI (its `observe` returns two values where the loop
//! unpacks three, §7.23): this is a working implementation after upstream LIBERO's, so its
//! numbers have no counterpart in the authors' code. The Fisher pass keeps BatchNorm's running
//! statistics untouched (a measurement should not move the model).

use super::hooks::{AlgoKind, AlgoState, Algorithm, Context, Phase};
use crate::lifelong::learner::{host_tensor, Learner, Penalty, StepRule};
use crate::lifelong::protocol::Protocol;
use crate::lifelong::windows::{assemble, epoch_order, task_windows, Batch};
use crate::lifelong::LifelongError;
use crate::model::state::{HostData, HostTensor, StateDict};
use std::collections::BTreeMap;

pub struct Ewc {
    lambda: f64,
    gamma: f64,
    /// Fisher diagonal and anchor by parameter name (host copies, for checkpoints).
    fisher: BTreeMap<String, Vec<f32>>,
    anchor: BTreeMap<String, Vec<f32>>,
    penalty: Option<Penalty>,
}

impl Ewc {
    pub fn new(protocol: &Protocol) -> Self {
        Ewc {
            lambda: protocol.ewc.lambda,
            gamma: protocol.ewc.gamma,
            fisher: BTreeMap::new(),
            anchor: BTreeMap::new(),
            penalty: None,
        }
    }

    /// The Fisher diagonal (tests and the differential check).
    pub fn fisher(&self) -> &BTreeMap<String, Vec<f32>> {
        &self.fisher
    }

    fn build_penalty(&mut self, learner: &dyn Learner) {
        let device = learner.device();
        let terms = self
            .fisher
            .iter()
            .filter_map(|(n, f)| {
                self.anchor
                    .get(n)
                    .map(|a| (n.clone(), (host_tensor(f.clone(), device), host_tensor(a.clone(), device))))
            })
            .collect();
        self.penalty = Some(Penalty { lambda: self.lambda, terms });
    }

    /// F_new of `task`: [`fisher_of`](Self::fisher_of) its batches (one pass over the task's
    /// windows in a seeded order, at most `max_windows_per_epoch`).
    pub fn task_fisher(learner: &mut dyn Learner, task: usize, ctx: &Context) -> BTreeMap<String, Vec<f32>> {
        let t = &ctx.protocol.train;
        let order = epoch_order(&task_windows(ctx.data, task), ctx.seed, t.max_windows_per_epoch);
        let device = learner.device().clone();
        let seq_len = learner.cfg().size.seq_len;
        let batches = order.chunks(t.batch_size).map(|chunk| assemble(ctx.data, chunk, seq_len, None, &device));
        Self::fisher_of(learner, batches)
    }

    /// The mean over `batches` of the squared gradients of the training loss, by parameter.
    pub fn fisher_of(learner: &mut dyn Learner, batches: impl Iterator<Item = Batch>) -> BTreeMap<String, Vec<f32>> {
        let mut sum: BTreeMap<String, Vec<f32>> = BTreeMap::new();
        let mut count = 0usize;
        for batch in batches {
            let (_, sq) = learner.squared_grads(&batch);
            for (name, g) in sq {
                let acc = sum.entry(name).or_insert_with(|| vec![0.0; g.len()]);
                acc.iter_mut().zip(&g).for_each(|(a, x)| *a += x);
            }
            count += 1;
        }
        for v in sum.values_mut() {
            v.iter_mut().for_each(|x| *x /= count.max(1) as f32);
        }
        sum
    }
}

impl Algorithm for Ewc {
    fn kind(&self) -> AlgoKind {
        AlgoKind::Ewc
    }

    fn step_rule(&self, _phase: Phase) -> StepRule<'_> {
        StepRule { penalty: self.penalty.as_ref(), ..Default::default() }
    }

    fn end_task(&mut self, learner: &mut dyn Learner, task: usize, ctx: &Context) -> Result<(), LifelongError> {
        let fresh = Self::task_fisher(learner, task, ctx);
        for (name, f) in fresh {
            let acc = self.fisher.entry(name).or_insert_with(|| vec![0.0; f.len()]);
            acc.iter_mut().zip(&f).for_each(|(a, x)| *a = self.gamma as f32 * *a + x);
        }
        self.anchor = learner.params().into_iter().map(|(n, t)| (n, crate::model::state::to_vec_f32(&t))).collect();
        self.build_penalty(learner);
        Ok(())
    }

    fn save(&self) -> AlgoState {
        let mut tensors = StateDict::default();
        for (prefix, map) in [("fisher", &self.fisher), ("anchor", &self.anchor)] {
            for (name, v) in map {
                tensors.tensors.insert(format!("{prefix}.{name}"), HostTensor::f32(vec![v.len()], v.clone()));
            }
        }
        AlgoState { tensors, json: serde_json::Value::Null }
    }

    fn restore(&mut self, state: AlgoState, learner: &dyn Learner, _ctx: &Context) -> Result<(), LifelongError> {
        self.fisher.clear();
        self.anchor.clear();
        for (key, t) in state.tensors.tensors {
            let HostData::F32(v) = t.data else {
                return Err(LifelongError::Checkpoint(format!("EWC state {key}: expected f32")));
            };
            match key.split_once('.') {
                Some(("fisher", n)) => self.fisher.insert(n.to_owned(), v),
                Some(("anchor", n)) => self.anchor.insert(n.to_owned(), v),
                _ => return Err(LifelongError::Checkpoint(format!("EWC state: unknown entry {key}"))),
            };
        }
        if !self.fisher.is_empty() {
            self.build_penalty(learner);
        }
        Ok(())
    }
}
