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
        linear_out_in(x, self.weight.val(), self.bias.as_ref().map(|b| b.val()))
    }
}

/// y = x Wᵀ + b for a weight stored `[out, in]` (torch's layout), over any leading axes.
///
/// The leading axes are folded into the rows of one 2-D matmul against the transposed *view* of
/// W, which Flex's GEMM reads through its strides. `module::linear` instead takes a `[in, out]`
/// weight and, for 3-D inputs at some shapes, reshapes the transposed view to rank 3 first,
/// which makes Flex copy the whole weight on every call (perf: 19% of a batch-1 inference step
/// at the quick size).
pub fn linear_out_in<const D: usize>(x: Tensor<D>, weight: Tensor<2>, bias: Option<Tensor<1>>) -> Tensor<D> {
    let dims = x.dims();
    let d_in = dims[D - 1];
    let d_out = weight.dims()[0];
    let rows = dims[..D - 1].iter().product::<usize>();
    let y = x.reshape([rows, d_in]).matmul(weight.transpose());
    let y = match bias {
        Some(b) => y + b.reshape([1, d_out]),
        None => y,
    };
    let mut out = dims;
    out[D - 1] = d_out;
    y.reshape(out)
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

/// Inverted dropout (`nn.Dropout`): active only when `train` and `p > 0`; seeded by the device
/// RNG.
///
/// The mask is drawn on the host by a PCG generator seeded with 48 bits from the device RNG, one
/// draw per call: burn's `random_like(Bernoulli)` samples each element through its distribution
/// sampler on ChaCha, 5% of a quick-size train step (perf, 2026-12-17). Same seed, same masks.
pub fn dropout<const D: usize>(x: Tensor<D>, p: f64, train: bool) -> Tensor<D> {
    if !train || p == 0.0 {
        return x;
    }
    let device = x.device();
    let seed = Tensor::<1>::random([2], Distribution::Uniform(0.0, (1u32 << 24) as f64), &device).into_data().try_to_vec::<f32>().expect("a float tensor");
    let seed = (seed[0] as u64) << 24 | seed[1] as u64;
    let mut rng = <rand_pcg::Pcg32 as rand_core::SeedableRng>::seed_from_u64(seed);
    let (threshold, scale) = (((1.0 - p) * 4294967296.0) as u64, (1.0 / (1.0 - p)) as f32);
    let mask: Vec<f32> = (0..x.shape().num_elements()).map(|_| if (rand_core::RngCore::next_u32(&mut rng) as u64) < threshold { scale } else { 0.0 }).collect();
    let mask = Tensor::<D>::from_data(burn::tensor::TensorData::new(mask, x.shape()), &device);
    x * mask
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::state::{to_vec_f32, with_seed};
    use burn::tensor::Device;

    /// Dropout keeps each value with probability 1 - p, scaled by 1 / (1 - p); the same seed
    /// gives the same mask, another seed another one; eval mode and p = 0 are the identity.
    #[test]
    fn dropout_keeps_one_minus_p_scaled_and_is_seeded() {
        let device = Device::flex();
        let ones = || Tensor::<2>::ones([200, 500], &device);
        let draw = |seed: u64| with_seed(&device, seed, || to_vec_f32(&dropout(ones(), 0.25, true)));
        let (a, b, c) = (draw(1), draw(1), draw(2));
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert!(a.iter().all(|&v| v == 0.0 || (v - 4.0 / 3.0).abs() < 1e-6));
        let dropped = a.iter().filter(|&&v| v == 0.0).count() as f64 / a.len() as f64;
        assert!((dropped - 0.25).abs() < 0.005, "dropped {dropped}");
        assert_eq!(to_vec_f32(&dropout(ones(), 0.25, false)), to_vec_f32(&ones()));
        assert_eq!(to_vec_f32(&dropout(ones(), 0.0, true)), to_vec_f32(&ones()));
    }
}
