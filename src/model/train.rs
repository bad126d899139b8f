//! Training pieces (reference_spec.md §4.1, §5.1, §7.2; mirrors `reference_py/speci_ref/train.py`):
//! AdamW with the reference's settings, global-norm clipping at 100, exact freezing of earlier
//! codebook rows, the cosine schedule.
//!
//! The optimizer is written out (not burn's `AdamW`) because three things must match torch
//! exactly: eps 1e-8 (burn's default is 1e-5), decoupled weight decay applied before the moment
//! update, and clipping by the *global* norm over all parameters (burn's `GradientClipping::Norm`
//! is per parameter). Parameters without a gradient (dead modules) are skipped, as torch skips
//! `grad is None`; with `optimize_prompts = false` (official) the codebook is not in the
//! optimizer, and its never-zeroed gradients still accumulate and count in the clipping norm, as
//! in the authors' code.

use crate::model::state::{HostData, HostTensor, ParamTable, StateDict};
use burn::module::{ModuleMapper, Param, ParamId};
use burn::tensor::{Gradients, Tensor};
use std::collections::{HashMap, HashSet};
use std::ops::Range;

/// The code's optimiser settings (§5.1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamWConfig {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    pub weight_decay: f64,
    /// Global L2 norm the gradients are clipped to before the update.
    pub clip_norm: f64,
}

impl Default for AdamWConfig {
    fn default() -> Self {
        AdamWConfig { lr: 1e-4, beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay: 1e-4, clip_norm: CLIP_NORM }
    }
}

/// Global-norm clipping threshold (§5.1).
pub const CLIP_NORM: f64 = 100.0;

/// CosineAnnealingLR's closed form after `epoch` scheduler steps (T_max 50, eta_min 1e-5 in the code).
pub fn cosine_lr(epoch: usize, base: f64, t_max: usize, eta_min: f64) -> f64 {
    eta_min + (base - eta_min) * (1.0 + (std::f64::consts::PI * epoch as f64 / t_max as f64).cos()) / 2.0
}

/// A gradient, flattened, by parameter id.
type FlatGrads = HashMap<ParamId, Tensor<1>>;

/// Which parameters the optimizer owns and which rows it must leave bit-identical.
#[derive(Debug, Clone, Default)]
pub struct Membership {
    /// Parameters outside the optimizer whose gradients accumulate (never zeroed) and count in the norm.
    pub outside: HashSet<ParamId>,
    /// Parameter -> the rows of its leading axis a step may change; every other row is restored
    /// bit-identical after the step (exact freezing: AdamW's weight decay scales whole tensors).
    pub trainable_rows: HashMap<ParamId, Range<usize>>,
}

impl Membership {
    /// The reference's rule (`speci_ref.train.trainable_row_ranges`) for a policy whose codebook
    /// parameters are named `prompt.*`: with `optimize_prompts` the first `frozen_rows` rows are
    /// frozen, otherwise the prompts stay outside the optimizer.
    pub fn for_codebook(table: &ParamTable, optimize_prompts: bool, frozen_rows: usize) -> Self {
        let prompt: Vec<ParamId> =
            table.names.iter().filter(|(_, n)| n.starts_with("prompt.")).map(|(id, _)| *id).collect();
        let mut m = Membership::default();
        if optimize_prompts {
            if frozen_rows > 0 {
                m.trainable_rows = prompt.into_iter().map(|id| (id, frozen_rows..usize::MAX)).collect();
            }
        } else {
            m.outside = prompt.into_iter().collect();
        }
        m
    }

    /// Task-specific mode factors (`CP_lambda`, `*.CP_attention`, `*.mlp_CP` with a leading task
    /// axis): only the active task's slice may change.
    pub fn with_task_factors(mut self, table: &ParamTable, active_task: usize) -> Self {
        let factor = |n: &str| n == "CP_lambda" || n.ends_with(".CP_attention") || n.ends_with(".mlp_CP");
        for (id, _) in table.names.iter().filter(|(_, n)| factor(n)) {
            self.trainable_rows.insert(*id, active_task..active_task + 1);
        }
        self
    }
}

