//! ViT-T baseline (LIBERO's BCViLTPolicy; reference_spec.md §3.3; mirrors
//! `reference_py/speci_ref/policies/vit_t.py`).
//!
//! Spatial stage per step: patch tokens of both cameras (conv 7x7/2 + BN + ReLU, then an 8x8 patch
//! conv + BN) with learned position and modality embeddings, a language token, and a learned
//! spatial token in front; a full-attention transformer; the spatial token, down-sampled,
//! summarises the step. Temporal stage: tokens [lang, spatial summary, joint, gripper] per step,
//! sinusoidal PE, a block-causal transformer, the language slot into the GMM head. The inference
//! queue grows from 1 to T.

use crate::config::{QueuePadding, ResolvedConfig};
use crate::model::layers::decoders::{ActionDecoder, ActionDecoderDims};
use crate::model::layers::perception::{ExtraModalityTokens, LanguageEncoder, Observation};
use crate::model::layers::resnet::ConvGeometry;
use crate::model::layers::{gmm_nll, AttentionDims, BatchNorm2d, Conv2d, GmmHead, GmmParams, Linear};
use crate::model::resnet_t::{decode_plain, decode_plain_newest, last_step_head, pe_buffer};
use crate::model::speci::{LatentQueue, ACTION_DIM};
use crate::model::state::{Init, VarBuilder};
use crate::model::ModelError;
use burn::module::{Module, Param};
use burn::tensor::{activation, Tensor};

/// Patch size of the second convolution.
pub const PATCH: usize = 8;
const CAMERAS: usize = 2;

/// `PatchEncoder`: conv.{0: Conv2d 7x7/2 no bias, 1: BN, 2: ReLU}, `proj` (8x8/8 with bias), `bn`.
#[derive(Module, Debug)]
pub struct PatchEncoder {
    pub conv: Conv2d,
    pub conv_bn: BatchNorm2d,
    pub proj: Conv2d,
    pub bn: BatchNorm2d,
}

impl PatchEncoder {
    pub fn new(vb: &VarBuilder, width: usize, embed: usize) -> Self {
        PatchEncoder {
            conv: Conv2d::new(
                &vb.pp("conv").pp(0),
                3,
                width,
                ConvGeometry::new(7, 2, 3),
                false,
                Init::TorchDefault { fan_in: 3 * 49 },
            ),
            conv_bn: BatchNorm2d::new(&vb.pp("conv").pp(1), width),
            proj: Conv2d::new(
                &vb.pp("proj"),
                width,
                embed,
                ConvGeometry::new(PATCH, PATCH, 0),
                true,
                Init::TorchDefault { fan_in: width * PATCH * PATCH },
            ),
            bn: BatchNorm2d::new(&vb.pp("bn"), embed),
        }
    }

    /// (N, 3, H, W) -> (N, patches, embed), patches in row-major order.
    pub fn forward(&self, x: Tensor<4>, train: bool) -> Tensor<3> {
        let h = activation::relu(self.conv_bn.forward(self.conv.forward(x), train));
        let y = self.bn.forward(self.proj.forward(h), train);
        let [n, c, ph, pw] = y.dims();
        y.reshape([n, c, ph * pw]).swap_dims(1, 2)
    }
}

#[derive(Module, Debug)]
pub struct VitTPolicy {
    pub encoders: Vec<PatchEncoder>,
    pub language_encoder_spatial: LanguageEncoder,
    /// (1, 1, Ep).
    pub spatial_token: Param<Tensor<3>>,
    /// (1, 2 * patches, Ep).
    pub patch_pos_embed: Param<Tensor<3>>,
    /// (1, 3, Ep): rows cam0, cam1, sentence.
    pub modality_embed: Param<Tensor<3>>,
    pub spatial_transformer: ActionDecoder,
    pub spatial_down_sample: Linear,
    pub extra_encoder: ExtraModalityTokens,
    pub language_encoder_temporal: LanguageEncoder,
    pub inv_freq: Tensor<1>,
    pub temporal_transformer: ActionDecoder,
    pub policy_head: GmmHead,
    pub patches: usize,
}

#[derive(Debug, Clone)]
pub struct VitTForward {
    /// Per camera (B*T, patches, Ep).
    pub patches: Vec<Tensor<3>>,
    /// Spatial transformer output (B*T, 1 + 2 * patches + 1, Ep).
    pub spatial: Tensor<3>,
    /// (B, T, 2, Et).
    pub extra: Tensor<4>,
    /// Temporal transformer output (B, T*4, Et).
    pub temporal: Tensor<3>,
    pub head: GmmParams<3, 4>,
}

fn decoder_dims(
    layers: usize,
    dim: usize,
    heads: usize,
    head_size: usize,
    mlp: usize,
    dropout: f64,
) -> ActionDecoderDims {
    ActionDecoderDims { layers, attention: AttentionDims { dim, heads, head_size, dropout }, mlp_hidden: mlp }
}

