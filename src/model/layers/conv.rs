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

/// C (m x n) = A (m x k) · B (k x n) on matrixmultiply, its columns split over the rayon pool
/// (matrixmultiply itself runs on one thread). A has row and column strides `a.1`, `a.2`; B and
/// C are row-major with row strides `ldb`, `ldc` (column windows of wider matrices); C need not
/// be initialised (β = 0).
fn sgemm_rows(m: usize, k: usize, n: usize, a: (&[f32], usize, usize), b: &[f32], ldb: usize, c: &mut [f32], ldc: usize) {
    let (a, rsa, csa) = a;
    // Elements a rows x cols matrix with these strides reaches, from its first.
    let span = |rows: usize, rs: usize, cols: usize, cs: usize| if rows == 0 || cols == 0 { 0 } else { (rows - 1) * rs + (cols - 1) * cs + 1 };
    assert!(a.len() >= span(m, rsa, k, csa) && b.len() >= span(k, ldb, n, 1) && c.len() >= span(m, ldc, n, 1), "sgemm_rows: an operand is too short");
    let blocks = rayon::current_num_threads().clamp(1, n.max(1).div_ceil(256));
    let width = n.div_ceil(blocks);
    let (a_ptr, b_ptr, c_ptr) = (a.as_ptr() as usize, b.as_ptr() as usize, c.as_mut_ptr() as usize);
    (0..blocks).into_par_iter().for_each(|blk| {
        let (j0, j1) = (blk * width, ((blk + 1) * width).min(n));
        if j0 >= j1 {
            return;
        }
        // SAFETY: the asserts above keep every access in bounds; each block writes only the
        // columns j0..j1 of C, so blocks never touch the same element.
        unsafe {
            matrixmultiply::sgemm(m, k, j1 - j0, 1.0, a_ptr as *const f32, rsa as isize, csa as isize, (b_ptr as *const f32).add(j0), ldb as isize, 1, 0.0, (c_ptr as *mut f32).add(j0), ldc as isize, 1);
        }
    });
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

/// y (N, C_out, Ho, Wo) = W (C_out, C_in·kh·kw) · colsᵀ per chunk of images, on
/// matrixmultiply: 36-44 GFLOP/s at the quick size's shapes on one thread, where burn-flex's
/// gemm reaches 17-34 in this layout and 22-36 in its best one (`examples/gemm_shapes.rs`).
fn im2col_forward(x: &FlexTensor, w: &FlexTensor, g: &Geometry) -> FlexTensor {
    let (xv, wv) = (f32_values(x), f32_values(w)); // w: (C_out, C_in·kh·kw), row-major
    let (l, chunk, ckk) = (g.positions(), g.chunk(CHUNK_FLOATS), g.ckk());
    let mut y = vec![0.0f32; g.n * g.c_out * l];
    let mut part = vec![0.0f32; g.c_out * chunk.min(g.n) * l];
    for n0 in (0..g.n).step_by(chunk) {
        let nb = chunk.min(g.n - n0);
        let cols = nb * l;
        let cols_t = im2col_t(&xv, g, n0, nb); // (ckk, nb·L), row-major
        sgemm_rows(g.c_out, ckk, cols, (&wv, ckk, 1), &cols_t, cols, &mut part, cols);
        let dst = &mut y[n0 * g.c_out * l..(n0 + nb) * g.c_out * l];
        dst.par_chunks_mut(l).enumerate().for_each(|(idx, out)| {
            let (b, co) = (idx / g.c_out, idx % g.c_out);
            out.copy_from_slice(&part[(co * nb + b) * l..][..l]);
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
    let mut dcols_t = vec![0.0f32; ckk * chunk.min(g.n) * l];
    for n0 in (0..g.n).step_by(chunk) {
        let nb = chunk.min(g.n - n0);
        let cols = nb * l;
        // A = Wᵀ (ckk x C_out) over wv; B = the chunk's columns n0·L.. of dY (C_out x cols).
        sgemm_rows(ckk, g.c_out, cols, (&wv, 1, ckk), &dyv[n0 * l..], row, &mut dcols_t, cols);
        col2im(&dcols_t[..ckk * cols], g, nb, &mut dx[n0 * g.c_in * plane..(n0 + nb) * g.c_in * plane]);
    }
    FlexTensor::from_data(TensorData::new(dx, [g.n, g.c_in, g.h, g.w]))
}