/// torch.optim.AdamW (single-tensor CPU path) with global-norm clipping.
#[derive(Debug, Default)]
pub struct AdamW {
    pub config: AdamWConfig,
    steps: HashMap<ParamId, i32>,
    moments: HashMap<ParamId, (Tensor<1>, Tensor<1>)>,
    /// Accumulated gradients of the parameters outside the optimizer.
    stale: FlatGrads,
    pub membership: Membership,
}

impl AdamW {
    pub fn new(config: AdamWConfig, membership: Membership) -> Self {
        AdamW { config, membership, ..Default::default() }
    }

    /// One step on `module`: gradients from `grads`, clipped by the global norm at `CLIP_NORM`.
    /// Returns the module with updated parameters and the norm before clipping.
    pub fn step<M: burn::module::Module>(&mut self, module: M, grads: &Gradients) -> (M, f64) {
        self.step_edited(module, grads, &mut |_, g| g)
    }

    /// [`step`](Self::step) with each clipped gradient passed through `edit` before the update
    /// (PackNet zeroes the gradients of weights other tasks own, after clipping, as its code does).
    pub fn step_edited<M: burn::module::Module>(
        &mut self,
        module: M,
        grads: &Gradients,
        edit: &mut dyn FnMut(ParamId, Tensor<1>) -> Tensor<1>,
    ) -> (M, f64) {
        let mut collect = Collect { grads, found: HashMap::new() };
        module.visit(&mut collect);
        let mut fresh = collect.found;
        // Outside the optimizer: gradients accumulate across steps (torch's never-zeroed .grad).
        for id in &self.membership.outside {
            if let Some(g) = fresh.remove(id) {
                let acc = match self.stale.remove(id) {
                    Some(old) => old + g,
                    None => g,
                };
                self.stale.insert(*id, acc);
            }
        }
        let norm = global_norm(fresh.values().chain(self.stale.values()));
        let coef = (self.config.clip_norm / (norm + 1e-6)).min(1.0);
        for g in fresh.values_mut().chain(self.stale.values_mut()) {
            *g = g.clone() * coef;
        }
        for (id, g) in fresh.iter_mut() {
            *g = edit(*id, g.clone());
        }
        let mut update = Update { opt: self, grads: fresh };
        (module.map(&mut update), norm)
    }

    /// The optimiser's state by parameter name (`step.NAME` i64, `exp_avg.NAME`,
    /// `exp_avg_sq.NAME`, `stale.NAME` for accumulated gradients outside it), for a checkpoint
    /// that resumes bit-identically: ids change when a module is rebuilt, names do not.
    pub fn export_state(&self, table: &ParamTable) -> StateDict {
        let mut out = StateDict::default();
        let host = |t: &Tensor<1>| HostTensor::f32(t.dims().to_vec(), crate::model::state::to_vec_f32(t));
        for (id, name) in &table.names {
            if let Some(step) = self.steps.get(id) {
                out.tensors.insert(
                    format!("step.{name}"),
                    HostTensor { shape: vec![], data: HostData::I64(vec![*step as i64]) },
                );
            }
            if let Some((m, v)) = self.moments.get(id) {
                out.tensors.insert(format!("exp_avg.{name}"), host(m));
                out.tensors.insert(format!("exp_avg_sq.{name}"), host(v));
            }
            if let Some(g) = self.stale.get(id) {
                out.tensors.insert(format!("stale.{name}"), host(g));
            }
        }
        out
    }

