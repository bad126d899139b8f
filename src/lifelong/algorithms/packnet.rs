//! PackNet (reference_spec.md §4.3) and TaskSpecificParameter, the authors' default (§4.4).
//!
//! Every Linear and Conv2d weight (state-dict name `*.weight` of rank >= 2) carries a mask of
//! owners: 0 free, k + 1 owned by task k. At a task's start the free entries go to it; its steps
//! update only the weights it owns (gradients of the others zeroed after clipping); with
//! `packnet_freeze_bias_norm` (§7.27) biases, LayerNorm and BatchNorm never train and BatchNorm
//! runs in eval mode. After the main phase the task keeps the largest (1 - prune_fraction) of its
//! weights by magnitude, the rest become free (and zero), and a post-prune phase fine-tunes what
//! it kept. Task j is evaluated with the weights of tasks <= j only.
//!
//! TSP differs in four ways: weights whose name contains `CP` are neither masked nor pruned; at
//! each task's start the task-agnostic CP tensors (the Tucker core and per-layer factors, all but
//! `CP_U` / `CP_V`) are re-initialised (xavier-uniform); they are snapshotted per task at the
//! start and at every improvement, and task j's end-of-task evaluation uses its snapshot; the
//! post-prune threshold is 0.95. (With the `paper` variant's task-specific factors the CP tensors
//! already hold one slice per task: TSP then re-initialises nothing and the snapshots are the
//! slices themselves, so the view changes nothing.)

use super::hooks::{AlgoKind, AlgoState, Algorithm, Context, Phase};
use crate::lifelong::learner::{host_tensor, GradEdit, Learner, StepRule};
use crate::lifelong::protocol::Protocol;
use crate::lifelong::LifelongError;
use crate::model::state::{HostData, HostTensor, StateDict};
use crate::util::rng::SplitMix64;
use burn::tensor::Tensor;
use std::collections::{BTreeMap, BTreeSet};

/// The CP tensors every task shares under TSP (`shared_cp_weights` in the code).
const TSP_SHARED_CP: [&str; 2] = ["CP_U.weight", "CP_V.weight"];

pub struct PackNet {
    tsp: bool,
    prune_fraction: f64,
    freeze_bias_norm: bool,
    /// Whether TSP re-initialises and snapshots the CP tensors (task-agnostic factors only).
    swap_cp: bool,
    /// Owner masks of the prunable weights (0 free, k + 1 task k).
    masks: BTreeMap<String, Vec<u8>>,
    /// Biases of masked layers and every norm parameter: never trained with `freeze_bias_norm`.
    frozen: BTreeSet<String>,
    /// TSP: the task-specific CP tensors by task.
    snapshots: BTreeMap<usize, BTreeMap<String, HostTensor>>,
    task: usize,
    /// The gradient rule of the current task: the owned-weight masks on the training device.
    keep: BTreeMap<String, Tensor<1>>,
    edit: Option<Box<GradEdit>>,
}

/// Whether a parameter is a Linear / Conv2d weight (masked by PackNet).
pub fn is_prunable(name: &str, shape: &[usize], tsp: bool) -> bool {
    name.ends_with(".weight") && shape.len() >= 2 && !(tsp && name.contains("CP"))
}

/// The CP tensors TSP makes task-specific.
pub fn is_task_cp(name: &str) -> bool {
    name.contains("CP") && !TSP_SHARED_CP.contains(&name)
}

impl PackNet {
    pub fn new(learner: &dyn Learner, protocol: &Protocol, tsp: bool) -> Self {
        let state = learner.state();
        let shapes: BTreeMap<&str, &[usize]> =
            state.tensors.iter().map(|(k, t)| (k.as_str(), t.shape.as_slice())).collect();
        let params: BTreeSet<String> = learner.param_names().into_iter().collect();
        let mut masks = BTreeMap::new();
        let mut frozen = BTreeSet::new();
        for name in &params {
            let shape = shapes.get(name.as_str()).copied().unwrap_or(&[]);
            if is_prunable(name, shape, tsp) {
                masks.insert(name.clone(), vec![0u8; shape.iter().product()]);
            }
        }
        for name in &params {
            let shape = shapes.get(name.as_str()).copied().unwrap_or(&[]);
            let norm_weight = name.ends_with(".weight") && shape.len() == 1;
            let bias_of = name.strip_suffix(".bias").map(|p| format!("{p}.weight"));
            let bias_of_masked_or_norm =
                bias_of.is_some_and(|w| masks.contains_key(&w) || shapes.get(w.as_str()).is_some_and(|s| s.len() == 1));
            if norm_weight || bias_of_masked_or_norm {
                frozen.insert(name.clone());
            }
        }
        let swap_cp = tsp && !learner.cfg().switches.ma_task_specific;
        PackNet {
            tsp,
            prune_fraction: protocol.packnet.prune_fraction,
            freeze_bias_norm: learner.cfg().lifelong.packnet_freeze_bias_norm,
            swap_cp,
            masks,
            frozen,
            snapshots: BTreeMap::new(),
            task: 0,
            keep: BTreeMap::new(),
            edit: None,
        }
    }