impl VitTPolicy {
    pub fn new(vb: &VarBuilder, cfg: &ResolvedConfig) -> Result<Self, ModelError> {
        let s = &cfg.size;
        let (ep, et) = (s.vit_patch_embed, s.vit_temporal_embed);
        let patches = (s.image_size / 2 / PATCH).pow(2);
        let bad = |message| ModelError::Invalid { what: "ViT-T".into(), message };
        let spatial = decoder_dims(
            s.vit_spatial_layers,
            ep,
            s.vit_spatial_heads,
            s.vit_spatial_head_size,
            s.vit_spatial_mlp,
            s.dropout,
        );
        let temporal = decoder_dims(
            s.vit_temporal_layers,
            et,
            s.vit_temporal_heads,
            s.vit_temporal_head_size,
            s.vit_temporal_mlp,
            s.dropout,
        );
        Ok(VitTPolicy {
            encoders: (0..CAMERAS).map(|i| PatchEncoder::new(&vb.pp("encoders").pp(i), s.resnet_width, ep)).collect(),
            language_encoder_spatial: LanguageEncoder::new(&vb.pp("language_encoder_spatial"), s.text_dim, ep),
            spatial_token: vb.param("spatial_token", [1, 1, ep], Init::Normal(1.0)),
            patch_pos_embed: vb.param("patch_pos_embed", [1, patches * CAMERAS, ep], Init::Normal(1.0)),
            modality_embed: vb.param("modality_embed", [1, CAMERAS + 1, ep], Init::Normal(1.0)),
            spatial_transformer: ActionDecoder::new(&vb.pp("spatial_transformer"), cfg, spatial, None).map_err(bad)?,
            spatial_down_sample: Linear::new(&vb.pp("spatial_down_sample"), ep, et, true),
            extra_encoder: ExtraModalityTokens::new(&vb.pp("extra_encoder"), et),
            language_encoder_temporal: LanguageEncoder::new(&vb.pp("language_encoder_temporal"), s.text_dim, et),
            inv_freq: pe_buffer(vb, et),
            temporal_transformer: ActionDecoder::new(&vb.pp("temporal_transformer"), cfg, temporal, None)
                .map_err(bad)?,
            policy_head: GmmHead::new(
                &vb.pp("policy_head"),
                et,
                ACTION_DIM,
                s.gmm_hidden,
                s.gmm_layers,
                s.gmm_modes,
                s.gmm_min_std,
            ),
            patches,
        })
    }

    /// Per step [lang, spatial summary, joint, gripper]: tokens (B, T, 4, Et), with the stage outputs.
    fn encode(
        &self,
        obs: &Observation,
        task_emb: Tensor<2>,
        train: bool,
    ) -> (Tensor<4>, Vec<Tensor<3>>, Tensor<3>, Tensor<4>) {
        let [b, t, _] = obs.joint_states.dims();
        let patches: Vec<Tensor<3>> = self
            .encoders
            .iter()
            .zip([&obs.agentview, &obs.eye_in_hand])
            .map(|(enc, x)| {
                let [_, _, c, h, w] = x.dims();
                enc.forward(x.clone().reshape([b * t, c, h, w]), train)
            })
            .collect();
        let ep = self.spatial_token.dims()[2];
        let x = Tensor::cat(patches.clone(), 1) + self.patch_pos_embed.val();
        let lang = self.language_encoder_spatial.forward(task_emb.clone());
        let lang = lang.reshape([b, 1, ep]).expand([b, t, ep]).reshape([b * t, 1, ep]);
        let x = Tensor::cat(vec![x, lang], 1) + self.modality_rows();
        let token = self.spatial_token.val().expand([b * t, 1, ep]);
        let spatial = self.spatial_transformer.forward(Tensor::cat(vec![token, x], 1), None, None, train);
        let summary = self.spatial_down_sample.forward(spatial.clone().narrow(1, 0, 1));
        let et = summary.dims()[2];
        let summary = summary.reshape([b, t, 1, et]);
        let lang_t = self.language_encoder_temporal.forward(task_emb).reshape([b, 1, 1, et]).expand([b, t, 1, et]);
        let extra = self.extra_encoder.forward(obs.joint_states.clone(), obs.gripper_states.clone());
        (Tensor::cat(vec![lang_t, summary, extra.clone()], 2), patches, spatial, extra)
    }

    /// `modality_embed[:, modality_idx]`: row c for the patches of camera c, the last row for the sentence.
    fn modality_rows(&self) -> Tensor<3> {
        let m = self.modality_embed.val();
        let ep = m.dims()[2];
        let mut rows: Vec<Tensor<3>> =
            (0..CAMERAS).map(|c| m.clone().narrow(1, c, 1).expand([1, self.patches, ep])).collect();
        rows.push(m.narrow(1, CAMERAS, 1));
        Tensor::cat(rows, 1)
    }

    pub fn forward(&self, obs: &Observation, task_emb: Tensor<2>, train: bool) -> VitTForward {
        let (tokens, patches, spatial, extra) = self.encode(obs, task_emb, train);
        let (temporal, h) = decode_plain(&self.temporal_transformer, &self.inv_freq, tokens, train);
        VitTForward { patches, spatial, extra, temporal, head: self.policy_head.forward(h) }
    }

    pub fn loss(&self, out: &VitTForward, actions: Tensor<3>) -> Tensor<1> {
        gmm_nll(&out.head, actions)
    }

    pub fn queue(cfg: &ResolvedConfig) -> LatentQueue {
        LatentQueue::new(cfg.size.seq_len, QueuePadding::Grow)
    }

    pub fn step(&self, queue: &mut LatentQueue, obs: &Observation, task_emb: Tensor<2>) -> GmmParams<2, 3> {
        let (tokens, _, _, _) = self.encode(obs, task_emb, false);
        let window = queue.push(tokens);
        last_step_head(&self.policy_head, decode_plain_newest(&self.temporal_transformer, &self.inv_freq, window))
    }
}
