//! GMM policy head and its NLL: paper Eq. (8)-(9); reference_spec.md §2.11 (mirrors
//! `reference_py/speci_ref/gmm.py`).
//!
//! share = Linear(E, H), ReLU, ..., Linear(H, H) (no activation after the last; keys `share.0`,
//! `share.2`, ...); means = tanh(Linear), stds = softplus(Linear) + min_std, logits = Linear.
//! The mixture of diagonal Gaussians is written out with a hand-written stable log-sum-exp
//! (burn 0.22 has none). [`gmm_sample`] draws an action from the mixture (the policies' `act`).

use super::linear::Linear;
use crate::model::state::{to_vec_f32, VarBuilder};
use crate::util::rng::SplitMix64;
use burn::module::Module;
use burn::tensor::{activation, Tensor, TensorData};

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
    pub fn new(
        vb: &VarBuilder,
        in_dim: usize,
        action_dim: usize,
        hidden: usize,
        num_layers: usize,
        modes: usize,
        min_std: f64,
    ) -> Self {
        let sizes: Vec<usize> = std::iter::once(in_dim).chain(std::iter::repeat_n(hidden, num_layers)).collect();
        // nn.Sequential indices: Linear at 2i (ReLU at 2i+1) for i < num_layers, then the last Linear.
        let mut share: Vec<Linear> =
            (0..num_layers).map(|i| Linear::new(&vb.pp("share").pp(2 * i), sizes[i], sizes[i + 1], true)).collect();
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
    let comp =
        (z.clone() * z * (-0.5) - p.stds.clone().log() - half_log_2pi).sum_dim(3).reshape([b, t, p.logits.dims()[2]]);
    let joint = activation::log_softmax(p.logits.clone(), 2) + comp;
    logsumexp_last(joint).reshape([b, t])
}

/// Eq. (9): mean over every (batch, step) of -log p(a).
pub fn gmm_nll(p: &GmmParams<3, 4>, action: Tensor<3>) -> Tensor<1> {
    gmm_log_prob(p, action).mean().neg()
}

/// A seeded source of the draws [`gmm_sample`] needs ([`SplitMix64`]: the same stream on every
/// platform, so a rollout's actions are reproducible from its seed).
#[derive(Debug, Clone)]
pub struct ActionSampler(SplitMix64);

impl ActionSampler {
    pub fn new(seed: u64) -> Self {
        ActionSampler(SplitMix64::new(seed))
    }

    /// An index drawn with probabilities softmax(logits).
    fn mode(&mut self, logits: &[f32]) -> usize {
        let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max) as f64;
        let weights: Vec<f64> = logits.iter().map(|&l| (l as f64 - max).exp()).collect();
        let mut u = self.0.next_f64() * weights.iter().sum::<f64>();
        for (k, w) in weights.iter().enumerate() {
            if u < *w {
                return k;
            }
            u -= w;
        }
        weights.len() - 1 // u landed on the rounding of the sum
    }
}

/// One action per row from the mixture of [`GmmParams`] (B, K, A) / (B, K), as the reference's
/// `gmm_sample` (torch.distributions' `sample()`): pick a mode k ~ softmax(logits), then
/// a = mu_k + std_k * N(0, I). Drawn on the host (B x (1 + A) numbers per control step);
/// returns (B, A) on the parameters' device.
pub fn gmm_sample(p: &GmmParams<2, 3>, sampler: &mut ActionSampler) -> Tensor<2> {
    let [b, k, a] = p.means.dims();
    let (means, stds, logits) = (to_vec_f32(&p.means), to_vec_f32(&p.stds), to_vec_f32(&p.logits));
    let mut actions = Vec::with_capacity(b * a);
    for row in 0..b {
        let mode = sampler.mode(&logits[row * k..(row + 1) * k]);
        let at = (row * k + mode) * a;
        for d in 0..a {
            actions.push((means[at + d] as f64 + stds[at + d] as f64 * sampler.0.normal()) as f32);
        }
    }
    Tensor::from_data(TensorData::new(actions, [b, a]), &p.means.device())
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Device;

    fn params(means: Vec<f32>, stds: Vec<f32>, logits: Vec<f32>, [b, k, a]: [usize; 3]) -> GmmParams<2, 3> {
        let device = Device::flex();
        GmmParams {
            means: Tensor::from_data(TensorData::new(means, [b, k, a]), &device),
            stds: Tensor::from_data(TensorData::new(stds, [b, k, a]), &device),
            logits: Tensor::from_data(TensorData::new(logits, [b, k]), &device),
        }
    }

    /// A one-hot mixture with zero spread returns its mean exactly; the same seed gives the same
    /// draws and another seed different ones.
    #[test]
    fn sampling_is_seeded_and_picks_the_dominant_mode() {
        let p = params(vec![0.1, -0.2, 0.7, 0.5], vec![1e-30, 1e-30, 1e-30, 1e-30], vec![-1e4, 0.0], [1, 2, 2]);
        assert_eq!(to_vec_f32(&gmm_sample(&p, &mut ActionSampler::new(3))), vec![0.7, 0.5]);
        let p = params(vec![0.0; 4], vec![1.0; 4], vec![0.0, 0.0], [1, 2, 2]);
        let draw = |seed| to_vec_f32(&gmm_sample(&p, &mut ActionSampler::new(seed)));
        assert_eq!(draw(5), draw(5));
        assert_ne!(draw(5), draw(6));
    }
}