    /// The masks (tests and the differential check).
    pub fn masks(&self) -> &BTreeMap<String, Vec<u8>> {
        &self.masks
    }

    /// Build the gradient rule of task `task` on the learner's device.
    fn build_edit(&mut self, learner: &dyn Learner, task: usize) {
        let owner = (task + 1) as u8;
        let device = learner.device().clone();
        self.keep = self
            .masks
            .iter()
            .map(|(n, m)| {
                (n.clone(), host_tensor(m.iter().map(|&o| if o == owner { 1.0 } else { 0.0 }).collect(), &device))
            })
            .collect();
        let keep = self.keep.clone();
        let frozen = if self.freeze_bias_norm { self.frozen.clone() } else { BTreeSet::new() };
        self.edit = Some(Box::new(move |name: &str, g: Tensor<1>| {
            if let Some(k) = keep.get(name) {
                g * k.clone()
            } else if frozen.contains(name) {
                g.zeros_like()
            } else {
                g
            }
        }));
    }

    fn snapshot(&mut self, learner: &dyn Learner, task: usize) {
        if !self.swap_cp {
            return;
        }
        let state = learner.state();
        let cp = state.tensors.into_iter().filter(|(n, _)| is_task_cp(n)).collect();
        self.snapshots.insert(task, cp);
    }

    /// Re-initialise the task-specific CP tensors with xavier-uniform draws from `seed`.
    fn reinit_cp(&self, learner: &mut dyn Learner, seed: u64) -> Result<(), LifelongError> {
        let mut state = learner.state();
        let mut rng = SplitMix64::new(seed);
        let params: BTreeSet<String> = learner.param_names().into_iter().collect();
        for (name, t) in state.tensors.iter_mut() {
            if !params.contains(name) || !is_task_cp(name) || t.shape.len() < 2 {
                continue;
            }
            let rf: usize = t.shape[2..].iter().product();
            let (fan_in, fan_out) = (t.shape[1] * rf, t.shape[0] * rf);
            let bound = (6.0 / (fan_in + fan_out) as f64).sqrt();
            let n = t.shape.iter().product();
            t.data = HostData::F32((0..n).map(|_| rng.uniform(-bound, bound) as f32).collect());
        }
        learner.set_state(state)
    }

    fn with_masked(
        state: &mut StateDict,
        masks: &BTreeMap<String, Vec<u8>>,
        mut f: impl FnMut(&str, &mut [f32], &[u8]),
    ) {
        for (name, mask) in masks {
            if let Some(HostTensor { data: HostData::F32(w), .. }) = state.tensors.get_mut(name) {
                f(name, w, mask);
            }
        }
    }
}

/// torch.kthvalue(x, k): the k-th smallest (1-based).
fn kth_smallest(values: &mut [f32], k: usize) -> f32 {
    values.sort_by(|a, b| a.total_cmp(b));
    values[k - 1]
}

impl Algorithm for PackNet {
    fn kind(&self) -> AlgoKind {
        if self.tsp {
            AlgoKind::Tsp
        } else {
            AlgoKind::Packnet
        }
    }

    fn start_task(&mut self, learner: &mut dyn Learner, task: usize, ctx: &Context) -> Result<(), LifelongError> {
        let owner = (task + 1) as u8;
        for m in self.masks.values_mut() {
            m.iter_mut().filter(|o| **o == 0).for_each(|o| *o = owner);
        }
        self.task = task;
        if self.swap_cp {
            self.reinit_cp(learner, ctx.seed)?;
            self.snapshot(learner, task);
        }
        self.build_edit(learner, task);
        Ok(())
    }

