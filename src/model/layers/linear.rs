//! Dense layers in PyTorch's conventions (reference_spec.md, "Conventions").
//!
//! * [`Linear`]: weight stored `[out, in]` as in torch (`y = x W^T + b`), so state dicts load
//!   unchanged; burn's own `nn::Linear` stores `[in, out]`.
//! * [`LayerNorm`]: eps 1e-5, weight 1 / bias 0 (`nn.LayerNorm` defaults).
//!
//! On the Flex CPU backend the product `x Wᵀ` and its two gradients run on
//! `speci_kernels::matmul` (the convolutions' 6x16 AVX2 micro-kernel) through the backend
//! extension [`FastLinear`]: burn-flex's GEMM (the `gemm` crate) re-packs both operands on every
//! call and reached 32-47 GFLOP/s on the decoders' shapes, 40% of a batch-1 inference step at
//! the paper size (perf, 2026-12-18).

use super::conv::f32_values;
use crate::model::state::{Init, VarBuilder};
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Autodiff, Backend, Dispatch, Flex};
use burn::module::{Module, Param};
use burn::tensor::{module, Distribution, Tensor, TensorData};
use speci_kernels::matmul::{matmul, matmul_packed, PackedB, View};
use std::sync::{Arc, Mutex};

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
/// The leading axes are folded into the rows of one 2-D product. On a Flex device it runs on
/// [`FastLinear`]; elsewhere as a matmul against the transposed *view* of W, which the backend
/// reads through its strides (`module::linear` takes a `[in, out]` weight and, for 3-D inputs,
/// reshapes the transposed view to rank 3 first, which made Flex copy the whole weight on every
/// call: 19% of a batch-1 inference step at the quick size).
pub fn linear_out_in<const D: usize>(x: Tensor<D>, weight: Tensor<2>, bias: Option<Tensor<1>>) -> Tensor<D> {
    let dims = x.dims();
    let d_in = dims[D - 1];
    let d_out = weight.dims()[0];
    let rows = dims[..D - 1].iter().product::<usize>();
    let x = x.reshape([rows, d_in]);
    let y = if crate::model::device::our_kernels_apply(&x.device()) {
        Tensor::from_dispatch(<Dispatch as FastLinear>::fast_matmul_nt(x.into_dispatch(), weight.into_dispatch()))
    } else {
        x.matmul(weight.transpose())
    };
    let y = match bias {
        Some(b) => y + b.reshape([1, d_out]),
        None => y,
    };
    let mut out = dims;
    out[D - 1] = d_out;
    y.reshape(out)
}

#[backend_extension(Flex, Autodiff)]
pub trait FastLinear: Backend {
    /// x (M, K) · Wᵀ for W (N, K): (M, N).
    fn fast_matmul_nt(x: FloatTensor<Self>, weight: FloatTensor<Self>) -> FloatTensor<Self>;
}

fn dims2(t: &FlexTensor) -> [usize; 2] {
    let s = t.layout().shape();
    [s[0], s[1]]
}

fn matmul_nt(x: &FlexTensor, w: &FlexTensor) -> FlexTensor {
    let ([m, k], [n, _]) = (dims2(x), dims2(w));
    let xs = f32_values(x);
    let y = matmul(View::row_major(&xs, m, k), View::row_major(&f32_values(w), n, k).t());
    FlexTensor::from_data(TensorData::new(y, [m, n]))
}

/// The inference-time product: the weight's packing is kept ([`PACKED_WEIGHTS`]) when the weight
/// is held elsewhere too (a module's parameter), so a control step does not re-pack every layer.
fn matmul_nt_eval(x: &FlexTensor, w: &FlexTensor) -> FlexTensor {
    let ([m, k], [n, _]) = (dims2(x), dims2(w));
    if w.is_unique() {
        return matmul_nt(x, w);
    }
    let Some(packed) = PACKED_WEIGHTS.lock().map(|mut c| c.get_or_pack(w, n, k)).unwrap_or(None) else {
        return matmul_nt(x, w);
    };
    let y = matmul_packed(View::row_major(&f32_values(x), m, k), &packed);
    FlexTensor::from_data(TensorData::new(y, [m, n]))
}

/// Packed transposed weights (Wᵀ for the tile) of the eval path, least recently used first out
/// past [`PACK_CACHE_BYTES`].
///
/// Sound because each entry pins the weight's buffer with a clone: while it lives no other tensor
/// can own that address, and Flex copies a shared buffer before writing it (`Arc::make_mut`), so
/// the values behind a key never change. An entry whose pin is the buffer's last holder (the
/// module was dropped) is dropped at the next insertion.
struct PackCache {
    entries: Vec<PackEntry>,
    clock: u64,
}

struct PackEntry {
    key: (usize, usize, usize),
    pin: FlexTensor,
    packed: Arc<PackedB>,
    used: u64,
}

/// Memory the cache may hold (the paper-size SPECI's linear weights take ~60 MB).
const PACK_CACHE_BYTES: usize = 256 << 20;

static PACKED_WEIGHTS: Mutex<PackCache> = Mutex::new(PackCache { entries: Vec::new(), clock: 0 });

