//! The expandable skill codebook: paper Eq. (4)-(6), reference_spec.md §2.8, §7.1-7.6
//! (mirrors `reference_py/speci_ref/codebook.py`).
//!
//! Per skill layer l the codebook holds skill vectors P_l (pool x l_p x E), keys K_l (pool x E)
//! and attention vectors A_l (pool x E); each task adds M = `skills_per_task` slots. The pieces
//! are plain functions so each can be checked on its own:
//!
//! * [`gram_schmidt`]: rows [s, f) become orthonormal to every earlier row, rows >= f zero;
//! * [`slot_window`]: which slots a forward pass reads and which of them are frozen (§7.1);
//! * [`select_top_c`]: Eq. (5)-(6), cosine of (x ⊙ A_k) with K_k, top-C, softmax;
//! * [`ortho_penalty`]: the code's mean((X X^T - I)^2) (§7.6).

use crate::config::{Prefix, PromptTaskCount, ResolvedConfig};
use crate::model::layers::activation::softmax_last;
use crate::model::state::{to_vec_f32, Init, VarBuilder};
use crate::model::topk::torch_topk_indices;
use burn::module::{Module, Param};
use burn::tensor::{IndexingUpdateOp, Int, Tensor, TensorData};

/// The code's threshold on a squared norm before it skips a row / redraws a vector.
pub const DEGENERATE: f64 = 1e-8;

/// `F.normalize`'s eps: rows are divided by max(||x||, 1e-12).
pub const NORMALIZE_EPS: f64 = 1e-12;

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CodebookError {
    #[error("gram_schmidt: slot range [{start}, {end}) outside 0..{rows}")]
    Range { start: usize, end: usize, rows: usize },
    #[error("gram_schmidt: `draw` returned {got} values, expected {expected}")]
    Draw { got: usize, expected: usize },
    #[error("gram_schmidt: rows hold {len} values, not a multiple of {cols} columns")]
    Shape { len: usize, cols: usize },
    #[error("gram_schmidt: row {row} cannot be orthogonal to {earlier} earlier rows in {cols} dimensions")]
    Full { row: usize, earlier: usize, cols: usize },
}

/// Re-initialise rows [start, end) of an (n, d) row-major matrix; keep [0, start); zero [end, n).
///
/// Each new row is a fresh draw (`draw(d)`; standard normal in the model) minus its projections
/// onto every earlier row of the output, then L2-normalised. As in the code the projections are
/// taken of the *original* draw (classical Gram-Schmidt); earlier rows with squared norm < 1e-8
/// are skipped, and a draw whose residual is degenerate (||u||^2 < 1e-8 ||v||^2) is redrawn.
/// Sums run in f64; the result is rounded to f32 once per row.
pub fn gram_schmidt(
    rows: &[f32],
    cols: usize,
    start: usize,
    end: usize,
    mut draw: impl FnMut(usize) -> Vec<f32>,
) -> Result<Vec<f32>, CodebookError> {
    if cols == 0 || !rows.len().is_multiple_of(cols) {
        return Err(CodebookError::Shape { len: rows.len(), cols });
    }
    let n = rows.len() / cols;
    if !(start <= end && end <= n) {
        return Err(CodebookError::Range { start, end, rows: n });
    }
    let mut out = vec![0.0f32; n * cols];
    out[..start * cols].copy_from_slice(&rows[..start * cols]);
    for k in start..end {
        // Past `cols` independent rows every residual is degenerate: refuse instead of redrawing forever.
        let earlier = out[..k * cols].chunks_exact(cols).filter(|row| dot64(row, row) >= DEGENERATE).count();
        if earlier >= cols {
            return Err(CodebookError::Full { row: k, earlier, cols });
        }
        let u = loop {
            let v = draw(cols);
            if v.len() != cols {
                return Err(CodebookError::Draw { got: v.len(), expected: cols });
            }
            let u = residual(&out[..k * cols], cols, &v);
            if dot(&u, &u) >= DEGENERATE * dot64(&v, &v) {
                break u;
            }
        };
        let norm = dot(&u, &u).sqrt();
        for (o, x) in out[k * cols..(k + 1) * cols].iter_mut().zip(&u) {
            *o = (x / norm) as f32;
        }
    }
    Ok(out)
}

