//! A 2-D convolution with a faster forward and backward pass on the Flex CPU backend (issue 5, item 5).
//!
//! burn 0.22's Flex backend loses to PyTorch on our ResNet trunk in three places: its default
//! weight gradient is a *convolution* of the input with the output gradient as kernel (channels
//! and batch swapped), which runs as im2col tiles of kh·kw output positions against a K of
//! N·Ho·Wo; its input gradient is a transposed convolution; and its forward runs one small GEMM
//! per image and tile of <= 512 positions (re-packing the weights each time) or, with <= 4 input
//! and <= 16 output channels (the tiny model's 7x7 stem), a direct loop. Here all
//! three are GEMMs over an im2col matrix, as in PyTorch's CPU path
//! (`aten/src/ATen/native/ConvolutionMM2d.cpp`, "slow_conv2d"):
//!
//! * y (C_out, n·Ho·Wo) = W (C_out, C_in·kh·kw) · colsᵀ(x) (C_in·kh·kw, n·Ho·Wo), one GEMM per
//!   chunk of n images;
//! * dW (C_out, C_in·kh·kw) = dY (C_out, n·Ho·Wo) · cols(x) (n·Ho·Wo, C_in·kh·kw), one GEMM
//!   per chunk of n images (im2col of the chunk, bounded at 8 MiB);
//! * dx = col2im(Wᵀ · dY): the column gradient (C_in·kh·kw, n·Ho·Wo), summed back onto the input
//!   positions each column entry was read from.
//!
//! The op is a burn backend extension: a trait implemented for `Flex` and for `Autodiff<Flex, _>`
//! (which records the backward above). Other backends, biased, grouped or dilated
//! convolutions fall back to `burn::tensor::module::conv2d`. The golden ResNet, SPECI and training
//! cases (tests/golden_*.rs) check it against PyTorch; `tests/conv_kernel.rs` checks it against
//! burn's own conv on random shapes.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::ops::FloatTensorOps;
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Autodiff, Backend, Dispatch, Flex};
use burn::tensor::ops::ConvOptions;
use burn::tensor::{module, Tensor, TensorData};
use rayon::prelude::*;
use speci_kernels::conv::{col2im, im2col_t, Geometry};

/// Upper bound on the im2col buffer of one chunk of images (floats; 8 MiB): small enough for the
/// allocator to reuse freed chunks instead of mapping (and page-faulting) fresh memory each time.
const CHUNK_FLOATS: usize = 2 << 20;

#[backend_extension(Flex, Autodiff)]
pub trait FastConv: Backend {
    /// conv2d without bias, groups 1, dilation 1, symmetric padding.
    fn fast_conv2d(x: FloatTensor<Self>, weight: FloatTensor<Self>, options: ConvOptions<2>) -> FloatTensor<Self>;
}

impl FastConv for Flex {
    fn fast_conv2d(x: FloatTensor<Self>, weight: FloatTensor<Self>, options: ConvOptions<2>) -> FloatTensor<Self> {
        forward(&x, &weight, &options)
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
        let geometry = geometry(&x, &w, &options);
        let grad_t = channels_first(grad);
        if let Some(node) = node_w {
            grads.register::<Flex>(node.id, weight_grad(&x, &grad_t, &geometry));
        }
        if let Some(node) = node_x {
            grads.register::<Flex>(node.id, input_grad(&w, &grad_t, &geometry));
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
        && x.device().without_autodiff() == burn::tensor::Device::flex();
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

/// (N, C, H, W) -> contiguous (C, N·H·W): the output gradient with channels as rows.
fn channels_first(t: FlexTensor) -> FlexTensor {
    let s = t.layout().shape().clone();
    let (n, c, h, w) = (s[0], s[1], s[2], s[3]);
    let t = Flex::float_permute(t, &[1, 0, 2, 3]);
    Flex::float_reshape(t.to_contiguous(), [c, n * h * w].into())
}

pub(super) fn f32_values(t: &FlexTensor) -> std::borrow::Cow<'_, [f32]> {
    match t.as_slice::<f32>() {
        Some(s) if t.is_contiguous() => std::borrow::Cow::Borrowed(s),
        _ => std::borrow::Cow::Owned(t.to_contiguous().storage::<f32>().to_vec()),
    }
}

fn flex(values: Vec<f32>, shape: [usize; 2]) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(values, shape))
}

/// The forward, always as im2col + one GEMM per chunk of images. Flex's own forward
/// (`burn_flex::ops::conv::conv3d_impl`) runs one GEMM per image and tile of <= 512 positions,
/// re-packing the weights for every one, after a scalar NCHW -> NHWC copy: measured at the quick
/// size (perf), that forward was 35% of a bench run, the packing alone 8%.
fn forward(x: &FlexTensor, w: &FlexTensor, options: &ConvOptions<2>) -> FlexTensor {
    im2col_forward(x, w, &geometry(x, w, options))
}

