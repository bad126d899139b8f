//! Temporal pieces shared by the decoders (reference_spec.md §2.5-2.6, §7.13, §7.14).
//!
//! * the sinusoidal position encoding with base 10 (not 10000), `[sin | cos]` concatenated;
//! * the block-causal mask over T steps of M tokens;
//! * the prompt cross-attention mask over keys `[prefix | tokens]`: the code's misaligned mask,
//!   the aligned one, and the aligned one for a single pooled prefix.
//!
//! Masks are `true` where a query may attend (as the reference's bool masks).

use crate::config::PromptMask;
use burn::tensor::{Bool, Device, Tensor, TensorData};

/// The reference's `inv_freq` buffer: f_i = 1 / base^(2i / C), C = size rounded up to even.
pub fn inv_freq(size: usize, base: f64) -> Vec<f32> {
    let channels = size + size % 2;
    (0..channels)
        .step_by(2)
        .map(|i| {
            // torch computes the exponent in f32 and the power in f32: mirror it so the buffer matches bit for bit
            // as far as f32 allows.
            let e = i as f32 / channels as f32;
            1.0 / (base as f32).powf(e)
        })
        .collect()
}

/// PE (T, size): row t = [sin(t f) | cos(t f)] with `inv_freq` f (§2.5).
pub fn position_encoding(inv_freq: &[f32], steps: usize, device: &Device) -> Tensor<2> {
    let half = inv_freq.len();
    let mut values = Vec::with_capacity(steps * 2 * half);
    for t in 0..steps {
        let arg: Vec<f32> = inv_freq.iter().map(|f| t as f32 * f).collect();
        values.extend(arg.iter().map(|a| a.sin()));
        values.extend(arg.iter().map(|a| a.cos()));
    }
    Tensor::from_data(TensorData::new(values, [steps, 2 * half]), device)
}

/// A host-side boolean mask, rows = queries, columns = keys.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mask {
    pub rows: usize,
    pub cols: usize,
    pub allowed: Vec<bool>,
}

impl Mask {
    fn from_times(q_time: &[usize], col_time: &[usize]) -> Self {
        let allowed = q_time.iter().flat_map(|&q| col_time.iter().map(move |&c| c <= q)).collect();
        Mask { rows: q_time.len(), cols: col_time.len(), allowed }
    }

    pub fn to_tensor(&self, device: &Device) -> Tensor<2, Bool> {
        Tensor::from_data(TensorData::new(self.allowed.clone(), [self.rows, self.cols]), device)
    }
}

fn step_times(count: usize, per_step: usize) -> Vec<usize> {
    (0..count).map(|i| i / per_step).collect()
}

/// §2.6: (T*M, T*M), token i sees token j iff floor(j/M) <= floor(i/M).
pub fn block_causal_mask(steps: usize, per_step: usize) -> Mask {
    let t = step_times(steps * per_step, per_step);
    Mask::from_times(&t, &t)
}

/// §2.7 / §7.13: the prompt attention's mask over `[prefix | tokens]` with `prefixes` prefix keys.
///
/// `Misaligned` (code): 2*T*M columns, column j treated as time floor(j / 2M), whatever the key
/// layout; only defined for one prefix per token. `Aligned`: prefix n sits at time floor(n/M)
/// like token n; a single pooled prefix is visible to every query.
pub fn prompt_mask(steps: usize, per_step: usize, prefixes: usize, kind: PromptMask) -> Result<Mask, String> {
    let n = steps * per_step;
    let q_time = step_times(n, per_step);
    let col_time = match kind {
        PromptMask::Misaligned => {
            if prefixes != n {
                return Err(format!(
                    "the code's misaligned prompt mask needs one prefix per token ({n}), got {prefixes}"
                ));
            }
            step_times(2 * n, 2 * per_step)
        }
        PromptMask::Aligned => {
            let pre = if prefixes == 1 { vec![0] } else { step_times(prefixes, per_step) };
            pre.into_iter().chain(q_time.iter().copied()).collect()
        }
    };
    Ok(Mask::from_times(&q_time, &col_time))
}
