//! Attention and feed-forward blocks of the two decoders, with optional mode approximation
//! (paper Eq. (7) prefix-tuning into the MCA, Eq. (11) the CP branch; reference_spec.md §2.7,
//! §2.9; mirrors `reference_py/speci_ref/attention.py`, parameter names included).
//!
//! With mode approximation the output projection is `proj` plus the branch of slice 3, and the
//! code's never-used `output_layer` is kept (dead) so state dicts match; each of q, k, v gets its
//! branch added; the module's factor is `CP_attention` (R x 4). Without it, `output_layer.0`
//! is the projection, as in the code's plain `Attention`. No dropout on attention probabilities;
//! masked logits are -inf.

use super::activation::{gelu, softmax_last};
use super::linear::{dropout, Linear};
use crate::model::mode_approx::{BranchSlices, ModeApprox, TaskTensor};
use crate::model::state::VarBuilder;
use burn::module::Module;
use burn::tensor::{Bool, Tensor};

/// (B, N, H*Dh) -> (B, H, N, Dh).
pub fn split_heads(x: Tensor<3>, heads: usize) -> Tensor<4> {
    let [b, n, e] = x.dims();
    x.reshape([b, n, heads, e / heads]).swap_dims(1, 2)
}

/// (B, H, N, Dh) -> (B, N, H*Dh).
pub fn merge_heads(x: Tensor<4>) -> Tensor<3> {
    let [b, h, n, d] = x.dims();
    x.swap_dims(1, 2).reshape([b, n, h * d])
}

/// softmax(q k^T * scale, masked to -inf where `mask` is false) v, heads merged.
/// `mask` is (N_q, N_k), `true` = may attend; it is broadcast over batch and heads.
pub fn attend(q: Tensor<4>, k: Tensor<4>, v: Tensor<4>, scale: f64, mask: Option<&Tensor<2, Bool>>) -> Tensor<3> {
    let mut logits = q.matmul(k.swap_dims(2, 3)) * scale;
    if let Some(mask) = mask {
        let dims = logits.dims();
        let blocked = mask.clone().bool_not().reshape([1, 1, dims[2], dims[3]]).expand(dims);
        logits = logits.mask_fill(blocked, f32::NEG_INFINITY);
    }
    merge_heads(softmax_last(logits).matmul(v))
}

/// The output projection shared by both attentions: `proj` + CP branch, or `output_layer.0`.
#[derive(Module, Debug)]
pub struct Projection {
    /// `output_layer.0`: the projection without mode approximation; dead (kept for the state dict) with it.
    pub output_layer: Linear,
    /// `proj`: the projection with mode approximation.
    pub proj: Option<Linear>,
    pub dropout: f64,
}

impl Projection {
    fn new(vb: &VarBuilder, dim: usize, inner: usize, dropout: f64, with_ma: bool) -> Self {
        Projection {
            output_layer: Linear::new(&vb.pp("output_layer").pp(0), inner, dim, true),
            proj: with_ma.then(|| Linear::new(&vb.pp("proj"), dim, dim, true)),
            dropout,
        }
    }

    fn forward(&self, x: Tensor<3>, ma: Option<(&ModeApprox, &BranchSlices)>, train: bool) -> Tensor<3> {
        match (ma, &self.proj) {
            (Some((ma, slices)), Some(proj)) => {
                let out = proj.forward(x.clone()) + ma.branch(x, slices, 3, self.dropout, train);
                dropout(out, self.dropout, train)
            }
            _ => dropout(self.output_layer.forward(x), self.dropout, train),
        }
    }
}

/// Attention hyper-parameters.
#[derive(Debug, Clone, Copy)]
pub struct AttentionDims {
    pub dim: usize,
    pub heads: usize,
    pub head_size: usize,
    pub dropout: f64,
}

impl AttentionDims {
    fn inner(&self) -> usize {
        self.heads * self.head_size
    }

    fn scale(&self) -> f64 {
        (self.head_size as f64).powf(-0.5)
    }
}

/// MSA with fused qkv (no bias): the code's `Hier_CP_Attention` / `CP_Attention_Action` / `Attention`.
#[derive(Module, Debug)]
pub struct SelfAttention {
    pub qkv: Linear,
    pub projection: Projection,
    /// `CP_attention` (R x 4), present with mode approximation.
    pub cp_attention: Option<TaskTensor<2, 3>>,
    pub heads: usize,
    pub scale: f64,
    pub dropout: f64,
}

