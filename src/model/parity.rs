//! Parity of the Rust model with the PyTorch reference: one comparison engine for the golden
//! files (`golden/`, tests/golden_*.rs), live cases built through pyo3 (tests/parity_live.rs)
//! and the `speci parity` report.
//!
//! A [`Case`] holds a reference case's tensors, named as `reference_py/speci_ref/golden.py`
//! writes them: `input.<name>`, `param.<state-dict key>`, `output.<name>`,
//! `input.cotangent.<output>`, `grad.input.<name>`, `grad.param.<key>`. [`run`] builds the Rust
//! module from the case's parameters, feeds it the same inputs, and records one [`Record`] per
//! compared tensor. Module cases differentiate loss = sum_k sum(output_k * cotangent_k); whole
//! policies their training loss (GMM NLL + prompt loss); training cases replay 20 AdamW steps.
//!
//! Tolerances (architecture.md "Parity contract"; issue 5 item 3), the same for every layer and
//! never loosened per case:
//! * forward outputs and BatchNorm statistics: max |rust - torch| <= [`FORWARD_TOL`] x max(1, max |torch|);
//! * gradients (and parameters after training): the same with [`GRAD_TOL`];
//! * training loss and gradient norm: <= [`TRAIN_REL_TOL`] relative, every step;
//! * masks: exact.

use crate::config::{PromptMask, ResolvedConfig};
use crate::model::codebook::{gram_schmidt, ortho_penalty, select_top_c, slot_window};
use crate::model::layers::perception::Observation;
use crate::model::layers::{
    block_causal_mask, gmm_log_prob, gmm_nll, inv_freq, position_encoding, prompt_mask, AttentionDims, BatchNorm2d,
    FeedForward, GmmHead, GmmParams, ModeApproxFeedForward, PromptAttention, ResnetEncoder, SelfAttention, SpatialSoftmax,
};
use crate::model::mode_approx::ModeApprox;
use crate::model::policy::Policy;
use crate::model::resnet_rnn::ResnetRnnPolicy;
use crate::model::resnet_t::ResnetTPolicy;
use crate::model::speci::{LatentQueue, SpeciPolicy};
use crate::model::state::{to_vec_f32, AnyTensor, HostTensor, IntoAny, ModelError, ParamTable, StateDict, VarBuilder};
use crate::model::train::{AdamW, AdamWConfig, Membership};
use crate::model::vit_t::VitTPolicy;
use burn::tensor::{Device, Gradients, Tensor, TensorData};
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::Path;

/// Forward outputs: max-abs error bound at unit scale.
pub const FORWARD_TOL: f64 = 1e-5;
/// Gradients: max-abs error bound at unit scale.
pub const GRAD_TOL: f64 = 1e-4;
/// Training: loss and pre-clipping gradient norm, relative, per step.
pub const TRAIN_REL_TOL: f64 = 1e-4;

/// Tokens per step of the SPECI decoders: [lang, joint, gripper, agentview, eye_in_hand].
pub const TOKENS_PER_STEP: usize = 5;

/// One compared tensor (or, for training, one per-step series).
#[derive(Debug, Clone, serde::Serialize)]
pub struct Record {
    pub case: String,
    /// The tensor's key in the case (`output.hook.encoders.0`, `grad.param.CP_U.weight`, ...).
    pub name: String,
    pub max_abs: f64,
    /// max |rust - torch| / max |torch| (scale-relative; per step for training series).
    pub max_rel: f64,
    /// The stated tolerance (unit-scale for tensors, relative for training series).
    pub tolerance: f64,
    /// The absolute bound applied: tolerance x max(1, max |torch|) (training: = tolerance).
    pub bound: f64,
    pub pass: bool,
    /// Training records: the distances to the reference's float64 run of the same steps.
    pub exact: Option<ExactCheck>,
}

/// A training record against the exact trajectory (the reference's float64 run, `exact.*`), in
/// the record's own measure: relative per step for the loss and gradient-norm series, max abs
/// for trained parameters. It passes a record the direct comparison fails when Rust is within
/// the tolerance of the exact values, or no further from them than PyTorch's own f32 run.
/// "Further" compares the two runs' errors in that measure, a max over steps or elements, as
/// the tolerance does: it is the accuracy of each run; element by element, two correct f32 runs
/// that part at a kink are off at different elements.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct ExactCheck {
    /// Rust's f32 run against the exact trajectory.
    pub rust: f64,
    /// PyTorch's f32 run (the case's `output.*`) against the exact trajectory.
    pub reference: f64,
    /// The bound in the same measure: the tolerance (series) or tolerance x max(1, max |exact|).
    pub bound: f64,
    /// PyTorch's f32 run without oneDNN (`control.*`, live cases asked for it), held to Rust's rule.
    pub control: Option<ControlCheck>,
}

/// The control of a training record: PyTorch's own f32 training with its native convolutions
/// (another summation order) judged by the rule Rust is judged by, so `speci parity --seeds`
/// can say how often the comparison would fail PyTorch against itself.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct ControlCheck {
    /// Against PyTorch's f32 run, in the direct comparison's measure.
    pub direct: f64,
    /// Against the float64 run.
    pub exact: f64,
    pub pass: bool,
}

impl ExactCheck {
    /// Rust is within the bound of the exact values, or at least as close to them as PyTorch.
    pub fn pass(&self) -> bool {
        self.rust <= self.bound.max(self.reference)
    }
}

impl Record {
    fn is_series(&self) -> bool {
        self.name == "output.losses" || self.name == "output.grad_norms"
    }

    /// The direct comparison's error over its bound (<= 1: within tolerance of PyTorch).
    fn direct_ratio(&self) -> f64 {
        if self.is_series() { ratio(self.max_rel, self.tolerance) } else { ratio(self.max_abs, self.bound) }
    }

    /// Passed through the exact trajectory, not the direct comparison.
    pub fn decided_by_exact(&self) -> bool {
        self.pass && self.exact.is_some() && self.direct_ratio() > 1.0
    }

    /// The error over what it was allowed, in the measure that decided `pass` (<= 1: pass).
    pub fn margin(&self) -> f64 {
        match self.exact {
            Some(e) if self.direct_ratio() > 1.0 => ratio(e.rust, e.bound.max(e.reference)),
            _ => self.direct_ratio(),
        }
    }
}

fn ratio(err: f64, bound: f64) -> f64 {
    if bound > 0.0 { err / bound } else if err > 0.0 { f64::INFINITY } else { 0.0 }
}

/// A case that cannot be compared at all (as opposed to one that compares and fails).
#[derive(Debug, thiserror::Error)]
pub enum ParityError {
    #[error("parity case `{case}`: {message}")]
    Case { case: String, message: String },
    #[error("parity case `{case}`: {source}")]
    Model { case: String, source: ModelError },
}

/// One reference case and the comparisons made so far.
pub struct Case {
    pub name: String,
    pub tensors: StateDict,
    pub config: Option<ResolvedConfig>,
    /// The case's parameters: `kind` and its fields (form, mask, tasks_expanded, top_c, ...).
    pub params: serde_json::Value,
    pub device: Device,
    /// Input leaves (with gradient tracking) by name, for `grad.input.*`.
    inputs: BTreeMap<String, AnyTensor>,
    pub records: Vec<Record>,
}

/// The autodiff Flex device every comparison runs on.
pub fn device() -> Device {
    Device::flex().autodiff()
}

impl Case {
    pub fn new(name: impl Into<String>, tensors: StateDict, config: Option<ResolvedConfig>, params: serde_json::Value) -> Case {
        Case { name: name.into(), tensors, config, params, device: device(), inputs: BTreeMap::new(), records: Vec::new() }
    }