/// y (N, C_out, Ho, Wo) from yᵀ (nb·L, C_out) = cols (nb·L, C_in·kh·kw) · Wᵀ per chunk of
/// images: with the few output channels as the GEMM's columns, burn-flex's gemm runs up to
/// 1.7x faster than W · colsᵀ (`examples/gemm_shapes.rs`; the quick size's forward 15% faster
/// in `speci bench model --no-torch`, runs taken in turn).
fn im2col_forward(x: &FlexTensor, w: &FlexTensor, g: &Geometry) -> FlexTensor {
    let xv = f32_values(x);
    let w2 = Flex::float_reshape(w.to_contiguous(), [g.c_out, g.ckk()].into());
    let w2_t = Flex::float_transpose(w2.clone());
    let (l, chunk) = (g.positions(), g.chunk(CHUNK_FLOATS));
    let mut y = vec![0.0f32; g.n * g.c_out * l];
    for n0 in (0..g.n).step_by(chunk) {
        let nb = chunk.min(g.n - n0);
        let cols_t = flex(im2col_t(&xv, g, n0, nb), [g.ckk(), nb * l]);
        let dst = &mut y[n0 * g.c_out * l..(n0 + nb) * g.c_out * l];
        let part = Flex::float_matmul(Flex::float_transpose(cols_t), w2_t.clone()); // (nb·L, C_out)
        let part = f32_values(&part);
        // Back to (image, channel, position): each output row gathers one channel's column.
        dst.par_chunks_mut(l).enumerate().for_each(|(idx, out)| {
            let (b, co) = (idx / g.c_out, idx % g.c_out);
            let rows = &part[b * l * g.c_out..(b + 1) * l * g.c_out];
            for (p, o) in out.iter_mut().enumerate() {
                *o = rows[p * g.c_out + co];
            }
        });
    }
    FlexTensor::from_data(TensorData::new(y, [g.n, g.c_out, g.ho, g.wo]))
}

/// dWᵀ (C_in·kh·kw, C_out) = Σ_chunks cols (C_in·kh·kw, nb·L) · dY (nb·L, C_out), then dW.
/// With the long image axis as the inner dimension and the few output channels as columns,
/// burn-flex's gemm runs 1.3-2x faster than dY · colsᵀ (`examples/gemm_shapes.rs`, quick
/// size shapes, one thread; matrixmultiply is slower in both layouts).
fn weight_grad(x: &FlexTensor, grad_t: &FlexTensor, g: &Geometry) -> FlexTensor {
    let xv = f32_values(x);
    let (l, chunk) = (g.positions(), g.chunk(CHUNK_FLOATS));
    let mut acc: Option<FlexTensor> = None;
    for n0 in (0..g.n).step_by(chunk) {
        let nb = chunk.min(g.n - n0);
        let cols_t = flex(im2col_t(&xv, g, n0, nb), [g.ckk(), nb * l]);
        let dy = grad_t.narrow(1, n0 * l, nb * l);
        let part = Flex::float_matmul(cols_t, Flex::float_transpose(dy));
        acc = Some(match acc {
            Some(a) => Flex::float_add(a, part),
            None => part,
        });
    }
    let dw_t = acc.expect("a convolution has at least one image");
    Flex::float_reshape(Flex::float_transpose(dw_t).to_contiguous(), [g.c_out, g.c_in, g.kh, g.kw].into())
}

/// dx (N, C_in, H, W) = col2im(Wᵀ · dY) per chunk of images. The GEMM (inner dimension: the
/// few output channels) is matrixmultiply's: 2-5x burn-flex's gemm in every layout there (at
/// the quick size's shapes, one thread: 48-65 against 10-33 GFLOP/s, `examples/gemm_shapes.rs`;
/// PyTorch's `mm`, 30-70).
fn input_grad(w: &FlexTensor, grad_t: &FlexTensor, g: &Geometry) -> FlexTensor {
    let wv = f32_values(w); // (C_out, C_in·kh·kw), row-major
    let dyv = f32_values(grad_t); // (C_out, N·L), row-major
    let (l, chunk) = (g.positions(), g.chunk(CHUNK_FLOATS));
    let (plane, ckk, row) = (g.h * g.w, g.ckk(), g.n * l);
    let mut dx = vec![0.0f32; g.n * g.c_in * plane];
    let mut dcols_t = Vec::new();
    for n0 in (0..g.n).step_by(chunk) {
        let nb = chunk.min(g.n - n0);
        let cols = nb * l;
        dcols_t.clear();
        dcols_t.resize(ckk * cols, 0.0f32);
        // SAFETY: A = Wᵀ (ckk x C_out) reads wv[co * ckk + r]; B = dY's columns n0·L.. of the
        // chunk (C_out x cols) reads dyv[co * row + n0 * l + c]; C (ckk x cols) is dcols_t,
        // all in bounds by the lengths above.
        unsafe {
            matrixmultiply::sgemm(ckk, g.c_out, cols, 1.0, wv.as_ptr(), 1, ckk as isize, dyv.as_ptr().add(n0 * l), row as isize, 1, 0.0, dcols_t.as_mut_ptr(), cols as isize, 1);
        }
        col2im(&dcols_t, g, nb, &mut dx[n0 * g.c_in * plane..(n0 + nb) * g.c_in * plane]);
    }
    FlexTensor::from_data(TensorData::new(dx, [g.n, g.c_in, g.h, g.w]))
}
