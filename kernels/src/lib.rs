//! CPU kernels of SPECI's ResNet trunk on plain `f32` slices (issue 5, item 5).
//!
//! They live in their own crate so that they are compiled at opt-level 3 (vectorised) in every
//! profile, while the `speci` crate itself builds at opt-level 1 for compile speed (Cargo.toml,
//! `[profile.dev.package.speci-kernels]`). The burn glue (backend extensions, autodiff
//! backward nodes) stays in `speci::model::layers::{conv, batch_norm}`; nothing here knows burn.
//!
//! * [`activation`]: the exact GELU and its derivative, one vectorised pass each;
//! * [`conv`]: the convolution's forward, input gradient and weight gradient as GEMMs over the
//!   column matrix of PyTorch's CPU "slow_conv2d" (`aten/src/ATen/native/ConvolutionMM2d.cpp`),
//!   read in place from shifted copies of each image ([`conv::Planes`]) instead of materialised;
//! * [`winograd`]: F(2x2, 3x3) for the 3x3 stride-1 convolutions at inference, 16 matrix
//!   products on [`matmul`] with 16/36 of the direct sum's multiplications;
//! * [`gemm`]: their micro-kernels, a 6x16 AVX2/FMA tile (scalar without AVX2) and a dot-product
//!   tile along the positions for the weight gradient;
//! * [`matmul`]: dense products for the linear layers (`x Wᵀ`, `dy W`, `dyᵀ x`) on the same tile;
//! * [`max_pool`]: the stem's max pooling with the argmax of each window, and its backward;
//! * [`softmax`]: softmax along rows and its backward, one vectorised pass per row each;
//! * [`batch_norm`]: BatchNorm2d in training mode (batch statistics, normalisation, backward) and
//!   eval mode, each a few passes over NCHW data instead of a dozen tensor ops.
//!
//! Every reduction runs in a fixed order (BatchNorm: per channel, sequential over the batch and
//! positions, in f64; the convolutions: per output element over the inner index in order, the
//! weight gradient's images and positions in fixed groups), whatever the number of threads: the
//! same input gives the same bits on the same machine.

pub mod activation;
pub mod batch_norm;
pub mod conv;
pub mod gemm;
pub mod matmul;
pub mod max_pool;
pub mod softmax;
pub mod winograd;

/// Reproducible test inputs in [-1, 1) (an LCG; the kernels' tests share it).
#[cfg(test)]
pub(crate) mod test_values {
    pub fn values(n: usize, seed: u64) -> Vec<f32> {
        let mut state = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (0..n)
            .map(|_| {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                ((state >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
            })
            .collect()
    }
}