    /// A golden case `golden/<name>.safetensors` with its manifest entry (config and extras);
    /// `kind` and the kind's fields are derived from the case name (see [`golden_params`]).
    pub fn open_golden(dir: &Path, name: &str) -> Result<Case, ParityError> {
        let fail = |message: String| ParityError::Case { case: name.to_owned(), message };
        let tensors = StateDict::load(&dir.join(format!("{name}.safetensors")))
            .map_err(|source| ParityError::Model { case: name.to_owned(), source })?;
        let manifest_path = dir.join("manifest.json");
        let text = std::fs::read_to_string(&manifest_path).map_err(|e| fail(format!("{}: {e}", manifest_path.display())))?;
        let manifest: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| fail(format!("{}: not JSON: {e}", manifest_path.display())))?;
        let entry = &manifest["cases"][name];
        if entry.is_null() {
            return Err(fail(format!("{}: no entry `cases.{name}`", manifest_path.display())));
        }
        let config = match &entry["config"] {
            serde_json::Value::Null => None,
            cfg => Some(serde_json::from_value(cfg.clone()).map_err(|e| fail(format!("{}: cases.{name}.config: {e}", manifest_path.display())))?),
        };
        let mut params = golden_params(name);
        for field in ["tasks_expanded", "steps", "lr", "top_c", "start", "end", "init_case"] {
            if !entry[field].is_null() {
                params[field] = entry[field].clone();
            }
        }
        let mut case = Case::new(name, tensors, config, params);
        if let Some(init) = case.params["init_case"].as_str().map(str::to_owned) {
            // Training cases start from the state dict stored in their model case.
            let init_tensors = StateDict::load(&dir.join(format!("{init}.safetensors")))
                .map_err(|source| ParityError::Model { case: name.to_owned(), source })?;
            for (key, value) in init_tensors.tensors.into_iter().filter(|(k, _)| k.starts_with("param.")) {
                case.tensors.tensors.insert(key, value);
            }
        }
        Ok(case)
    }

    /// The same case on another device (its autodiff form): the CUDA check runs the golden
    /// cases on `cuda` with the tolerances they have on Flex.
    pub fn on_device(mut self, device: &Device) -> Case {
        self.device = device.clone().autodiff();
        self
    }

    fn fail(&self, message: impl Into<String>) -> ParityError {
        ParityError::Case { case: self.name.clone(), message: message.into() }
    }

    fn model_err(&self, source: ModelError) -> ParityError {
        ParityError::Model { case: self.name.clone(), source }
    }

    pub fn config(&self) -> Result<&ResolvedConfig, ParityError> {
        self.config.as_ref().ok_or_else(|| self.fail("the case has no config"))
    }

    pub fn param_usize(&self, field: &str) -> Result<usize, ParityError> {
        self.params[field].as_u64().map(|v| v as usize).ok_or_else(|| self.fail(format!("parameter `{field}`: expected an integer")))
    }

    pub fn param_str(&self, field: &str) -> Result<&str, ParityError> {
        self.params[field].as_str().ok_or_else(|| self.fail(format!("parameter `{field}`: expected a string")))
    }

    /// A builder that loads the case's parameters (`param.` prefix stripped).
    pub fn var_builder(&self) -> VarBuilder {
        VarBuilder::load(self.tensors.strip_prefix("param."), &self.device)
    }

    fn finish_builder(&self, vb: VarBuilder) -> Result<ParamTable, ParityError> {
        vb.finish().map_err(|e| self.model_err(e.into()))
    }

    pub fn host(&self, key: &str) -> Result<&HostTensor, ParityError> {
        self.tensors.tensors.get(key).ok_or_else(|| self.fail(format!("tensor `{key}` not found")))
    }

    /// `input.<name>` as a leaf that tracks its gradient.
    pub fn input<const D: usize>(&mut self, name: &str) -> Result<Tensor<D>, ParityError>
    where
        Tensor<D>: IntoAny,
    {
        let t = self.constant::<D>(&format!("input.{name}"))?.require_grad();
        self.inputs.insert(name.to_owned(), t.clone().into_any());
        Ok(t)
    }

    /// Any stored tensor as a constant (no gradient). torch scalars (shape []) are burn [1].
    pub fn constant<const D: usize>(&self, key: &str) -> Result<Tensor<D>, ParityError> {
        let host = self.host(key)?;
        let shape = if host.shape.is_empty() && D == 1 { vec![1] } else { host.shape.clone() };
        if shape.len() != D {
            return Err(self.fail(format!("`{key}` has shape {:?}, expected rank {D}", host.shape)));
        }
        Ok(Tensor::from_data(TensorData::new(host.to_f32(), shape), &self.device))
    }

    /// Compare `actual` with the stored tensor `key`: max |a - e| <= tol * max(1, max |e|).
    pub fn check<const D: usize>(&mut self, key: &str, actual: Tensor<D>, tol: f64) -> Result<(), ParityError> {
        self.check_as(key, key, actual, tol)
    }

    /// [`Case::check`] against the reference tensor `key`, recorded as `record`.
    fn check_as<const D: usize>(&mut self, record: &str, key: &str, actual: Tensor<D>, tol: f64) -> Result<(), ParityError> {
        let got = HostTensor::f32(actual.dims().to_vec(), to_vec_f32(&actual));
        self.check_host_as(record, key, &got, tol)
    }

    pub fn check_host(&mut self, key: &str, got: &HostTensor, tol: f64) -> Result<(), ParityError> {
        self.check_host_as(key, key, got, tol)
    }

    /// [`Case::check_host`] against the reference tensor `key`, recorded as `record`.
    fn check_host_as(&mut self, record: &str, key: &str, got: &HostTensor, tol: f64) -> Result<(), ParityError> {
        let mut want = self.host(key)?.clone();
        if want.shape.is_empty() {
            want.shape = vec![1];
        }
        if got.shape != want.shape {
            return Err(self.fail(format!("`{key}`: Rust shape {:?}, reference shape {:?}", got.shape, want.shape)));
        }
        let (err, scale) = max_abs_diff(&got.to_f32(), &want.to_f32());
        let bound = tol * scale.max(1.0);
        let max_rel = if scale > 0.0 { err / scale } else { err };
        self.records.push(Record { case: self.name.clone(), name: record.to_owned(), max_abs: err, max_rel, tolerance: tol, bound, pass: err <= bound, exact: None });
        Ok(())
    }

    /// A per-step series (training losses, gradient norms) against `key`: relative error per step.
    pub fn check_relative(&mut self, key: &str, got: &[f64], tol: f64) -> Result<(), ParityError> {
        let want: Vec<f64> = self.host(key)?.to_f32().into_iter().map(f64::from).collect();
        if want.len() != got.len() {
            return Err(self.fail(format!("`{key}`: Rust has {} steps, the reference {}", got.len(), want.len())));
        }
        let (abs, rel) = series_error(got, &want);
        self.records.push(Record { case: self.name.clone(), name: key.to_owned(), max_abs: abs, max_rel: rel, tolerance: tol, bound: tol, pass: rel <= tol, exact: None });
        Ok(())
    }

    /// A training series `output.<name>` (loss, gradient norm): relative per step, arbitrated by
    /// the exact trajectory `exact.<name>` when the case has it (see [`ExactCheck`]).
    pub fn check_training_series(&mut self, name: &str, got: &[f64], tol: f64) -> Result<(), ParityError> {
        self.check_relative(&format!("output.{name}"), got, tol)?;
        self.arbitrate(name, got, tol, true)
    }

    /// A trained parameter `output.<name>` at the gradient scale, arbitrated like the series.
    pub fn check_training_tensor(&mut self, name: &str, got: &HostTensor, tol: f64) -> Result<(), ParityError> {
        self.check_host(&format!("output.{name}"), got, tol)?;
        let values: Vec<f64> = got.to_f32().into_iter().map(f64::from).collect();
        self.arbitrate(name, &values, tol, false)
    }

    /// Add the exact-trajectory check to the record just pushed for `output.<name>`.
    fn arbitrate(&mut self, name: &str, got: &[f64], tol: f64, relative: bool) -> Result<(), ParityError> {
        let exact_key = format!("exact.{name}");
        if !self.tensors.tensors.contains_key(&exact_key) {
            return Ok(());
        }
        let as_f64 = |k: &str| -> Result<Vec<f64>, ParityError> { Ok(self.host(k)?.to_f32().into_iter().map(f64::from).collect()) };
        let same_shape = |k: &str| -> Result<(), ParityError> {
            let (a, b) = (&self.host(k)?.shape, &self.host(&format!("output.{name}"))?.shape);
            if a == b { Ok(()) } else { Err(self.fail(format!("`{k}` has shape {a:?}, `output.{name}` {b:?}"))) }
        };
        same_shape(&exact_key)?;
        let (exact, reference) = (as_f64(&exact_key)?, as_f64(&format!("output.{name}"))?);
        // The record's measure: max relative error per step (series) or max abs (tensors).
        let measure = |a: &[f64], b: &[f64]| { let (abs, rel) = series_error(a, b); if relative { rel } else { abs } };
        let distance = |a: &[f64]| measure(a, &exact);
        let scale = exact.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        let bound = if relative { tol } else { tol * scale.max(1.0) };
        let mut check = ExactCheck { rust: distance(got), reference: distance(&reference), bound, control: None };
        let direct_bound = self.records.last().expect("pushed by the caller").bound;
        let control_key = format!("control.{name}");
        if self.tensors.tensors.contains_key(&control_key) {
            same_shape(&control_key)?;
            let control = as_f64(&control_key)?;
            let direct = measure(&control, &reference);
            let exact = distance(&control);
            let pass = direct <= direct_bound || ExactCheck { rust: exact, ..check }.pass();
            check.control = Some(ControlCheck { direct, exact, pass });
        }
        let record = self.records.last_mut().expect("pushed by the caller");
        record.pass |= check.pass();
        record.exact = Some(check);
        Ok(())
    }

    /// loss = sum_k sum(output_k * cotangent_k) over the outputs the case stores a cotangent for.
    pub fn cotangent_loss(&self, outputs: Vec<(&str, AnyTensor)>) -> Result<Tensor<1>, ParityError> {
        let mut total: Option<Tensor<1>> = None;
        for (name, out) in outputs {
            let key = format!("input.cotangent.{name}");
            if !self.tensors.tensors.contains_key(&key) {
                continue;
            }
            let term = match out {
                AnyTensor::D1(t) => (t * self.constant::<1>(&key)?).sum(),
                AnyTensor::D2(t) => (t * self.constant::<2>(&key)?).sum(),
                AnyTensor::D3(t) => (t * self.constant::<3>(&key)?).sum(),
                AnyTensor::D4(t) => (t * self.constant::<4>(&key)?).sum(),
            };
            total = Some(match total { Some(acc) => acc + term, None => term });
        }
        total.ok_or_else(|| self.fail("no output has a stored cotangent"))
    }

    /// Every `grad.param.*` and `grad.input.*` against burn's gradients. A parameter the loss
    /// does not reach must have an all-zero reference gradient.
    pub fn check_grads(&mut self, table: &ParamTable, grads: &Gradients, tol: f64) -> Result<(), ParityError> {
        let keys: Vec<String> = self.tensors.tensors.keys().filter(|k| k.starts_with("grad.")).cloned().collect();
        if keys.is_empty() {
            return Err(self.fail("no gradients stored"));
        }
        for key in keys {
            let leaf = if let Some(name) = key.strip_prefix("grad.param.") {
                table.params.get(name).ok_or_else(|| self.fail(format!("`{key}`: the Rust module has no parameter `{name}`")))?.clone()
            } else {
                let name = key.strip_prefix("grad.input.").ok_or_else(|| self.fail(format!("`{key}`: not grad.param. or grad.input.")))?;
                self.inputs.get(name).ok_or_else(|| self.fail(format!("`{key}`: input `{name}` was not used")))?.clone()
            };
            let got = leaf.grad(grads).unwrap_or_else(|| {
                let shape = leaf.shape();
                HostTensor::f32(shape.clone(), vec![0.0; shape.iter().product()])
            });
            self.check_host(&key, &got, tol)?;
        }
        Ok(())
    }

    /// `output.bn_after.<prefix>.<name>.running_{mean,var}`: BatchNorm statistics after the training forward.
    pub fn check_batch_norms(&mut self, prefix: &str, bns: Vec<(String, &BatchNorm2d)>) -> Result<(), ParityError> {
        for (name, bn) in bns {
            let key = format!("output.bn_after.{prefix}.{name}");
            self.check(&format!("{key}.running_mean"), bn.running_mean.value_sync(), FORWARD_TOL)?;
            self.check(&format!("{key}.running_var"), bn.running_var.value_sync(), FORWARD_TOL)?;
        }
        Ok(())
    }

    /// The training window of a whole-model case: images u8 / 255, proprio as gradient-tracking inputs.
    pub fn observation(&mut self) -> Result<Observation, ParityError> {
        Ok(Observation {
            agentview: self.constant::<5>("input.agentview_rgb_u8")? / 255.0,
            eye_in_hand: self.constant::<5>("input.eye_in_hand_rgb_u8")? / 255.0,
            joint_states: self.input::<3>("joint_states")?,
            gripper_states: self.input::<3>("gripper_states")?,
        })
    }

    /// Control step `t` of the case's eval rollout (`input.act.*`), as (B, 1, ...) tensors.
    fn act_observation(&self, t: usize) -> Result<Observation, ParityError> {
        let image = |key: &str| -> Result<Tensor<5>, ParityError> { Ok((self.constant::<5>(key)? / 255.0).narrow(1, t, 1)) };
        let proprio = |key: &str| -> Result<Tensor<3>, ParityError> { Ok(self.constant::<3>(key)?.narrow(1, t, 1)) };
        Ok(Observation {
            agentview: image("input.act.agentview_rgb_u8")?,
            eye_in_hand: image("input.act.eye_in_hand_rgb_u8")?,
            joint_states: proprio("input.act.joint_states")?,
            gripper_states: proprio("input.act.gripper_states")?,
        })
    }

    /// The case's three eval-mode control steps, checked against `output.act.<t>.{means,stds,logits}`.
    pub fn check_act_steps(&mut self, step: impl FnMut(&Observation, Tensor<2>) -> GmmParams<2, 3>) -> Result<(), ParityError> {
        self.act_steps_as("", step)
    }

    /// [`Case::check_act_steps`], each record's name followed by `suffix`.
    fn act_steps_as(&mut self, suffix: &str, mut step: impl FnMut(&Observation, Tensor<2>) -> GmmParams<2, 3>) -> Result<(), ParityError> {
        let emb = self.constant::<2>("input.act.task_emb")?;
        for t in 0..3 {
            let p = step(&self.act_observation(t)?, emb.clone());
            let key = |what: &str| format!("output.act.{t}.{what}");
            self.check_as(&format!("{}{suffix}", key("means")), &key("means"), p.means, FORWARD_TOL)?;
            self.check_as(&format!("{}{suffix}", key("stds")), &key("stds"), p.stds, FORWARD_TOL)?;
            self.check_as(&format!("{}{suffix}", key("logits")), &key("logits"), p.logits, FORWARD_TOL)?;
        }
        Ok(())
    }

    /// The three control steps again without autodiff (the device's plain form: the inference
    /// kernels rollouts use, e.g. packed-weight linears, eval BatchNorm, Winograd convolutions),
    /// on a policy that `build` makes from `state` (the weights and BatchNorm statistics the
    /// training forward left), against the same reference steps; recorded as `<key> (plain)`.
    pub fn check_act_steps_plain<P: Policy>(&mut self, state: StateDict, build: impl FnOnce(&VarBuilder) -> Result<P, ModelError>) -> Result<(), ParityError> {
        let cfg = self.config()?.clone();
        let plain = self.device.clone().inner();
        let vb = VarBuilder::load(state, &plain);
        let policy = build(&vb).map_err(|e| self.model_err(e))?;
        vb.finish().map_err(|e| self.model_err(e.into()))?;
        let mut memory = P::memory(&cfg);
        // The observations are built on the case's device: the plain one for these steps.
        let autodiff = std::mem::replace(&mut self.device, plain);
        let checked = self.act_steps_as(" (plain)", |obs, emb| policy.step_params(&mut memory, obs, emb));
        self.device = autodiff;
        checked
    }

    /// The GMM outputs and the loss of a whole-model case (a baseline's loss is its NLL).
    pub fn check_head(&mut self, head: &GmmParams<3, 4>, nll: Tensor<1>, loss: Tensor<1>) -> Result<(), ParityError> {
        self.check("output.hook.policy_head", head.means.clone(), FORWARD_TOL)?;
        self.check("output.means", head.means.clone(), FORWARD_TOL)?;
        self.check("output.stds", head.stds.clone(), FORWARD_TOL)?;
        self.check("output.logits", head.logits.clone(), FORWARD_TOL)?;
        self.check("output.nll", nll, FORWARD_TOL)?;
        self.check("output.loss", loss, FORWARD_TOL)
    }

    /// `output.*`, `grad.*`, `exact.*` and `control.*` tensors of the case no comparison covered (must be none).
    pub fn unchecked(&self) -> Vec<String> {
        let checked: BTreeSet<&str> = self.records.iter().map(|r| r.name.as_str()).collect();
        let mut arbitrated: BTreeSet<String> = BTreeSet::new();
        for r in &self.records {
            if let Some(e) = r.exact {
                arbitrated.insert(r.name.replacen("output.", "exact.", 1));
                if e.control.is_some() {
                    arbitrated.insert(r.name.replacen("output.", "control.", 1));
                }
            }
        }
        self.tensors.tensors.keys()
            .filter(|k| if k.starts_with("exact.") || k.starts_with("control.") { !arbitrated.contains(k.as_str()) } else {
                (k.starts_with("output.") || k.starts_with("grad.")) && !checked.contains(k.as_str())
            })
            .cloned()
            .collect()
    }

    pub fn failures(&self) -> Vec<&Record> {
        self.records.iter().filter(|r| !r.pass).collect()
    }
}