impl SelfAttention {
    pub fn new(vb: &VarBuilder, d: AttentionDims, ma: Option<&ModeApprox>) -> Self {
        SelfAttention {
            qkv: Linear::new(&vb.pp("qkv"), d.dim, 3 * d.inner(), false),
            projection: Projection::new(vb, d.dim, d.inner(), d.dropout, ma.is_some()),
            cp_attention: ma.map(|ma| ma.new_factor(vb, "CP_attention", 4)),
            heads: d.heads,
            scale: d.scale(),
            dropout: d.dropout,
        }
    }

    /// x (B, N, E), mask (N, N) -> (B, N, E).
    pub fn forward(
        &self,
        x: Tensor<3>,
        mask: Option<&Tensor<2, Bool>>,
        ma: Option<&ModeApprox>,
        train: bool,
    ) -> Tensor<3> {
        self.forward_queries(x, mask, ma, train, None)
    }

    /// The outputs of the queries at tokens `rows` = (first, count) only: x (B, N, E), mask
    /// (count, N) -> (B, count, E), as `forward(..).narrow(1, first, count)` (keys and values are
    /// every token's; each query's attention, projection and branch are its own).
    pub fn forward_rows(
        &self,
        x: Tensor<3>,
        mask: Option<&Tensor<2, Bool>>,
        ma: Option<&ModeApprox>,
        train: bool,
        rows: (usize, usize),
    ) -> Tensor<3> {
        self.forward_queries(x, mask, ma, train, Some(rows))
    }

    fn forward_queries(
        &self,
        x: Tensor<3>,
        mask: Option<&Tensor<2, Bool>>,
        ma: Option<&ModeApprox>,
        train: bool,
        rows: Option<(usize, usize)>,
    ) -> Tensor<3> {
        let [b, n, _] = x.dims();
        let mut qkv = self.qkv.forward(x.clone());
        let slices = ma_slices(ma, &self.cp_attention);
        if let (Some(ma), Some(s)) = (ma, &slices) {
            let deltas = (0..3).map(|w| ma.branch(x.clone(), s, w, self.dropout, train)).collect();
            qkv = qkv + Tensor::cat(deltas, 2);
        }
        // (B, N, 3, H, Dh) -> (3, B, H, N, Dh)
        let head_size = qkv.dims()[2] / (3 * self.heads);
        let qkv = qkv.reshape([b, n, 3, self.heads, head_size]).permute([2, 0, 3, 1, 4]);
        let part = |i: usize| -> Tensor<4> { qkv.clone().narrow(0, i, 1).squeeze_dim(0) };
        let queries = match rows {
            Some((first, count)) => part(0).narrow(2, first, count),
            None => part(0),
        };
        let out = attend(queries, part(1), part(2), self.scale, mask);
        self.projection.forward(out, ma.zip(slices.as_ref()), train)
    }
}

/// The module's core slices, when both the policy's factors and the module's factor exist.
fn ma_slices(ma: Option<&ModeApprox>, factor: &Option<TaskTensor<2, 3>>) -> Option<BranchSlices> {
    ma.zip(factor.as_ref()).map(|(ma, f)| ma.branch_slices(f))
}

/// MCA with separate q, k, v (no bias) and optional per-token prefix keys/values (Eq. 7):
/// the code's `CP_Attention_Skill_Prompt`. Keys are `[prefix | tokens]`.
#[derive(Module, Debug)]
pub struct PromptAttention {
    pub q: Linear,
    pub k: Linear,
    pub v: Linear,
    pub projection: Projection,
    pub cp_attention: Option<TaskTensor<2, 3>>,
    pub heads: usize,
    pub scale: f64,
    pub dropout: f64,
}

impl PromptAttention {
    pub fn new(vb: &VarBuilder, d: AttentionDims, ma: Option<&ModeApprox>) -> Self {
        PromptAttention {
            q: Linear::new(&vb.pp("q"), d.dim, d.inner(), false),
            k: Linear::new(&vb.pp("k"), d.dim, d.inner(), false),
            v: Linear::new(&vb.pp("v"), d.dim, d.inner(), false),
            projection: Projection::new(vb, d.dim, d.inner(), d.dropout, ma.is_some()),
            cp_attention: ma.map(|ma| ma.new_factor(vb, "CP_attention", 4)),
            heads: d.heads,
            scale: d.scale(),
            dropout: d.dropout,
        }
    }

