//! BatchNorm2d as one backend operation on the Flex CPU backend.
//!
//! burn 0.22 already differentiates `batch_norm_train` as one autodiff node, but Flex has no
//! kernel of its own for it: the default `ModuleOps` bodies build it from about a dozen tensor
//! ops (two transposed copies for the channel means, sub, mul, sqrt, div, mul, add; the backward
//! another dozen), each a full pass over the activations with a fresh allocation. Here the
//! forward is three passes and the backward two ([`speci_kernels::batch_norm`], computed as
//! PyTorch's CPU kernels compute it: double-precision channel sums, `x * alpha + shift`).
//!
//! The op is a burn backend extension implemented for `Flex` and `Autodiff<Flex, _>` (the backward
//! node mirrors burn-autodiff's own `BatchNormTrainOps`); eval mode uses the same
//! `x * alpha + shift` pass on Flex. Other backends fall back to `burn::tensor::module`. Checked
//! against PyTorch by the golden ResNet / SPECI / training cases and against burn's own op by
//! `tests/conv_kernel.rs`.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Autodiff, AutodiffBackend, Backend, Dispatch, Flex};
use burn::tensor::{module, Tensor, TensorData};
use speci_kernels::batch_norm as kernel;

#[backend_extension(Flex, Autodiff)]
pub trait FastBatchNormTrain: Backend {
    /// Training-mode BatchNorm over (N, C, ...): (output, batch mean, biased batch variance).
    fn fast_batch_norm_train(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        epsilon: f64,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>);
}

#[backend_extension(Flex)]
pub trait FastBatchNormEval: Backend {
    /// Eval-mode BatchNorm over (N, C, ...) with given statistics.
    fn fast_batch_norm_eval(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        mean: FloatTensor<Self>,
        var: FloatTensor<Self>,
        epsilon: f64,
    ) -> FloatTensor<Self>;
}

/// (n, c, plane) of an (N, C, ...) tensor.
fn dims(t: &FlexTensor) -> (usize, usize, usize) {
    let s = t.layout().shape();
    let (n, c) = (s[0], s[1]);
    (n, c, s.iter().skip(2).product())
}

fn values(t: &FlexTensor) -> std::borrow::Cow<'_, [f32]> {
    super::conv::f32_values(t)
}

fn flex(values: Vec<f32>, shape: Vec<usize>) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(values, shape))
}

fn train_forward(
    x: &FlexTensor,
    gamma: &FlexTensor,
    beta: &FlexTensor,
    epsilon: f64,
) -> (FlexTensor, FlexTensor, FlexTensor) {
    let (n, c, plane) = dims(x);
    let (y, mean, var) = kernel::train_forward(&values(x), n, c, plane, &values(gamma), &values(beta), epsilon);
    (flex(y, x.layout().shape().to_vec()), flex(mean, vec![c]), flex(var, vec![c]))
}

impl FastBatchNormTrain for Flex {
    fn fast_batch_norm_train(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        epsilon: f64,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        train_forward(&x, &gamma, &beta, epsilon)
    }
}

impl FastBatchNormEval for Flex {
    fn fast_batch_norm_eval(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        mean: FloatTensor<Self>,
        var: FloatTensor<Self>,
        epsilon: f64,
    ) -> FloatTensor<Self> {
        let (_, c, plane) = dims(&x);
        let (alpha, shift) = kernel::affine(&values(&gamma), &values(&beta), &values(&mean), &values(&var), epsilon);
        flex(kernel::apply(&values(&x), c, plane, &alpha, &shift), x.layout().shape().to_vec())
    }
}

#[derive(Debug)]
struct FastBatchNormBackward;

