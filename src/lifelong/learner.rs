//! The policies as the trainer and the algorithms see them: one object-safe [`Learner`] over
//! every policy file of `model/` (SPECI, ResNet-T, ResNet-RNN, ViT-T), so that one training loop
//! serves them all. A learner owns its policy on the autodiff device and the state-dict names of
//! its parameters; evaluation gets a plain-device copy ([`RolloutPolicy`]) built from a state dict.

use super::windows::Batch;
use super::LifelongError;
use crate::config::ResolvedConfig;
use crate::model::codebook::slot_window;
use crate::model::layers::perception::Observation;
use crate::model::layers::resnet::with_frozen_statistics;
use crate::model::layers::ActionSampler;
use crate::model::policy::{Policy, RolloutMemory};
use crate::model::resnet_rnn::ResnetRnnPolicy;
use crate::model::resnet_t::ResnetTPolicy;
use crate::model::speci::SpeciPolicy;
use crate::model::state::{to_vec_f32, with_seed, ModelError, ParamTable, StateDict, VarBuilder};
use crate::model::train::{AdamW, Membership};
use crate::model::vit_t::VitTPolicy;
use burn::module::{Module, ModuleVisitor, Param};
use burn::tensor::{Device, Distribution, Tensor, TensorData};
use std::collections::BTreeMap;

/// How a policy is built, reloaded and moved to a new task.
pub trait Trainable: Policy + Module + Sized + 'static {
    /// A fresh policy drawn from `seed` (SPECI: its codebook expanded for task 0).
    fn init(cfg: &ResolvedConfig, seed: u64, device: &Device) -> Result<(Self, ParamTable), ModelError>;
    /// A policy from a state dict saved while learning `task`.
    fn load(
        state: StateDict,
        cfg: &ResolvedConfig,
        task: usize,
        device: &Device,
    ) -> Result<(Self, ParamTable), ModelError>;
    /// Task boundary: SPECI grows its codebook by M skills (Gram-Schmidt against the earlier
    /// ones, fresh directions from `draw`) and points its task-specific factors at `task`.
    fn begin_task(&mut self, _task: usize, _draw: &mut dyn FnMut(usize) -> Vec<f32>) -> Result<(), ModelError> {
        Ok(())
    }
    /// Multitask training (all tasks at once, §4.6): SPECI's codebook as the reference's
    /// `start_multitask` leaves it.
    fn begin_multitask(&mut self, _draw: &mut dyn FnMut(usize) -> Vec<f32>) -> Result<(), ModelError> {
        Ok(())
    }
    /// Read the codebook as Multitask does, without new draws (a reloaded Multitask policy).
    fn mark_multitask(&mut self) {}
}

fn build<P>(
    seed: u64,
    device: &Device,
    new: impl FnOnce(&VarBuilder) -> Result<P, ModelError>,
) -> Result<(P, ParamTable), ModelError> {
    with_seed(device, seed, || {
        let vb = VarBuilder::init(seed, device);
        let p = new(&vb)?;
        Ok((p, vb.finish()?))
    })
}

fn reload<P>(
    state: StateDict,
    device: &Device,
    new: impl FnOnce(&VarBuilder) -> Result<P, ModelError>,
) -> Result<(P, ParamTable), ModelError> {
    let vb = VarBuilder::load(state, device);
    let p = new(&vb)?;
    Ok((p, vb.finish()?))
}

impl Trainable for SpeciPolicy {
    fn init(cfg: &ResolvedConfig, seed: u64, device: &Device) -> Result<(Self, ParamTable), ModelError> {
        SpeciPolicy::init(cfg, seed, device)
    }
    fn load(
        state: StateDict,
        cfg: &ResolvedConfig,
        task: usize,
        device: &Device,
    ) -> Result<(Self, ParamTable), ModelError> {
        SpeciPolicy::load(state, cfg, task, device)
    }
    fn begin_task(&mut self, task: usize, draw: &mut dyn FnMut(usize) -> Vec<f32>) -> Result<(), ModelError> {
        if task > 0 {
            if let Some(cb) = &mut self.prompt {
                cb.expand(task, draw)
                    .map_err(|e| ModelError::Invalid { what: "codebook expansion".into(), message: e.to_string() })?;
            }
        }
        self.set_task(task)
    }
    fn begin_multitask(&mut self, draw: &mut dyn FnMut(usize) -> Vec<f32>) -> Result<(), ModelError> {
        if let Some(cb) = &mut self.prompt {
            cb.start_multitask(draw)
                .map_err(|e| ModelError::Invalid { what: "codebook (multitask)".into(), message: e.to_string() })?;
        }
        Ok(())
    }
    fn mark_multitask(&mut self) {
        if let Some(cb) = &mut self.prompt {
            cb.multitask = true;
        }
    }
}