    /// Restore [`export_state`](Self::export_state)'s output onto the parameters of `table`
    /// (a module rebuilt from the same checkpoint) on `device`. Unknown names are an error.
    pub fn import_state(
        &mut self,
        state: &StateDict,
        table: &ParamTable,
        device: &burn::tensor::Device,
    ) -> Result<(), crate::model::ModelError> {
        let ids: HashMap<&str, ParamId> = table.names.iter().map(|(id, n)| (n.as_str(), *id)).collect();
        let (mut steps, mut moments, mut stale) = (HashMap::new(), HashMap::new(), HashMap::new());
        let mut pending: HashMap<ParamId, (Option<Tensor<1>>, Option<Tensor<1>>)> = HashMap::new();
        for (key, t) in &state.tensors {
            let (kind, name) = key.split_once('.').ok_or_else(|| bad_state(key))?;
            let id = *ids.get(name).ok_or_else(|| bad_state(key))?;
            match (kind, &t.data) {
                ("step", HostData::I64(v)) if v.len() == 1 => {
                    steps.insert(id, v[0] as i32);
                }
                ("exp_avg" | "exp_avg_sq" | "stale", HostData::F32(v)) => {
                    let tensor = Tensor::<1>::from_data(burn::tensor::TensorData::new(v.clone(), [v.len()]), device);
                    match kind {
                        "exp_avg" => pending.entry(id).or_default().0 = Some(tensor),
                        "exp_avg_sq" => pending.entry(id).or_default().1 = Some(tensor),
                        _ => {
                            stale.insert(id, tensor);
                        }
                    }
                }
                _ => return Err(bad_state(key)),
            }
        }
        for (id, pair) in pending {
            match pair {
                (Some(m), Some(v)) => {
                    moments.insert(id, (m, v));
                }
                _ => return Err(bad_state(&format!("the moments of {}", table.names[&id]))),
            }
        }
        self.steps = steps;
        self.moments = moments;
        self.stale = stale;
        Ok(())
    }

    /// torch's `_single_tensor_adamw` for one parameter, in its operation order.
    fn update(&mut self, id: ParamId, p: Tensor<1>, g: Tensor<1>) -> Tensor<1> {
        let c = self.config;
        let step = self.steps.entry(id).or_insert(0);
        *step += 1;
        let t = *step;
        let (m, v) = self.moments.remove(&id).unwrap_or_else(|| (p.zeros_like(), p.zeros_like()));
        let p = p * (1.0 - c.lr * c.weight_decay);
        let m = m.clone() + (g.clone() - m) * (1.0 - c.beta1); // lerp(m, g, 1 - beta1), weight < 0.5
        let v = v * c.beta2 + g.clone() * (1.0 - c.beta2) * g;
        let bias1 = 1.0 - c.beta1.powi(t);
        let bias2_sqrt = (1.0 - c.beta2.powi(t)).sqrt();
        let denom = v.clone().sqrt() / bias2_sqrt + c.eps;
        let p = p + m.clone() * (-c.lr / bias1) / denom;
        self.moments.insert(id, (m, v));
        p
    }
}

fn bad_state(key: &str) -> crate::model::ModelError {
    crate::model::ModelError::Invalid {
        what: "optimizer state".into(),
        message: format!("entry `{key}` does not name a parameter of this model"),
    }
}

fn global_norm<'a>(grads: impl Iterator<Item = &'a Tensor<1>>) -> f64 {
    let squares: f64 = grads
        .map(|g| {
            let n: f64 = (g.clone() * g.clone()).sum().sqrt().into_scalar::<f32>() as f64;
            n * n
        })
        .sum();
    squares.sqrt()
}

struct Collect<'a> {
    grads: &'a Gradients,
    found: FlatGrads,
}

impl burn::module::ModuleVisitor for Collect<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = param.val().grad(self.grads) {
            let n = g.shape().num_elements();
            self.found.insert(param.id, g.reshape([n]));
        }
    }
}

struct Update<'a> {
    opt: &'a mut AdamW,
    grads: FlatGrads,
}

