//! The exact GELU (`nn.GELU()`, erf form) as one backend operation on the Flex CPU backend.
//!
//! burn's `activation::gelu` is five tensor ops (divide, erf through scalar libm `erff`, add,
//! two multiplies), each a pass over the values with a fresh buffer, and autodiff records the
//! backward of each: 8% of a quick-size batch-1 inference step (perf, 2026-12-18). Here the
//! forward and the backward are one vectorised pass each ([`speci_kernels::activation`]), with
//! the erf PyTorch's vectorised CPU kernel uses (Abramowitz & Stegun 7.1.26). A backend extension
//! for `Flex` and `Autodiff<Flex, _>`; other backends fall back to `activation::gelu`.

use super::conv::f32_values;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Autodiff, Backend, Dispatch, Flex};
use burn::tensor::{activation, Tensor, TensorData};
use speci_kernels::activation as kernel;

#[backend_extension(Flex, Autodiff)]
pub trait FastGelu: Backend {
    /// x·Φ(x), elementwise, any shape.
    fn fast_gelu(x: FloatTensor<Self>) -> FloatTensor<Self>;
}

fn forward(x: &FlexTensor) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(kernel::gelu(&f32_values(x)), x.layout().shape().to_vec()))
}

impl FastGelu for Flex {
    fn fast_gelu(x: FloatTensor<Self>) -> FloatTensor<Self> {
        forward(&x)
    }
}

#[derive(Debug)]
struct GeluBackward;

impl Backward<Flex, 1> for GeluBackward {
    /// The input.
    type State = FlexTensor;

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_x] = ops.parents;
        let grad = grads.consume::<Flex>(&ops.node);
        let x = ops.state;
        if let Some(node) = node_x {
            let dx = kernel::gelu_backward(&f32_values(&x), &f32_values(&grad));
            grads.register::<Flex>(node.id, FlexTensor::from_data(TensorData::new(dx, x.layout().shape().to_vec())));
        }
    }
}

impl<C: CheckpointStrategy> FastGelu for Autodiff<Flex, C> {
    fn fast_gelu(x: FloatTensor<Self>) -> FloatTensor<Self> {
        let prep = GeluBackward.prepare::<C>([x.node()]).compute_bound().stateful();
        let x = x.into_primitive();
        let out = forward(&x);
        match prep {
            OpsKind::Tracked(prep) => prep.finish(x, out),
            OpsKind::UnTracked(prep) => prep.finish(out),
        }
    }
}

/// Exact GELU: x·Φ(x) = x/2·(1 + erf(x/√2)), fused on a Flex device (with or without autodiff).
pub fn gelu<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    if !crate::model::device::is_flex(&x.device()) {
        return activation::gelu(x);
    }
    Tensor::from_dispatch(<Dispatch as FastGelu>::fast_gelu(x.into_dispatch()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::state::{to_vec_f32, with_seed};
    use burn::tensor::{Device, Distribution};

    /// The fused op against burn's composed GELU, forward and gradient, on a strided view.
    #[test]
    fn fused_gelu_matches_burns_forward_and_gradient() {
        let device = Device::flex().autodiff();
        let x = with_seed(&device, 3, || Tensor::<3>::random([4, 5, 6], Distribution::Normal(0.0, 2.0), &device));
        let x = x.swap_dims(1, 2).require_grad();
        let weights = Tensor::<3>::from_data(TensorData::new((0..120).map(|i| (i % 7) as f32 - 3.0).collect::<Vec<_>>(), [4, 6, 5]), &device);
        let (ours, burns) = (gelu(x.clone()), activation::gelu(x.clone()));
        let close = |a: &[f32], b: &[f32], tol: f32| a.iter().zip(b).all(|(p, q)| (p - q).abs() <= tol * (1.0 + q.abs()));
        assert!(close(&to_vec_f32(&ours), &to_vec_f32(&burns), 3e-7));
        let grad = |y: Tensor<3>| {
            let g = (y * weights.clone()).sum().backward();
            to_vec_f32(&x.grad(&g).expect("x requires grad"))
        };
        assert!(close(&grad(ours), &grad(burns), 1e-6));
    }
}
