//! The fast conv2d (src/model/layers/conv.rs) against burn's own conv2d: outputs and the
//! gradients of x and the weight agree on random shapes (kernel 1/3/7, stride 1/2, padding 0..3,
//! non-square images, odd sizes). The golden tests check both against PyTorch.

use burn::tensor::ops::ConvOptions;
use burn::tensor::{module, Device, Distribution, Tensor};
use speci::model::layers::conv::conv2d;
use speci::model::state::{to_vec_f32, with_seed};

fn max_abs_diff(a: &Tensor<4>, b: &Tensor<4>) -> (f32, f32) {
    let (a, b) = (to_vec_f32(a), to_vec_f32(b));
    let scale = b.iter().fold(1.0f32, |m, x| m.max(x.abs()));
    (a.iter().zip(&b).fold(0.0f32, |m, (x, y)| m.max((x - y).abs())), scale)
}

/// (N, C_in, H, W, C_out, kernel, stride, padding). The last one spans several of the weight
/// gradient's position steps and image groups (`speci_kernels::conv`: 9216 positions per
/// image, shifted copies of 0.9 M floats each, over the 256-position step and the 2^18-float
/// group), so every step and group after the first is checked too.
type ConvShape = (usize, usize, usize, usize, usize, usize, usize, usize);
const SHAPES: [ConvShape; 8] = [
    (2, 3, 9, 11, 4, 3, 1, 1),
    (3, 3, 16, 16, 5, 7, 2, 3),
    (2, 4, 8, 8, 6, 3, 2, 1),
    (2, 4, 7, 9, 6, 1, 2, 0),
    (1, 2, 5, 5, 3, 3, 1, 0),
    (2, 5, 6, 4, 2, 1, 1, 0),
    (2, 2, 6, 7, 3, 3, 2, 2),
    (3, 32, 96, 96, 4, 3, 1, 1),
];

#[test]
fn fast_conv_matches_burns_conv_forward_and_backward() {
    let device = Device::flex().autodiff();
    for (case, &(n, ci, h, w, co, k, s, p)) in SHAPES.iter().enumerate() {
        let (x, wt, cot) = with_seed(&device, 100 + case as u64, || {
            (
                Tensor::<4>::random([n, ci, h, w], Distribution::Normal(0.0, 1.0), &device),
                Tensor::<4>::random([co, ci, k, k], Distribution::Normal(0.0, 1.0), &device),
                Tensor::<4>::random(
                    [n, co, (h + 2 * p - k) / s + 1, (w + 2 * p - k) / s + 1],
                    Distribution::Normal(0.0, 1.0),
                    &device,
                ),
            )
        });
        let options = ConvOptions::new([s, s], [p, p], [1, 1], 1);
        let run = |fast: bool| {
            let (x, wt) = (x.clone().detach().require_grad(), wt.clone().detach().require_grad());
            let y = if fast {
                conv2d(x.clone(), wt.clone(), None, options.clone())
            } else {
                module::conv2d(x.clone(), wt.clone(), None, options.clone())
            };
            let grads = (y.clone() * cot.clone()).sum().backward();
            (y, x.grad(&grads).unwrap(), wt.grad(&grads).unwrap())
        };
        let (y0, dx0, dw0) = run(false);
        let (y1, dx1, dw1) = run(true);
        for (what, a, b) in [("y", &y1, &y0), ("dx", &dx1.clone(), &dx0.clone()), ("dw", &dw1.clone(), &dw0.clone())] {
            let (err, scale) = max_abs_diff(a, b);
            assert!(err <= 1e-5 * scale, "shape {case} {what}: max |diff| {err} at scale {scale}");
        }
    }
}

/// Without autodiff: the direct kernel (a 7x7 stem) and Winograd's F(2x2, 3x3) (64 input
/// channels, 16x16 and odd 17x15 outputs) against burn's conv.
#[test]
fn fast_conv_without_autodiff_matches_burns_forward() {
    let device = Device::flex();
    for (case, &(n, ci, h, w, co, k, s, p)) in [
        (2usize, 3usize, 10usize, 10usize, 4usize, 7usize, 2usize, 3usize),
        (1, 64, 16, 16, 8, 3, 1, 1),
        (2, 64, 17, 15, 5, 3, 1, 1),
    ]
    .iter()
    .enumerate()
    {
        let (x, wt) = with_seed(&device, 7 + case as u64, || {
            (
                Tensor::<4>::random([n, ci, h, w], Distribution::Default, &device),
                Tensor::<4>::random([co, ci, k, k], Distribution::Default, &device),
            )
        });
        let options = ConvOptions::new([s, s], [p, p], [1, 1], 1);
        let a = conv2d(x.clone(), wt.clone(), None, options.clone());
        let b = module::conv2d(x, wt, None, options);
        let (err, scale) = max_abs_diff(&a, &b);
        assert!(err <= 1e-5 * scale, "case {case}: max |diff| {err} at scale {scale}");
    }
}

