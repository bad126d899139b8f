//! The interface every policy speaks (style.md: LeRobot's `forward -> loss` / `select_action`):
//! the training loss over a window, and control steps that carry a rollout memory (the latent
//! queue of §2.13, or the LSTM state) and sample an action from the GMM head (Eq. 8).
//!
//! The lifelong trainer and the evaluation rollouts are written once against [`Policy`]; each
//! policy file keeps its own `forward` (whose outputs differ: hooks, prompt loss, alphas).

use crate::config::ResolvedConfig;
use crate::model::layers::perception::Observation;
use crate::model::layers::{gmm_sample, ActionSampler, GmmParams};
use crate::model::resnet_rnn::{LstmState, ResnetRnnPolicy};
use crate::model::resnet_t::ResnetTPolicy;
use crate::model::speci::{LatentQueue, SpeciPolicy};
use crate::model::vit_t::VitTPolicy;
use burn::tensor::Tensor;

/// What a rollout carries from one control step to the next.
pub trait RolloutMemory {
    /// Forget everything: the next step is an episode's first.
    fn reset(&mut self);
}

impl RolloutMemory for LatentQueue {
    fn reset(&mut self) {
        LatentQueue::reset(self);
    }
}

/// ResNet-RNN's LSTM state (kept only with `rnn_stateful_eval`).
impl RolloutMemory for Option<LstmState> {
    fn reset(&mut self) {
        *self = None;
    }
}

pub trait Policy {
    type Memory: RolloutMemory;

    /// An empty rollout memory for this policy under `cfg` (SPECI's queue pads per
    /// `queue_padding`; ResNet-T's and ViT-T's grow; the LSTM starts from zero).
    fn memory(cfg: &ResolvedConfig) -> Self::Memory;

    /// The training objective over a window (B, T): GMM NLL (Eq. 9) plus any auxiliary loss
    /// (SPECI's prompt loss), in training mode (dropout, batch statistics).
    fn training_loss(&self, obs: &Observation, task_emb: Tensor<2>, actions: Tensor<3>) -> Tensor<1>;

    /// One eval-mode control step (B, 1, ...): the GMM parameters of the newest step.
    fn step_params(&self, memory: &mut Self::Memory, obs: &Observation, task_emb: Tensor<2>) -> GmmParams<2, 3>;

    /// One eval-mode control step: an action (B, A) sampled from the mixture.
    fn act(
        &self,
        memory: &mut Self::Memory,
        obs: &Observation,
        task_emb: Tensor<2>,
        sampler: &mut ActionSampler,
    ) -> Tensor<2> {
        gmm_sample(&self.step_params(memory, obs, task_emb), sampler)
    }
}

impl Policy for SpeciPolicy {
    type Memory = LatentQueue;

    fn memory(cfg: &ResolvedConfig) -> LatentQueue {
        LatentQueue::new(cfg.size.seq_len, cfg.switches.queue_padding)
    }

    fn training_loss(&self, obs: &Observation, task_emb: Tensor<2>, actions: Tensor<3>) -> Tensor<1> {
        self.loss(&self.forward(obs, task_emb, true), actions).0
    }

    fn step_params(&self, memory: &mut LatentQueue, obs: &Observation, task_emb: Tensor<2>) -> GmmParams<2, 3> {
        self.step(memory, obs, task_emb)
    }
}

impl Policy for ResnetTPolicy {
    type Memory = LatentQueue;

    fn memory(cfg: &ResolvedConfig) -> LatentQueue {
        ResnetTPolicy::queue(cfg)
    }

    fn training_loss(&self, obs: &Observation, task_emb: Tensor<2>, actions: Tensor<3>) -> Tensor<1> {
        self.loss(&self.forward(obs, task_emb, true), actions)
    }

    fn step_params(&self, memory: &mut LatentQueue, obs: &Observation, task_emb: Tensor<2>) -> GmmParams<2, 3> {
        self.step(memory, obs, task_emb)
    }
}

impl Policy for VitTPolicy {
    type Memory = LatentQueue;

    fn memory(cfg: &ResolvedConfig) -> LatentQueue {
        VitTPolicy::queue(cfg)
    }

    fn training_loss(&self, obs: &Observation, task_emb: Tensor<2>, actions: Tensor<3>) -> Tensor<1> {
        self.loss(&self.forward(obs, task_emb, true), actions)
    }

    fn step_params(&self, memory: &mut LatentQueue, obs: &Observation, task_emb: Tensor<2>) -> GmmParams<2, 3> {
        self.step(memory, obs, task_emb)
    }
}

impl Policy for ResnetRnnPolicy {
    type Memory = Option<LstmState>;

    fn memory(_cfg: &ResolvedConfig) -> Option<LstmState> {
        None
    }

    fn training_loss(&self, obs: &Observation, task_emb: Tensor<2>, actions: Tensor<3>) -> Tensor<1> {
        self.loss(&self.forward(obs, task_emb, true), actions)
    }

    fn step_params(&self, memory: &mut Option<LstmState>, obs: &Observation, task_emb: Tensor<2>) -> GmmParams<2, 3> {
        self.step(memory, obs, task_emb)
    }
}
