//! SPECI: perception -> skill inference (codebook + prefix-tuning) -> action execution -> GMM
//! (paper Sec. III, Fig. 2; reference_spec.md §2; mirrors `reference_py/speci_ref/policies/speci.py`).
//!
//! The three ablation switches of Table III (`hier`, `codebook`, `mode_approx`) build every
//! combination: the first stage is a skill decoder (codebook and/or mode approximation) or a
//! plain decoder; with `hier` a second, action-execution decoder follows (the PE is added again
//! before it); the head reads the language-slot token (index 0) of every step. Parameter names are
//! the authors' state-dict keys (`CP_U.weight`, `prompt.e_k_0`,
//! `temporal_transformer_skill.layers.0.1.qkv.weight`, ...).

use crate::config::ResolvedConfig;
use crate::model::codebook::SkillCodebook;
use crate::model::layers::decoders::{ActionDecoder, ActionDecoderDims, SkillDecoder};
use crate::model::layers::perception::{Encoded, Observation, Perception};
use crate::model::layers::{block_causal_mask, gmm_nll, inv_freq, position_encoding, GmmHead, GmmParams};
use crate::model::mode_approx::ModeApprox;
use crate::model::state::{to_vec_f32, StateDict, VarBuilder};
use burn::module::Module;
use burn::tensor::{Bool, Device, Tensor, TensorData};

/// Tokens per step: [lang, joint, gripper, agentview, eye_in_hand].
pub const TOKENS_PER_STEP: usize = 5;
/// Action dimension (LIBERO: 6-DoF end-effector delta + gripper): the simulator's action, which
/// the model may not import (`data` checks that the two agree).
pub const ACTION_DIM: usize = 7;
/// Base of the sinusoidal position encoding (§2.5: 10, not 10000).
pub const PE_BASE: f64 = 10.0;

/// The first temporal stage: a skill decoder, or a plain decoder when SPECI's modules are ablated.
#[derive(Module, Debug)]
pub enum FirstStage {
    Skill(SkillDecoder),
    Plain(ActionDecoder),
}

#[derive(Module, Debug)]
pub struct SpeciPolicy {
    pub ma: Option<ModeApprox>,
    pub perception: Perception,
    /// `temporal_position_encoding_fn.inv_freq`.
    pub inv_freq: Tensor<1>,
    /// `temporal_transformer_skill` with `hier`, else `temporal_transformer`.
    pub first: FirstStage,
    /// `temporal_transformer_action` (only with `hier`).
    pub action: Option<ActionDecoder>,
    /// `prompt` (only with `codebook`).
    pub prompt: Option<SkillCodebook>,
    pub policy_head: GmmHead,
}

/// Everything one training forward computes (the golden whole-model cases compare all of it).
#[derive(Debug, Clone)]
pub struct SpeciForward {
    pub encoded: Encoded,
    /// Output of the first decoder (B, N, E).
    pub first: Tensor<3>,
    /// Output of the action decoder (B, N, E), with `hier`.
    pub action: Option<Tensor<3>>,
    pub head: GmmParams<3, 4>,
    pub prompt_loss: Tensor<1>,
    pub alphas: Vec<Tensor<3>>,
}

fn err(e: String) -> crate::model::ModelError {
    crate::model::ModelError::Invalid { what: "SPECI policy".into(), message: e }
}

