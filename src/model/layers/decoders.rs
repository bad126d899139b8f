//! The two temporal decoders (paper Sec. III-C/D; reference_spec.md §2.7, §2.9, §3.1; mirrors
//! `reference_py/speci_ref/decoders.py`, names `layers.<l>.<i>` as the code's nn.ModuleList).
//!
//! * [`SkillDecoder`], layer l = [LN1, MSA, MCA, LN2, FF]: the codebook turns the layer's query
//!   into prefixes (Eq. 4-6), x += MSA(LN1 x), x += MCA(LN1 x; [prefix | tokens]) (Eq. 7; the same
//!   LN1 for both), x += DropPath(FF(LN2 x)).
//! * [`ActionDecoder`], layer = [LN1, MSA, LN2, FF]: x += MSA(LN1 x), x += DropPath(FF(LN2 x)).
//!   Without mode approximation it is the code's plain `TransformerDecoder` (ResNet-T).
//!
//! Pre-norm, no final LayerNorm; stochastic depth only on the FF branch.

use super::attention::{AttentionDims, FeedForward, ModeApproxFeedForward, PromptAttention, SelfAttention};
use super::linear::LayerNorm;
use super::temporal::{block_causal_mask, prompt_mask};
use crate::config::{Prefix, PromptMask, PromptQuery, ResolvedConfig};
use crate::model::codebook::SkillCodebook;
use crate::model::mode_approx::ModeApprox;
use crate::model::state::VarBuilder;
use burn::module::Module;
use burn::tensor::{Bool, Distribution, Tensor};

/// The FF of a decoder layer: plain MLP (`net.*`) or the CP-MLP (`fc1`, `fc2`, `mlp_CP`).
#[derive(Module, Debug)]
pub enum DecoderFeedForward {
    Plain(FeedForward),
    ModeApprox(ModeApproxFeedForward),
}

impl DecoderFeedForward {
    fn new(
        vb: &VarBuilder,
        cfg: &ResolvedConfig,
        dim: usize,
        hidden: usize,
        ma: Option<&ModeApprox>,
    ) -> Result<Self, String> {
        Ok(match ma {
            Some(ma) if cfg.switches.ma_on_mlp => DecoderFeedForward::ModeApprox(ModeApproxFeedForward::new(
                vb,
                dim,
                hidden,
                cfg.size.dropout,
                cfg.switches.cp_mlp_dropout,
                ma,
            )?),
            _ => DecoderFeedForward::Plain(FeedForward::new(vb, dim, hidden, cfg.size.dropout)),
        })
    }

    fn forward(&self, x: Tensor<3>, ma: Option<&ModeApprox>, train: bool) -> Tensor<3> {
        match (self, ma) {
            (DecoderFeedForward::ModeApprox(ff), Some(ma)) => ff.forward(x, ma, train),
            (DecoderFeedForward::ModeApprox(_), None) => panic!("a CP-MLP needs the policy's mode approximation"),
            (DecoderFeedForward::Plain(ff), _) => ff.forward(x, train),
        }
    }
}

/// DropPath (stochastic depth): drop each sample's branch with probability p, rescale by 1/(1-p).
pub fn drop_path(x: Tensor<3>, p: f64, train: bool) -> Tensor<3> {
    if !train || p == 0.0 {
        return x;
    }
    let b = x.dims()[0];
    let keep: Tensor<3> = Tensor::random([b, 1, 1], Distribution::Bernoulli(1.0 - p), &x.device());
    x * keep / (1.0 - p)
}

/// The code's `Norm` wrapper: keys `<i>.norm.weight`, `<i>.norm.bias`.
fn norm(vb: &VarBuilder, i: usize, dim: usize) -> LayerNorm {
    LayerNorm::new(&vb.pp(i).pp("norm"), dim)
}

#[derive(Module, Debug)]
pub struct SkillLayer {
    pub ln1: LayerNorm,
    pub msa: SelfAttention,
    pub mca: PromptAttention,
    pub ln2: LayerNorm,
    pub ff: DecoderFeedForward,
}

/// What the skill decoder returns besides its output.
#[derive(Debug, Clone)]
pub struct SkillOutput {
    /// (B, N, E).
    pub x: Tensor<3>,
    /// Sum over layers of the codebook's ortho loss (shape `[1]`).
    pub prompt_loss: Tensor<1>,
    /// Selection weights per layer (B, N or 1, slots).
    pub alphas: Vec<Tensor<3>>,
}

