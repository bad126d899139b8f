//! The exact GELU (`nn.GELU()`, erf form) and the softmax along the last dimension, each as one
//! backend operation on the Flex CPU backend.
//!
//! burn's `activation::gelu` is five tensor ops (divide, erf through scalar libm `erff`, add,
//! two multiplies), each a pass over the values with a fresh buffer, and autodiff records the
//! backward of each: 8% of a quick-size batch-1 inference step (perf, 2026-12-18). Here the
//! forward and the backward are one vectorised pass each ([`speci_kernels::activation`]), with
//! the erf PyTorch's vectorised CPU kernel uses (Abramowitz & Stegun 7.1.26). A backend extension
//! for `Flex` and `Autodiff<Flex, _>`; other backends fall back to `activation::gelu`.
//!
//! The softmax (attention, Eq. (1); top-C selection, Eq. (6); spatial softmax): burn Flex's
//! forward adds scalar libm exponentials in one serial chain, and under autodiff burn records it
//! as its composed ops (max, subtract, exp, sum, divide) with a backward for each. Here the
//! forward is [`speci_kernels::softmax`]'s vectorised row pass and the backward the one formula
//! `dx = y·(dy - Σ dy·y)` from the saved output, as PyTorch's `softmax_backward_data`.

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
pub trait FastActivation: Backend {
    /// x·Φ(x), elementwise, any shape.
    fn fast_gelu(x: FloatTensor<Self>) -> FloatTensor<Self>;
    /// Softmax along the last dimension, any non-empty shape.
    fn fast_softmax_last(x: FloatTensor<Self>) -> FloatTensor<Self>;
}

/// A one-input op's backward: dx = `rule(saved, dy)`, from the tensor its forward saved (GELU:
/// the input; softmax: the output).
#[derive(Debug)]
struct SavedBackward {
    rule: fn(&FlexTensor, &FlexTensor) -> FlexTensor,
}

impl Backward<Flex, 1> for SavedBackward {
    type State = FlexTensor;

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_x] = ops.parents;
        let grad = grads.consume::<Flex>(&ops.node);
        if let Some(node) = node_x {
            grads.register::<Flex>(node.id, (self.rule)(&ops.state, &grad));
        }
    }
}

/// Which tensor a tracked op keeps for its backward.
#[derive(Clone, Copy)]
enum Save {
    Input,
    Output,
}

/// `forward` under autodiff, with [`SavedBackward`] keeping `save` for `rule`.
fn tracked<C: CheckpointStrategy>(
    x: FloatTensor<Autodiff<Flex, C>>,
    forward: fn(&FlexTensor) -> FlexTensor,
    rule: fn(&FlexTensor, &FlexTensor) -> FlexTensor,
    save: Save,
) -> FloatTensor<Autodiff<Flex, C>> {
    let prep = SavedBackward { rule }.prepare::<C>([x.node()]).compute_bound().stateful();
    let x = x.into_primitive();
    let out = forward(&x);
    match prep {
        OpsKind::Tracked(prep) => match save {
            Save::Input => prep.finish(x, out),
            Save::Output => prep.finish(out.clone(), out),
        },
        OpsKind::UnTracked(prep) => prep.finish(out),
    }
}

fn shaped(values: Vec<f32>, like: &FlexTensor) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(values, like.layout().shape().to_vec()))
}

fn gelu_forward(x: &FlexTensor) -> FlexTensor {
    shaped(kernel::gelu(&f32_values(x)), x)
}

/// dx = dy · GELU'(x), from the input x.
fn gelu_rule(x: &FlexTensor, dy: &FlexTensor) -> FlexTensor {
    shaped(kernel::gelu_backward(&f32_values(x), &f32_values(dy)), x)
}

/// Exact GELU: x·Φ(x) = x/2·(1 + erf(x/√2)), fused on a Flex device (with or without autodiff).
pub fn gelu<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    if !crate::model::device::our_kernels_apply(&x.device()) {
        return activation::gelu(x);
    }
    Tensor::from_dispatch(<Dispatch as FastActivation>::fast_gelu(x.into_dispatch()))
}

/// Rows of the last dimension (`softmax_last` keeps empty tensors away).
fn row_len(t: &FlexTensor) -> usize {
    t.layout().shape().last().copied().unwrap_or(1)
}

fn softmax_forward(x: &FlexTensor) -> FlexTensor {
    shaped(speci_kernels::softmax::softmax_rows(&f32_values(x), row_len(x)), x)
}