/// v minus its projections onto each non-degenerate row of `earlier` (classical Gram-Schmidt).
fn residual(earlier: &[f32], cols: usize, v: &[f32]) -> Vec<f64> {
    let mut u: Vec<f64> = v.iter().map(|&x| x as f64).collect();
    for row in earlier.chunks_exact(cols) {
        let denom = dot64(row, row);
        if denom < DEGENERATE {
            continue;
        }
        let coef = dot64(v, row) / denom;
        for (ui, &r) in u.iter_mut().zip(row) {
            *ui -= coef * r as f64;
        }
    }
    u
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn dot64(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(&x, &y)| x as f64 * y as f64).sum()
}

/// Slots [0, end) are read; [0, frozen) of them are detached (no gradient).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SlotWindow {
    pub end: usize,
    pub frozen: usize,
}

/// Which slots a forward pass reads (§7.1).
///
/// `Actual` (paper): at task k read [0, (k+1)M); in training [0, kM) are frozen.
/// `Hardcoded` (code): forward forces task_count = 1: read [0, 2M); in training [0, M) frozen.
pub fn slot_window(mode: PromptTaskCount, task: usize, per_task: usize, train: bool) -> SlotWindow {
    let task = match mode {
        PromptTaskCount::Hardcoded => 1,
        PromptTaskCount::Actual => task,
    };
    SlotWindow { end: (task + 1) * per_task, frozen: if train { task * per_task } else { 0 } }
}

/// Rows divided by max(||row||, eps) along the last axis, as `F.normalize`.
///
/// Written as x / sqrt(max(||x||^2, eps^2)) (the same value) so an all-zero row (the code's
/// empty slots) has a finite gradient: the clamp stops it before the square root.
pub fn normalize_last<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    let sq = (x.clone() * x.clone()).sum_dim(D - 1);
    x / sq.clamp_min(NORMALIZE_EPS * NORMALIZE_EPS).sqrt()
}

/// Eq. (5)-(6): weights alpha (B, N, n_slots), at most C non-zero, summing to 1.
///
/// gamma_k = cos(query ⊙ A_k, K_k); the C largest go through a softmax, the rest are zero.
/// query (B, N, E), keys and attn (n_slots, E). Ties among equal gammas (the code's all-zero
/// slots) are broken as `torch.topk` breaks them on the CPU ([`torch_topk_indices`]).
pub fn select_top_c(query: Tensor<3>, keys: Tensor<2>, attn: Tensor<2>, top_c: usize) -> Tensor<3> {
    let [b, n, e] = query.dims();
    let slots = keys.dims()[0];
    let a_query = query.reshape([b, n, 1, e]) * attn.reshape([1, 1, slots, e]); // (B, N, n, E)
    let q = normalize_last(a_query);
    let k = normalize_last(keys).reshape([1, 1, slots, e]);
    let gamma = (q * k).sum_dim(3).reshape([b, n, slots]);
    let c = top_c.min(slots);
    // The selected set is decided on the host so that ties break exactly as torch.topk's (see
    // `topk`); the values are then gathered from gamma, so gradients flow as through topk.
    let host = to_vec_f32(&gamma);
    let index: Vec<i64> = host.chunks(slots).flat_map(|row| torch_topk_indices(row, c)).map(|i| i as i64).collect();
    let index = Tensor::<3, Int>::from_data(TensorData::new(index, [b, n, c]), &gamma.device());
    let values = gamma.clone().gather(2, index.clone());
    gamma.zeros_like().scatter(2, index, softmax_last(values), IndexingUpdateOp::Add)
}

/// mean((X X^T - I)^2) over the n x n entries, X (n, d).
pub fn ortho_penalty(x: Tensor<2>) -> Tensor<1> {
    let n = x.dims()[0];
    let eye: Tensor<2> = Tensor::eye(n, &x.device());
    let g = x.clone().matmul(x.transpose()) - eye;
    (g.clone() * g).mean()
}

/// One layer's selection: prefixes Ek, Ev (B, N or 1, l_p/2, E), the ortho loss (shape `[1]`) and alpha.
#[derive(Debug, Clone)]
pub struct Selection {
    pub ek: Tensor<4>,
    pub ev: Tensor<4>,
    pub loss: Tensor<1>,
    pub alpha: Tensor<3>,
}