impl Trainable for ResnetTPolicy {
    fn init(cfg: &ResolvedConfig, seed: u64, device: &Device) -> Result<(Self, ParamTable), ModelError> {
        build(seed, device, |vb| ResnetTPolicy::new(vb, cfg))
    }
    fn load(
        state: StateDict,
        cfg: &ResolvedConfig,
        _task: usize,
        device: &Device,
    ) -> Result<(Self, ParamTable), ModelError> {
        reload(state, device, |vb| ResnetTPolicy::new(vb, cfg))
    }
}

impl Trainable for VitTPolicy {
    fn init(cfg: &ResolvedConfig, seed: u64, device: &Device) -> Result<(Self, ParamTable), ModelError> {
        build(seed, device, |vb| VitTPolicy::new(vb, cfg))
    }
    fn load(
        state: StateDict,
        cfg: &ResolvedConfig,
        _task: usize,
        device: &Device,
    ) -> Result<(Self, ParamTable), ModelError> {
        reload(state, device, |vb| VitTPolicy::new(vb, cfg))
    }
}

impl Trainable for ResnetRnnPolicy {
    fn init(cfg: &ResolvedConfig, seed: u64, device: &Device) -> Result<(Self, ParamTable), ModelError> {
        build(seed, device, |vb| Ok(ResnetRnnPolicy::new(vb, cfg)))
    }
    fn load(
        state: StateDict,
        cfg: &ResolvedConfig,
        _task: usize,
        device: &Device,
    ) -> Result<(Self, ParamTable), ModelError> {
        reload(state, device, |vb| Ok(ResnetRnnPolicy::new(vb, cfg)))
    }
}

/// EWC's quadratic penalty lambda * sum_i F_i (theta_i - theta*_i)^2 over named parameters.
pub struct Penalty {
    pub lambda: f64,
    /// name -> (Fisher diagonal, anchor theta*), flattened, on the training device.
    pub terms: BTreeMap<String, (Tensor<1>, Tensor<1>)>,
}

/// What an algorithm changes about one optimiser step.
#[derive(Default)]
pub struct StepRule<'a> {
    /// BatchNorm in eval mode during the training forward (PackNet).
    pub frozen_statistics: bool,
    /// Added to the loss (EWC).
    pub penalty: Option<&'a Penalty>,
    /// Applied to each clipped gradient by parameter name before the update (PackNet's masks).
    pub grad_edit: Option<&'a GradEdit>,
}

/// A change to one parameter's flattened gradient, by its state-dict name.
pub type GradEdit = dyn Fn(&str, Tensor<1>) -> Tensor<1>;

/// Loss and pre-clipping gradient norm of one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepStats {
    pub loss: f64,
    pub grad_norm: f64,
}

/// A policy on the evaluation (plain) device with its rollout memory.
pub trait RolloutPolicy {
    /// Forget the episode: the next call is a first step.
    fn reset(&mut self);
    /// One control step for a batch (B, 1, ...): actions (B, 7) sampled from the GMM head.
    fn act(&mut self, obs: &Observation, task_emb: Tensor<2>, sampler: &mut ActionSampler) -> Vec<[f32; 7]>;
    /// One control step like [`act`](Self::act), but each action is the mean of the GMM's most
    /// likely mode instead of a sample (a diagnostic: `speci eval --mode-mean`).
    fn act_mode_mean(&mut self, obs: &Observation, task_emb: Tensor<2>) -> Vec<[f32; 7]>;
}

/// A rollout policy whose every action is its most likely mode's mean.
pub struct ModeMean<'a>(pub &'a mut dyn RolloutPolicy);

