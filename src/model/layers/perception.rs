//! Multimodal perception and fusion (paper Sec. III-B; reference_spec.md §2.2-2.4; mirrors
//! `reference_py/speci_ref/perception.py::{LanguageEncoder, ExtraModalityTokens, spatial_encode}`).
//!
//! Token order per step: [lang, joint, gripper, agentview, eye_in_hand]. FiLM reads the raw text
//! embedding repeated over T; the language token is one Linear of it.

use super::linear::Linear;
use super::resnet::ResnetEncoder;
use crate::config::ResolvedConfig;
use crate::model::state::VarBuilder;
use burn::module::Module;
use burn::tensor::{Device, Distribution, Tensor};

/// Proprio modalities in token order, with their widths (the simulator's observation widths:
/// `data` checks that they agree).
pub const PROPRIO: [(&str, usize); 2] = [("joint_states", 7), ("gripper_states", 2)];

/// The code's `MLPEncoder` with num_layers = 1 (`language_encoder.projection.0`).
#[derive(Module, Debug)]
pub struct LanguageEncoder {
    pub projection: Linear,
}

impl LanguageEncoder {
    pub fn new(vb: &VarBuilder, text_dim: usize, out_dim: usize) -> Self {
        LanguageEncoder { projection: Linear::new(&vb.pp("projection").pp(0), text_dim, out_dim, true) }
    }

    pub fn forward(&self, task_emb: Tensor<2>) -> Tensor<2> {
        self.projection.forward(task_emb)
    }
}

/// One Linear per proprio modality (`extra_encoder.encoders.{0,1}.0`), stacked as tokens (B, T, 2, E).
/// The code's stray `proprio_mlp` attribute (the last encoder again) is kept as an alias.
#[derive(Module, Debug)]
pub struct ExtraModalityTokens {
    pub encoders: Vec<Linear>,
}

impl ExtraModalityTokens {
    pub fn new(vb: &VarBuilder, out_dim: usize) -> Self {
        let encoders = PROPRIO
            .iter()
            .enumerate()
            .map(|(i, &(_, d))| Linear::new(&vb.pp("encoders").pp(i).pp(0), d, out_dim, true))
            .collect();
        let last = PROPRIO.len() - 1;
        for p in ["weight", "bias"] {
            vb.alias(&format!("proprio_mlp.0.{p}"), &format!("encoders.{last}.0.{p}"));
        }
        ExtraModalityTokens { encoders }
    }

    /// joint (B, T, 7), gripper (B, T, 2) -> (B, T, 2, E).
    pub fn forward(&self, joint: Tensor<3>, gripper: Tensor<3>) -> Tensor<4> {
        let tokens = vec![self.encoders[0].forward(joint), self.encoders[1].forward(gripper)];
        Tensor::stack(tokens, 2)
    }
}

/// One time window of observations: images (B, T, 3, S, S) in [0, 1], proprio (B, T, d).
#[derive(Debug, Clone)]
pub struct Observation {
    pub agentview: Tensor<5>,
    pub eye_in_hand: Tensor<5>,
    pub joint_states: Tensor<3>,
    pub gripper_states: Tensor<3>,
}

impl Observation {
    /// A window of random observations from the device RNG (tests, property checks): images
    /// U[0, 1) (B, T, 3, S, S), joint (B, T, 7) and gripper (B, T, 2) states N(0, 1), drawn in
    /// that order. Draw inside `with_seed` for reproducible values.
    pub fn random(batch: usize, steps: usize, image_size: usize, device: &Device) -> Self {
        let image = || Tensor::random([batch, steps, 3, image_size, image_size], Distribution::Default, device);
        Observation {
            agentview: image(),
            eye_in_hand: image(),
            joint_states: Tensor::random([batch, steps, 7], Distribution::Normal(0.0, 1.0), device),
            gripper_states: Tensor::random([batch, steps, 2], Distribution::Normal(0.0, 1.0), device),
        }
    }
}

/// The perception modules of a policy under the authors' policy-level names.
#[derive(Module, Debug)]
pub struct Perception {
    /// `encoders.0` (agentview), `encoders.1` (eye_in_hand).
    pub encoders: Vec<ResnetEncoder>,
    pub language_encoder: LanguageEncoder,
    pub extra_encoder: ExtraModalityTokens,
}

/// What `spatial_encode` computes, with the per-module outputs the golden cases hook.
#[derive(Debug, Clone)]
pub struct Encoded {
    /// (B, T, 5, E).
    pub tokens: Tensor<4>,
    /// Per camera (B*T, E).
    pub cameras: Vec<Tensor<2>>,
    /// (B, E).
    pub language: Tensor<2>,
    /// (B, T, 2, E).
    pub extra: Tensor<4>,
}

impl Perception {
    pub fn new(vb: &VarBuilder, cfg: &ResolvedConfig, out_dim: usize) -> Self {
        let s = &cfg.size;
        let encoders = (0..2)
            .map(|i| ResnetEncoder::new(&vb.pp("encoders").pp(i), s.image_size, s.resnet_width, s.text_dim, out_dim))
            .collect();
        Perception {
            encoders,
            language_encoder: LanguageEncoder::new(&vb.pp("language_encoder"), s.text_dim, out_dim),
            extra_encoder: ExtraModalityTokens::new(&vb.pp("extra_encoder"), out_dim),
        }
    }

    /// Tokens (B, T, 5, E) in the order [lang, joint, gripper, agentview, eye_in_hand].
    pub fn encode(&self, obs: &Observation, task_emb: Tensor<2>, train: bool) -> Encoded {
        let extra = self.extra_encoder.forward(obs.joint_states.clone(), obs.gripper_states.clone());
        let [b, t, _, e] = extra.dims();
        let language = self.language_encoder.forward(task_emb.clone());
        let lang_tok = language.clone().reshape([b, 1, 1, e]).expand([b, t, 1, e]);
        let text_dim = task_emb.dims()[1];
        let film_lang = task_emb.reshape([b, 1, text_dim]).expand([b, t, text_dim]).reshape([b * t, text_dim]);
        let cameras: Vec<Tensor<2>> = self
            .encoders
            .iter()
            .zip([&obs.agentview, &obs.eye_in_hand])
            .map(|(enc, x)| {
                let [_, _, c, h, w] = x.dims();
                enc.forward(x.clone().reshape([b * t, c, h, w]), film_lang.clone(), train)
            })
            .collect();
        let mut tokens = vec![lang_tok, extra.clone()];
        tokens.extend(cameras.iter().map(|y| y.clone().reshape([b, t, 1, e])));
        Encoded { tokens: Tensor::cat(tokens, 2), cameras, language, extra }
    }
}