/// (max |got - want|, max |got - want| / |want|) over the steps of a series.
pub fn series_error(got: &[f64], want: &[f64]) -> (f64, f64) {
    got.iter().zip(want).fold((0.0f64, 0.0f64), |(abs, rel), (&g, &w)| {
        let e = distance(g, w);
        (abs.max(e), rel.max(e / w.abs().max(1e-12)))
    })
}

/// |x - y|; a NaN against a number (or infinities apart) is infinitely far, so that it fails
/// every bound (`f64::max` would drop a NaN error), and equal values, NaN with NaN included, are 0.
pub fn distance(x: f64, y: f64) -> f64 {
    if x == y || (x.is_nan() && y.is_nan()) {
        return 0.0;
    }
    let d = (x - y).abs();
    if d.is_nan() { f64::INFINITY } else { d }
}

/// (max |a - b|, max |b|), [`distance`] per element.
pub fn max_abs_diff(a: &[f32], b: &[f32]) -> (f64, f64) {
    let err = a.iter().zip(b).map(|(x, y)| distance(*x as f64, *y as f64)).fold(0.0, f64::max);
    let scale = b.iter().map(|y| (*y as f64).abs()).fold(0.0, f64::max);
    (err, scale)
}

/// `kind` and fixed fields of a golden case, from its name (golden.py's case list).
pub fn golden_params(name: &str) -> serde_json::Value {
    use serde_json::json;
    let form = |rest: &str| rest.split('_').next().unwrap_or_default().to_owned();
    if let Some(rest) = name.strip_prefix("self_attention_") {
        json!({"kind": "self_attention", "form": rest})
    } else if let Some(rest) = name.strip_prefix("prompt_attention_") {
        json!({"kind": "prompt_attention", "form": form(rest), "mask": rest.rsplit('_').next().unwrap_or_default()})
    } else if let Some(rest) = name.strip_prefix("ff_mode_approx_") {
        json!({"kind": "ff_mode_approx", "form": rest})
    } else if let Some(rest) = name.strip_prefix("delta_w_") {
        json!({"kind": "delta_w", "form": rest})
    } else if name == "spatial_softmax" {
        json!({"kind": "spatial_softmax", "channels": 6, "height": 4, "width": 5, "num_kp": 3})
    } else if name.starts_with("train_") {
        json!({"kind": "train"})
    } else if name.starts_with("speci_") || ["resnet_t", "resnet_rnn", "vit_t"].contains(&name) {
        json!({"kind": "model", "tasks_expanded": 0})
    } else {
        json!({"kind": name})
    }
}

/// Run the Rust side of `case` (by `params.kind`) and record every comparison. Errors only when
/// the case cannot be compared (missing tensor, shape mismatch, unloadable parameters, a tensor
/// left uncompared); out-of-tolerance values are records with `pass = false`.
pub fn run(case: &mut Case) -> Result<(), ParityError> {
    let kind = case.param_str("kind")?.to_owned();
    match kind.as_str() {
        "temporal" => temporal(case),
        "self_attention" => self_attention(case),
        "prompt_attention" => prompt_attention(case),
        "ff_mode_approx" => ff_mode_approx(case),
        "ff_plain" => ff_plain(case),
        "delta_w" => delta_w(case),
        "gram_schmidt" => gram_schmidt_case(case),
        "select_top_c" => select_top_c_case(case),
        "ortho_penalty" => ortho_penalty_case(case),
        "gmm_head" => gmm_head(case),
        "spatial_softmax" => spatial_softmax(case),
        "resnet_encoder" => resnet_encoder(case),
        "model" => match case.config()?.policy.as_str() {
            "speci" => speci_model(case),
            "resnet_t" => resnet_t(case),
            "resnet_rnn" => resnet_rnn(case),
            "vit_t" => vit_t(case),
            other => Err(case.fail(format!("config.policy: unknown policy `{other}`"))),
        },
        "train" => train(case),
        other => Err(case.fail(format!("parameter `kind`: unknown case kind `{other}`"))),
    }?;
    let unchecked = case.unchecked();
    if !unchecked.is_empty() {
        return Err(case.fail(format!("tensors never compared: {unchecked:?}")));
    }
    Ok(())
}

// -------------------------------------------------------------------------------------------
// modules
// -------------------------------------------------------------------------------------------

fn dims(cfg: &ResolvedConfig) -> AttentionDims {
    let s = &cfg.size;
    AttentionDims { dim: s.embed_size, heads: s.num_heads, head_size: s.head_output_size, dropout: s.dropout }
}

/// The mode approximation of an attention case: `ma.*` in its state dict, none for form `none`.
fn mode_approx(case: &Case, cfg: &ResolvedConfig, vb: &VarBuilder) -> Result<Option<ModeApprox>, ParityError> {
    Ok((case.param_str("form")? != "none").then(|| ModeApprox::new(&vb.pp("ma"), cfg)))
}

fn prompt_mask_kind(case: &Case) -> Result<PromptMask, ParityError> {
    match case.param_str("mask")? {
        "aligned" => Ok(PromptMask::Aligned),
        "misaligned" => Ok(PromptMask::Misaligned),
        other => Err(case.fail(format!("parameter `mask`: expected aligned or misaligned, got `{other}`"))),
    }
}

/// Differentiate sum(y * cotangent) and compare `output.y` and every gradient.
fn check_y<const D: usize>(case: &mut Case, table: &ParamTable, y: Tensor<D>) -> Result<(), ParityError>
where
    Tensor<D>: IntoAny,
{
    case.check("output.y", y.clone(), FORWARD_TOL)?;
    let grads = case.cotangent_loss(vec![("y", y.into_any())])?.backward();
    case.check_grads(table, &grads, GRAD_TOL)
}

fn temporal(case: &mut Case) -> Result<(), ParityError> {
    let cfg = case.config()?.clone();
    let (t, e, m) = (cfg.size.seq_len, cfg.size.embed_size, TOKENS_PER_STEP);
    let pe = position_encoding(&inv_freq(e, 10.0), t, &case.device);
    case.check("output.position_encoding", pe, FORWARD_TOL)?;
    let bad = |e: String| ParityError::Case { case: case.name.clone(), message: e };
    let masks = [
        ("output.block_causal_mask", block_causal_mask(t, m)),
        ("output.prompt_mask_misaligned", prompt_mask(t, m, t * m, PromptMask::Misaligned).map_err(|e| bad(e.to_string()))?),
        ("output.prompt_mask_aligned", prompt_mask(t, m, t * m, PromptMask::Aligned).map_err(|e| bad(e.to_string()))?),
        ("output.prompt_mask_pooled", prompt_mask(t, m, 1, PromptMask::Aligned).map_err(|e| bad(e.to_string()))?),
    ];
    for (key, mask) in masks {
        let got = HostTensor::f32(vec![mask.rows, mask.cols], mask.allowed.iter().map(|&a| a as u8 as f32).collect());
        case.check_host(key, &got, 0.0)?; // masks are exact
    }
    Ok(())
}

fn self_attention(case: &mut Case) -> Result<(), ParityError> {
    let cfg = case.config()?.clone();
    let vb = case.var_builder();
    let ma = mode_approx(case, &cfg, &vb)?;
    let block = SelfAttention::new(&vb.pp("block"), dims(&cfg), ma.as_ref());
    let table = case.finish_builder(vb)?;
    let x = case.input::<3>("x")?;
    let mask = block_causal_mask(cfg.size.seq_len, TOKENS_PER_STEP).to_tensor(&case.device);
    let y = block.forward(x, Some(&mask), ma.as_ref(), true);
    check_y(case, &table, y)
}

fn prompt_attention(case: &mut Case) -> Result<(), ParityError> {
    let cfg = case.config()?.clone();
    let kind = prompt_mask_kind(case)?;
    let vb = case.var_builder();
    let ma = mode_approx(case, &cfg, &vb)?;
    let block = PromptAttention::new(&vb.pp("block"), dims(&cfg), ma.as_ref());
    let table = case.finish_builder(vb)?;
    let (x, pk, pv) = (case.input::<3>("x")?, case.input::<4>("pk")?, case.input::<4>("pv")?);
    let n = cfg.size.seq_len * TOKENS_PER_STEP;
    let mask = prompt_mask(cfg.size.seq_len, TOKENS_PER_STEP, n, kind).map_err(|e| case.fail(e.to_string()))?.to_tensor(&case.device);
    let y = block.forward(x, Some(&mask), ma.as_ref(), Some((pk, pv)), true);
    check_y(case, &table, y)
}

