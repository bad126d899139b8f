//! A 2-D convolution with a faster forward and backward pass on the Flex CPU backend.
//!
//! burn 0.22's Flex backend loses to PyTorch on our ResNet trunk in three places: its default
//! weight gradient is a *convolution* of the input with the output gradient as kernel (channels
//! and batch swapped), which runs as im2col tiles of kh·kw output positions against a K of
//! N·Ho·Wo; its input gradient is a transposed convolution; and its forward runs one small GEMM
//! per image and tile of <= 512 positions (re-packing the weights each time) or, with <= 4 input
//! and <= 16 output channels (the tiny model's 7x7 stem), a direct loop. Here all three run on
//! the kernels of `speci_kernels::conv`, GEMMs over the column matrix of PyTorch's CPU
//! "slow_conv2d" (`aten/src/ATen/native/ConvolutionMM2d.cpp`) that read it in place from s_h·kw
//! shifted copies of each image instead of materialising it (an "indirect" GEMM), on an AVX2
//! 6x16 micro-kernel (`speci_kernels::gemm`):
//!
//! * y = W · cols(x), per image and block of 16 output positions;
//! * dx: at stride 1 the convolution of dY with the flipped, channel-swapped weight (the same
//!   kernel as the forward); otherwise Wᵀ · dY tile by tile, added onto the shifted copies'
//!   gradient and folded back onto the image;
//! * dW = dY · cols(x)ᵀ as dot products along the positions, over groups of images;
//! * without autodiff (inference), 3x3 stride-1 convolutions with at least 64 input channels and
//!   16x16 outputs by Winograd's F(2x2, 3x3) (`speci_kernels::winograd`): 16 matrix products
//!   with 16/36 of the multiplications, equal to the direct sum to rounding.
//!
//! The op is a burn backend extension: a trait implemented for `Flex` and for `Autodiff<Flex, _>`
//! (which records the backward above). Other backends, biased, grouped or dilated
//! convolutions fall back to `burn::tensor::module::conv2d`. The golden ResNet, SPECI and training
//! cases (tests/golden_*.rs) check it against PyTorch; `tests/conv_kernel.rs` checks it against
//! burn's own conv on random shapes, and the kernel crate's tests against the definition.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Autodiff, Backend, Dispatch, Flex};
use burn::tensor::ops::ConvOptions;
use burn::tensor::{module, Tensor, TensorData};
use speci_kernels::conv::{conv2d_forward, conv2d_input_grad, conv2d_weight_grad, Geometry};
use speci_kernels::winograd;

#[backend_extension(Flex, Autodiff)]
pub trait FastConv: Backend {
    /// conv2d without bias, groups 1, dilation 1, symmetric padding.
    fn fast_conv2d(x: FloatTensor<Self>, weight: FloatTensor<Self>, options: ConvOptions<2>) -> FloatTensor<Self>;
}

impl FastConv for Flex {
    /// Without autodiff (inference, evaluation rollouts): 3x3 stride-1 convolutions with enough
    /// tiles and channels by Winograd's F(2x2, 3x3), the rest like the training forward.
    fn fast_conv2d(x: FloatTensor<Self>, weight: FloatTensor<Self>, options: ConvOptions<2>) -> FloatTensor<Self> {
        let g = geometry(&x, &weight, &options);
        let kernel = if winograd::applies(&g) { winograd::conv3x3_forward } else { conv2d_forward };
        let y = kernel(&f32_values(&x), &f32_values(&weight), &g);
        FlexTensor::from_data(TensorData::new(y, [g.n, g.c_out, g.ho, g.wo]))
    }
}

#[derive(Debug)]
struct FastConvBackward;

impl Backward<Flex, 2> for FastConvBackward {
    type State = (FlexTensor, FlexTensor, ConvOptions<2>);

    fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_x, node_w] = ops.parents;
        let grad = grads.consume::<Flex>(&ops.node);
        let (x, w, options) = ops.state;
        let g = geometry(&x, &w, &options);
        let dy = f32_values(&grad);
        if let Some(node) = node_w {
            let dw = conv2d_weight_grad(&f32_values(&x), &dy, &g);
            grads.register::<Flex>(node.id, FlexTensor::from_data(TensorData::new(dw, [g.c_out, g.c_in, g.kh, g.kw])));
        }
        if let Some(node) = node_x {
            let dx = conv2d_input_grad(&f32_values(&w), &dy, &g);
            grads.register::<Flex>(node.id, FlexTensor::from_data(TensorData::new(dx, [g.n, g.c_in, g.h, g.w])));
        }
    }
}

impl<C: CheckpointStrategy> FastConv for Autodiff<Flex, C> {
    fn fast_conv2d(x: FloatTensor<Self>, weight: FloatTensor<Self>, options: ConvOptions<2>) -> FloatTensor<Self> {
        let prep = FastConvBackward.prepare::<C>([x.node(), weight.node()]).compute_bound().stateful();
        let (x, w) = (x.into_primitive(), weight.into_primitive());
        let out = forward(&x, &w, &options);
        match prep {
            OpsKind::Tracked(prep) => prep.finish((x, w, options), out),
            OpsKind::UnTracked(prep) => prep.finish(out),
        }
    }
}

/// `module::conv2d`, through the fast path when it applies (no bias, groups 1, dilation 1,
/// symmetric padding, a Flex device with or without autodiff).
pub fn conv2d(x: Tensor<4>, weight: Tensor<4>, bias: Option<Tensor<1>>, options: ConvOptions<2>) -> Tensor<4> {
    let simple = bias.is_none()
        && options.groups == 1
        && options.dilation == [1, 1]
        && options.padding.iter().all(|(a, b)| a == b)
        && crate::model::device::our_kernels_apply(&x.device());
    if !simple {
        return module::conv2d(x, weight, bias, options);
    }
    Tensor::from_dispatch(<Dispatch as FastConv>::fast_conv2d(x.into_dispatch(), weight.into_dispatch(), options))
}

/// The kernels' geometry of a Flex convolution (shapes checked by burn before we get here).
fn geometry(x: &FlexTensor, w: &FlexTensor, options: &ConvOptions<2>) -> Geometry {
    let (xs, ws) = (x.layout().shape(), w.layout().shape());
    Geometry::new(xs[0], xs[1], xs[2], xs[3], ws[0], ws[2], ws[3], options.stride, options.padding_begin())
        .expect("burn validated the convolution's shapes")
}

pub(super) fn f32_values(t: &FlexTensor) -> std::borrow::Cow<'_, [f32]> {
    match t.as_slice::<f32>() {
        Some(s) if t.is_contiguous() => std::borrow::Cow::Borrowed(s),
        _ => std::borrow::Cow::Owned(t.to_contiguous().storage::<f32>().to_vec()),
    }
}

/// The forward on the fused kernel (Flex's own, `burn_flex::ops::conv::conv3d_impl`, runs one
/// GEMM per image and tile of <= 512 positions, re-packing the weights for every one, after a
/// scalar NCHW -> NHWC copy: measured at the quick size (perf), that forward was 35% of a bench
/// run, the packing alone 8%).
fn forward(x: &FlexTensor, w: &FlexTensor, options: &ConvOptions<2>) -> FlexTensor {
    let g = geometry(x, w, options);
    let y = conv2d_forward(&f32_values(x), &f32_values(w), &g);
    FlexTensor::from_data(TensorData::new(y, [g.n, g.c_out, g.ho, g.wo]))
}
