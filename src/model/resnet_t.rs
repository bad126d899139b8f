//! ResNet-T baseline (LIBERO's BCTransformerPolicy as in the SPECI fork; reference_spec.md §3.1;
//! mirrors `reference_py/speci_ref/policies/resnet_t.py`).
//!
//! SPECI's perception, one plain temporal transformer (`temporal_transformer`, no codebook, no mode
//! approximation, depth `resnet_t_layers`), the language-slot token of every step into the GMM head.
//! The inference queue grows from 1 to T (no padding), as in the code.

use crate::config::{QueuePadding, ResolvedConfig};
use crate::model::layers::decoders::{ActionDecoder, ActionDecoderDims};
use crate::model::layers::perception::{Encoded, Observation, Perception};
use crate::model::layers::{block_causal_mask, gmm_nll, inv_freq, position_encoding, GmmHead, GmmParams};
use crate::model::speci::{LatentQueue, ACTION_DIM, PE_BASE};
use crate::model::state::{to_vec_f32, VarBuilder};
use crate::model::ModelError;
use burn::module::Module;
use burn::tensor::{Bool, Tensor, TensorData};

#[derive(Module, Debug)]
pub struct ResnetTPolicy {
    pub perception: Perception,
    pub inv_freq: Tensor<1>,
    pub temporal_transformer: ActionDecoder,
    pub policy_head: GmmHead,
}

/// One training forward: the encoder outputs, the decoder output (B, N, E) and the head.
#[derive(Debug, Clone)]
pub struct ResnetTForward {
    pub encoded: Encoded,
    pub decoded: Tensor<3>,
    pub head: GmmParams<3, 4>,
}

/// The `inv_freq` buffer of `temporal_position_encoding_fn` for width `e`.
pub(crate) fn pe_buffer(vb: &VarBuilder, e: usize) -> Tensor<1> {
    let freqs = inv_freq(e, PE_BASE);
    let n = freqs.len();
    vb.pp("temporal_position_encoding_fn")
        .buffer("inv_freq", [n], move |d| Tensor::from_data(TensorData::new(freqs, [n]), d))
}

/// tokens (B, T, M, E) + PE -> block-causal decoder -> (decoder output (B, T*M, E), slot-0 features (B, T, E)).
pub(crate) fn decode_plain(
    dec: &ActionDecoder,
    inv_freq: &Tensor<1>,
    tokens: Tensor<4>,
    train: bool,
) -> (Tensor<3>, Tensor<3>) {
    let [b, t, m, e] = tokens.dims();
    let (x, mask) = positioned(inv_freq, tokens);
    let out = dec.forward(x, Some(&mask), None, train);
    let h = out.clone().reshape([b, t, m, e]).narrow(2, 0, 1).reshape([b, t, e]);
    (out, h)
}

/// Eval mode, [`decode_plain`]'s `h` at the newest step alone (B, 1, E), through
/// [`ActionDecoder::forward_row`].
pub(crate) fn decode_plain_newest(dec: &ActionDecoder, inv_freq: &Tensor<1>, tokens: Tensor<4>) -> Tensor<3> {
    let [_, t, m, _] = tokens.dims();
    let (x, mask) = positioned(inv_freq, tokens);
    dec.forward_row(x, &mask, None, (t - 1) * m)
}

/// tokens (B, T, M, E) + the position encoding, flattened to (B, T·M, E), and the block-causal mask.
fn positioned(inv_freq: &Tensor<1>, tokens: Tensor<4>) -> (Tensor<3>, Tensor<2, Bool>) {
    let [b, t, m, e] = tokens.dims();
    let device = tokens.device();
    let pe = position_encoding(&to_vec_f32(inv_freq), t, &device).reshape([1, t, 1, e]);
    ((tokens + pe).reshape([b, t * m, e]), block_causal_mask(t, m).to_tensor(&device))
}

/// The head at the newest step of `h` (B, t, E): (B, K, A) / (B, K).
pub(crate) fn last_step_head(head: &GmmHead, h: Tensor<3>) -> GmmParams<2, 3> {
    let [b, t, _] = h.dims();
    let p = head.forward(h.narrow(1, t - 1, 1));
    let (k, a) = (head.modes, head.action_dim);
    GmmParams { means: p.means.reshape([b, k, a]), stds: p.stds.reshape([b, k, a]), logits: p.logits.reshape([b, k]) }
}

impl ResnetTPolicy {
    pub fn new(vb: &VarBuilder, cfg: &ResolvedConfig) -> Result<Self, ModelError> {
        let s = &cfg.size;
        let dims = ActionDecoderDims { layers: s.resnet_t_layers, ..ActionDecoderDims::from_size(cfg) };
        let temporal_transformer = ActionDecoder::new(&vb.pp("temporal_transformer"), cfg, dims, None)
            .map_err(|message| ModelError::Invalid { what: "ResNet-T".into(), message })?;
        Ok(ResnetTPolicy {
            perception: Perception::new(vb, cfg, s.embed_size),
            inv_freq: pe_buffer(vb, s.embed_size),
            temporal_transformer,
            policy_head: GmmHead::new(
                &vb.pp("policy_head"),
                s.embed_size,
                ACTION_DIM,
                s.gmm_hidden,
                s.gmm_layers,
                s.gmm_modes,
                s.gmm_min_std,
            ),
        })
    }

    pub fn forward(&self, obs: &Observation, task_emb: Tensor<2>, train: bool) -> ResnetTForward {
        let encoded = self.perception.encode(obs, task_emb, train);
        let (decoded, h) = decode_plain(&self.temporal_transformer, &self.inv_freq, encoded.tokens.clone(), train);
        ResnetTForward { encoded, decoded, head: self.policy_head.forward(h) }
    }

    /// GMM NLL (mean over B, T); ResNet-T has no auxiliary loss.
    pub fn loss(&self, out: &ResnetTForward, actions: Tensor<3>) -> Tensor<1> {
        gmm_nll(&out.head, actions)
    }

    /// The code's queue for this baseline: it grows from 1 to T.
    pub fn queue(cfg: &ResolvedConfig) -> LatentQueue {
        LatentQueue::new(cfg.size.seq_len, QueuePadding::Grow)
    }

    /// One eval-mode control step through the latent queue.
    pub fn step(&self, queue: &mut LatentQueue, obs: &Observation, task_emb: Tensor<2>) -> GmmParams<2, 3> {
        let window = queue.push(self.perception.encode(obs, task_emb, false).tokens);
        last_step_head(&self.policy_head, decode_plain_newest(&self.temporal_transformer, &self.inv_freq, window))
    }
}