fn ff_mode_approx(case: &mut Case) -> Result<(), ParityError> {
    let cfg = case.config()?.clone();
    let vb = case.var_builder();
    let ma = ModeApprox::new(&vb.pp("ma"), &cfg);
    let e = cfg.size.embed_size;
    let block = ModeApproxFeedForward::new(&vb.pp("block"), e, 4 * e, cfg.size.dropout, cfg.switches.cp_mlp_dropout, &ma)
        .map_err(|e| case.fail(e.to_string()))?;
    let table = case.finish_builder(vb)?;
    let y = block.forward(case.input::<3>("x")?, &ma, true);
    check_y(case, &table, y)
}

fn ff_plain(case: &mut Case) -> Result<(), ParityError> {
    let cfg = case.config()?.clone();
    let vb = case.var_builder();
    let block = FeedForward::new(&vb, cfg.size.embed_size, cfg.size.mlp_hidden_size, cfg.size.dropout);
    let table = case.finish_builder(vb)?;
    let y = block.forward(case.input::<3>("x")?, true);
    check_y(case, &table, y)
}

fn delta_w(case: &mut Case) -> Result<(), ParityError> {
    let cfg = case.config()?.clone();
    let vb = case.var_builder();
    let ma = ModeApprox::new(&vb.pp("ma"), &cfg);
    let block = SelfAttention::new(&vb.pp("block"), dims(&cfg), Some(&ma));
    case.finish_builder(vb)?;
    let factor = block.cp_attention.as_ref().ok_or_else(|| case.fail("the attention block has no CP_attention factor"))?;
    let delta = ma.reconstruct_delta(factor);
    case.check("output.delta_w", delta, FORWARD_TOL)
}

fn gram_schmidt_case(case: &mut Case) -> Result<(), ParityError> {
    let (start, end) = (case.param_usize("start")?, case.param_usize("end")?);
    let rows = case.host("input.rows")?.clone();
    let draws = case.host("input.draws")?.to_f32();
    let cols = *rows.shape.get(1).ok_or_else(|| case.fail("input.rows: expected rank 2"))?;
    let mut next = draws.chunks_exact(cols).map(|c| c.to_vec());
    let mut wrong_width = false;
    let out = gram_schmidt(&rows.to_f32(), cols, start, end, |d| {
        wrong_width |= d != cols;
        next.next().unwrap_or_else(|| vec![0.0; d])
    })
    .map_err(|e| case.fail(e.to_string()))?;
    let unused = next.count();
    if wrong_width || unused != 0 {
        return Err(case.fail(format!("Rust used a different number of draws than the reference ({unused} left over)")));
    }
    case.check_host("output.rows", &HostTensor::f32(rows.shape.clone(), out), FORWARD_TOL)
}

fn select_top_c_case(case: &mut Case) -> Result<(), ParityError> {
    let top_c = case.param_usize("top_c")?;
    let (q, k, a) = (case.input::<3>("query")?, case.input::<2>("keys")?, case.input::<2>("attn")?);
    let alpha = select_top_c(q, k, a, top_c);
    case.check("output.alpha", alpha.clone(), FORWARD_TOL)?;
    let grads = case.cotangent_loss(vec![("alpha", alpha.into_any())])?.backward();
    case.check_grads(&ParamTable::default(), &grads, GRAD_TOL)
}

fn ortho_penalty_case(case: &mut Case) -> Result<(), ParityError> {
    let p = ortho_penalty(case.input::<2>("x")?);
    case.check("output.penalty", p.clone(), FORWARD_TOL)?;
    let grads = case.cotangent_loss(vec![("penalty", p.into_any())])?.backward();
    case.check_grads(&ParamTable::default(), &grads, GRAD_TOL)
}

fn gmm_head(case: &mut Case) -> Result<(), ParityError> {
    let cfg = case.config()?.clone();
    let s = &cfg.size;
    let vb = case.var_builder();
    let head = GmmHead::new(&vb, s.embed_size, 7, s.gmm_hidden, s.gmm_layers, s.gmm_modes, s.gmm_min_std);
    let table = case.finish_builder(vb)?;
    let (x, action) = (case.input::<3>("x")?, case.input::<3>("action")?);
    let p = head.forward(x);
    let log_prob = gmm_log_prob(&p, action.clone());
    let nll = gmm_nll(&p, action);
    case.check("output.means", p.means.clone(), FORWARD_TOL)?;
    case.check("output.stds", p.stds.clone(), FORWARD_TOL)?;
    case.check("output.logits", p.logits.clone(), FORWARD_TOL)?;
    case.check("output.log_prob", log_prob.clone(), FORWARD_TOL)?;
    case.check("output.nll", nll.clone(), FORWARD_TOL)?;
    let outputs = vec![("means", p.means.into_any()), ("stds", p.stds.into_any()), ("logits", p.logits.into_any()),
        ("log_prob", log_prob.into_any()), ("nll", nll.into_any())];
    let grads = case.cotangent_loss(outputs)?.backward();
    case.check_grads(&table, &grads, GRAD_TOL)
}

fn spatial_softmax(case: &mut Case) -> Result<(), ParityError> {
    let (c, h, w, k) = (case.param_usize("channels")?, case.param_usize("height")?, case.param_usize("width")?, case.param_usize("num_kp")?);
    let vb = case.var_builder();
    let ss = SpatialSoftmax::new(&vb, c, h, w, k);
    let table = case.finish_builder(vb)?;
    // The coordinate grids Rust computes equal the reference's buffers.
    let (px, py) = crate::model::layers::resnet::spatial_grid(h, w);
    case.check_host("param.pos_x", &HostTensor::f32(vec![1, h * w], px), FORWARD_TOL)?;
    case.check_host("param.pos_y", &HostTensor::f32(vec![1, h * w], py), FORWARD_TOL)?;
    let y = ss.forward(case.input::<4>("x")?);
    check_y(case, &table, y)
}

fn resnet_encoder(case: &mut Case) -> Result<(), ParityError> {
    let cfg = case.config()?.clone();
    let s = &cfg.size;
    let vb = case.var_builder();
    let enc = ResnetEncoder::new(&vb, s.image_size, s.resnet_width, s.text_dim, s.embed_size);
    let table = case.finish_builder(vb)?;
    let (x, lang) = (case.input::<4>("x")?, case.input::<2>("lang")?);
    let y: Tensor<2> = enc.forward(x, lang, true);
    check_y(case, &table, y)
}

// -------------------------------------------------------------------------------------------
// whole policies
// -------------------------------------------------------------------------------------------

fn speci_model(case: &mut Case) -> Result<(), ParityError> {
    let cfg = case.config()?.clone();
    let tasks = case.param_usize("tasks_expanded")?;
    let vb = case.var_builder();
    let mut policy = SpeciPolicy::new(&vb, &cfg).map_err(|e| case.model_err(e))?;
    let table = case.finish_builder(vb)?;
    policy.set_task(tasks).map_err(|e| case.model_err(e))?;

    let obs = case.observation()?;
    let task_emb = case.input::<2>("task_emb")?;
    let out = policy.forward(&obs, task_emb, true);
    let (loss, nll) = policy.loss(&out, case.constant::<3>("input.actions")?);

    case.check("output.hook.encoders.0", out.encoded.cameras[0].clone(), FORWARD_TOL)?;
    case.check("output.hook.encoders.1", out.encoded.cameras[1].clone(), FORWARD_TOL)?;
    case.check("output.hook.language_encoder", out.encoded.language.clone(), FORWARD_TOL)?;
    case.check("output.hook.extra_encoder", out.encoded.extra.clone(), FORWARD_TOL)?;
    let first_hook = if cfg.ablation.hier { "output.hook.temporal_transformer_skill" } else { "output.hook.temporal_transformer" };
    case.check(first_hook, out.first.clone(), FORWARD_TOL)?;
    if let Some(action) = &out.action {
        case.check("output.hook.temporal_transformer_action", action.clone(), FORWARD_TOL)?;
    }
    for (i, alpha) in out.alphas.iter().enumerate() {
        case.check(&format!("output.alpha.{i}"), alpha.clone(), FORWARD_TOL)?;
    }
    case.check("output.prompt_loss", out.prompt_loss.clone(), FORWARD_TOL)?;
    case.check_head(&out.head, nll, loss.clone())?;
    case.check_grads(&table, &loss.backward(), GRAD_TOL)?;
    // The training forward updated BatchNorm's running statistics (momentum 0.1, unbiased variance).
    for (i, enc) in policy.perception.encoders.iter().enumerate() {
        case.check_batch_norms(&format!("encoders.{i}"), enc.batch_norms())?;
    }
    let mut queue = LatentQueue::new(cfg.size.seq_len, cfg.switches.queue_padding);
    case.check_act_steps(|obs, emb| policy.step(&mut queue, obs, emb))?;
    case.check_act_steps_plain(table.export(&policy), |vb| {
        let mut plain = SpeciPolicy::new(vb, &cfg)?;
        plain.set_task(tasks)?;
        Ok(plain)
    })
}

/// The baselines have no auxiliary loss: the reference stores a zero prompt loss.
fn no_aux_loss(case: &mut Case) -> Result<(), ParityError> {
    case.check_host("output.prompt_loss", &HostTensor::f32(vec![1], vec![0.0]), 0.0)
}

fn resnet_t(case: &mut Case) -> Result<(), ParityError> {
    let cfg = case.config()?.clone();
    let vb = case.var_builder();
    let policy = ResnetTPolicy::new(&vb, &cfg).map_err(|e| case.model_err(e))?;
    let table = case.finish_builder(vb)?;
    let obs = case.observation()?;
    let out = policy.forward(&obs, case.input::<2>("task_emb")?, true);
    let loss = policy.loss(&out, case.constant::<3>("input.actions")?);
    case.check("output.hook.encoders.0", out.encoded.cameras[0].clone(), FORWARD_TOL)?;
    case.check("output.hook.encoders.1", out.encoded.cameras[1].clone(), FORWARD_TOL)?;
    case.check("output.hook.language_encoder", out.encoded.language.clone(), FORWARD_TOL)?;
    case.check("output.hook.extra_encoder", out.encoded.extra.clone(), FORWARD_TOL)?;
    case.check("output.hook.temporal_transformer", out.decoded.clone(), FORWARD_TOL)?;
    case.check_head(&out.head, loss.clone(), loss.clone())?;
    no_aux_loss(case)?;
    case.check_grads(&table, &loss.backward(), GRAD_TOL)?;
    for (i, enc) in policy.perception.encoders.iter().enumerate() {
        case.check_batch_norms(&format!("encoders.{i}"), enc.batch_norms())?;
    }
    let mut queue = ResnetTPolicy::queue(&cfg);
    case.check_act_steps(|obs, emb| policy.step(&mut queue, obs, emb))?;
    case.check_act_steps_plain(table.export(&policy), |vb| ResnetTPolicy::new(vb, &cfg))
}

