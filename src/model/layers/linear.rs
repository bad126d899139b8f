//! Dense layers in PyTorch's conventions (reference_spec.md, "Conventions").
//!
//! * [`Linear`]: weight stored `[out, in]` as in torch (`y = x W^T + b`), so state dicts load
//!   unchanged; burn's own `nn::Linear` stores `[in, out]`.
//! * [`LayerNorm`]: eps 1e-5, weight 1 / bias 0 (`nn.LayerNorm` defaults).
//! * [`gelu`]: the exact erf form (`nn.GELU()` default, not the tanh approximation).

use crate::model::state::{Init, VarBuilder};
use burn::module::{Module, Param};
use burn::tensor::{activation, module, Distribution, Tensor};

/// `nn.Linear(in, out, bias)` with torch's default initialisation.
#[derive(Module, Debug)]
pub struct Linear {
    /// `[out, in]`, torch layout.
    pub weight: Param<Tensor<2>>,
    pub bias: Option<Param<Tensor<1>>>,
}

impl Linear {
    pub fn new(vb: &VarBuilder, d_in: usize, d_out: usize, bias: bool) -> Self {
        let init = Init::TorchDefault { fan_in: d_in };
        Self::with_init(vb, d_in, d_out, bias, init)
    }

    /// A linear layer whose weight uses `init` (bias, if any, keeps torch's default).
    pub fn with_init(vb: &VarBuilder, d_in: usize, d_out: usize, bias: bool, init: Init) -> Self {
        let weight = vb.param("weight", [d_out, d_in], init);
        let bias = bias.then(|| vb.param("bias", [d_out], Init::TorchDefault { fan_in: d_in }));
        Linear { weight, bias }
    }

    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        module::linear(x, self.weight.val().transpose(), self.bias.as_ref().map(|b| b.val()))
    }
}

/// `nn.LayerNorm(dim)`: eps 1e-5, elementwise affine.
#[derive(Module, Debug)]
pub struct LayerNorm {
    pub weight: Param<Tensor<1>>,
    pub bias: Param<Tensor<1>>,
}

pub const LAYER_NORM_EPS: f64 = 1e-5;

impl LayerNorm {
    pub fn new(vb: &VarBuilder, dim: usize) -> Self {
        LayerNorm { weight: vb.param("weight", [dim], Init::Ones), bias: vb.param("bias", [dim], Init::Zeros) }
    }

    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        module::layer_norm(x, self.weight.val(), Some(self.bias.val()), LAYER_NORM_EPS)
    }
}

/// Exact GELU: x * Phi(x) = x/2 * (1 + erf(x / sqrt 2)).
pub fn gelu<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    activation::gelu(x)
}

/// Inverted dropout (`nn.Dropout`): active only when `train` and `p > 0`; draws from the device RNG.
pub fn dropout<const D: usize>(x: Tensor<D>, p: f64, train: bool) -> Tensor<D> {
    if !train || p == 0.0 {
        return x;
    }
    let keep = x.random_like(Distribution::Bernoulli(1.0 - p));
    x * keep / (1.0 - p)
}