/// The authors' `CodaPrompt` with the paper's growth rule as an option (§2.8, §7.1-7.6).
/// Parameter names `e_p_{l}`, `e_k_{l}`, `e_a_{l}` under the policy's `prompt`.
#[derive(Module, Debug)]
pub struct SkillCodebook {
    /// P_l (pool, l_p, E).
    pub e_p: Vec<Param<Tensor<3>>>,
    /// K_l (pool, E).
    pub e_k: Vec<Param<Tensor<2>>>,
    /// A_l (pool, E).
    pub e_a: Vec<Param<Tensor<2>>>,
    pub per_task: usize,
    pub top_c: usize,
    pub pooled: bool,
    pub ortho_mu: f64,
    /// The task whose window the forward reads (set by [`SkillCodebook::expand`]).
    pub task_count: usize,
    /// Multitask training (every task at once, §4.6): see [`SkillCodebook::start_multitask`].
    pub multitask: bool,
    #[module(skip)]
    pub mode: PromptTaskCount,
}

impl SkillCodebook {
    /// Built with zero tensors: the caller either loads them or runs [`expand`](Self::expand)(0),
    /// as the reference does at construction.
    pub fn new(vb: &VarBuilder, cfg: &ResolvedConfig) -> Self {
        let s = &cfg.size;
        let (pool, e) = (cfg.pool_size(), s.embed_size);
        let layers = 0..s.num_layers;
        SkillCodebook {
            e_p: layers
                .clone()
                .map(|l| vb.param(&format!("e_p_{l}"), [pool, s.prompt_length, e], Init::Zeros))
                .collect(),
            e_k: layers.clone().map(|l| vb.param(&format!("e_k_{l}"), [pool, e], Init::Zeros)).collect(),
            e_a: layers.map(|l| vb.param(&format!("e_a_{l}"), [pool, e], Init::Zeros)).collect(),
            per_task: s.skills_per_task,
            top_c: s.top_c,
            pooled: cfg.switches.prefix == Prefix::Pooled,
            ortho_mu: cfg.switches.ortho_mu,
            task_count: 0,
            multitask: false,
            mode: cfg.switches.prompt_task_count,
        }
    }

    fn window(&self, train: bool) -> SlotWindow {
        if self.multitask && self.mode == PromptTaskCount::Actual {
            let pool = self.e_k.first().map_or(0, |k| k.val().dims()[0]);
            return SlotWindow { end: pool, frozen: 0 };
        }
        slot_window(self.mode, self.task_count, self.per_task, train)
    }

    /// Multitask training (§4.6), as the reference's `start_multitask`: with `actual` (paper)
    /// the whole pool is orthonormalised (fresh draws) and every forward reads and trains it
    /// all; with `hardcoded` (code, [verified] in reference_spec.md) `process_task_count(-1)`
    /// fills rows [pool - M, pool) with normalised draws and zeroes the rest while forward still
    /// reads slots [0, 2M): the code's prompts are all zero under Multitask.
    pub fn start_multitask(&mut self, mut draw: impl FnMut(usize) -> Vec<f32>) -> Result<(), CodebookError> {
        self.multitask = true;
        for l in 0..self.e_k.len() {
            // The reference's order per layer: e_k, e_a, e_p (each flattened to rows).
            self.e_k[l] = self.multitask_rows(&self.e_k[l], &mut draw)?;
            self.e_a[l] = self.multitask_rows(&self.e_a[l], &mut draw)?;
            self.e_p[l] = self.multitask_rows(&self.e_p[l], &mut draw)?;
        }
        Ok(())
    }

    /// One codebook tensor as [`start_multitask`](Self::start_multitask) leaves it, same id.
    fn multitask_rows<const D: usize>(
        &self,
        p: &Param<Tensor<D>>,
        draw: &mut impl FnMut(usize) -> Vec<f32>,
    ) -> Result<Param<Tensor<D>>, CodebookError> {
        let t = p.val();
        let dims = t.dims();
        let (rows, cols) = (dims[0], dims[1..].iter().product::<usize>());
        let out = match self.mode {
            PromptTaskCount::Actual => gram_schmidt(&to_vec_f32(&t), cols, 0, rows, draw)?,
            PromptTaskCount::Hardcoded => {
                let mut out = vec![0f32; rows * cols];
                for k in rows.saturating_sub(self.per_task)..rows {
                    let v = draw(cols);
                    let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
                    out[k * cols..(k + 1) * cols].iter_mut().zip(&v).for_each(|(o, x)| *o = x / norm);
                }
                out
            }
        };
        let device = t.device();
        let fresh = Tensor::<D>::from_data(TensorData::new(out, dims), &device);
        let fresh = if device.is_autodiff() { fresh.require_grad() } else { fresh };
        Ok(Param::initialized(p.id, fresh))
    }