fn resnet_rnn(case: &mut Case) -> Result<(), ParityError> {
    let cfg = case.config()?.clone();
    let vb = case.var_builder();
    let policy = ResnetRnnPolicy::new(&vb, &cfg);
    let table = case.finish_builder(vb)?;
    let obs = case.observation()?;
    let out = policy.forward(&obs, case.input::<2>("task_emb")?, true);
    let loss = policy.loss(&out, case.constant::<3>("input.actions")?);
    case.check("output.hook.encoders.0", out.cameras[0].clone(), FORWARD_TOL)?;
    case.check("output.hook.encoders.1", out.cameras[1].clone(), FORWARD_TOL)?;
    case.check("output.hook.language_encoder", out.language.clone(), FORWARD_TOL)?;
    case.check("output.hook.rnn", out.rnn.clone(), FORWARD_TOL)?;
    case.check_head(&out.head, loss.clone(), loss.clone())?;
    no_aux_loss(case)?;
    case.check_grads(&table, &loss.backward(), GRAD_TOL)?;
    for (i, enc) in policy.encoders.iter().enumerate() {
        case.check_batch_norms(&format!("encoders.{i}"), enc.batch_norms())?;
    }
    let mut state = None;
    case.check_act_steps(|obs, emb| policy.step(&mut state, obs, emb))?;
    case.check_act_steps_plain(table.export(&policy), |vb| Ok(ResnetRnnPolicy::new(vb, &cfg)))
}

fn vit_t(case: &mut Case) -> Result<(), ParityError> {
    let cfg = case.config()?.clone();
    let vb = case.var_builder();
    let policy = VitTPolicy::new(&vb, &cfg).map_err(|e| case.model_err(e))?;
    let table = case.finish_builder(vb)?;
    let obs = case.observation()?;
    let out = policy.forward(&obs, case.input::<2>("task_emb")?, true);
    let loss = policy.loss(&out, case.constant::<3>("input.actions")?);
    case.check("output.hook.encoders.0", out.patches[0].clone(), FORWARD_TOL)?;
    case.check("output.hook.encoders.1", out.patches[1].clone(), FORWARD_TOL)?;
    case.check("output.hook.spatial_transformer", out.spatial.clone(), FORWARD_TOL)?;
    case.check("output.hook.extra_encoder", out.extra.clone(), FORWARD_TOL)?;
    case.check("output.hook.temporal_transformer", out.temporal.clone(), FORWARD_TOL)?;
    case.check_head(&out.head, loss.clone(), loss.clone())?;
    no_aux_loss(case)?;
    case.check_grads(&table, &loss.backward(), GRAD_TOL)?;
    for (i, enc) in policy.encoders.iter().enumerate() {
        case.check_batch_norms(&format!("encoders.{i}"), vec![("conv.1".to_owned(), &enc.conv_bn), ("bn".to_owned(), &enc.bn)])?;
    }
    let mut queue = VitTPolicy::queue(&cfg);
    case.check_act_steps(|obs, emb| policy.step(&mut queue, obs, emb))?;
    case.check_act_steps_plain(table.export(&policy), |vb| VitTPolicy::new(vb, &cfg))
}

// -------------------------------------------------------------------------------------------
// training
// -------------------------------------------------------------------------------------------

/// Training batch `i` of a training case (`input.batch<i>.*`): observation, task embedding, actions.
pub fn training_batch(case: &Case, i: usize) -> Result<(Observation, Tensor<2>, Tensor<3>), ParityError> {
    let key = |k: &str| format!("input.batch{i}.{k}");
    let obs = Observation {
        agentview: case.constant::<5>(&key("agentview_rgb_u8"))? / 255.0,
        eye_in_hand: case.constant::<5>(&key("eye_in_hand_rgb_u8"))? / 255.0,
        joint_states: case.constant::<3>(&key("joint_states"))?,
        gripper_states: case.constant::<3>(&key("gripper_states"))?,
    };
    Ok((obs, case.constant::<2>(&key("task_emb"))?, case.constant::<3>(&key("actions"))?))
}

/// `steps` AdamW steps (the reference's settings at `lr`) of the whole SPECI from the case's
/// `param.*`, alternating `input.batch0` / `input.batch1`: per-step loss and pre-clipping
/// gradient norm (relative), then the tracked parameters `output.final.*` (gradient bound:
/// each step moves a parameter by an Adam-normalised function of its gradient).
fn train(case: &mut Case) -> Result<(), ParityError> {
    let cfg = case.config()?.clone();
    let tasks = case.param_usize("tasks_expanded")?;
    let steps = case.param_usize("steps")?;
    let lr = case.params["lr"].as_f64().ok_or_else(|| case.fail("parameter `lr`: expected a number"))?;
    let vb = case.var_builder();
    let mut policy = SpeciPolicy::new(&vb, &cfg).map_err(|e| case.model_err(e))?;
    let table = case.finish_builder(vb)?;
    policy.set_task(tasks).map_err(|e| case.model_err(e))?;

    let frozen = slot_window(cfg.switches.prompt_task_count, tasks, cfg.size.skills_per_task, true).frozen;
    let mut membership = Membership::for_codebook(&table, cfg.switches.optimize_prompts, frozen);
    if cfg.switches.ma_task_specific {
        membership = membership.with_task_factors(&table, tasks);
    }
    let mut opt = AdamW::new(AdamWConfig { lr, ..AdamWConfig::default() }, membership);
    let batches = [training_batch(case, 0)?, training_batch(case, 1)?];
    let (mut losses, mut norms) = (Vec::new(), Vec::new());
    for step in 0..steps {
        let (obs, emb, actions) = &batches[step % 2];
        let out = policy.forward(obs, emb.clone(), true);
        let (loss, _) = policy.loss(&out, actions.clone());
        losses.push(loss.clone().into_scalar::<f32>() as f64);
        let grads = loss.backward();
        let (next, norm) = opt.step(policy, &grads);
        policy = next;
        norms.push(norm);
    }
    case.check_training_series("losses", &losses, TRAIN_REL_TOL)?;
    case.check_training_series("grad_norms", &norms, TRAIN_REL_TOL)?;
    let by_name = named_values(&policy, &table);
    let finals: Vec<String> = case.tensors.tensors.keys().filter_map(|k| k.strip_prefix("output.final.").map(str::to_owned)).collect();
    for key in finals {
        let got = by_name.get(&key).ok_or_else(|| case.fail(format!("no parameter `{key}`")))?.clone();
        case.check_training_tensor(&format!("final.{key}"), &got, GRAD_TOL)?;
    }
    Ok(())
}

/// Current parameter values of `module` by state-dict name (ids recorded when it was built).
pub fn named_values<M: burn::module::Module>(module: &M, table: &ParamTable) -> HashMap<String, HostTensor> {
    struct Named<'a> {
        table: &'a ParamTable,
        out: HashMap<String, HostTensor>,
    }
    impl burn::module::ModuleVisitor for Named<'_> {
        fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<Tensor<D>>) {
            if let Some(name) = self.table.names.get(&param.id) {
                let t = param.val();
                self.out.insert(name.clone(), HostTensor::f32(t.dims().to_vec(), to_vec_f32(&t)));
            }
        }
    }
    let mut v = Named { table, out: HashMap::new() };
    module.visit(&mut v);
    v.out
}

/// A policy's initial state dict drawn by Rust from `seed` (SPECI: codebook expanded for task
/// 0), for live cases where the reference loads Rust's weights.
pub fn rust_init_state(cfg: &ResolvedConfig, seed: u64) -> Result<StateDict, ModelError> {
    let device = device();
    if cfg.policy == "speci" {
        let (policy, table) = SpeciPolicy::init(cfg, seed, &device)?;
        return Ok(table.export(&policy));
    }
    crate::model::state::with_seed(&device, seed, || {
        let vb = VarBuilder::init(seed, &device);
        Ok(match cfg.policy.as_str() {
            "resnet_t" => {
                let p = ResnetTPolicy::new(&vb, cfg)?;
                vb.finish()?.export(&p)
            }
            "resnet_rnn" => {
                let p = ResnetRnnPolicy::new(&vb, cfg);
                vb.finish()?.export(&p)
            }
            "vit_t" => {
                let p = VitTPolicy::new(&vb, cfg)?;
                vb.finish()?.export(&p)
            }
            other => return Err(ModelError::Invalid { what: "config.policy".into(), message: format!("unknown policy `{other}`") }),
        })
    })
}

// -------------------------------------------------------------------------------------------
// tables
// -------------------------------------------------------------------------------------------

/// One row of the per-layer table: the records of one case whose keys share a layer.
#[derive(Debug, Clone)]
pub struct LayerRow {
    pub case: String,
    pub layer: String,
    pub tensors: usize,
    pub max_abs: f64,
    pub max_rel: f64,
    pub tolerance: f64,
    pub pass: bool,
    /// Some record passed through the exact (float64) trajectory, not the direct comparison.
    pub by_exact: bool,
}

impl LayerRow {
    /// `yes`, `yes (f64)` (passed through the exact trajectory) or `NO`.
    pub fn verdict(&self) -> &'static str {
        match (self.pass, self.by_exact) {
            (true, false) => "yes",
            (true, true) => "yes (f64)",
            (false, _) => "NO",
        }
    }
}

/// The layer a record belongs to: its kind (forward, grad, grad input, bn stats, act step,
/// trained param, weights) and module path up to `depth` components, a parameter's own name
/// dropped (`grad temporal_transformer_skill.layers.0`).
pub fn layer_of(name: &str, depth: usize) -> String {
    let (group, path) = if let Some(p) = name.strip_prefix("grad.param.") {
        ("grad", p)
    } else if let Some(p) = name.strip_prefix("grad.input.") {
        ("grad input", p)
    } else if let Some(p) = name.strip_prefix("output.bn_after.") {
        ("bn stats", p)
    } else if let Some(p) = name.strip_prefix("output.act.") {
        ("act step", p)
    } else if let Some(p) = name.strip_prefix("output.hook.") {
        ("forward", p)
    } else if let Some(p) = name.strip_prefix("output.final.") {
        ("trained param", p)
    } else if let Some(p) = name.strip_prefix("output.") {
        ("forward", p)
    } else if let Some(p) = name.strip_prefix("param.") {
        ("weights", p)
    } else {
        ("other", name)
    };
    let parts: Vec<&str> = path.split('.').collect();
    let keep = if ["grad", "bn stats", "trained param", "weights"].contains(&group) { parts.len().saturating_sub(1).clamp(1, depth) } else { parts.len().min(depth) };
    format!("{group} {}", parts[..keep.max(1)].join("."))
}

/// Group records by (case, layer), in first-seen order.
pub fn layer_rows(records: &[Record], depth: usize) -> Vec<LayerRow> {
    let mut rows: Vec<LayerRow> = Vec::new();
    let mut index: HashMap<(String, String, u64), usize> = HashMap::new();
    for r in records {
        let layer = layer_of(&r.name, depth);
        let key = (r.case.clone(), layer.clone(), r.tolerance.to_bits());
        match index.get(&key) {
            Some(&i) => {
                let row = &mut rows[i];
                row.tensors += 1;
                row.max_abs = row.max_abs.max(r.max_abs);
                row.max_rel = row.max_rel.max(r.max_rel);
                row.pass &= r.pass;
                row.by_exact |= r.decided_by_exact();
            }
            None => {
                index.insert(key, rows.len());
                rows.push(LayerRow { case: r.case.clone(), layer, tensors: 1, max_abs: r.max_abs, max_rel: r.max_rel, tolerance: r.tolerance,
                    pass: r.pass, by_exact: r.decided_by_exact() });
            }
        }
    }
    rows
}

/// A Markdown table of `rows`.
pub fn markdown_table(rows: &[LayerRow]) -> String {
    let mut out = String::from("| case | layer | tensors | max abs | max rel | tolerance | pass |\n|---|---|---:|---:|---:|---:|:---:|\n");
    for r in rows {
        out.push_str(&format!("| {} | {} | {} | {:.2e} | {:.2e} | {:.0e} | {} |\n", r.case, r.layer, r.tensors, r.max_abs, r.max_rel,
            r.tolerance, if r.pass { r.verdict() } else { "**NO**" }));
    }
    out
}