#[derive(Module, Debug)]
pub struct SkillDecoder {
    pub layers: Vec<SkillLayer>,
    pub dropout: f64,
    pub with_prompts: bool,
    pub pooled: bool,
    pub query_is_state: bool,
    #[module(skip)]
    pub prompt_mask: PromptMask,
}

impl SkillDecoder {
    pub fn new(
        vb: &VarBuilder,
        cfg: &ResolvedConfig,
        ma: Option<&ModeApprox>,
        with_prompts: bool,
    ) -> Result<Self, String> {
        let s = &cfg.size;
        let d =
            AttentionDims { dim: s.embed_size, heads: s.num_heads, head_size: s.head_output_size, dropout: s.dropout };
        let layers = (0..s.num_layers)
            .map(|l| {
                let vb = vb.pp("layers").pp(l);
                Ok(SkillLayer {
                    ln1: norm(&vb, 0, d.dim),
                    msa: SelfAttention::new(&vb.pp(1), d, ma),
                    mca: PromptAttention::new(&vb.pp(2), d, ma),
                    ln2: norm(&vb, 3, d.dim),
                    ff: DecoderFeedForward::new(&vb.pp(4), cfg, d.dim, s.mlp_hidden_size, ma)?,
                })
            })
            .collect::<Result<_, String>>()?;
        Ok(SkillDecoder {
            layers,
            dropout: s.dropout,
            with_prompts,
            pooled: cfg.switches.prefix == Prefix::Pooled,
            query_is_state: cfg.switches.prompt_query == PromptQuery::StateEmbedding,
            prompt_mask: cfg.switches.prompt_mask,
        })
    }

    /// x (B, N, E) with N = T * tokens_per_step.
    pub fn forward(
        &self,
        x: Tensor<3>,
        tokens_per_step: usize,
        ma: Option<&ModeApprox>,
        codebook: Option<&SkillCodebook>,
        train: bool,
    ) -> SkillOutput {
        let [_, n, _] = x.dims();
        let device = x.device();
        let steps = n / tokens_per_step;
        let mask = block_causal_mask(steps, tokens_per_step).to_tensor(&device);
        let n_prefix = if self.pooled { 1 } else { n };
        let pmask = if self.with_prompts {
            prompt_mask(steps, tokens_per_step, n_prefix, self.prompt_mask)
                .unwrap_or_else(|e| panic!("skill decoder: {e}"))
                .to_tensor(&device)
        } else {
            mask.clone()
        };
        let state = x.clone();
        let mut x = x;
        let mut prompt_loss: Tensor<1> = Tensor::zeros([1], &device);
        let mut alphas = Vec::new();
        for (l, layer) in self.layers.iter().enumerate() {
            let prefix = match (self.with_prompts, codebook) {
                (true, Some(cb)) => {
                    let query = if self.query_is_state { state.clone() } else { x.clone() };
                    let sel = cb.forward(query, l, train);
                    prompt_loss = prompt_loss + sel.loss;
                    alphas.push(sel.alpha);
                    Some((sel.ek, sel.ev))
                }
                (true, None) => panic!("a skill decoder with prompts needs the codebook"),
                _ => None,
            };
            x = x.clone() + layer.msa.forward(layer.ln1.forward(x.clone()), Some(&mask), ma, train);
            x = x.clone() + layer.mca.forward(layer.ln1.forward(x.clone()), Some(&pmask), ma, prefix, train);
            x = x.clone() + drop_path(layer.ff.forward(layer.ln2.forward(x), ma, train), self.dropout, train);
        }
        SkillOutput { x, prompt_loss, alphas }
    }
}

#[derive(Module, Debug)]
pub struct ActionLayer {
    pub ln1: LayerNorm,
    pub msa: SelfAttention,
    pub ln2: LayerNorm,
    pub ff: DecoderFeedForward,
}

/// Hyper-parameters of an action decoder (SPECI uses the size preset's; the baselines their own).
#[derive(Debug, Clone, Copy)]
pub struct ActionDecoderDims {
    pub layers: usize,
    pub attention: AttentionDims,
    pub mlp_hidden: usize,
}

impl ActionDecoderDims {
    pub fn from_size(cfg: &ResolvedConfig) -> Self {
        let s = &cfg.size;
        ActionDecoderDims {
            layers: s.num_layers,
            attention: AttentionDims {
                dim: s.embed_size,
                heads: s.num_heads,
                head_size: s.head_output_size,
                dropout: s.dropout,
            },
            mlp_hidden: s.mlp_hidden_size,
        }
    }
}