impl RolloutPolicy for ModeMean<'_> {
    fn reset(&mut self) {
        self.0.reset();
    }

    fn act(&mut self, obs: &Observation, task_emb: Tensor<2>, _sampler: &mut ActionSampler) -> Vec<[f32; 7]> {
        self.0.act_mode_mean(obs, task_emb)
    }

    fn act_mode_mean(&mut self, obs: &Observation, task_emb: Tensor<2>) -> Vec<[f32; 7]> {
        self.0.act_mode_mean(obs, task_emb)
    }
}

struct Rollout<P: Policy> {
    policy: P,
    memory: P::Memory,
}

impl<P: Policy> RolloutPolicy for Rollout<P> {
    fn reset(&mut self) {
        self.memory.reset();
    }

    fn act(&mut self, obs: &Observation, task_emb: Tensor<2>, sampler: &mut ActionSampler) -> Vec<[f32; 7]> {
        let a = self.policy.act(&mut self.memory, obs, task_emb, sampler);
        let v = to_vec_f32(&a);
        v.chunks_exact(7).map(|c| c.try_into().expect("7-D actions")).collect()
    }

    fn act_mode_mean(&mut self, obs: &Observation, task_emb: Tensor<2>) -> Vec<[f32; 7]> {
        let params = self.policy.step_params(&mut self.memory, obs, task_emb);
        let [b, k, a] = params.means.dims();
        let (means, logits) = (to_vec_f32(&params.means), to_vec_f32(&params.logits));
        (0..b)
            .map(|i| {
                let row = &logits[i * k..(i + 1) * k];
                let best = (0..k).max_by(|&x, &y| row[x].total_cmp(&row[y])).expect("at least one mode");
                let at = (i * k + best) * a;
                means[at..at + a].iter().map(|&x| x.clamp(-1.0, 1.0)).collect::<Vec<f32>>().try_into().expect("7-D")
            })
            .collect()
    }
}

/// The trainer's and algorithms' view of a policy under training.
pub trait Learner {
    fn cfg(&self) -> &ResolvedConfig;
    fn device(&self) -> &Device;
    /// The task the policy is set up for.
    fn task(&self) -> usize;
    /// Move to `task` (see [`Trainable::begin_task`]); draws are seeded by `seed`.
    fn begin_task(&mut self, task: usize, seed: u64) -> Result<(), LifelongError>;
    /// [`begin_task`](Self::begin_task) with the normal draws taken from `draws` in order instead
    /// (the differential check replays the reference's draws); an error if they run out.
    fn begin_task_with_draws(&mut self, task: usize, draws: &[f32]) -> Result<(), LifelongError>;
    /// Set up for Multitask (every task at once, model task 0); draws seeded by `seed`.
    fn begin_multitask(&mut self, seed: u64) -> Result<(), LifelongError>;
    /// Mark a reloaded policy as a Multitask one (no draws): checkpoints and evaluation.
    fn set_multitask(&mut self);
    /// The normal draws the last `begin_task` / `begin_multitask` consumed, in order
    /// (differential checks).
    fn codebook_draws(&self) -> &[f32];
    /// Which parameters an optimiser for the current task owns, and which rows it must leave
    /// bit-identical (earlier codebook rows, other tasks' factors). `optimize_prompts` is the
    /// variant's switch, or true where the code rebuilds its optimiser after the prompts.
    fn membership(&self, optimize_prompts: bool) -> Membership;
    /// One optimiser step on `batch`.
    fn train_step(&mut self, batch: &Batch, opt: &mut AdamW, rule: &StepRule) -> StepStats;
    /// The training loss of `batch` (training mode, no step) and the squared gradient of every
    /// parameter by name (one term of EWC's Fisher); BatchNorm statistics are left untouched.
    fn squared_grads(&mut self, batch: &Batch) -> (f64, BTreeMap<String, Vec<f32>>);
    /// The current weights (and buffers) as a state dict.
    fn state(&self) -> StateDict;
    /// Replace the weights (a checkpoint of the same config and task).
    fn set_state(&mut self, state: StateDict) -> Result<(), LifelongError>;
    /// The current value of each parameter, flattened, on the training device.
    fn params(&self) -> BTreeMap<String, Tensor<1>>;
    /// A plain-device copy of `state` for rollouts of `task`.
    fn rollout(&self, state: StateDict, task: usize) -> Result<Box<dyn RolloutPolicy>, LifelongError>;
    /// Parameter names in state-dict order.
    fn param_names(&self) -> Vec<String>;
    /// Set the task index the next [`set_state`](Self::set_state) loads for, without any
    /// re-initialisation (resuming from a checkpoint saved while learning `task`).
    fn set_task(&mut self, task: usize);
    /// The optimiser's state by parameter name.
    fn export_optimizer(&self, opt: &AdamW) -> StateDict;
    /// Restore [`export_optimizer`](Self::export_optimizer)'s output onto the current parameters.
    fn import_optimizer(&self, opt: &mut AdamW, state: &StateDict) -> Result<(), LifelongError>;
}