/// The training records against the exact trajectory: one row per series or trained parameter
/// (with the control's columns when the records have one).
pub fn exact_table(records: &[Record]) -> String {
    let with_control = records.iter().any(|r| r.exact.is_some_and(|e| e.control.is_some()));
    let mut out = String::from("| case | output | rust vs torch | rust vs f64 | torch vs f64 | bound | pass | decided by |");
    out.push_str(if with_control { " control vs torch | control vs f64 | control pass |\n" } else { "\n" });
    out.push_str("|---|---|---:|---:|---:|---:|:---:|---|");
    out.push_str(if with_control { "---:|---:|:---:|\n" } else { "\n" });
    for r in records {
        let Some(e) = r.exact else { continue };
        let direct = if r.is_series() { r.max_rel } else { r.max_abs };
        let by = if r.decided_by_exact() { "f64" } else if r.pass { "torch" } else { "-" };
        out.push_str(&format!("| {} | {} | {direct:.2e} | {:.2e} | {:.2e} | {:.0e} | {} | {by} |",
            r.case, r.name.trim_start_matches("output."), e.rust, e.reference, e.bound, if r.pass { "yes" } else { "**NO**" }));
        match (with_control, e.control) {
            (true, Some(c)) => out.push_str(&format!(" {:.2e} | {:.2e} | {} |\n", c.direct, c.exact, if c.pass { "yes" } else { "no" })),
            (true, None) => out.push_str(" - | - | - |\n"),
            (false, _) => out.push('\n'),
        }
    }
    out
}

/// The report section on the training cases' exact trajectory (empty when no record has one).
fn exact_section(records: &[Record]) -> String {
    if records.iter().all(|r| r.exact.is_none()) {
        return String::new();
    }
    let arbitrated = records.iter().filter(|r| r.decided_by_exact()).count();
    format!("\n## Training against the exact trajectory\n\nThe reference also runs each training case's 20 steps in \
        float64 from the same start (`exact.*`, reference_py/speci_ref/golden.py `_exact_run`). A training record passes \
        when Rust is within tolerance of PyTorch's f32 run (`decided by` torch) or, failing that, when Rust is within \
        the bound of the float64 run or no further from it than PyTorch's f32 run is (`decided by` f64): 20 Adam steps \
        amplify f32 rounding wherever a gradient element is mostly cancellation (Adam divides by sqrt(v)), and at some \
        seeds PyTorch's own f32 run is 1e-4..1e-3 away from the float64 one. Distances in each record's measure \
        (series: max relative error per step; trained parameters: max abs, bound tolerance x max(1, max |f64|)). \
        {arbitrated} record(s) decided by f64.\n\n{}", exact_table(records))
}

// -------------------------------------------------------------------------------------------
// live cases (feature `python`)
// -------------------------------------------------------------------------------------------

#[cfg(feature = "python")]
static LIVE: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Build the reference case `args` (see `reference_py/speci_ref/live.py`) in the embedded
/// interpreter, handing it `tensors` (e.g. `param.*` Rust initialised), and wrap it as a [`Case`].
#[cfg(feature = "python")]
pub fn live_case(name: &str, args: &serde_json::Value, tensors: &StateDict) -> Result<Case, ParityError> {
    let fail = |message: String| ParityError::Case { case: name.to_owned(), message };
    // One case at a time: the reference seeds torch's global RNG and sets its thread count, and
    // torch releases the GIL inside ops, so two threads building cases would interleave draws.
    let _guard = LIVE.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    let (tensors, meta) = crate::python::with_python(|py| crate::python::call_json(py, "speci_ref.live", "case", args, tensors))
        .map_err(|e| fail(e.to_string()))?;
    let config = match &meta["config"] {
        serde_json::Value::Null => None,
        cfg => Some(serde_json::from_value(cfg.clone()).map_err(|e| fail(format!("reference config: {e}")))?),
    };
    let mut params = meta["args"].clone();
    for field in ["tasks_expanded", "steps", "lr"] {
        if !meta[field].is_null() {
            params[field] = meta[field].clone();
        }
    }
    Ok(Case::new(name, tensors, config, params))
}

/// A live whole-policy case whose weights Rust draws (`rust_init_state`) and the reference loads
/// strictly: besides the usual comparisons, the state dict must come back bit for bit.
#[cfg(feature = "python")]
pub fn live_rust_init_case(name: &str, args: &serde_json::Value) -> Result<Case, ParityError> {
    let fail = |message: String| ParityError::Case { case: name.to_owned(), message };
    let cfg_json = crate::python::with_python(|py| {
        let live = crate::python::import(py, "speci_ref.live")?;
        let json = crate::python::import(py, "json")?;
        let to_py = || -> pyo3::PyResult<String> {
            use pyo3::types::PyAnyMethods;
            let py_args = json.call_method1("loads", (args.to_string(),))?;
            let cfg = live.call_method1("config", (py_args,))?.call_method0("to_json")?;
            cfg.extract()
        };
        to_py().map_err(|e| crate::python::PythonError::from_py(py, "speci_ref.live.config", e))
    })
    .map_err(|e| fail(e.to_string()))?;
    let cfg: ResolvedConfig = serde_json::from_str(&cfg_json).map_err(|e| fail(format!("reference config: {e}")))?;
    let seed = args["seed"].as_u64().ok_or_else(|| fail("args.seed: expected an integer".into()))?;
    let state = rust_init_state(&cfg, seed).map_err(|source| ParityError::Model { case: name.to_owned(), source })?;
    let mut sent = StateDict::default();
    for (k, v) in &state.tensors {
        sent.tensors.insert(format!("param.{k}"), v.clone());
    }
    let mut case = live_case(name, args, &sent)?;
    for (key, value) in &sent.tensors {
        if !matches!(value.data, crate::model::state::HostData::F32(_)) {
            continue; // bookkeeping counters: torch keeps its own
        }
        case.check_host(key, value, 0.0)?;
    }
    Ok(case)
}

/// One entry of the full live set `speci parity` runs: a name, the reference args, and whether
/// Rust draws the initial weights.
#[derive(Debug, Clone)]
pub struct LiveSpec {
    pub name: String,
    pub args: serde_json::Value,
    pub rust_init: bool,
}

/// The full live set: every module (both mode-approximation forms and `none`, both prompt masks,
/// top-C with and without ties), SPECI in both variants after 0, 1, 2 expansions, SPECI under the
/// seven Table III ablations and the switch values no preset uses, the three baselines (ResNet-RNN
/// also with its state carried), Rust-initialised SPECI (both variants) and baselines, and 20 AdamW steps of
/// SPECI in both variants (paper also after one expansion), all from `seed`; with `control`, the
/// training cases also run PyTorch's f32 training without oneDNN ([`ControlCheck`]).
pub fn live_suite(seed: u64, control: bool) -> Vec<LiveSpec> {
    use serde_json::json;
    let mut out = Vec::new();
    let mut add = |name: String, args: serde_json::Value, rust_init: bool| out.push(LiveSpec { name, args, rust_init });
    add("temporal".into(), json!({"kind": "temporal", "seed": seed}), false);
    add("resnet_encoder".into(), json!({"kind": "resnet_encoder", "seed": seed, "batch": 3}), false);
    add("spatial_softmax".into(), json!({"kind": "spatial_softmax", "seed": seed, "batch": 2, "channels": 6, "height": 4, "width": 5, "num_kp": 3}), false);
    for form in ["tucker", "cp", "none"] {
        add(format!("self_attention_{form}"), json!({"kind": "self_attention", "seed": seed, "batch": 2, "form": form}), false);
        for mask in ["aligned", "misaligned"] {
            add(format!("prompt_attention_{form}_{mask}"), json!({"kind": "prompt_attention", "seed": seed, "batch": 2, "form": form, "mask": mask}), false);
        }
        if form != "none" {
            add(format!("ff_mode_approx_{form}"), json!({"kind": "ff_mode_approx", "seed": seed, "batch": 2, "form": form}), false);
            add(format!("delta_w_{form}"), json!({"kind": "delta_w", "seed": seed, "batch": 1, "form": form}), false);
        }
    }
    add("ff_plain".into(), json!({"kind": "ff_plain", "seed": seed, "batch": 2}), false);
    add("gram_schmidt".into(), json!({"kind": "gram_schmidt", "seed": seed, "rows": 9, "cols": 6, "start": 3, "end": 6}), false);
    for (top_c, ties) in [(3, false), (3, true), (1, false), (9, false)] {
        let tag = if ties { "_ties" } else { "" };
        add(format!("select_top_c_{top_c}{tag}"), json!({"kind": "select_top_c", "seed": seed, "batch": 2, "tokens": 5, "slots": 7, "dim": 8, "top_c": top_c, "ties": ties}), false);
    }
    add("ortho_penalty".into(), json!({"kind": "ortho_penalty", "seed": seed, "rows": 5, "dim": 8}), false);
    add("gmm_head".into(), json!({"kind": "gmm_head", "seed": seed, "batch": 2}), false);
    for variant in ["paper", "official"] {
        for tasks in 0..3 {
            add(format!("speci_{variant}_task{tasks}"), json!({"kind": "model", "policy": "speci", "variant": variant, "tasks": tasks, "seed": seed, "batch": 2}), false);
        }
        add(format!("speci_{variant}_rust_init"), json!({"kind": "model", "policy": "speci", "variant": variant, "tasks": 0, "seed": seed, "batch": 2}), true);
    }
    // Table III: every ablation (the name lists the modules taken out), after one expansion.
    for off in 1u8..8 {
        let (hier, codebook, mode_approx) = (off & 1 == 0, off & 2 == 0, off & 4 == 0);
        let names: Vec<&str> = [(hier, "hier"), (codebook, "codebook"), (mode_approx, "mode_approx")].iter().filter(|(on, _)| !on).map(|(_, n)| *n).collect();
        add(format!("speci_paper_without_{}", names.join("_")), json!({"kind": "model", "policy": "speci", "variant": "paper", "tasks": 1, "seed": seed, "batch": 2,
            "ablation": {"hier": hier, "codebook": codebook, "mode_approx": mode_approx}}), false);
    }
    // The switch values no preset uses.
    for (name, variant, switches) in [
        ("speci_paper_pooled_prefix", "paper", json!({"prefix": "pooled"})),
        ("speci_paper_state_query", "paper", json!({"prompt_query": "state_embedding"})),
        ("speci_paper_growing_queue", "paper", json!({"queue_padding": "grow"})),
        ("speci_official_aligned_mask", "official", json!({"prompt_mask": "aligned"})),
    ] {
        // Two layers per decoder: at the first, the state embedding is the residual stream.
        add(name.into(), json!({"kind": "model", "policy": "speci", "variant": variant, "tasks": 1, "seed": seed, "batch": 2,
            "size": {"num_layers": 2}, "switches": switches}), false);
    }
    add("resnet_rnn_stateful".into(), json!({"kind": "model", "policy": "resnet_rnn", "variant": "paper", "seed": seed, "batch": 2,
        "switches": {"rnn_stateful_eval": true}}), false);
    for policy in ["resnet_t", "resnet_rnn", "vit_t"] {
        add(policy.into(), json!({"kind": "model", "policy": policy, "variant": "paper", "seed": seed, "batch": 2}), false);
        add(format!("{policy}_rust_init"), json!({"kind": "model", "policy": policy, "variant": "paper", "seed": seed, "batch": 2}), true);
    }
    for (variant, tasks) in [("paper", 0), ("paper", 1), ("official", 0)] {
        add(format!("train_{variant}_task{tasks}"), json!({"kind": "train", "variant": variant, "tasks": tasks, "seed": seed, "batch": 2, "control": control}), false);
    }
    out
}

