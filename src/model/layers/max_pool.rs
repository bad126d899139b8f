//! The stem's `MaxPool2d(3, stride 2, padding 1)` (torchvision's ResNet-18, reference_spec.md
//! "Perception") on the Flex CPU backend, forward and backward, on `speci_kernels::max_pool`.
//!
//! burn-flex's own max pooling scans each window with a bounds check and an index division per
//! value: perf put it at 9-11% of a quick-size train step, the largest cost after the
//! convolutions (2026-12-17). Like [`super::conv`] this is a backend extension for `Flex` and
//! `Autodiff<Flex, _>`; the window rule (ties keep the first maximum, NaN wins) is PyTorch's, and
//! other backends fall back to `module::max_pool2d`. The golden ResNet and SPECI cases check it
//! against PyTorch, `tests/conv_kernel.rs` against burn's pooling.

use super::conv::f32_values;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Autodiff, Backend, Dispatch, Flex};
use burn::tensor::module;
use burn::tensor::ops::MaxPoolOptions;
use burn::tensor::{Tensor, TensorData};
use speci_kernels::max_pool::{max_pool2d_backward, max_pool2d_forward, PoolGeometry};

#[backend_extension(Flex, Autodiff)]
pub trait FastMaxPool: Backend {
    /// Square window `kernel`, `stride`, symmetric `pad`; dilation 1, floor mode.
    fn fast_max_pool2d(x: FloatTensor<Self>, kernel: usize, stride: usize, pad: usize) -> FloatTensor<Self>;
}

fn geometry(x: &FlexTensor, kernel: usize, stride: usize, pad: usize) -> PoolGeometry {
    let s = x.layout().shape();
    PoolGeometry::new(s[0] * s[1], s[2], s[3], kernel, stride, pad)
        .expect("max_pool2d checked the geometry before dispatch")
}

fn forward(x: &FlexTensor, g: &PoolGeometry) -> (FlexTensor, Vec<u32>) {
    let shape = x.layout().shape().clone();
    let (y, idx) = max_pool2d_forward(&f32_values(x), g);
    (FlexTensor::from_data(TensorData::new(y, [shape[0], shape[1], g.ho, g.wo])), idx)
}

impl FastMaxPool for Flex {
    fn fast_max_pool2d(x: FloatTensor<Self>, kernel: usize, stride: usize, pad: usize) -> FloatTensor<Self> {
        forward(&x, &geometry(&x, kernel, stride, pad)).0
    }
}

#[derive(Debug)]
struct MaxPoolBackward;

impl Backward<Flex, 1> for MaxPoolBackward {
    /// The argmax of every window, the geometry and the input's shape.
    type State = (Vec<u32>, PoolGeometry, [usize; 4]);

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_x] = ops.parents;
        let grad = grads.consume::<Flex>(&ops.node);
        let (idx, g, shape) = ops.state;
        if let Some(node) = node_x {
            let dx = max_pool2d_backward(&f32_values(&grad), &idx, &g);
            grads.register::<Flex>(node.id, FlexTensor::from_data(TensorData::new(dx, shape)));
        }
    }
}

impl<C: CheckpointStrategy> FastMaxPool for Autodiff<Flex, C> {
    fn fast_max_pool2d(x: FloatTensor<Self>, kernel: usize, stride: usize, pad: usize) -> FloatTensor<Self> {
        let prep = MaxPoolBackward.prepare::<C>([x.node()]).compute_bound().stateful();
        let x = x.into_primitive();
        let g = geometry(&x, kernel, stride, pad);
        let s = x.layout().shape();
        let shape = [s[0], s[1], s[2], s[3]];
        let (out, idx) = forward(&x, &g);
        match prep {
            OpsKind::Tracked(prep) => prep.finish((idx, g, shape), out),
            OpsKind::UnTracked(prep) => prep.finish(out),
        }
    }
}

/// `module::max_pool2d` with a square `kernel`, `stride` and `pad` (dilation 1, floor mode),
/// through the fast path on a Flex device (with or without autodiff) when the geometry is valid.
pub fn max_pool2d(x: Tensor<4>, kernel: usize, stride: usize, pad: usize) -> Tensor<4> {
    let [n, c, h, w] = x.dims();
    let valid = PoolGeometry::new(n * c, h, w, kernel, stride, pad).is_some();
    if !valid || !crate::model::device::our_kernels_apply(&x.device()) {
        return module::max_pool2d(
            x,
            MaxPoolOptions::new([kernel, kernel]).with_stride([stride, stride]).with_padding([pad, pad]),
        );
    }
    Tensor::from_dispatch(<Dispatch as FastMaxPool>::fast_max_pool2d(x.into_dispatch(), kernel, stride, pad))
}