    /// x (B, N, E); prefix (pk, pv) each (B, P, 1, E); mask (N, P + N) -> (B, N, E).
    pub fn forward(
        &self,
        x: Tensor<3>,
        mask: Option<&Tensor<2, Bool>>,
        ma: Option<&ModeApprox>,
        prefix: Option<(Tensor<4>, Tensor<4>)>,
        train: bool,
    ) -> Tensor<3> {
        let (mut q, mut k, mut v) = (self.q.forward(x.clone()), self.k.forward(x.clone()), self.v.forward(x.clone()));
        let slices = ma_slices(ma, &self.cp_attention);
        if let (Some(ma), Some(s)) = (ma, &slices) {
            let delta = |w| ma.branch(x.clone(), s, w, self.dropout, train);
            q = q + delta(0);
            k = k + delta(1);
            v = v + delta(2);
        }
        let (q, mut k, mut v) = (split_heads(q, self.heads), split_heads(k, self.heads), split_heads(v, self.heads));
        if let Some((pk, pv)) = prefix {
            let flat = |p: Tensor<4>| {
                let [b, n, l, e] = p.dims();
                split_heads(p.reshape([b, n * l, e]), self.heads)
            };
            k = Tensor::cat(vec![flat(pk), k], 2);
            v = Tensor::cat(vec![flat(pv), v], 2);
        }
        let out = attend(q, k, v, self.scale, mask);
        self.projection.forward(out, ma.zip(slices.as_ref()), train)
    }
}

/// Plain MLP (the code's `TransformerFeedForwardNN`, keys `net.0`, `net.3`): Linear, GELU, Dropout, Linear, Dropout.
#[derive(Module, Debug)]
pub struct FeedForward {
    pub fc1: Linear,
    pub fc2: Linear,
    pub dropout: f64,
}

impl FeedForward {
    pub fn new(vb: &VarBuilder, dim: usize, hidden: usize, dropout: f64) -> Self {
        FeedForward {
            fc1: Linear::new(&vb.pp("net").pp(0), dim, hidden, true),
            fc2: Linear::new(&vb.pp("net").pp(3), hidden, dim, true),
            dropout,
        }
    }

    pub fn forward<const D: usize>(&self, x: Tensor<D>, train: bool) -> Tensor<D> {
        let h = dropout(gelu(self.fc1.forward(x)), self.dropout, train);
        dropout(self.fc2.forward(h), self.dropout, train)
    }
}

/// The code's `CPTransformerFeedForwardNN`: fc1/fc2 with a CP branch through 8 mode slices.
///
/// F1 = reshape(S[:, :, 0:4], (R, 4R)), F2 = reshape(S[:, :, 4:8], (R, 4R)) row-major, so
/// F[i, 4j + c] = S[i, j, c]; the branch output is read back as 4 chunks of R (index c'R + r'):
/// the code's "index scramble", reproduced exactly. Hidden = 4E.
#[derive(Module, Debug)]
pub struct ModeApproxFeedForward {
    pub fc1: Linear,
    pub fc2: Linear,
    /// `mlp_CP` (R x 8).
    pub mlp_cp: TaskTensor<2, 3>,
    /// Dropout on the CP branch (§7.12: the code's `nn.Dropout()`, p = 0.5).
    pub cp_dropout: f64,
    pub dropout: f64,
}

impl ModeApproxFeedForward {
    pub fn new(
        vb: &VarBuilder,
        dim: usize,
        hidden: usize,
        dropout: f64,
        cp_dropout: f64,
        ma: &ModeApprox,
    ) -> Result<Self, String> {
        if hidden != 4 * dim {
            return Err(format!("mode approximation on the MLP needs hidden = 4 x dim, got {hidden} vs {dim}"));
        }
        Ok(ModeApproxFeedForward {
            fc1: Linear::new(&vb.pp("fc1"), dim, hidden, true),
            fc2: Linear::new(&vb.pp("fc2"), hidden, dim, true),
            mlp_cp: ma.new_factor(vb, "mlp_CP", 8),
            cp_dropout,
            dropout,
        })
    }

    /// x (B, N, E) -> (B, N, E).
    pub fn forward(&self, x: Tensor<3>, ma: &ModeApprox, train: bool) -> Tensor<3> {
        let [b, n, e] = x.dims();
        let r = ma.rank;
        let s = ma.slices(&self.mlp_cp);
        let f1 = s.clone().slice([0..r, 0..r, 0..4]).reshape([r, 4 * r]);
        let f2 = s.slice([0..r, 0..r, 4..8]).reshape([r, 4 * r]);
        let z1 = dropout(burn::tensor::module::linear(ma.down(x.clone()), f1, None), self.cp_dropout, train);
        let h = self.fc1.forward(x) + ma.up(z1.reshape([b, n, 4, r])).reshape([b, n, 4 * e]);
        let a = dropout(gelu(h), self.dropout, train);
        let z2 = ma.down(a.clone().reshape([b, n, 4, e])).reshape([b, n, 4 * r]);
        let z2 = dropout(burn::tensor::module::linear(z2, f2.transpose(), None), self.cp_dropout, train);
        let y = self.fc2.forward(a) + ma.up(z2);
        dropout(y, self.dropout, train)
    }
}