    fn step_rule(&self, _phase: Phase) -> StepRule<'_> {
        StepRule { frozen_statistics: self.freeze_bias_norm, penalty: None, grad_edit: self.edit.as_deref() }
    }

    fn after_main(&mut self, learner: &mut dyn Learner, task: usize) -> Result<bool, LifelongError> {
        let owner = (task + 1) as u8;
        let mut state = learner.state();
        let fraction = self.prune_fraction;
        let mut masks = std::mem::take(&mut self.masks);
        for (name, mask) in masks.iter_mut() {
            let Some(HostTensor { data: HostData::F32(w), .. }) = state.tensors.get_mut(name) else { continue };
            let mut owned: Vec<f32> =
                w.iter().zip(mask.iter()).filter(|(_, &o)| o == owner).map(|(x, _)| x.abs()).collect();
            let rank = (fraction * owned.len() as f64).round_ties_even() as usize;
            if rank > 0 {
                let cutoff = kth_smallest(&mut owned, rank);
                for (x, o) in w.iter().zip(mask.iter_mut()) {
                    if *o == owner && x.abs() <= cutoff {
                        *o = 0;
                    }
                }
            }
            for (x, o) in w.iter_mut().zip(mask.iter()) {
                if *o == 0 {
                    *x = 0.0;
                }
            }
        }
        self.masks = masks;
        learner.set_state(state)?;
        self.build_edit(learner, task);
        Ok(true)
    }

    fn post_prune_threshold(&self, protocol: &Protocol) -> f64 {
        if self.tsp {
            protocol.packnet.tsp_post_threshold
        } else {
            protocol.packnet.packnet_post_threshold
        }
    }

    fn on_improvement(&mut self, learner: &dyn Learner, task: usize) {
        self.snapshot(learner, task);
    }

    fn eval_view(&self, mut state: StateDict, j: usize) -> Result<StateDict, LifelongError> {
        let limit = (j + 1) as u8;
        Self::with_masked(&mut state, &self.masks, |_, w, mask| {
            for (x, &o) in w.iter_mut().zip(mask) {
                if o == 0 || o > limit {
                    *x = 0.0;
                }
            }
        });
        if let Some(snap) = self.snapshots.get(&j) {
            for (name, t) in snap {
                state.tensors.insert(name.clone(), t.clone());
            }
        }
        Ok(state)
    }

    fn save(&self) -> AlgoState {
        let mut tensors = StateDict::default();
        for (name, m) in &self.masks {
            tensors
                .tensors
                .insert(format!("mask.{name}"), HostTensor { shape: vec![m.len()], data: HostData::U8(m.clone()) });
        }
        for (task, snap) in &self.snapshots {
            for (name, t) in snap {
                tensors.tensors.insert(format!("snapshot{task}.{name}"), t.clone());
            }
        }
        AlgoState { tensors, json: serde_json::json!({ "task": self.task }) }
    }

    fn restore(&mut self, state: AlgoState, learner: &dyn Learner, _ctx: &Context) -> Result<(), LifelongError> {
        let bad = |m: String| LifelongError::Checkpoint(format!("PackNet state: {m}"));
        self.task = state.json["task"].as_u64().ok_or_else(|| bad("no task".into()))? as usize;
        self.snapshots.clear();
        for (key, t) in state.tensors.tensors {
            if let Some(name) = key.strip_prefix("mask.") {
                let HostData::U8(m) = t.data else { return Err(bad(format!("{key}: expected u8"))) };
                let slot = self
                    .masks
                    .get_mut(name)
                    .ok_or_else(|| bad(format!("{key}: not a prunable weight of this policy")))?;
                if slot.len() != m.len() {
                    return Err(bad(format!("{key}: {} entries, expected {}", m.len(), slot.len())));
                }
                *slot = m;
            } else if let Some(rest) = key.strip_prefix("snapshot") {
                let (task, name) = rest.split_once('.').ok_or_else(|| bad(key.clone()))?;
                let task: usize = task.parse().map_err(|_| bad(key.clone()))?;
                self.snapshots.entry(task).or_default().insert(name.to_owned(), t);
            }
        }
        self.build_edit(learner, self.task);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kthvalue_is_one_based_and_rounding_is_pythons() {
        assert_eq!(kth_smallest(&mut [3.0, 1.0, 2.0], 1), 1.0);
        assert_eq!(kth_smallest(&mut [3.0, 1.0, 2.0], 3), 3.0);
        assert_eq!((0.75f64 * 2.0).round_ties_even(), 2.0);
        assert_eq!((0.5f64).round_ties_even(), 0.0);
        assert_eq!((2.5f64).round_ties_even(), 2.0);
    }

    #[test]
    fn prunable_weights_are_linear_and_conv_weights() {
        assert!(is_prunable("encoders.0.conv1.weight", &[8, 3, 7, 7], false));
        assert!(is_prunable("CP_U.weight", &[64, 32], false));
        assert!(!is_prunable("CP_U.weight", &[64, 32], true));
        assert!(!is_prunable("encoders.0.bn1.weight", &[8], false));
        assert!(!is_prunable("prompt.e_k_0", &[20, 32], false));
        assert!(!is_prunable("lstm.weight_ih_l0", &[128, 64], false));
        assert!(
            is_task_cp("CP_C")
                && is_task_cp("temporal_transformer_skill.layers.0.0.CP_attention")
                && !is_task_cp("CP_U.weight")
        );
    }
}
