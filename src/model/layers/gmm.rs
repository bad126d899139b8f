//! GMM policy head and its NLL: paper Eq. (8)-(9); reference_spec.md §2.11 (mirrors
//! `reference_py/speci_ref/gmm.py`).
//!
//! share = Linear(E, H), ReLU, ..., Linear(H, H) (no activation after the last; keys `share.0`,
//! `share.2`, ...); means = tanh(Linear), stds = softplus(Linear) + min_std, logits = Linear.
//! The mixture of diagonal Gaussians is written out with a hand-written stable log-sum-exp
//! (burn 0.22 has none).

use super::linear::Linear;
use crate::model::state::VarBuilder;
use burn::module::Module;
use burn::tensor::{activation, Tensor};

/// The head's outputs for (..., E) inputs: means and stds (..., K, A), logits (..., K).
#[derive(Debug, Clone)]
pub struct GmmParams<const D: usize, const DK: usize> {
    pub means: Tensor<DK>,
    pub stds: Tensor<DK>,
    pub logits: Tensor<D>,
}

#[derive(Module, Debug)]
pub struct GmmHead {
    pub share: Vec<Linear>,
    pub mean_layer: Linear,
    pub logstd_layer: Linear,
    pub logits_layer: Linear,
    pub modes: usize,
    pub action_dim: usize,
    pub min_std: f64,
}

impl GmmHead {
    pub fn new(vb: &VarBuilder, in_dim: usize, action_dim: usize, hidden: usize, num_layers: usize, modes: usize, min_std: f64) -> Self {
        let sizes: Vec<usize> = std::iter::once(in_dim).chain(std::iter::repeat_n(hidden, num_layers)).collect();
        // nn.Sequential indices: Linear at 2i (ReLU at 2i+1) for i < num_layers, then the last Linear.
        let mut share: Vec<Linear> = (0..num_layers)
            .map(|i| Linear::new(&vb.pp("share").pp(2 * i), sizes[i], sizes[i + 1], true))
            .collect();
        share.push(Linear::new(&vb.pp("share").pp(2 * num_layers), sizes[num_layers - 1], sizes[num_layers], true));
        GmmHead {
            share,
            mean_layer: Linear::new(&vb.pp("mean_layer"), hidden, action_dim * modes, true),
            logstd_layer: Linear::new(&vb.pp("logstd_layer"), hidden, action_dim * modes, true),
            logits_layer: Linear::new(&vb.pp("logits_layer"), hidden, modes, true),
            modes,
            action_dim,
            min_std,
        }
    }

    /// x (B, T, E) -> means, stds (B, T, K, A), logits (B, T, K).
    pub fn forward(&self, x: Tensor<3>) -> GmmParams<3, 4> {
        let [b, t, _] = x.dims();
        let last = self.share.len() - 1;
        let mut h = x;
        for (i, layer) in self.share.iter().enumerate() {
            h = layer.forward(h);
            if i < last {
                h = activation::relu(h);
            }
        }
        let shape = [b, t, self.modes, self.action_dim];
        let means = self.mean_layer.forward(h.clone()).tanh().reshape(shape);
        let stds = (activation::softplus(self.logstd_layer.forward(h.clone()), 1.0) + self.min_std).reshape(shape);
        GmmParams { means, stds, logits: self.logits_layer.forward(h) }
    }
}

/// Stable log-sum-exp over the last axis: m + log(sum(exp(x - m))), m = max detached.
/// Detaching m is exact: the value does not depend on m, so neither does the gradient (softmax).
pub fn logsumexp_last<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    let m = x.clone().max_dim(D - 1).detach();
    (x - m.clone()).exp().sum_dim(D - 1).log() + m
}

/// log sum_k softmax(logits)_k N(a | mu_k, diag(std_k^2)) for actions (B, T, A): shape (B, T).
pub fn gmm_log_prob(p: &GmmParams<3, 4>, action: Tensor<3>) -> Tensor<2> {
    let [b, t, a] = action.dims();
    let z = (action.reshape([b, t, 1, a]) - p.means.clone()) / p.stds.clone();
    let half_log_2pi = 0.5 * (2.0 * std::f64::consts::PI).ln();
    let comp = (z.clone() * z * (-0.5) - p.stds.clone().log() - half_log_2pi).sum_dim(3).reshape([b, t, p.logits.dims()[2]]);
    let joint = activation::log_softmax(p.logits.clone(), 2) + comp;
    logsumexp_last(joint).reshape([b, t])
}

/// Eq. (9): mean over every (batch, step) of -log p(a).
pub fn gmm_nll(p: &GmmParams<3, 4>, action: Tensor<3>) -> Tensor<1> {
    gmm_log_prob(p, action).mean().neg()
}