impl SpeciPolicy {
    /// Build under `vb` (the policy-level names). Codebook tensors start at zero: load them, or
    /// call `expand(0)` on `prompt` as the reference's constructor does.
    pub fn new(vb: &VarBuilder, cfg: &ResolvedConfig) -> Result<Self, crate::model::ModelError> {
        let (s, ab) = (&cfg.size, cfg.ablation);
        let e = s.embed_size;
        let ma = ab.mode_approx.then(|| ModeApprox::new(vb, cfg));
        let perception = Perception::new(vb, cfg, e);
        let freqs = inv_freq(e, PE_BASE);
        let n_freq = freqs.len();
        let inv_freq = vb
            .pp("temporal_position_encoding_fn")
            .buffer("inv_freq", [n_freq], move |d| Tensor::from_data(TensorData::new(freqs, [n_freq]), d));
        let first_name = if ab.hier { "temporal_transformer_skill" } else { "temporal_transformer" };
        let dims = ActionDecoderDims::from_size(cfg);
        let first = if ab.codebook || ab.mode_approx {
            FirstStage::Skill(SkillDecoder::new(&vb.pp(first_name), cfg, ma.as_ref(), ab.codebook).map_err(err)?)
        } else {
            FirstStage::Plain(ActionDecoder::new(&vb.pp(first_name), cfg, dims, None).map_err(err)?)
        };
        let action = if ab.hier {
            Some(ActionDecoder::new(&vb.pp("temporal_transformer_action"), cfg, dims, ma.as_ref()).map_err(err)?)
        } else {
            None
        };
        let prompt = ab.codebook.then(|| SkillCodebook::new(&vb.pp("prompt"), cfg));
        let policy_head =
            GmmHead::new(&vb.pp("policy_head"), e, ACTION_DIM, s.gmm_hidden, s.gmm_layers, s.gmm_modes, s.gmm_min_std);
        Ok(SpeciPolicy { ma, perception, inv_freq, first, action, prompt, policy_head })
    }

    /// A fresh policy from the seeded device RNG, the codebook expanded for task 0 (rows [0, M)
    /// orthonormal, the rest zero), as the reference's constructor leaves it. Same seed, same bits.
    pub fn init(
        cfg: &ResolvedConfig,
        seed: u64,
        device: &Device,
    ) -> Result<(Self, crate::model::ParamTable), crate::model::ModelError> {
        crate::model::state::with_seed(device, seed, || {
            let vb = VarBuilder::init(seed, device);
            let mut policy = Self::new(&vb, cfg)?;
            let table = vb.finish()?;
            if let Some(cb) = &mut policy.prompt {
                cb.expand(0, |d| {
                    to_vec_f32(&Tensor::<1>::random([d], burn::tensor::Distribution::Normal(0.0, 1.0), device))
                })
                .map_err(|e| err(e.to_string()))?;
            }
            Ok((policy, table))
        })
    }

    /// Load a state dict saved after `task` codebook expansions. Fails, listing every missing /
    /// extra / mis-shaped tensor, when it does not fit `cfg`; a checkpoint of the other variant is
    /// recognised and named. Nothing is half-loaded: on error no policy is returned.
    pub fn load(
        state: StateDict,
        cfg: &ResolvedConfig,
        task: usize,
        device: &Device,
    ) -> Result<(Self, crate::model::ParamTable), crate::model::ModelError> {
        let found = checkpoint_variant(&state);
        let vb = VarBuilder::load(state, device);
        let mut policy = Self::new(&vb, cfg)?;
        let table = vb.finish().map_err(|problems| match found {
            Some(found) if found != cfg.variant => crate::model::ModelError::WrongVariant {
                expected: cfg.variant.clone(),
                found: found.to_owned(),
                problems,
            },
            _ => crate::model::ModelError::Load(problems),
        })?;
        policy.set_task(task)?;
        Ok((policy, table))
    }

    /// Point the codebook window and the task-specific factors at task `task` (no re-initialisation;
    /// for a state dict saved after `task` expansions).
    pub fn set_task(&mut self, task: usize) -> Result<(), crate::model::ModelError> {
        if let Some(cb) = &mut self.prompt {
            cb.task_count = task;
        }
        if let Some(ma) = &mut self.ma {
            ma.set_task(task).map_err(err)?;
        }
        Ok(())
    }

    fn position_encoding(&self, steps: usize, device: &Device) -> Tensor<2> {
        let freqs = to_vec_f32(&self.inv_freq);
        position_encoding(&freqs, steps, device)
    }