impl Backward<Flex, 3> for FastBatchNormBackward {
    /// x, gamma, batch mean, batch variance, epsilon.
    type State = (FlexTensor, FlexTensor, FlexTensor, FlexTensor, f64);

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_x, node_gamma, node_beta] = ops.parents;
        let mut grad = grads.consume::<Flex>(&ops.node);
        let (x, gamma, mean, var, epsilon) = ops.state;
        let (n, c, plane) = dims(&x);
        let (xs, gs, ms, vs) = (values(&x), values(&gamma), values(&mean), values(&var));
        // The output gradient is ours: when it owns its whole buffer, dx is written over it.
        let whole = grad.as_slice::<f32>().map(|s| s.len()) == Some(grad.storage::<f32>().len());
        let (dx, dgamma, dbeta) = match grad.try_storage_mut::<f32>().filter(|_| whole) {
            Some(dy) => {
                let (dgamma, dbeta) = kernel::train_backward_in_place(&xs, dy, n, c, plane, &gs, &ms, &vs, epsilon);
                (grad, dgamma, dbeta)
            }
            None => {
                let (dx, dgamma, dbeta) =
                    kernel::train_backward(&xs, &values(&grad), n, c, plane, &gs, &ms, &vs, epsilon);
                (flex(dx, x.layout().shape().to_vec()), dgamma, dbeta)
            }
        };
        if let Some(node) = node_x {
            grads.register::<Flex>(node.id, dx);
        }
        if let Some(node) = node_gamma {
            grads.register::<Flex>(node.id, flex(dgamma, vec![c]));
        }
        if let Some(node) = node_beta {
            grads.register::<Flex>(node.id, flex(dbeta, vec![c]));
        }
    }
}

impl<C: CheckpointStrategy> FastBatchNormTrain for Autodiff<Flex, C> {
    fn fast_batch_norm_train(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        epsilon: f64,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        let prep = FastBatchNormBackward.prepare::<C>([x.node(), gamma.node(), beta.node()]).compute_bound().stateful();
        let (x, gamma, beta) = (x.into_primitive(), gamma.into_primitive(), beta.into_primitive());
        let (y, mean, var) = train_forward(&x, &gamma, &beta, epsilon);
        let (m, v) =
            (<Self as AutodiffBackend>::from_inner(mean.clone()), <Self as AutodiffBackend>::from_inner(var.clone()));
        let y = match prep {
            OpsKind::Tracked(prep) => prep.finish((x, gamma, mean, var, epsilon), y),
            OpsKind::UnTracked(prep) => prep.finish(y),
        };
        (y, m, v)
    }
}

fn on_flex(x: &Tensor<4>) -> bool {
    crate::model::device::our_kernels_apply(&x.device())
}

/// `module::batch_norm_train` (output, batch mean, biased batch variance), fused on Flex.
pub fn batch_norm_train(
    x: Tensor<4>,
    gamma: Tensor<1>,
    beta: Tensor<1>,
    epsilon: f64,
) -> (Tensor<4>, Tensor<1>, Tensor<1>) {
    if !on_flex(&x) {
        let out = module::batch_norm_train(x, gamma, beta, epsilon);
        return (out.output, out.mean, out.variance);
    }
    let (y, m, v) = <Dispatch as FastBatchNormTrain>::fast_batch_norm_train(
        x.into_dispatch(),
        gamma.into_dispatch(),
        beta.into_dispatch(),
        epsilon,
    );
    (Tensor::from_dispatch(y), Tensor::from_dispatch(m), Tensor::from_dispatch(v))
}

/// `module::batch_norm` with given statistics, fused on Flex without autodiff.
pub fn batch_norm_eval(
    x: Tensor<4>,
    gamma: Tensor<1>,
    beta: Tensor<1>,
    mean: Tensor<1>,
    var: Tensor<1>,
    epsilon: f64,
) -> Tensor<4> {
    if !on_flex(&x) || x.device().is_autodiff() {
        return module::batch_norm(x, gamma, beta, mean, var, epsilon);
    }
    Tensor::from_dispatch(<Dispatch as FastBatchNormEval>::fast_batch_norm_eval(
        x.into_dispatch(),
        gamma.into_dispatch(),
        beta.into_dispatch(),
        mean.into_dispatch(),
        var.into_dispatch(),
        epsilon,
    ))
}