struct PolicyLearner<P: Trainable> {
    cfg: ResolvedConfig,
    device: Device,
    policy: Option<P>,
    table: ParamTable,
    task: usize,
    multitask: bool,
    codebook_draws: Vec<f32>,
}

/// A fresh learner for `cfg.policy` drawn from `seed` on the autodiff version of `device`.
pub fn new_learner(cfg: &ResolvedConfig, seed: u64, device: &Device) -> Result<Box<dyn Learner>, LifelongError> {
    let device = device.clone().autodiff();
    fn make<P: Trainable>(cfg: &ResolvedConfig, seed: u64, device: Device) -> Result<Box<dyn Learner>, LifelongError> {
        let (policy, table) = P::init(cfg, seed, &device).map_err(LifelongError::Model)?;
        Ok(Box::new(PolicyLearner {
            cfg: cfg.clone(),
            device,
            policy: Some(policy),
            table,
            task: 0,
            multitask: false,
            codebook_draws: Vec::new(),
        }))
    }
    match cfg.policy.as_str() {
        "speci" => make::<SpeciPolicy>(cfg, seed, device),
        "resnet_t" => make::<ResnetTPolicy>(cfg, seed, device),
        "resnet_rnn" => make::<ResnetRnnPolicy>(cfg, seed, device),
        "vit_t" => make::<VitTPolicy>(cfg, seed, device),
        other => Err(LifelongError::Config(format!(
            "unknown policy `{other}`: expected speci, resnet_t, resnet_rnn or vit_t"
        ))),
    }
}

/// A plain-device rollout policy from a checkpoint (`speci eval`).
pub fn rollout_from_state(
    cfg: &ResolvedConfig,
    state: StateDict,
    task: usize,
) -> Result<Box<dyn RolloutPolicy>, LifelongError> {
    fn make<P: Trainable>(
        cfg: &ResolvedConfig,
        state: StateDict,
        task: usize,
    ) -> Result<Box<dyn RolloutPolicy>, LifelongError> {
        let (policy, _) = P::load(state, cfg, task, &Device::flex()).map_err(LifelongError::Model)?;
        Ok(Box::new(Rollout { memory: P::memory(cfg), policy }))
    }
    match cfg.policy.as_str() {
        "speci" => make::<SpeciPolicy>(cfg, state, task),
        "resnet_t" => make::<ResnetTPolicy>(cfg, state, task),
        "resnet_rnn" => make::<ResnetRnnPolicy>(cfg, state, task),
        "vit_t" => make::<VitTPolicy>(cfg, state, task),
        other => Err(LifelongError::Config(format!("unknown policy `{other}`"))),
    }
}

impl<P: Trainable> PolicyLearner<P> {
    fn policy(&self) -> &P {
        self.policy.as_ref().expect("the policy is put back after every step")
    }

    fn loss(&self, policy: &P, batch: &Batch, frozen: bool) -> Tensor<1> {
        let run = || policy.training_loss(&batch.obs, batch.task_emb.clone(), batch.actions.clone());
        if frozen {
            with_frozen_statistics(run)
        } else {
            run()
        }
    }
}

/// Every float parameter of a module, flattened, by state-dict name.
fn named_params<M: Module>(module: &M, table: &ParamTable) -> BTreeMap<String, Tensor<1>> {
    struct Named<'a> {
        table: &'a ParamTable,
        out: BTreeMap<String, Tensor<1>>,
    }
    impl ModuleVisitor for Named<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let Some(name) = self.table.names.get(&param.id) {
                let t = param.val();
                let n = t.shape().num_elements();
                self.out.insert(name.clone(), t.reshape([n]));
            }
        }
    }
    let mut v = Named { table, out: BTreeMap::new() };
    module.visit(&mut v);
    v.out
}