/// dx = y · (dy - Σ dy·y) per row, from the output y.
fn softmax_rule(y: &FlexTensor, dy: &FlexTensor) -> FlexTensor {
    shaped(speci_kernels::softmax::softmax_rows_backward(&f32_values(y), &f32_values(dy), row_len(y)), y)
}

impl FastActivation for Flex {
    fn fast_gelu(x: FloatTensor<Self>) -> FloatTensor<Self> {
        gelu_forward(&x)
    }

    fn fast_softmax_last(x: FloatTensor<Self>) -> FloatTensor<Self> {
        softmax_forward(&x)
    }
}

impl<C: CheckpointStrategy> FastActivation for Autodiff<Flex, C> {
    fn fast_gelu(x: FloatTensor<Self>) -> FloatTensor<Self> {
        tracked::<C>(x, gelu_forward, gelu_rule, Save::Input)
    }

    fn fast_softmax_last(x: FloatTensor<Self>) -> FloatTensor<Self> {
        tracked::<C>(x, softmax_forward, softmax_rule, Save::Output)
    }
}

/// Softmax along the last dimension (`dim` must be D - 1), fused on a Flex device (with or
/// without autodiff); burn's `activation::softmax` elsewhere.
pub fn softmax_last<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    if !crate::model::device::our_kernels_apply(&x.device()) || x.dims().contains(&0) {
        return activation::softmax(x, D - 1);
    }
    Tensor::from_dispatch(<Dispatch as FastActivation>::fast_softmax_last(x.into_dispatch()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::state::{to_vec_f32, with_seed};
    use burn::tensor::{Device, Distribution};

    /// `fused` against burn's `reference` on the gradient leaf `x`: forward within 3e-7 and the
    /// gradient of Σ weights·y within 1e-6, relative to 1 + |reference|.
    fn assert_matches(
        x: &Tensor<3>,
        weights: &Tensor<3>,
        fused: impl Fn(Tensor<3>) -> Tensor<3>,
        reference: impl Fn(Tensor<3>) -> Tensor<3>,
    ) {
        let (ours, burns) = (fused(x.clone()), reference(x.clone()));
        let close =
            |a: &[f32], b: &[f32], tol: f32| a.iter().zip(b).all(|(p, q)| (p - q).abs() <= tol * (1.0 + q.abs()));
        assert!(close(&to_vec_f32(&ours), &to_vec_f32(&burns), 3e-7));
        let grad = |y: Tensor<3>| {
            let g = (y * weights.clone()).sum().backward();
            to_vec_f32(&x.grad(&g).expect("x requires grad"))
        };
        assert!(close(&grad(ours), &grad(burns), 1e-6));
    }

    fn ramp(len: usize, period: usize, shape: [usize; 3], device: &Device) -> Tensor<3> {
        Tensor::from_data(
            TensorData::new((0..len).map(|i| (i % period) as f32 - (period / 2) as f32).collect::<Vec<_>>(), shape),
            device,
        )
    }

    /// The fused op against burn's composed GELU, forward and gradient, on a strided view.
    #[test]
    fn fused_gelu_matches_burns_forward_and_gradient() {
        let device = Device::flex().autodiff();
        let x = with_seed(&device, 3, || Tensor::<3>::random([4, 5, 6], Distribution::Normal(0.0, 2.0), &device));
        assert_matches(&x.swap_dims(1, 2).require_grad(), &ramp(120, 7, [4, 6, 5], &device), gelu, activation::gelu);
    }

    /// The fused softmax against burn's, forward and gradient, on a strided view with masked
    /// (-inf) entries.
    #[test]
    fn fused_softmax_matches_burns_forward_and_gradient() {
        let device = Device::flex().autodiff();
        let x = with_seed(&device, 5, || Tensor::<3>::random([3, 7, 11], Distribution::Normal(0.0, 3.0), &device));
        let masked = ramp(231, 5, [3, 11, 7], &device).equal_elem(-2.0);
        let fill = move |x: Tensor<3>| x.mask_fill(masked.clone(), f32::NEG_INFINITY);
        let fill2 = fill.clone();
        assert_matches(
            &x.swap_dims(1, 2).require_grad(),
            &ramp(231, 9, [3, 11, 7], &device),
            move |x| softmax_last(fill(x)),
            move |x| activation::softmax(fill2(x), 2),
        );
    }
}