    /// tokens (B, T, 5, E) -> decoder outputs and the language-slot features (B, T, E).
    fn decode(
        &self,
        tokens: Tensor<4>,
        train: bool,
    ) -> (Tensor<3>, Option<Tensor<3>>, Tensor<3>, Tensor<1>, Vec<Tensor<3>>) {
        let [b, t, m, e] = tokens.dims();
        let (first, pe, prompt_loss, alphas) = self.first_stage(tokens, train);
        let action = self.action.as_ref().map(|dec| {
            let (x, mask) = action_input(&first, pe, t, m);
            dec.forward(x, Some(&mask), self.ma.as_ref(), train)
        });
        let last = action.clone().unwrap_or_else(|| first.clone());
        let h = last.reshape([b, t, m, e]).narrow(2, 0, 1).reshape([b, t, e]);
        (first, action, h, prompt_loss, alphas)
    }

    /// Eval mode, the newest step's language-slot feature alone (B, 1, E): `decode(..).2`'s last
    /// step, with the action decoder's last layer run for that one token
    /// ([`ActionDecoder::forward_row`]).
    fn decode_newest(&self, tokens: Tensor<4>) -> Tensor<3> {
        let [_, t, m, _] = tokens.dims();
        let (first, pe, _, _) = self.first_stage(tokens, false);
        let newest = (t - 1) * m;
        match &self.action {
            Some(dec) => {
                let (x, mask) = action_input(&first, pe, t, m);
                dec.forward_row(x, &mask, self.ma.as_ref(), newest)
            }
            None => first.narrow(1, newest, 1),
        }
    }

    /// The first decoder over tokens + PE: its output (B, T·M, E), the PE (1, T, 1, E), the
    /// prompt loss and the selection weights.
    fn first_stage(&self, tokens: Tensor<4>, train: bool) -> (Tensor<3>, Tensor<4>, Tensor<1>, Vec<Tensor<3>>) {
        let [b, t, m, e] = tokens.dims();
        let device = tokens.device();
        let pe = self.position_encoding(t, &device).reshape([1, t, 1, e]);
        let x = (tokens + pe.clone()).reshape([b, t * m, e]);
        match &self.first {
            FirstStage::Skill(dec) => {
                let out = dec.forward(x, m, self.ma.as_ref(), self.prompt.as_ref(), train);
                (out.x, pe, out.prompt_loss, out.alphas)
            }
            FirstStage::Plain(dec) => {
                let mask = block_causal_mask(t, m).to_tensor(&device);
                (dec.forward(x, Some(&mask), None, train), pe, Tensor::zeros([1], &device), Vec::new())
            }
        }
    }

    /// The training forward over a window (B, T): GMM parameters per step, prompt loss, hooks.
    pub fn forward(&self, obs: &Observation, task_emb: Tensor<2>, train: bool) -> SpeciForward {
        let encoded = self.perception.encode(obs, task_emb, train);
        let (first, action, h, prompt_loss, alphas) = self.decode(encoded.tokens.clone(), train);
        let head = self.policy_head.forward(h);
        SpeciForward { encoded, first, action, head, prompt_loss, alphas }
    }

    /// Total loss = GMM NLL (mean over B, T) + prompt loss (§2.12); also returns the NLL.
    pub fn loss(&self, out: &SpeciForward, actions: Tensor<3>) -> (Tensor<1>, Tensor<1>) {
        let nll = gmm_nll(&out.head, actions);
        (nll.clone() + out.prompt_loss.clone(), nll)
    }
}

/// The action decoder's input: the first decoder's output (B, T·M, E) with the position
/// encoding (1, T, 1, E) added again, and the block-causal mask over T steps of M tokens.
fn action_input(first: &Tensor<3>, pe: Tensor<4>, t: usize, m: usize) -> (Tensor<3>, Tensor<2, Bool>) {
    let [b, _, e] = first.dims();
    let x = (first.clone().reshape([b, t, m, e]) + pe).reshape([b, t * m, e]);
    (x, block_causal_mask(t, m).to_tensor(&first.device()))
}