impl PackCache {
    /// The packing of W (n, k), from the cache or made now; `None` when W's values are not one
    /// contiguous f32 run (then there is no stable key).
    fn get_or_pack(&mut self, w: &FlexTensor, n: usize, k: usize) -> Option<Arc<PackedB>> {
        let values = w.as_slice::<f32>()?;
        let key = (values.as_ptr() as usize, n, k);
        self.clock += 1;
        if let Some(e) = self.entries.iter_mut().find(|e| e.key == key) {
            e.used = self.clock;
            return Some(e.packed.clone());
        }
        let packed = Arc::new(PackedB::new(View::row_major(values, n, k).t()));
        self.entries.retain(|e| !e.pin.is_unique());
        let mut bytes: usize = self.entries.iter().map(|e| e.packed.bytes()).sum::<usize>() + packed.bytes();
        while bytes > PACK_CACHE_BYTES && !self.entries.is_empty() {
            let oldest = (0..self.entries.len()).min_by_key(|&i| self.entries[i].used).expect("not empty");
            bytes -= self.entries.swap_remove(oldest).packed.bytes();
        }
        if packed.bytes() <= PACK_CACHE_BYTES {
            self.entries.push(PackEntry { key, pin: w.clone(), packed: packed.clone(), used: self.clock });
        }
        Some(packed)
    }
}

impl FastLinear for Flex {
    fn fast_matmul_nt(x: FloatTensor<Self>, weight: FloatTensor<Self>) -> FloatTensor<Self> {
        matmul_nt_eval(&x, &weight)
    }
}

#[derive(Debug)]
struct MatmulNtBackward;

impl Backward<Flex, 2> for MatmulNtBackward {
    type State = (FlexTensor, FlexTensor);

    /// dx = dy W, dW = dyᵀ x.
    fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_x, node_w] = ops.parents;
        let grad = grads.consume::<Flex>(&ops.node);
        let (x, w) = ops.state;
        let ([m, k], [n, _]) = (dims2(&x), dims2(&w));
        let dy = f32_values(&grad);
        let dy = View::row_major(&dy, m, n);
        if let Some(node) = node_w {
            let x = f32_values(&x);
            let dw = matmul(dy.t(), View::row_major(&x, m, k));
            grads.register::<Flex>(node.id, FlexTensor::from_data(TensorData::new(dw, [n, k])));
        }
        if let Some(node) = node_x {
            let w = f32_values(&w);
            let dx = matmul(dy, View::row_major(&w, n, k));
            grads.register::<Flex>(node.id, FlexTensor::from_data(TensorData::new(dx, [m, k])));
        }
    }
}

impl<C: CheckpointStrategy> FastLinear for Autodiff<Flex, C> {
    fn fast_matmul_nt(x: FloatTensor<Self>, weight: FloatTensor<Self>) -> FloatTensor<Self> {
        let prep = MatmulNtBackward.prepare::<C>([x.node(), weight.node()]).compute_bound().stateful();
        let (x, w) = (x.into_primitive(), weight.into_primitive());
        let out = matmul_nt(&x, &w);
        match prep {
            OpsKind::Tracked(prep) => prep.finish((x, w), out),
            OpsKind::UnTracked(prep) => prep.finish(out),
        }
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
    let seed = Tensor::<1>::random([2], Distribution::Uniform(0.0, (1u32 << 24) as f64), &device)
        .into_data()
        .try_to_vec::<f32>()
        .expect("a float tensor");
    let seed = (seed[0] as u64) << 24 | seed[1] as u64;
    let mut rng = <rand_pcg::Pcg32 as rand_core::SeedableRng>::seed_from_u64(seed);
    let (threshold, scale) = (((1.0 - p) * 4294967296.0) as u64, (1.0 / (1.0 - p)) as f32);
    let mask: Vec<f32> = (0..x.shape().num_elements())
        .map(|_| if (rand_core::RngCore::next_u32(&mut rng) as u64) < threshold { scale } else { 0.0 })
        .collect();
    let mask = Tensor::<D>::from_data(burn::tensor::TensorData::new(mask, x.shape()), &device);
    x * mask
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::state::{to_vec_f32, with_seed};
    use burn::tensor::Device;

    /// The eval path keeps a shared weight's packing: the second product of the same weight gives
    /// the same bits, a new weight (another buffer) its own result, never the old one's; both
    /// agree with burn's matmul.
    #[test]
    fn eval_products_reuse_a_weights_packing_and_never_a_stale_one() {
        let device = Device::flex();
        let normal = Distribution::Normal(0.0, 1.0);
        // Drawn under the seed lock: other tests seed the shared device RNG and draw from it.
        let (x, w) = with_seed(&device, 7, || {
            (Tensor::<2>::random([20, 40], normal, &device), Tensor::<2>::random([35, 40], normal, &device))
        });
        let first = to_vec_f32(&linear_out_in(x.clone(), w.clone(), None));
        let again = to_vec_f32(&linear_out_in(x.clone(), w.clone(), None));
        assert_eq!(first, again);
        let burn = to_vec_f32(&x.clone().matmul(w.clone().transpose()));
        assert!(first.iter().zip(&burn).all(|(a, b)| (a - b).abs() <= 1e-5 * (1.0 + b.abs())));
        let doubled = w.clone() * 2.0;
        let second = to_vec_f32(&linear_out_in(x.clone(), doubled.clone(), None));
        assert!(second.iter().zip(&first).all(|(a, b)| (a - 2.0 * b).abs() <= 1e-5 * (1.0 + b.abs())));
        drop(w);
        let third = to_vec_f32(&linear_out_in(x, doubled, None));
        assert_eq!(second, third);
    }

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
