//! Reading golden cases (`golden/<case>.safetensors`, written by `reference_py/speci_ref/golden.py`)
//! and comparing Rust tensors with them.
//!
//! Naming inside a case: `input.<name>`, `param.<state-dict key>`, `output.<name>`,
//! `input.cotangent.<output>`, `grad.input.<name>`, `grad.param.<key>`. Module cases use the
//! loss sum_k sum(output_k * cotangent_k), so the gradients here come from the same scalar.
#![allow(dead_code)]

use burn::tensor::{Device, Gradients, Tensor, TensorData};
use speci::model::state::{to_vec_f32, AnyTensor, HostTensor, ParamTable, StateDict, VarBuilder};
use std::collections::BTreeMap;
use std::path::PathBuf;

/// Forward outputs: max-abs error bound at unit scale (architecture.md, "Parity contract").
pub const FORWARD_TOL: f64 = 1e-5;
/// Gradients: max-abs error bound at unit scale.
pub const GRAD_TOL: f64 = 1e-4;

pub fn device() -> Device {
    Device::flex().autodiff()
}

pub fn golden_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("golden")
}

pub struct Case {
    pub name: String,
    pub tensors: StateDict,
    pub device: Device,
    /// Input leaves (with gradient tracking) by name, for `grad.input.*`.
    pub inputs: BTreeMap<String, AnyTensor>,
    /// One line per compared tensor: (what, max abs error, bound); printed by `report`.
    pub lines: Vec<(String, f64, f64)>,
}

impl Case {
    pub fn open(name: &str) -> Case {
        let path = golden_dir().join(format!("{name}.safetensors"));
        let tensors = StateDict::load(&path).unwrap_or_else(|e| panic!("golden case {name}: {e}"));
        Case { name: name.to_owned(), tensors, device: device(), inputs: BTreeMap::new(), lines: Vec::new() }
    }

    /// A builder that loads the case's parameters (`param.` prefix stripped, plus `extra_prefix`).
    pub fn params(&self, extra_prefix: &str) -> VarBuilder {
        VarBuilder::load(self.tensors.strip_prefix(&format!("param.{extra_prefix}")), &self.device)
    }

    pub fn host(&self, key: &str) -> &HostTensor {
        self.tensors.get(key).unwrap_or_else(|e| panic!("golden case {}: {e}", self.name))
    }

    /// `input.<name>` as a leaf that tracks its gradient.
    pub fn input<const D: usize>(&mut self, name: &str) -> Tensor<D>
    where
        Tensor<D>: speci::model::state::IntoAny,
    {
        let t = self.constant::<D>(&format!("input.{name}")).require_grad();
        self.inputs.insert(name.to_owned(), speci::model::state::IntoAny::into_any(t.clone()));
        t
    }

    /// Any stored tensor as a constant (no gradient).
    pub fn constant<const D: usize>(&self, key: &str) -> Tensor<D> {
        let host = self.host(key);
        if host.shape.is_empty() && D == 1 {
            // torch scalars (shape []) are burn tensors of shape [1]
            return Tensor::from_data(TensorData::new(host.to_f32(), [1]), &self.device);
        }
        assert_eq!(host.shape.len(), D, "golden {}: `{key}` has shape {:?}, expected rank {D}", self.name, host.shape);
        Tensor::from_data(TensorData::new(host.to_f32(), host.shape.clone()), &self.device)
    }

    /// Compare `actual` with the stored tensor `key`: max |a - e| <= tol * max(1, max |e|).
    pub fn check<const D: usize>(&mut self, key: &str, actual: Tensor<D>, tol: f64) -> f64 {
        let got = HostTensor::f32(actual.dims().to_vec(), to_vec_f32(&actual));
        self.check_host(key, &got, tol)
    }

    pub fn check_host(&mut self, key: &str, got: &HostTensor, tol: f64) -> f64 {
        let mut want = self.host(key).clone();
        if want.shape.is_empty() {
            want.shape = vec![1]; // torch scalar vs burn [1]
        }
        assert_eq!(got.shape, want.shape, "golden {}: `{key}` shape", self.name);
        let (err, scale) = max_abs_diff(&got.to_f32(), &want.to_f32());
        let bound = tol * scale.max(1.0);
        self.lines.push((key.to_owned(), err, bound));
        assert!(err <= bound, "golden {}: `{key}` max abs error {err:.3e} > {bound:.3e} (tol {tol:e} x scale {scale:.3})", self.name);
        err
    }