/// Which variant preset a SPECI state dict was saved from, judged by its mode-approximation
/// tensors: `paper` = CP core (`CP_lambda`), attention only; `official` = Tucker core (`CP_C`) and
/// CP-MLPs (`*.mlp_CP`). `None` when it is neither (an ablation or another policy).
pub fn checkpoint_variant(state: &StateDict) -> Option<&'static str> {
    let has = |name: &str| state.tensors.contains_key(name);
    let mlp = state.tensors.keys().any(|k| k.ends_with(".mlp_CP"));
    match (has("CP_lambda"), has("CP_C"), mlp) {
        (true, false, false) => Some("paper"),
        (false, true, true) => Some("official"),
        _ => None,
    }
}

/// The inference queue of encoder outputs (§2.13, §7.26): SPECI stores the first step T times
/// (`RepeatFirst`); the baselines let the window grow from 1 to T (`Grow`). Only the last T are kept.
#[derive(Debug, Clone)]
pub struct LatentQueue {
    pub length: usize,
    pub padding: crate::config::QueuePadding,
    items: Vec<Tensor<4>>,
}

impl LatentQueue {
    pub fn new(length: usize, padding: crate::config::QueuePadding) -> Self {
        LatentQueue { length, padding, items: Vec::new() }
    }

    /// z (B, 1, M, E) -> the window (B, t, M, E), t <= T.
    pub fn push(&mut self, z: Tensor<4>) -> Tensor<4> {
        self.items.push(z.clone());
        if self.items.len() < self.length && self.padding == crate::config::QueuePadding::RepeatFirst {
            self.items.extend(std::iter::repeat_n(z, self.length - 1));
        }
        while self.items.len() > self.length {
            self.items.remove(0);
        }
        Tensor::cat(self.items.clone(), 1)
    }

    pub fn reset(&mut self) {
        self.items.clear();
    }
}

impl SpeciPolicy {
    /// One control step in eval mode (`get_action`): encode the step (B, 1, ...), push it on the
    /// queue, decode the window, and return the GMM parameters of the newest step (B, K, A) / (B, K).
    pub fn step(&self, queue: &mut LatentQueue, obs: &Observation, task_emb: Tensor<2>) -> GmmParams<2, 3> {
        let z = self.perception.encode(obs, task_emb, false).tokens;
        let window = queue.push(z);
        let b = window.dims()[0];
        let p = self.policy_head.forward(self.decode_newest(window));
        let (k, a) = (self.policy_head.modes, self.policy_head.action_dim);
        GmmParams {
            means: p.means.reshape([b, k, a]),
            stds: p.stds.reshape([b, k, a]),
            logits: p.logits.reshape([b, k]),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Ablation;
    use crate::model::state::with_seed;
    use burn::tensor::Distribution;

    /// The control step's shortened last layer gives the full decode's newest step: both
    /// variants, quick size (two layers per decoder, so one full layer precedes the shortened
    /// one), a window of random tokens.
    #[test]
    fn the_newest_step_alone_matches_the_full_decode() {
        for variant in ["paper", "official"] {
            let cfg = ResolvedConfig::resolve(
                &crate::config::default_configs_dir(),
                "speci",
                "quick",
                variant,
                Ablation::default(),
            )
            .unwrap();
            let device = Device::flex();
            let policy = with_seed(&device, 5, || SpeciPolicy::new(&VarBuilder::init(5, &device), &cfg).unwrap());
            assert!(
                policy.action.as_ref().is_some_and(|a| a.layers.len() >= 2),
                "{variant}: the case needs an earlier layer"
            );
            let s = &cfg.size;
            let tokens = with_seed(&device, 11, || {
                Tensor::<4>::random([2, s.seq_len, 5, s.embed_size], Distribution::Normal(0.0, 1.0), &device)
            });
            let (_, _, h, _, _) = policy.decode(tokens.clone(), false);
            let full = to_vec_f32(&h.narrow(1, s.seq_len - 1, 1));
            let newest = to_vec_f32(&policy.decode_newest(tokens));
            assert_eq!(full.len(), newest.len());
            for (a, b) in newest.iter().zip(&full) {
                assert!((a - b).abs() <= 1e-6 * (1.0 + b.abs()), "{variant}: {a} vs {b}");
            }
        }
    }
}