/// Build and compare one live case; the records on success.
#[cfg(feature = "python")]
pub fn run_live(spec: &LiveSpec) -> Result<Vec<Record>, ParityError> {
    let mut case = if spec.rust_init { live_rust_init_case(&spec.name, &spec.args)? } else { live_case(&spec.name, &spec.args, &StateDict::default())? };
    run(&mut case)?;
    Ok(case.records)
}

/// Per-case summary row of the report.
struct CaseSummary {
    case: String,
    tensors: usize,
    forward: f64,
    grad: f64,
    /// The closest call: max over records of error / bound (relative error / tolerance for
    /// training series); pass means <= 1.
    margin: f64,
    pass: bool,
}

fn case_summary(records: &[Record]) -> Vec<CaseSummary> {
    let mut out: Vec<CaseSummary> = Vec::new();
    for r in records {
        if out.last().map(|s| s.case != r.case).unwrap_or(true) {
            out.push(CaseSummary { case: r.case.clone(), tensors: 0, forward: 0.0, grad: 0.0, margin: 0.0, pass: true });
        }
        let s = out.last_mut().expect("pushed above");
        s.tensors += 1;
        if r.name.starts_with("grad.") { s.grad = s.grad.max(r.max_abs) } else { s.forward = s.forward.max(r.max_abs) }
        s.margin = s.margin.max(r.margin());
        s.pass &= r.pass;
    }
    out
}

/// The per-case summary table of both reports.
fn case_table(records: &[Record]) -> String {
    let mut out = String::from("| case | tensors | worst forward max abs | worst gradient max abs | worst error / bound | pass |\n|---|---:|---:|---:|---:|:---:|\n");
    for s in case_summary(records) {
        out.push_str(&format!("| {} | {} | {:.2e} | {:.2e} | {:.3} | {} |\n", s.case, s.tensors, s.forward, s.grad, s.margin,
            if s.pass { "yes" } else { "**NO**" }));
    }
    out
}

/// `1-20,312315`: seeds and inclusive ranges, comma-separated, each seed once.
pub fn parse_seeds(text: &str) -> Result<Vec<u64>, String> {
    let number = |t: &str| t.trim().parse::<u64>().map_err(|_| format!("`{t}` is not a seed (a non-negative integer)"));
    let mut seeds = Vec::new();
    for part in text.split(',') {
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b) = (number(a)?, number(b)?);
                if a > b || b - a >= 10_000 {
                    return Err(format!("`{part}`: expected a range `low-high` with low <= high, at most 10000 seeds"));
                }
                seeds.extend(a..=b);
            }
            None => seeds.push(number(part)?),
        }
    }
    let mut seen = std::collections::BTreeSet::new();
    if let Some(twice) = seeds.iter().find(|s| !seen.insert(**s)) {
        return Err(format!("seed {twice} is listed twice"));
    }
    Ok(seeds)
}

/// The records of the live set at one seed (`speci parity --seeds`).
pub struct SeedRun {
    pub seed: u64,
    pub records: Vec<Record>,
}

/// The report of `speci parity --seeds`: per seed what is out of tolerance, and for the training
/// records how often PyTorch's and Rust's f32 runs each end beyond the bound of the float64 run.
pub fn seeds_report(command: &str, torch_version: &str, runs: &[SeedRun]) -> String {
    let failing = runs.iter().filter(|r| r.records.iter().any(|x| !x.pass)).count();
    let training: Vec<(u64, &Record, ExactCheck)> = runs.iter()
        .flat_map(|r| r.records.iter().filter_map(move |x| x.exact.map(|e| (r.seed, x, e)))).collect();
    let beyond = |f: fn(&ExactCheck) -> f64| training.iter().filter(|(_, _, e)| f(e) > e.bound).count();
    let (torch_off, rust_off) = (beyond(|e| e.reference), beyond(|e| e.rust));
    let both_off = training.iter().filter(|(_, _, e)| e.reference > e.bound && e.rust > e.bound).count();
    let by_exact = training.iter().filter(|(_, r, _)| r.decided_by_exact()).count();
    let controls: Vec<(u64, ControlCheck)> = training.iter().filter_map(|(seed, _, e)| e.control.map(|c| (*seed, c))).collect();
    let control_failed: BTreeSet<u64> = controls.iter().filter(|(_, c)| !c.pass).map(|(s, _)| *s).collect();
    let control_off = controls.iter().filter(|(_, c)| !c.pass).count();
    let rust_failed: BTreeSet<u64> = training.iter().filter(|(_, r, _)| !r.pass).map(|(s, _, _)| *s).collect();
    let rust_failed_records = training.iter().filter(|(_, r, _)| !r.pass).count();
    let mut md = String::from("# Live parity across seeds\n\n");
    md.push_str(&format!("Generated by `{command}` (torch {torch_version}, one torch thread; src/model/parity.rs). Each seed runs \
        the full live set of `speci parity --seed S` with the same tolerances.\n\n"));
    md.push_str(&format!("**{} seeds, {failing} with a record out of tolerance.** Training records (loss and grad-norm series, \
        tracked parameters; {} in all): PyTorch's f32 run ends beyond the bound of the float64 run in {torch_off}, Rust's in \
        {rust_off}, both in {both_off}; {by_exact} passed through the float64 run (`yes (f64)`).\n\n", runs.len(), training.len()));
    if !controls.is_empty() {
        md.push_str(&format!("Control: PyTorch's own f32 training with oneDNN off (its native convolutions, another summation order), \
            judged by the rule Rust is judged by, fails {control_off} of {} training records, at {} of the seeds {:?}; Rust \
            fails {rust_failed_records}, at {} seeds {:?}. That is the rate this comparison gives two correct f32 \
            implementations.\n\n", controls.len(), control_failed.len(), control_failed, rust_failed.len(), rust_failed));
    }
    md.push_str("| seed | tensors | out of tolerance | decided by f64 | worst error / bound |\n|---:|---:|---:|---:|---:|\n");
    for r in runs {
        let worst = r.records.iter().map(Record::margin).fold(0.0, f64::max);
        md.push_str(&format!("| {} | {} | {} | {} | {worst:.3} |\n", r.seed, r.records.len(), r.records.iter().filter(|x| !x.pass).count(),
            r.records.iter().filter(|x| x.decided_by_exact()).count()));
    }
    md.push_str("\n## Records out of tolerance\n\n");
    let failed: Vec<&SeedRun> = runs.iter().filter(|r| r.records.iter().any(|x| !x.pass)).collect();
    if failed.is_empty() {
        md.push_str("None.\n");
    }
    for r in failed {
        md.push_str(&format!("Seed {}:\n\n", r.seed));
        let (exact, plain): (Vec<Record>, Vec<Record>) = r.records.iter().filter(|x| !x.pass).cloned().partition(|x| x.exact.is_some());
        if !exact.is_empty() {
            md.push_str(&exact_table(&exact));
        }
        if !plain.is_empty() {
            md.push_str(&markdown_table(&layer_rows(&plain, 3)));
        }
        md.push('\n');
    }
    md
}

/// The Markdown report `speci parity` writes: the command that made it, the tolerances, a
/// summary per case and the per-layer table.
pub fn markdown_report(command: &str, torch_version: &str, records: &[Record], depth: usize) -> String {
    let failed = records.iter().filter(|r| !r.pass).count();
    let mut md = String::new();
    md.push_str("# Live parity: Rust (burn, Flex CPU) vs the PyTorch reference\n\n");
    md.push_str(&format!("Generated by `{command}` (torch {torch_version}, one torch thread; src/model/parity.rs, \
        reference_py/speci_ref/live.py). Same command, same numbers.\n\n"));
    md.push_str(&format!("**{} tensors compared, {} out of tolerance.**\n\n", records.len(), failed));
    md.push_str(&format!("Tolerances, the same for every layer (architecture.md, \"Parity contract\"): forward outputs and BatchNorm \
        statistics max |rust - torch| <= {FORWARD_TOL:e} x max(1, max |torch|); gradients and trained parameters {GRAD_TOL:e} at \
        the same scale; training loss and pre-clipping gradient norm <= {TRAIN_REL_TOL:e} relative at every one of the 20 \
        AdamW steps; masks and round-tripped weights exact (0). `max rel` = max abs / max |torch| (per step for training \
        series); it is large only where the reference itself is ~0, e.g. a bias whose gradient vanishes analytically (a \
        per-keypoint bias before a spatial softmax) or the official prompt loss at 1e-15, which is why pass uses the \
        unit-scale bound. `rust_init` cases: Rust draws the weights, the reference loads them strictly (`param.*` rows: the weights \
        come back bit for bit).\n\n"));
    md.push_str("Known ties: torch's `topk` order among equal similarities is replayed in src/model/topk.rs \
        (`select_top_c_3_ties` duplicates a slot). Closest call: the `official` training gradient norm, whose f32 \
        rounding differences grow over the 20 steps (Adam divides by sqrt(v), and the official prompts' gradients \
        are never zeroed, as in the authors' code); the float64 run (below, `torch vs f64` and `rust vs f64`) shows which side \
        is off.\n\n");
    md.push_str("## Per case\n\n`worst error / bound`: the closest call of the case (training series: relative error / \
        tolerance); it passes at <= 1.\n\n");
    md.push_str(&case_table(records));
    md.push_str(&exact_section(records));
    md.push_str(&format!("\n## Per layer\n\nRecords grouped by case and layer (module path up to {depth} components).\n\n"));
    md.push_str(&markdown_table(&layer_rows(records, depth)));
    md
}

/// The checkout's golden/, unless `SPECI_GOLDEN` names another (like the configs' `SPECI_CONFIGS`).
pub fn default_golden_dir() -> std::path::PathBuf {
    std::env::var_os("SPECI_GOLDEN")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("golden"))
}

/// Names of the golden cases (`manifest.json`'s `cases`), sorted.
pub fn golden_case_names(dir: &Path) -> Result<Vec<String>, ParityError> {
    let path = dir.join("manifest.json");
    let fail = |message: String| ParityError::Case { case: "manifest".into(), message: format!("{}: {message}", path.display()) };
    let text = std::fs::read_to_string(&path).map_err(|e| fail(e.to_string()))?;
    let manifest: serde_json::Value = serde_json::from_str(&text).map_err(|e| fail(format!("not JSON: {e}")))?;
    let cases = manifest["cases"].as_object().ok_or_else(|| fail("no `cases` object".into()))?;
    Ok(cases.keys().cloned().collect())
}

/// Golden case `name` of `dir`, run on `device`: its records.
pub fn run_golden(dir: &Path, name: &str, device: &Device) -> Result<Vec<Record>, ParityError> {
    let mut case = Case::open_golden(dir, name)?.on_device(device);
    run(&mut case)?;
    Ok(case.records)
}