/// The squared gradient of every float parameter of `module` that has one, flattened, by
/// state-dict name. The gradient is read from the parameter itself: a reshaped copy (as in
/// [`named_params`]) is a new graph node whose gradient `backward` does not keep.
fn squared_grads_by_name<M: Module>(
    module: &M,
    table: &ParamTable,
    grads: &burn::tensor::Gradients,
) -> BTreeMap<String, Vec<f32>> {
    struct Squares<'a> {
        table: &'a ParamTable,
        grads: &'a burn::tensor::Gradients,
        out: BTreeMap<String, Vec<f32>>,
    }
    impl ModuleVisitor for Squares<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let (Some(name), Some(g)) = (self.table.names.get(&param.id), param.val().grad(self.grads)) {
                self.out.insert(name.clone(), to_vec_f32(&(g.clone() * g)));
            }
        }
    }
    let mut v = Squares { table, grads, out: BTreeMap::new() };
    module.visit(&mut v);
    v.out
}

impl Penalty {
    /// The penalty on `params` (the current, graph-tracked parameters).
    fn term(&self, params: &BTreeMap<String, Tensor<1>>, device: &Device) -> Tensor<1> {
        let mut total = Tensor::<1>::zeros([1], device);
        for (name, (fisher, anchor)) in &self.terms {
            if let Some(p) = params.get(name) {
                let d = p.clone() - anchor.clone();
                total = total + (fisher.clone() * d.clone() * d).sum();
            }
        }
        total * self.lambda
    }
}

impl<P: Trainable> Learner for PolicyLearner<P> {
    fn cfg(&self) -> &ResolvedConfig {
        &self.cfg
    }

    fn device(&self) -> &Device {
        &self.device
    }

    fn task(&self) -> usize {
        self.task
    }

    fn begin_task(&mut self, task: usize, seed: u64) -> Result<(), LifelongError> {
        let device = self.device.clone();
        let policy = self.policy.as_mut().expect("policy present");
        let mut drawn = Vec::new();
        let mut draw = |d: usize| {
            let v = to_vec_f32(&Tensor::<1>::random([d], Distribution::Normal(0.0, 1.0), &device));
            drawn.extend_from_slice(&v);
            v
        };
        with_seed(&device, seed, || policy.begin_task(task, &mut draw)).map_err(LifelongError::Model)?;
        self.codebook_draws = drawn;
        self.task = task;
        Ok(())
    }

    fn begin_task_with_draws(&mut self, task: usize, draws: &[f32]) -> Result<(), LifelongError> {
        let policy = self.policy.as_mut().expect("policy present");
        let mut at = 0;
        let mut short = false;
        let mut draw = |d: usize| {
            let end = (at + d).min(draws.len());
            short |= end - at < d;
            let mut v = draws[at..end].to_vec();
            v.resize(d, 0.0);
            at = end;
            v
        };
        policy.begin_task(task, &mut draw).map_err(LifelongError::Model)?;
        if short {
            return Err(LifelongError::Config(format!("begin_task({task}): the {} draws given ran out", draws.len())));
        }
        self.codebook_draws = draws[..at].to_vec();
        self.task = task;
        Ok(())
    }

    fn begin_multitask(&mut self, seed: u64) -> Result<(), LifelongError> {
        let device = self.device.clone();
        let policy = self.policy.as_mut().expect("policy present");
        let mut drawn = Vec::new();
        let mut draw = |d: usize| {
            let v = to_vec_f32(&Tensor::<1>::random([d], Distribution::Normal(0.0, 1.0), &device));
            drawn.extend_from_slice(&v);
            v
        };
        with_seed(&device, seed, || policy.begin_multitask(&mut draw)).map_err(LifelongError::Model)?;
        self.codebook_draws = drawn;
        self.task = 0;
        self.multitask = true;
        Ok(())
    }

    fn set_multitask(&mut self) {
        self.multitask = true;
        if let Some(p) = self.policy.as_mut() {
            p.mark_multitask();
        }
    }

    fn codebook_draws(&self) -> &[f32] {
        &self.codebook_draws
    }