    /// loss = sum_k sum(output_k * cotangent_k) over the given outputs (those the case stores a cotangent for).
    pub fn cotangent_loss(&self, outputs: Vec<(&str, AnyTensor)>) -> Tensor<1> {
        let mut total: Option<Tensor<1>> = None;
        for (name, out) in outputs {
            let key = format!("input.cotangent.{name}");
            if !self.tensors.tensors.contains_key(&key) {
                continue;
            }
            let term = match out {
                AnyTensor::D1(t) => (t * self.constant::<1>(&key)).sum(),
                AnyTensor::D2(t) => (t * self.constant::<2>(&key)).sum(),
                AnyTensor::D3(t) => (t * self.constant::<3>(&key)).sum(),
                AnyTensor::D4(t) => (t * self.constant::<4>(&key)).sum(),
            };
            total = Some(match total { Some(acc) => acc + term, None => term });
        }
        total.expect("no output has a stored cotangent")
    }

    /// Every `grad.param.*` and `grad.input.*` of the case against burn's gradients. A parameter the
    /// loss does not reach must have an all-zero golden gradient; every golden gradient must be checked.
    pub fn check_grads(&mut self, table: &ParamTable, grads: &Gradients, tol: f64) {
        let keys: Vec<String> = self.tensors.tensors.keys().filter(|k| k.starts_with("grad.")).cloned().collect();
        assert!(!keys.is_empty(), "golden {}: no gradients stored", self.name);
        for key in keys {
            let leaf = if let Some(name) = key.strip_prefix("grad.param.") {
                table.params.get(name).unwrap_or_else(|| panic!("golden {}: `{key}`: the Rust module has no parameter `{name}`", self.name)).clone()
            } else {
                let name = key.strip_prefix("grad.input.").expect("grad.param. or grad.input.");
                self.inputs.get(name).unwrap_or_else(|| panic!("golden {}: `{key}`: input `{name}` was not used", self.name)).clone()
            };
            let got = leaf.grad(grads).unwrap_or_else(|| {
                let shape = leaf.shape();
                HostTensor::f32(shape.clone(), vec![0.0; shape.iter().product()])
            });
            self.check_host(&key, &got, tol);
        }
    }

    /// `output.bn_after.<prefix>.<name>.running_{mean,var}`: BatchNorm statistics after the training forward.
    pub fn check_batch_norms(&mut self, prefix: &str, bns: Vec<(String, &speci::model::layers::BatchNorm2d)>) {
        assert!(!bns.is_empty());
        for (name, bn) in bns {
            let key = format!("output.bn_after.{prefix}.{name}");
            self.check(&format!("{key}.running_mean"), bn.running_mean.value_sync(), FORWARD_TOL);
            self.check(&format!("{key}.running_var"), bn.running_var.value_sync(), FORWARD_TOL);
        }
    }

    /// The training window of a whole-model case: images u8 / 255 (as the reference feeds them),
    /// proprio as gradient-tracking inputs.
    pub fn observation(&mut self) -> speci::model::layers::perception::Observation {
        speci::model::layers::perception::Observation {
            agentview: self.constant::<5>("input.agentview_rgb_u8") / 255.0,
            eye_in_hand: self.constant::<5>("input.eye_in_hand_rgb_u8") / 255.0,
            joint_states: self.input::<3>("joint_states"),
            gripper_states: self.input::<3>("gripper_states"),
        }
    }

    /// Control step `t` of the case's eval rollout (`input.act.*`), as (B, 1, ...) tensors.
    pub fn act_observation(&self, t: usize) -> speci::model::layers::perception::Observation {
        let image = |key: &str| (self.constant::<5>(key) / 255.0).narrow(1, t, 1);
        let proprio = |key: &str| self.constant::<3>(key).narrow(1, t, 1);
        speci::model::layers::perception::Observation {
            agentview: image("input.act.agentview_rgb_u8"),
            eye_in_hand: image("input.act.eye_in_hand_rgb_u8"),
            joint_states: proprio("input.act.joint_states"),
            gripper_states: proprio("input.act.gripper_states"),
        }
    }