#[derive(Module, Debug)]
pub struct ActionDecoder {
    pub layers: Vec<ActionLayer>,
    pub dropout: f64,
}

impl ActionDecoder {
    pub fn new(
        vb: &VarBuilder,
        cfg: &ResolvedConfig,
        dims: ActionDecoderDims,
        ma: Option<&ModeApprox>,
    ) -> Result<Self, String> {
        let d = dims.attention;
        let layers = (0..dims.layers)
            .map(|l| {
                let vb = vb.pp("layers").pp(l);
                Ok(ActionLayer {
                    ln1: norm(&vb, 0, d.dim),
                    msa: SelfAttention::new(&vb.pp(1), d, ma),
                    ln2: norm(&vb, 2, d.dim),
                    ff: DecoderFeedForward::new(&vb.pp(3), cfg, d.dim, dims.mlp_hidden, ma)?,
                })
            })
            .collect::<Result<_, String>>()?;
        Ok(ActionDecoder { layers, dropout: d.dropout })
    }

    pub fn forward(
        &self,
        x: Tensor<3>,
        mask: Option<&Tensor<2, Bool>>,
        ma: Option<&ModeApprox>,
        train: bool,
    ) -> Tensor<3> {
        let mut x = x;
        for layer in &self.layers {
            x = x.clone() + layer.msa.forward(layer.ln1.forward(x.clone()), mask, ma, train);
            x = self.feed_forward(layer, x, ma, train);
        }
        x
    }

    /// Eval-mode output at token `row` alone, (B, 1, E): `forward(x, mask, ..).narrow(1, row, 1)`
    /// with less work. What a control step reads is the newest step's first token; every layer
    /// but the last feeds all tokens' keys and values onward, but the last one only needs its
    /// query, projection and FF at `row` (12% of a quick-size batch-1 step, measured 2026-12-18).
    pub fn forward_row(&self, x: Tensor<3>, mask: &Tensor<2, Bool>, ma: Option<&ModeApprox>, row: usize) -> Tensor<3> {
        let Some((last, earlier)) = self.layers.split_last() else {
            return x.narrow(1, row, 1);
        };
        let mut x = x;
        for layer in earlier {
            x = x.clone() + layer.msa.forward(layer.ln1.forward(x.clone()), Some(mask), ma, false);
            x = self.feed_forward(layer, x, ma, false);
        }
        let row_mask = mask.clone().narrow(0, row, 1);
        let y = x.clone().narrow(1, row, 1)
            + last.msa.forward_rows(last.ln1.forward(x), Some(&row_mask), ma, false, (row, 1));
        self.feed_forward(last, y, ma, false)
    }

    /// x + DropPath(FF(LN2 x)).
    fn feed_forward(&self, layer: &ActionLayer, x: Tensor<3>, ma: Option<&ModeApprox>, train: bool) -> Tensor<3> {
        x.clone() + drop_path(layer.ff.forward(layer.ln2.forward(x), ma, train), self.dropout, train)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::state::{to_vec_f32, with_seed};
    use burn::tensor::Device;

    /// DropPath zeroes or keeps each sample's whole branch (never part of one), scales the kept
    /// ones by 1/(1-p), drops about a fraction p of the samples, is the identity in eval mode or at
    /// p = 0, and draws the same samples from the same seed.
    #[test]
    fn drop_path_drops_whole_samples_scaled_and_seeded() {
        let device = Device::flex();
        let (b, n, e, p) = (400, 3, 4, 0.25);
        let x = Tensor::<3>::ones([b, n, e], &device);
        assert_eq!(to_vec_f32(&drop_path(x.clone(), p, false)), to_vec_f32(&x));
        assert_eq!(to_vec_f32(&drop_path(x.clone(), 0.0, true)), to_vec_f32(&x));
        let draw = |seed| with_seed(&device, seed, || to_vec_f32(&drop_path(x.clone(), p, true)));
        let y = draw(8);
        assert_eq!(y, draw(8));
        assert_ne!(y, draw(9));
        let scale = (1.0 / (1.0 - p)) as f32;
        let mut dropped = 0;
        for sample in y.chunks(n * e) {
            assert!(
                sample.iter().all(|&v| v == 0.0) || sample.iter().all(|&v| (v - scale).abs() <= 1e-6),
                "{sample:?}"
            );
            dropped += usize::from(sample[0] == 0.0);
        }
        // Binomial(400, 0.25): mean 100, sd 8.7.
        assert!((60..=140).contains(&dropped), "{dropped} of {b} dropped at p = {p}");
    }
}