    fn membership(&self, optimize_prompts: bool) -> Membership {
        if self.cfg.policy != "speci" {
            return Membership::default();
        }
        let frozen =
            slot_window(self.cfg.switches.prompt_task_count, self.task, self.cfg.size.skills_per_task, true).frozen;
        let m = Membership::for_codebook(&self.table, optimize_prompts, frozen);
        if self.cfg.switches.ma_task_specific && self.cfg.ablation.mode_approx {
            m.with_task_factors(&self.table, self.task)
        } else {
            m
        }
    }

    fn train_step(&mut self, batch: &Batch, opt: &mut AdamW, rule: &StepRule) -> StepStats {
        let policy = self.policy.take().expect("the policy is put back after every step");
        let loss = self.loss(&policy, batch, rule.frozen_statistics);
        let value = loss.clone().into_scalar::<f32>() as f64;
        let total = match rule.penalty {
            Some(p) => loss + p.term(&named_params(&policy, &self.table), &self.device),
            None => loss,
        };
        let grads = total.backward();
        let (next, norm) = match rule.grad_edit {
            Some(edit) => {
                let names = &self.table.names;
                opt.step_edited(policy, &grads, &mut |id, g| match names.get(&id) {
                    Some(n) => edit(n, g),
                    None => g,
                })
            }
            None => opt.step(policy, &grads),
        };
        self.policy = Some(next);
        StepStats { loss: value, grad_norm: norm }
    }

    fn squared_grads(&mut self, batch: &Batch) -> (f64, BTreeMap<String, Vec<f32>>) {
        let policy = self.policy();
        let loss = self.loss(policy, batch, true);
        let value = loss.clone().into_scalar::<f32>() as f64;
        let grads = loss.backward();
        (value, squared_grads_by_name(policy, &self.table, &grads))
    }

    fn state(&self) -> StateDict {
        self.table.export(self.policy())
    }

    fn set_state(&mut self, state: StateDict) -> Result<(), LifelongError> {
        let state = with_aliases_following(state, &self.table.aliases);
        let (mut policy, table) = P::load(state, &self.cfg, self.task, &self.device).map_err(LifelongError::Model)?;
        if self.multitask {
            policy.mark_multitask();
        }
        self.policy = Some(policy);
        self.table = table;
        Ok(())
    }

    fn params(&self) -> BTreeMap<String, Tensor<1>> {
        named_params(self.policy(), &self.table)
    }

    fn rollout(&self, state: StateDict, task: usize) -> Result<Box<dyn RolloutPolicy>, LifelongError> {
        let state = with_aliases_following(state, &self.table.aliases);
        let (mut policy, _) = P::load(state, &self.cfg, task, &Device::flex()).map_err(LifelongError::Model)?;
        if self.multitask {
            policy.mark_multitask();
        }
        Ok(Box::new(Rollout { memory: P::memory(&self.cfg), policy }))
    }

    fn param_names(&self) -> Vec<String> {
        let mut v: Vec<String> = self.table.names.values().cloned().collect();
        v.sort();
        v
    }

    fn set_task(&mut self, task: usize) {
        self.task = task;
    }

    fn export_optimizer(&self, opt: &AdamW) -> StateDict {
        opt.export_state(&self.table)
    }

    fn import_optimizer(&self, opt: &mut AdamW, state: &StateDict) -> Result<(), LifelongError> {
        opt.import_state(state, &self.table, &self.device).map_err(LifelongError::Model)
    }
}

/// A host vector as a 1-D tensor on `device` (no gradient).
pub fn host_tensor(values: Vec<f32>, device: &Device) -> Tensor<1> {
    let n = values.len();
    Tensor::from_data(TensorData::new(values, [n]), device)
}

/// `state` with each alias (a second name the checkpoint writes for a shared tensor, e.g. the
/// code's stray `proprio_mlp`) set to its parameter's value: the algorithms edit parameters by
/// name (PackNet's masks, EWC, a restored snapshot), and the edited parameter is the one the
/// model computes with, so a stale alias must follow it rather than fail the load as conflicting.
fn with_aliases_following(mut state: StateDict, aliases: &BTreeMap<String, String>) -> StateDict {
    for (alias, target) in aliases {
        if let Some(value) = state.tensors.get(target).cloned() {
            if state.tensors.contains_key(alias) {
                state.tensors.insert(alias.clone(), value);
            }
        }
    }
    state
}