impl ModuleMapper for Update<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let id = param.id;
        if self.opt.membership.outside.contains(&id) {
            return param;
        }
        let Some(g) = self.grads.remove(&id) else { return param };
        let trainable = self.opt.membership.trainable_rows.get(&id).cloned();
        let opt = &mut *self.opt;
        param.map(|t| {
            let dims = t.dims();
            let n = t.shape().num_elements();
            let old = t.clone().detach();
            let mut new = opt.update(id, old.clone().reshape([n]), g).reshape(dims);
            if let Some(rows) = trainable {
                // Exact freezing: rows outside the trainable range come back bit-identical.
                let row: usize = dims[1..].iter().product();
                let (start, end) = (rows.start.min(dims[0]) * row, rows.end.min(dims[0]) * row);
                let (old, mut flat) = (old.reshape([n]), new.reshape([n]));
                if start > 0 {
                    flat = flat.slice_assign(0..start, old.clone().slice(0..start));
                }
                if end < n {
                    flat = flat.slice_assign(end..n, old.slice(end..n));
                }
                new = flat.reshape(dims);
            }
            let new = new.detach();
            if new.device().is_autodiff() {
                new.require_grad()
            } else {
                new
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::layers::linear::Linear;
    use crate::model::state::{to_vec_f32, VarBuilder};
    use burn::tensor::{Device, TensorData};

    /// Per parameter: (first moment after the step, raw gradient), flattened.
    type MomentAndGradient = (Vec<f32>, Vec<f32>);

    /// One AdamW step on a bias-carrying linear layer whose loss is `scale` * sum(W x + b): the
    /// returned norm, and each parameter's first moment m = (1 - beta1) * clipped gradient, next
    /// to the raw gradients.
    fn one_step(scale: f32) -> (f64, Vec<MomentAndGradient>) {
        let device = Device::flex().autodiff();
        let layer = crate::model::state::with_seed(&device, 3, || {
            Linear::new(&VarBuilder::init(3, &device).pp("lin"), 4, 3, true)
        });
        let x = Tensor::<2>::from_data(TensorData::new(vec![1.0f32, -2.0, 0.5, 3.0], [1, 4]), &device);
        let loss = layer.forward(x).sum() * scale;
        let grads = loss.backward();
        let raw = [
            to_vec_f32(&layer.weight.val().grad(&grads).unwrap()),
            to_vec_f32(&layer.bias.as_ref().unwrap().val().grad(&grads).unwrap()),
        ];
        let ids = [layer.weight.id, layer.bias.as_ref().unwrap().id];
        let mut opt = AdamW::new(AdamWConfig::default(), Membership::default());
        let (_, norm) = opt.step(layer, &grads);
        let moments = ids.iter().zip(raw).map(|(id, g)| (g, to_vec_f32(&opt.moments[id].0))).collect();
        (norm, moments)
    }

    /// Clipping is by the global norm over all parameters at 100 (torch's clip_grad_norm_: scale
    /// max_norm / (norm + 1e-6) when below 1), one factor for every parameter; below the
    /// threshold gradients pass unchanged.
    #[test]
    fn gradients_are_clipped_by_their_global_norm_at_100() {
        for scale in [1.0f32, 1000.0] {
            let (norm, moments) = one_step(scale);
            let want: f64 = moments.iter().flat_map(|(g, _)| g).map(|&v| v as f64 * v as f64).sum::<f64>().sqrt();
            assert!((norm - want).abs() <= 1e-5 * want, "norm {norm} vs {want}");
            let coef = (CLIP_NORM / (want + 1e-6)).min(1.0);
            assert_eq!(coef < 1.0, scale > 1.0, "the large loss is clipped, the small one not (norm {want})");
            for (g, m) in &moments {
                for (gi, mi) in g.iter().zip(m) {
                    let expect = 0.1 * *gi as f64 * coef;
                    assert!(
                        (*mi as f64 - expect).abs() <= 1e-6 * expect.abs().max(1e-3),
                        "m {mi} vs {expect} (coef {coef})"
                    );
                }
            }
            if scale > 1.0 {
                // A per-parameter rule would clip the bias (norm ~1,700) by its own norm instead.
                let bias_norm: f64 = moments[1].0.iter().map(|&v| v as f64 * v as f64).sum::<f64>().sqrt();
                assert!(CLIP_NORM / bias_norm > coef * 1.5, "the case tells global from per-parameter clipping");
            }
        }
    }

    #[test]
    fn cosine_schedule_matches_the_closed_form() {
        let (base, t_max, eta_min) = (1e-4, 50, 1e-5);
        assert_eq!(cosine_lr(0, base, t_max, eta_min), base);
        assert!((cosine_lr(t_max, base, t_max, eta_min) - eta_min).abs() < 1e-18);
        // Half way: the mean of base and eta_min (torch's CosineAnnealingLR closed form).
        assert!((cosine_lr(25, base, t_max, eta_min) - (base + eta_min) / 2.0).abs() < 1e-18);
        // reference_py/speci_ref/train.py::cosine_lr(10) = 9.140576474687264e-05
        assert!((cosine_lr(10, base, t_max, eta_min) - 9.140576474687264e-05).abs() < 1e-18);
    }
}