    /// `output.act.<t>.{means,stds,logits}`.
    pub fn check_act(&mut self, t: usize, p: speci::model::layers::GmmParams<2, 3>) {
        self.check(&format!("output.act.{t}.means"), p.means, FORWARD_TOL);
        self.check(&format!("output.act.{t}.stds"), p.stds, FORWARD_TOL);
        self.check(&format!("output.act.{t}.logits"), p.logits, FORWARD_TOL);
    }

    /// The case's three eval-mode control steps: `step(observation, task_emb)` per step, checked
    /// against `output.act.<t>.*`.
    pub fn check_act_steps(
        &mut self,
        mut step: impl FnMut(&speci::model::layers::perception::Observation, Tensor<2>) -> speci::model::layers::GmmParams<2, 3>,
    ) {
        let emb = self.constant::<2>("input.act.task_emb");
        for t in 0..3 {
            let p = step(&self.act_observation(t), emb.clone());
            self.check_act(t, p);
        }
    }

    /// The GMM outputs and the loss of a whole-model case (a baseline's loss is its NLL).
    pub fn check_head(&mut self, head: &speci::model::layers::GmmParams<3, 4>, nll: Tensor<1>, loss: Tensor<1>) {
        self.check("output.hook.policy_head", head.means.clone(), FORWARD_TOL);
        self.check("output.means", head.means.clone(), FORWARD_TOL);
        self.check("output.stds", head.stds.clone(), FORWARD_TOL);
        self.check("output.logits", head.logits.clone(), FORWARD_TOL);
        self.check("output.nll", nll, FORWARD_TOL);
        self.check("output.loss", loss, FORWARD_TOL);
    }

    /// The per-tensor table (shown with `cargo test -- --nocapture`). Also fails the test if any
    /// `output.*` or `grad.*` tensor of the case was not compared: nothing is skipped silently.
    pub fn report(&self) {
        let checked: std::collections::BTreeSet<&str> = self.lines.iter().map(|l| l.0.as_str()).collect();
        let unchecked: Vec<&String> = self.tensors.tensors.keys()
            .filter(|k| (k.starts_with("output.") || k.starts_with("grad.")) && !checked.contains(k.as_str()))
            .collect();
        assert!(unchecked.is_empty(), "golden {}: tensors never compared: {unchecked:?}", self.name);
        let (mut fwd, mut grad) = (0.0f64, 0.0f64);
        for (key, err, bound) in &self.lines {
            println!("{:<28} {:<60} {:>10.3e} <= {:.1e}", self.name, key, err, bound);
            if key.starts_with("grad.") { grad = grad.max(*err) } else { fwd = fwd.max(*err) }
        }
        println!("SUMMARY {:<28} forward {:.3e} grad {:.3e}", self.name, fwd, grad);
    }
}

/// The resolved config the case was generated with (manifest.json), as the Rust config struct.
pub fn case_config(name: &str) -> speci::config::ResolvedConfig {
    let path = golden_dir().join("manifest.json");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let manifest: serde_json::Value = serde_json::from_str(&text).expect("manifest.json is JSON");
    let cfg = manifest["cases"][name]["config"].clone();
    serde_json::from_value(cfg).unwrap_or_else(|e| panic!("manifest.json: case {name}: config: {e}"))
}

/// An integer field of a case's manifest entry (e.g. `start`, `top_c`).
pub fn case_field(name: &str, field: &str) -> usize {
    let path = golden_dir().join("manifest.json");
    let manifest: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    manifest["cases"][name][field].as_u64().unwrap_or_else(|| panic!("manifest.json: case {name}: no integer `{field}`")) as usize
}

/// (max |a - b|, max |b|).
pub fn max_abs_diff(a: &[f32], b: &[f32]) -> (f64, f64) {
    assert_eq!(a.len(), b.len());
    let err = a.iter().zip(b).map(|(x, y)| (*x as f64 - *y as f64).abs()).fold(0.0, f64::max);
    let scale = b.iter().map(|y| (*y as f64).abs()).fold(0.0, f64::max);
    (err, scale)
}