/// The fused BatchNorm (src/model/layers/batch_norm.rs) against burn's own `batch_norm_train`:
/// output, batch statistics and the gradients of x, gamma and beta; and eval mode against
/// `module::batch_norm`.
#[test]
fn fused_batch_norm_matches_burns_batch_norm() {
    use speci::model::layers::batch_norm::{batch_norm_eval, batch_norm_train};
    let device = Device::flex().autodiff();
    for (case, &[n, c, h, w]) in [[2, 3, 5, 7], [4, 8, 4, 4], [1, 2, 3, 3]].iter().enumerate() {
        let (x, gamma, beta, cot) = with_seed(&device, 200 + case as u64, || {
            (
                Tensor::<4>::random([n, c, h, w], Distribution::Normal(0.5, 2.0), &device),
                Tensor::<1>::random([c], Distribution::Normal(1.0, 0.3), &device),
                Tensor::<1>::random([c], Distribution::Normal(0.0, 0.3), &device),
                Tensor::<4>::random([n, c, h, w], Distribution::Normal(0.0, 1.0), &device),
            )
        });
        let run = |fast: bool| {
            let (x, g, b) = (
                x.clone().detach().require_grad(),
                gamma.clone().detach().require_grad(),
                beta.clone().detach().require_grad(),
            );
            let (y, mean, var) = if fast {
                batch_norm_train(x.clone(), g.clone(), b.clone(), 1e-5)
            } else {
                let out = module::batch_norm_train(x.clone(), g.clone(), b.clone(), 1e-5);
                (out.output, out.mean, out.variance)
            };
            let grads = (y.clone() * cot.clone()).sum().backward();
            let stats = Tensor::cat(vec![mean, var], 0).reshape([1, 1, 1, 2 * c]);
            let (dg, db) =
                (g.grad(&grads).unwrap().reshape([1, 1, 1, c]), b.grad(&grads).unwrap().reshape([1, 1, 1, c]));
            (y, stats, x.grad(&grads).unwrap(), dg, db)
        };
        let (y0, s0, dx0, dg0, db0) = run(false);
        let (y1, s1, dx1, dg1, db1) = run(true);
        for (what, a, b) in [("y", &y1, &y0), ("stats", &s1, &s0)] {
            let (err, scale) = max_abs_diff(a, b);
            assert!(err <= 1e-5 * scale, "case {case} {what}: max |diff| {err} at scale {scale}");
        }
        for (what, a, b) in [("dx", dx1, dx0), ("dgamma", dg1, dg0), ("dbeta", db1, db0)] {
            let (a, b) = (
                Tensor::<4>::from_data(a.into_data(), &Device::flex()),
                Tensor::<4>::from_data(b.into_data(), &Device::flex()),
            );
            let (err, scale) = max_abs_diff(&a, &b);
            assert!(err <= 1e-4 * scale, "case {case} {what}: max |diff| {err} at scale {scale}");
        }
        let flex = Device::flex();
        let on = |t: Tensor<1>| Tensor::<1>::from_data(t.into_data(), &flex);
        let (xe, ge, be) = (Tensor::<4>::from_data(x.clone().into_data(), &flex), on(gamma.clone()), on(beta.clone()));
        let (me, ve) = (on(gamma.clone().abs()), on(beta.clone().abs() + 0.5));
        let a = batch_norm_eval(xe.clone(), ge.clone(), be.clone(), me.clone(), ve.clone(), 1e-5);
        let b = module::batch_norm(xe, ge, be, me, ve, 1e-5);
        let (err, scale) = max_abs_diff(&a, &b);
        assert!(err <= 1e-5 * scale, "case {case} eval: max |diff| {err} at scale {scale}");
    }
}

/// The fast max pooling (src/model/layers/max_pool.rs) against burn's: outputs and input
/// gradients on random shapes (the stem's 3x3 / 2 / 1, odd sizes, a 2x2 / 2 / 0 window).
#[test]
fn fast_max_pool_matches_burns_forward_and_backward() {
    use burn::tensor::ops::MaxPoolOptions;
    use speci::model::layers::max_pool::max_pool2d;
    let device = Device::flex().autodiff();
    for (case, &(n, c, h, w, k, s, p)) in [
        (2usize, 3usize, 8usize, 8usize, 3usize, 2usize, 1usize),
        (1, 2, 7, 9, 3, 2, 1),
        (2, 2, 6, 5, 2, 2, 0),
        (1, 4, 5, 5, 3, 1, 1),
    ]
    .iter()
    .enumerate()
    {
        let (x, cot) = with_seed(&device, 300 + case as u64, || {
            let x = Tensor::<4>::random([n, c, h, w], Distribution::Normal(0.0, 1.0), &device);
            let out = |size: usize| (size + 2 * p - k) / s + 1;
            (x, Tensor::<4>::random([n, c, out(h), out(w)], Distribution::Normal(0.0, 1.0), &device))
        });
        let run = |fast: bool| {
            let x = x.clone().detach().require_grad();
            let y = if fast {
                max_pool2d(x.clone(), k, s, p)
            } else {
                module::max_pool2d(x.clone(), MaxPoolOptions::new([k, k]).with_stride([s, s]).with_padding([p, p]))
            };
            let grads = (y.clone() * cot.clone()).sum().backward();
            (y, x.grad(&grads).unwrap())
        };
        let ((y0, dx0), (y1, dx1)) = (run(false), run(true));
        assert_eq!(to_vec_f32(&y1), to_vec_f32(&y0), "case {case}: pooled values");
        assert_eq!(to_vec_f32(&dx1), to_vec_f32(&dx0), "case {case}: input gradient");
    }
}