/// The report of `speci parity --golden`: Rust on `device` against the stored reference tensors.
pub fn golden_report(command: &str, device: &str, records: &[Record], depth: usize) -> String {
    let failed = records.iter().filter(|r| !r.pass).count();
    let mut md = format!("# Golden parity: Rust (burn, device `{device}`) vs the reference's stored tensors\n\n");
    md.push_str(&format!("Generated by `{command}` (src/model/parity.rs; the tensors in golden/ were written by \
        reference_py/speci_ref/golden.py). Same tolerances as `cargo test` and the live report: forward max abs <= \
        {FORWARD_TOL:e} x max(1, max |torch|), gradients and trained parameters {GRAD_TOL:e}, training series \
        {TRAIN_REL_TOL:e} relative per step.\n\n**{} tensors compared, {failed} out of tolerance.**\n\n", records.len()));
    md.push_str("## Per case\n\n");
    md.push_str(&case_table(records));
    md.push_str(&exact_section(records));
    md.push_str(&format!("\n## Per layer\n\nModule paths up to {depth} components.\n\n"));
    md.push_str(&markdown_table(&layer_rows(records, depth)));
    md
}

/// Write `text` to `path` atomically (a sibling temporary file, then rename).
pub fn write_atomic(path: &Path, text: &str) -> std::io::Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    let tmp = path.with_extension("md.tmp");
    std::fs::write(&tmp, text)?;
    std::fs::rename(&tmp, path)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `speci parity --golden` walks the manifest: every case is listed, and a case run on a
    /// named device compares every stored tensor within tolerance.
    #[test]
    fn golden_cases_are_listed_and_run_on_a_named_device() {
        let names = golden_case_names(&default_golden_dir()).unwrap();
        assert!(names.len() >= 30 && names.iter().any(|n| n == "gmm_head"), "{names:?}");
        let device = crate::model::device::parse("flex").unwrap();
        let records = run_golden(&default_golden_dir(), "gmm_head", &device).unwrap();
        assert!(!records.is_empty() && records.iter().all(|r| r.pass), "{:?}", records.iter().filter(|r| !r.pass).map(|r| &r.name).collect::<Vec<_>>());
        let report = golden_report("speci parity --golden", "flex", &records, 3);
        assert!(report.contains("device `flex`") && report.contains("0 out of tolerance"), "{report}");
        let missing = golden_case_names(Path::new("/nonexistent")).unwrap_err().to_string();
        assert!(missing.contains("manifest.json"), "{missing}");
    }

    /// A case holding a 3-step series `output.losses` (PyTorch's f32 run) and `exact.losses`.
    fn series_case(reference: [f32; 3], exact: [f32; 3]) -> Case {
        let mut tensors = StateDict::default();
        tensors.tensors.insert("output.losses".into(), HostTensor::f32(vec![3], reference.to_vec()));
        tensors.tensors.insert("exact.losses".into(), HostTensor::f32(vec![3], exact.to_vec()));
        Case::new("train_test", tensors, None, serde_json::json!({}))
    }

    fn judged(reference: [f32; 3], exact: [f32; 3], rust: [f64; 3]) -> Record {
        let mut case = series_case(reference, exact);
        case.check_training_series("losses", &rust, TRAIN_REL_TOL).unwrap();
        assert!(case.unchecked().is_empty(), "{:?}", case.unchecked());
        case.records.pop().unwrap()
    }

    /// The training comparison: direct agreement with PyTorch's f32 run passes; otherwise Rust
    /// passes only within the tolerance of the float64 run or no further from it than PyTorch.
    #[test]
    fn a_training_series_is_arbitrated_by_the_exact_trajectory() {
        let exact = [2.0f32, 1.5, 1.0];
        let off = |v: [f32; 3], rel: f32| v.map(|x| x * (1.0 + rel));
        let as_f64 = |v: [f32; 3]| v.map(|x| x as f64);
        // Rust = PyTorch: passes directly, whatever the exact run says.
        let same = judged(off(exact, 1e-3), exact, as_f64(off(exact, 1e-3)));
        assert!(same.pass && !same.decided_by_exact() && same.margin() < 1e-3, "{same:?}");
        // PyTorch's f32 run is the one off the exact trajectory: Rust on it passes, through f64.
        let torch_off = judged(off(exact, 1e-3), exact, as_f64(exact));
        assert!(torch_off.pass && torch_off.decided_by_exact() && torch_off.margin() <= 1.0, "{torch_off:?}");
        // Rust off the exact trajectory that PyTorch follows: fails.
        let rust_off = judged(exact, exact, as_f64(off(exact, 1e-3)));
        assert!(!rust_off.pass && rust_off.margin() > 1.0, "{rust_off:?}");
        // Both off, on either side: Rust closer to the exact run than PyTorch passes, farther fails.
        let closer = judged(off(exact, 5e-4), exact, as_f64(off(exact, -3e-4)));
        assert!(closer.pass && closer.decided_by_exact(), "{closer:?}");
        let farther = judged(off(exact, 2e-4), exact, as_f64(off(exact, -5e-4)));
        assert!(!farther.pass, "{farther:?}");
        let e = farther.exact.unwrap();
        assert!((e.reference - 2e-4).abs() < 1e-6 && (e.rust - 5e-4).abs() < 1e-6 && e.bound == TRAIN_REL_TOL, "{e:?}");
    }

    /// An exact trajectory no record used is reported, like an uncompared output.
    #[test]
    fn an_unused_exact_trajectory_counts_as_unchecked() {
        let mut case = series_case([1.0; 3], [1.0; 3]);
        case.check_relative("output.losses", &[1.0; 3], TRAIN_REL_TOL).unwrap();
        assert_eq!(case.unchecked(), vec!["exact.losses".to_string()]);
    }

    /// Trained parameters are judged at the gradient bound, scaled by max(1, max |exact|).
    #[test]
    fn a_trained_parameter_is_arbitrated_at_its_scale() {
        let mut tensors = StateDict::default();
        tensors.tensors.insert("output.final.w".into(), HostTensor::f32(vec![2], vec![0.5, 3.0 + 9e-4]));
        tensors.tensors.insert("exact.final.w".into(), HostTensor::f32(vec![2], vec![0.5, 3.0]));
        let mut case = Case::new("train_test", tensors, None, serde_json::json!({}));
        case.check_training_tensor("final.w", &HostTensor::f32(vec![2], vec![0.5, 3.0 + 2e-4]), GRAD_TOL).unwrap();
        let r = &case.records[0];
        let e = r.exact.unwrap();
        assert!((e.bound - 3.0 * GRAD_TOL).abs() < 1e-9, "{e:?}");
        assert!(r.max_abs > r.bound && r.pass && r.decided_by_exact(), "7e-4 from PyTorch at bound 3e-4 fails directly, 2e-4 from f64 passes: {r:?}");
        let rows = layer_rows(&case.records, 3);
        assert_eq!(rows[0].verdict(), "yes (f64)");
        assert!(exact_table(&case.records).contains("| f64 |"));
    }

    /// `--seeds` lists: single seeds and inclusive ranges; bad parts named.
    #[test]
    fn seed_lists_parse_and_name_what_is_wrong() {
        assert_eq!(parse_seeds("1-3,312315").unwrap(), vec![1, 2, 3, 312315]);
        assert_eq!(parse_seeds("7").unwrap(), vec![7]);
        for (bad, says) in [("3-1", "low <= high"), ("a", "`a` is not a seed"), ("1,2-4,3", "seed 3 is listed twice"), ("0-20000", "at most")] {
            let e = parse_seeds(bad).unwrap_err();
            assert!(e.contains(says), "{bad}: {e}");
        }
    }

    /// The sweep report counts seeds with failures and which f32 run left the float64 one.
    #[test]
    fn the_seed_report_counts_failures_and_departures() {
        let judged_at = |reference: [f32; 3], rust: [f64; 3]| judged(reference, [2.0, 1.5, 1.0], rust);
        let good = judged_at([2.0, 1.5, 1.0], [2.0, 1.5, 1.0]);
        let torch_off = judged_at([2.0, 1.5, 1.0 + 1e-3], [2.0, 1.5, 1.0]);
        let rust_off = judged_at([2.0, 1.5, 1.0], [2.0, 1.5, 1.0 + 1e-3]);
        let runs = [SeedRun { seed: 1, records: vec![good, torch_off] }, SeedRun { seed: 2, records: vec![rust_off] }];
        let md = seeds_report("speci parity --seeds 1-2", "2.x", &runs);
        assert!(md.contains("**2 seeds, 1 with a record out of tolerance.**"), "{md}");
        assert!(md.contains("3 in all): PyTorch's f32 run ends beyond the bound of the float64 run in 1, Rust's in 1, both in 0; 1 passed"), "{md}");
        assert!(md.contains("Seed 2:") && !md.contains("Seed 1:"), "{md}");
    }

    /// The control (PyTorch without oneDNN) is held to Rust's rule, and its tensors count as used.
    #[test]
    fn the_control_run_is_judged_like_rust() {
        for (control, passes) in [([2.0f32, 1.5, 1.0 + 2e-5], true), ([2.0, 1.5, 1.0 + 1e-3], false)] {
            let mut case = series_case([2.0, 1.5, 1.0], [2.0, 1.5, 1.0]);
            case.tensors.tensors.insert("control.losses".into(), HostTensor::f32(vec![3], control.to_vec()));
            case.check_training_series("losses", &[2.0, 1.5, 1.0], TRAIN_REL_TOL).unwrap();
            assert!(case.unchecked().is_empty(), "{:?}", case.unchecked());
            let c = case.records[0].exact.unwrap().control.unwrap();
            assert_eq!(c.pass, passes, "{control:?}: {c:?}");
            assert!((c.direct - (control[2] as f64 - 1.0)).abs() < 1e-7 && (c.exact - c.direct).abs() < 1e-12, "{c:?}");
            assert!(case.records[0].pass, "the control does not decide Rust's record");
        }
    }

    /// A NaN fails every bound instead of vanishing in a max; equal values, NaN with NaN, agree.
    #[test]
    fn nan_and_infinite_differences_fail() {
        assert_eq!(distance(f64::NAN, 1.0), f64::INFINITY);
        assert_eq!(distance(1.0, f64::NAN), f64::INFINITY);
        assert_eq!(distance(f64::NAN, f64::NAN), 0.0);
        assert_eq!(distance(f64::INFINITY, f64::INFINITY), 0.0);
        assert_eq!(distance(f64::INFINITY, f64::NEG_INFINITY), f64::INFINITY);
        assert_eq!(series_error(&[1.0, f64::NAN], &[1.0, 2.0]).1, f64::INFINITY);
        assert_eq!(max_abs_diff(&[f32::NAN, 0.0], &[0.0, 0.0]).0, f64::INFINITY);
        let rust_nan = judged([2.0, 1.5, 1.0], [2.0, 1.5, 1.0], [2.0, f64::NAN, 1.0]);
        assert!(!rust_nan.pass && rust_nan.margin() == f64::INFINITY, "{rust_nan:?}");
    }

    /// `exact.*` must have the output's shape, not just its length.
    #[test]
    fn an_exact_trajectory_of_another_shape_is_an_error() {
        let mut tensors = StateDict::default();
        tensors.tensors.insert("output.final.w".into(), HostTensor::f32(vec![2, 3], vec![0.0; 6]));
        tensors.tensors.insert("exact.final.w".into(), HostTensor::f32(vec![3, 2], vec![0.0; 6]));
        let mut case = Case::new("train_test", tensors, None, serde_json::json!({}));
        let e = case.check_training_tensor("final.w", &HostTensor::f32(vec![2, 3], vec![0.0; 6]), GRAD_TOL).unwrap_err().to_string();
        assert!(e.contains("`exact.final.w` has shape [3, 2], `output.final.w` [2, 3]"), "{e}");
    }
}