    /// Task boundary (Gram-Schmidt, §2.8): keep slots [0, kM), fresh orthonormal [kM, (k+1)M) from
    /// `draw`, zero the rest, for K, A and P of every layer. Parameter ids are kept, so an
    /// optimizer keeps its state for them.
    pub fn expand(&mut self, task: usize, mut draw: impl FnMut(usize) -> Vec<f32>) -> Result<(), CodebookError> {
        let (start, end) = (task * self.per_task, (task + 1) * self.per_task);
        for l in 0..self.e_k.len() {
            // The reference's order per layer: e_k, e_a, e_p.
            self.e_k[l] = regram(&self.e_k[l], start, end, &mut draw)?;
            self.e_a[l] = regram(&self.e_a[l], start, end, &mut draw)?;
            self.e_p[l] = regram(&self.e_p[l], start, end, &mut draw)?;
        }
        self.task_count = task;
        self.multitask = false;
        Ok(())
    }

    /// Slots [0, end) of `p`, with [0, frozen) detached.
    fn slots<const D: usize>(p: &Param<Tensor<D>>, w: SlotWindow) -> Tensor<D> {
        let t = p.val();
        if w.frozen == 0 {
            return t.narrow(0, 0, w.end);
        }
        let frozen = t.clone().narrow(0, 0, w.frozen).detach();
        Tensor::cat(vec![frozen, t.narrow(0, w.frozen, w.end - w.frozen)], 0)
    }

    /// Prefixes for skill layer `l` from `query` (B, N, E) (Eq. 4-7).
    ///
    /// alpha (B, N, n) -> P~ = sum_k alpha_k P_k (B, N, l_p, E), split in halves. With a pooled
    /// prefix the token mean selects one prefix per sample.
    pub fn forward(&self, query: Tensor<3>, l: usize, train: bool) -> Selection {
        let w = self.window(train);
        let (k, a, p) = (Self::slots(&self.e_k[l], w), Self::slots(&self.e_a[l], w), Self::slots(&self.e_p[l], w));
        let query = if self.pooled { query.mean_dim(1) } else { query };
        let alpha = select_top_c(query, k.clone(), a.clone(), self.top_c);
        let [b, n, slots] = alpha.dims();
        let [_, lp, e] = p.dims();
        let prefix =
            alpha.clone().reshape([b * n, slots]).matmul(p.clone().reshape([slots, lp * e])).reshape([b, n, lp, e]);
        let half = lp / 2;
        let (ek, ev) = (prefix.clone().narrow(2, 0, half), prefix.narrow(2, half, lp - half));
        let loss = if train && self.ortho_mu > 0.0 {
            (ortho_penalty(k) + ortho_penalty(a) + ortho_penalty(p.reshape([slots, lp * e]))) * self.ortho_mu
        } else {
            Tensor::zeros([1], &alpha.device())
        };
        Selection { ek, ev, loss, alpha }
    }
}

/// Gram-Schmidt on a parameter flattened to rows, written back under the same id.
fn regram<const D: usize>(
    p: &Param<Tensor<D>>,
    start: usize,
    end: usize,
    draw: &mut impl FnMut(usize) -> Vec<f32>,
) -> Result<Param<Tensor<D>>, CodebookError> {
    let t = p.val();
    let dims = t.dims();
    let cols: usize = dims[1..].iter().product();
    let rows = to_vec_f32(&t);
    let out = gram_schmidt(&rows, cols, start, end, draw)?;
    let device = t.device();
    let fresh = Tensor::<D>::from_data(TensorData::new(out, dims), &device);
    // Gradients can only be tracked on an autodiff device.
    let fresh = if device.is_autodiff() { fresh.require_grad() } else { fresh };
    Ok(Param::initialized(p.id, fresh))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Past `cols` rows no draw has a non-degenerate residual: an error, not an endless redraw.
    #[test]
    fn gram_schmidt_refuses_more_rows_than_dimensions() {
        let mut rng = crate::util::rng::SplitMix64::new(0);
        let mut draw = |n: usize| (0..n).map(|_| rng.normal() as f32).collect::<Vec<f32>>();
        let rows = gram_schmidt(&[0.0; 24], 4, 0, 4, &mut draw).unwrap();
        let err = gram_schmidt(&rows, 4, 4, 5, &mut draw).unwrap_err();
        assert_eq!(err.to_string(), "gram_schmidt: row 4 cannot be orthogonal to 4 earlier rows in 4 dimensions");
    }
}
