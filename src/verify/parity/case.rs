//! A reference case: its tensors (inputs, parameters, the reference's outputs and gradients), its
//! config and parameters, and the comparisons made so far, one [`Record`] each. The checks here are
//! the whole comparison rule; [`super::cases`] says what to compare for each kind of case.

use super::{max_abs_diff, series_error, ControlCheck, ExactCheck, ParityError, Record, FORWARD_TOL};
use crate::config::ResolvedConfig;
use crate::model::layers::perception::Observation;
use crate::model::layers::{BatchNorm2d, GmmParams};
use crate::model::policy::Policy;
use crate::model::state::{to_vec_f32, AnyTensor, HostTensor, IntoAny, ModelError, ParamTable, StateDict, VarBuilder};
use burn::tensor::{Device, Gradients, Tensor, TensorData};
use std::collections::{BTreeMap, BTreeSet};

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
    pub fn new(
        name: impl Into<String>,
        tensors: StateDict,
        config: Option<ResolvedConfig>,
        params: serde_json::Value,
    ) -> Case {
        Case {
            name: name.into(),
            tensors,
            config,
            params,
            device: device(),
            inputs: BTreeMap::new(),
            records: Vec::new(),
        }
    }

    /// The same case on another device (its autodiff form): the CUDA check runs the golden
    /// cases on `cuda` with the tolerances they have on Flex.
    pub fn on_device(mut self, device: &Device) -> Case {
        self.device = device.clone().autodiff();
        self
    }

    pub(super) fn fail(&self, message: impl Into<String>) -> ParityError {
        ParityError::Case { case: self.name.clone(), message: message.into() }
    }

    pub(super) fn model_err(&self, source: ModelError) -> ParityError {
        ParityError::Model { case: self.name.clone(), source }
    }

    pub fn config(&self) -> Result<&ResolvedConfig, ParityError> {
        self.config.as_ref().ok_or_else(|| self.fail("the case has no config"))
    }

    pub fn param_usize(&self, field: &str) -> Result<usize, ParityError> {
        self.params[field]
            .as_u64()
            .map(|v| v as usize)
            .ok_or_else(|| self.fail(format!("parameter `{field}`: expected an integer")))
    }

    pub fn param_str(&self, field: &str) -> Result<&str, ParityError> {
        self.params[field].as_str().ok_or_else(|| self.fail(format!("parameter `{field}`: expected a string")))
    }

    /// A builder that loads the case's parameters (`param.` prefix stripped).
    pub fn var_builder(&self) -> VarBuilder {
        VarBuilder::load(self.tensors.strip_prefix("param."), &self.device)
    }

    pub(super) fn finish_builder(&self, vb: VarBuilder) -> Result<ParamTable, ParityError> {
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

    /// A batch stored under `prefix` (`<prefix>agentview_rgb_u8`, ..., `<prefix>actions`):
    /// observation (images scaled from u8), task embedding, actions.
    pub fn stored_batch(&self, prefix: &str) -> Result<(Observation, Tensor<2>, Tensor<3>), ParityError> {
        let key = |k: &str| format!("{prefix}{k}");
        let obs = Observation {
            agentview: self.constant::<5>(&key("agentview_rgb_u8"))? / 255.0,
            eye_in_hand: self.constant::<5>(&key("eye_in_hand_rgb_u8"))? / 255.0,
            joint_states: self.constant::<3>(&key("joint_states"))?,
            gripper_states: self.constant::<3>(&key("gripper_states"))?,
        };
        Ok((obs, self.constant::<2>(&key("task_emb"))?, self.constant::<3>(&key("actions"))?))
    }

    /// Compare `actual` with the stored tensor `key`: max |a - e| <= tol * max(1, max |e|).
    pub fn check<const D: usize>(&mut self, key: &str, actual: Tensor<D>, tol: f64) -> Result<(), ParityError> {
        self.check_as(key, key, actual, tol)
    }

    /// [`Case::check`] against the reference tensor `key`, recorded as `record`.
    fn check_as<const D: usize>(
        &mut self,
        record: &str,
        key: &str,
        actual: Tensor<D>,
        tol: f64,
    ) -> Result<(), ParityError> {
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
        self.records.push(Record {
            case: self.name.clone(),
            name: record.to_owned(),
            max_abs: err,
            max_rel,
            tolerance: tol,
            bound,
            pass: err <= bound,
            exact: None,
        });
        Ok(())
    }

    /// A per-step series (training losses, gradient norms) against `key`: relative error per step.
    pub fn check_relative(&mut self, key: &str, got: &[f64], tol: f64) -> Result<(), ParityError> {
        let want: Vec<f64> = self.host(key)?.to_f32().into_iter().map(f64::from).collect();
        if want.len() != got.len() {
            return Err(self.fail(format!("`{key}`: Rust has {} steps, the reference {}", got.len(), want.len())));
        }
        let (abs, rel) = series_error(got, &want);
        self.records.push(Record {
            case: self.name.clone(),
            name: key.to_owned(),
            max_abs: abs,
            max_rel: rel,
            tolerance: tol,
            bound: tol,
            pass: rel <= tol,
            exact: None,
        });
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
        let as_f64 = |k: &str| -> Result<Vec<f64>, ParityError> {
            Ok(self.host(k)?.to_f32().into_iter().map(f64::from).collect())
        };
        let same_shape = |k: &str| -> Result<(), ParityError> {
            let (a, b) = (&self.host(k)?.shape, &self.host(&format!("output.{name}"))?.shape);
            if a == b {
                Ok(())
            } else {
                Err(self.fail(format!("`{k}` has shape {a:?}, `output.{name}` {b:?}")))
            }
        };
        same_shape(&exact_key)?;
        let (exact, reference) = (as_f64(&exact_key)?, as_f64(&format!("output.{name}"))?);
        // The record's measure: max relative error per step (series) or max abs (tensors).
        let measure = |a: &[f64], b: &[f64]| {
            let (abs, rel) = series_error(a, b);
            if relative {
                rel
            } else {
                abs
            }
        };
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
            total = Some(match total {
                Some(acc) => acc + term,
                None => term,
            });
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
                table
                    .params
                    .get(name)
                    .ok_or_else(|| self.fail(format!("`{key}`: the Rust module has no parameter `{name}`")))?
                    .clone()
            } else {
                let name = key
                    .strip_prefix("grad.input.")
                    .ok_or_else(|| self.fail(format!("`{key}`: not grad.param. or grad.input.")))?;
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
        let image =
            |key: &str| -> Result<Tensor<5>, ParityError> { Ok((self.constant::<5>(key)? / 255.0).narrow(1, t, 1)) };
        let proprio = |key: &str| -> Result<Tensor<3>, ParityError> { Ok(self.constant::<3>(key)?.narrow(1, t, 1)) };
        Ok(Observation {
            agentview: image("input.act.agentview_rgb_u8")?,
            eye_in_hand: image("input.act.eye_in_hand_rgb_u8")?,
            joint_states: proprio("input.act.joint_states")?,
            gripper_states: proprio("input.act.gripper_states")?,
        })
    }

    /// The case's three eval-mode control steps, checked against `output.act.<t>.{means,stds,logits}`.
    pub fn check_act_steps(
        &mut self,
        step: impl FnMut(&Observation, Tensor<2>) -> GmmParams<2, 3>,
    ) -> Result<(), ParityError> {
        self.act_steps_as("", step)
    }

    /// [`Case::check_act_steps`], each record's name followed by `suffix`.
    fn act_steps_as(
        &mut self,
        suffix: &str,
        mut step: impl FnMut(&Observation, Tensor<2>) -> GmmParams<2, 3>,
    ) -> Result<(), ParityError> {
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
    pub fn check_act_steps_plain<P: Policy>(
        &mut self,
        state: StateDict,
        build: impl FnOnce(&VarBuilder) -> Result<P, ModelError>,
    ) -> Result<(), ParityError> {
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
        self.tensors
            .tensors
            .keys()
            .filter(|k| {
                if k.starts_with("exact.") || k.starts_with("control.") {
                    !arbitrated.contains(k.as_str())
                } else {
                    (k.starts_with("output.") || k.starts_with("grad.")) && !checked.contains(k.as_str())
                }
            })
            .cloned()
            .collect()
    }

    pub fn failures(&self) -> Vec<&Record> {
        self.records.iter().filter(|r| !r.pass).collect()
    }
}

/// A case holding a 3-step series `output.losses` (PyTorch's f32 run) and `exact.losses`.
#[cfg(test)]
pub(super) fn series_case(reference: [f32; 3], exact: [f32; 3]) -> Case {
    let mut tensors = StateDict::default();
    tensors.tensors.insert("output.losses".into(), HostTensor::f32(vec![3], reference.to_vec()));
    tensors.tensors.insert("exact.losses".into(), HostTensor::f32(vec![3], exact.to_vec()));
    Case::new("train_test", tensors, None, serde_json::json!({}))
}

/// The record of a training series judged against PyTorch's f32 run and the exact one.
#[cfg(test)]
pub(super) fn judged(reference: [f32; 3], exact: [f32; 3], rust: [f64; 3]) -> Record {
    let mut case = series_case(reference, exact);
    case.check_training_series("losses", &rust, super::TRAIN_REL_TOL).unwrap();
    assert!(case.unchecked().is_empty(), "{:?}", case.unchecked());
    case.records.pop().unwrap()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::verify::parity::{distance, GRAD_TOL, TRAIN_REL_TOL};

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
        let e = case
            .check_training_tensor("final.w", &HostTensor::f32(vec![2, 3], vec![0.0; 6]), GRAD_TOL)
            .unwrap_err()
            .to_string();
        assert!(e.contains("`exact.final.w` has shape [3, 2], `output.final.w` [2, 3]"), "{e}");
    }
}
