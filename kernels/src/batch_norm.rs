//! BatchNorm2d on NCHW data in a few passes, computed as PyTorch's CPU kernels compute it
//! (`aten/src/ATen/native/batch_norm.cpp`, `cpu/batch_norm_kernel.cpp`): per-channel sums in
//! double precision, the output as `x * alpha + shift` with `alpha = gamma / sqrt(var + eps)`,
//! `shift = beta - mean * alpha`, and the input gradient
//! `dx = (dy - mean(dy) - (x - mean) * dot / (M var_eps)) * gamma / sqrt(var_eps)` with
//! `dot = Σ (x - mean) dy` over the M = N·H·W values of the channel.
//!
//! Layout: `x` is (n, c, plane) row-major, `plane` = H·W. Statistics are biased (divided by M),
//! as the normalisation in training uses them.

use rayon::prelude::*;

/// Σ xs in f64, with 4 independent partial sums (vectorisable, fixed order).
fn sum(xs: &[f32]) -> f64 {
    let mut acc = [0.0f64; 4];
    let chunks = xs.chunks_exact(4);
    let rest = chunks.remainder();
    for c in chunks {
        for k in 0..4 {
            acc[k] += c[k] as f64;
        }
    }
    let tail: f64 = rest.iter().map(|&v| v as f64).sum();
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// Σ (xs - mean)^2 in f64 (as [`sum`]).
fn sum_sq_dev(xs: &[f32], mean: f64) -> f64 {
    let mut acc = [0.0f64; 4];
    let chunks = xs.chunks_exact(4);
    let rest = chunks.remainder();
    for c in chunks {
        for k in 0..4 {
            let d = c[k] as f64 - mean;
            acc[k] += d * d;
        }
    }
    let tail: f64 = rest.iter().map(|&v| (v as f64 - mean) * (v as f64 - mean)).sum();
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// (Σ dy, Σ (x - mean) dy) in f64 (as [`sum`]).
fn sum_and_dot(x: &[f32], dy: &[f32], mean: f64) -> (f64, f64) {
    let (mut s, mut d) = ([0.0f64; 4], [0.0f64; 4]);
    let (xc, gc) = (x.chunks_exact(4), dy.chunks_exact(4));
    let (xr, gr) = (xc.remainder(), gc.remainder());
    for (a, g) in xc.zip(gc) {
        for k in 0..4 {
            s[k] += g[k] as f64;
            d[k] += (a[k] as f64 - mean) * g[k] as f64;
        }
    }
    let (mut ts, mut td) = (0.0, 0.0);
    for (&a, &g) in xr.iter().zip(gr) {
        ts += g as f64;
        td += (a as f64 - mean) * g as f64;
    }
    ((s[0] + s[1]) + (s[2] + s[3]) + ts, (d[0] + d[1]) + (d[2] + d[3]) + td)
}

/// The planes of channel `ch`, one per image.
fn planes(x: &[f32], n: usize, c: usize, plane: usize, ch: usize) -> impl Iterator<Item = &[f32]> {
    (0..n).map(move |b| &x[(b * c + ch) * plane..][..plane])
}

/// Per-channel batch mean and biased variance (two passes, f64), rounded to f32 once.
pub fn batch_stats(x: &[f32], n: usize, c: usize, plane: usize) -> (Vec<f32>, Vec<f32>) {
    let m = (n * plane).max(1) as f64;
    (0..c)
        .into_par_iter()
        .map(|ch| {
            let mean = planes(x, n, c, plane, ch).map(sum).sum::<f64>() / m;
            let var = planes(x, n, c, plane, ch).map(|p| sum_sq_dev(p, mean)).sum::<f64>() / m;
            (mean as f32, var as f32)
        })
        .unzip()
}

/// Per-channel (alpha, shift) of `y = x * alpha + shift` for statistics `mean`, `var`.
pub fn affine(gamma: &[f32], beta: &[f32], mean: &[f32], var: &[f32], eps: f64) -> (Vec<f32>, Vec<f32>) {
    gamma
        .iter()
        .zip(beta)
        .zip(mean.iter().zip(var))
        .map(|((&g, &b), (&mu, &v))| {
            let inv_std = 1.0 / (v as f64 + eps).sqrt();
            let alpha = g as f64 * inv_std;
            (alpha as f32, (b as f64 - mu as f64 * alpha) as f32)
        })
        .unzip()
}

/// y = x * alpha[ch] + shift[ch], per plane.
pub fn apply(x: &[f32], c: usize, plane: usize, alpha: &[f32], shift: &[f32]) -> Vec<f32> {
    let mut y = vec![0.0f32; x.len()];
    y.par_chunks_mut(plane.max(1)).zip(x.par_chunks(plane.max(1))).enumerate().for_each(|(idx, (out, inp))| {
        let (a, s) = (alpha[idx % c], shift[idx % c]);
        for (o, &v) in out.iter_mut().zip(inp) {
            *o = v * a + s;
        }
    });
    y
}

/// Training-mode forward: (y, batch mean, biased batch variance).
pub fn train_forward(
    x: &[f32],
    n: usize,
    c: usize,
    plane: usize,
    gamma: &[f32],
    beta: &[f32],
    eps: f64,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let (mean, var) = batch_stats(x, n, c, plane);
    let (alpha, shift) = affine(gamma, beta, &mean, &var, eps);
    (apply(x, c, plane, &alpha, &shift), mean, var)
}

/// Gradients of the training-mode forward: (dx, dgamma, dbeta), given the batch statistics it
/// returned and the output gradient `dy` (same layout as `x`).
#[allow(clippy::too_many_arguments)]
pub fn train_backward(
    x: &[f32],
    dy: &[f32],
    n: usize,
    c: usize,
    plane: usize,
    gamma: &[f32],
    mean: &[f32],
    var: &[f32],
    eps: f64,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let mut dx = dy.to_vec();
    let (dgamma, dbeta) = train_backward_in_place(x, &mut dx, n, c, plane, gamma, mean, var, eps);
    (dx, dgamma, dbeta)
}

/// [`train_backward`] writing dx over `dy` (the same bits): the autodiff node owns the output
/// gradient, so the input gradient needs no buffer of its own.
#[allow(clippy::too_many_arguments)]
pub fn train_backward_in_place(
    x: &[f32],
    dy: &mut [f32],
    n: usize,
    c: usize,
    plane: usize,
    gamma: &[f32],
    mean: &[f32],
    var: &[f32],
    eps: f64,
) -> (Vec<f32>, Vec<f32>) {
    let m = (n * plane).max(1) as f64;
    // Per channel: Σ dy and Σ (x - mean) dy.
    let dy_read: &[f32] = dy;
    let sums: Vec<(f64, f64)> = (0..c)
        .into_par_iter()
        .map(|ch| {
            let mu = mean[ch] as f64;
            planes(x, n, c, plane, ch)
                .zip(planes(dy_read, n, c, plane, ch))
                .map(|(a, g)| sum_and_dot(a, g, mu))
                .fold((0.0, 0.0), |acc, v| (acc.0 + v.0, acc.1 + v.1))
        })
        .collect();
    // dx = (dy - grad_mean - (x - mean) k) * gamma inv_std, k = dot inv_std^2 / M.
    let coef: Vec<[f32; 4]> = (0..c)
        .map(|ch| {
            let inv_std = 1.0 / (var[ch] as f64 + eps).sqrt();
            let (s, dot) = sums[ch];
            let k = dot * inv_std * inv_std / m;
            [mean[ch], k as f32, (s / m) as f32, (gamma[ch] as f64 * inv_std) as f32]
        })
        .collect();
    let p = plane.max(1);
    dy.par_chunks_mut(p).zip(x.par_chunks(p)).enumerate().for_each(|(idx, (g, a))| {
        let [mu, k, grad_mean, scale] = coef[idx % c];
        for (gv, &xv) in g.iter_mut().zip(a) {
            *gv = (*gv - (xv - mu) * k - grad_mean) * scale;
        }
    });
    let dgamma = (0..c).map(|ch| (sums[ch].1 / (var[ch] as f64 + eps).sqrt()) as f32).collect();
    let dbeta = sums.iter().map(|s| s.0 as f32).collect();
    (dgamma, dbeta)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn data(len: usize, seed: u32) -> Vec<f32> {
        let mut s = seed.wrapping_mul(2654435761).max(1);
        (0..len)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 17;
                s ^= s << 5;
                (s % 2000) as f32 / 1000.0 - 0.7
            })
            .collect()
    }

    /// The straightforward formulas in f64 (what the kernel must reproduce to f32 rounding).
    fn naive(
        x: &[f32],
        n: usize,
        c: usize,
        plane: usize,
        gamma: &[f32],
        beta: &[f32],
        eps: f64,
    ) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let idx = |b: usize, ch: usize, p: usize| (b * c + ch) * plane + p;
        let m = (n * plane) as f64;
        let mut mean = vec![0.0; c];
        let mut var = vec![0.0; c];
        for ch in 0..c {
            for b in 0..n {
                for p in 0..plane {
                    mean[ch] += x[idx(b, ch, p)] as f64 / m;
                }
            }
            for b in 0..n {
                for p in 0..plane {
                    var[ch] += (x[idx(b, ch, p)] as f64 - mean[ch]).powi(2) / m;
                }
            }
        }
        let mut y = vec![0.0; x.len()];
        for b in 0..n {
            for ch in 0..c {
                for p in 0..plane {
                    let i = idx(b, ch, p);
                    y[i] = (x[i] as f64 - mean[ch]) / (var[ch] + eps).sqrt() * gamma[ch] as f64 + beta[ch] as f64;
                }
            }
        }
        (y, mean, var)
    }

    #[test]
    fn forward_matches_the_formula() {
        let (n, c, plane) = (3, 5, 7);
        let x = data(n * c * plane, 1);
        let (gamma, beta) = (data(c, 2), data(c, 3));
        let (y, mean, var) = train_forward(&x, n, c, plane, &gamma, &beta, 1e-5);
        let (ey, emean, evar) = naive(&x, n, c, plane, &gamma, &beta, 1e-5);
        for (a, b) in y.iter().zip(&ey).chain(mean.iter().zip(&emean)).chain(var.iter().zip(&evar)) {
            assert!((*a as f64 - b).abs() < 1e-5, "{a} vs {b}");
        }
    }

    /// The backward against central differences of L = Σ w ⊙ y (w fixed), in f64.
    #[test]
    fn backward_matches_finite_differences() {
        let (n, c, plane) = (2, 3, 5);
        let x = data(n * c * plane, 4);
        let (gamma, beta) = (data(c, 5), data(c, 6));
        let w = data(x.len(), 7);
        let eps = 1e-5;
        let (_, mean, var) = train_forward(&x, n, c, plane, &gamma, &beta, eps);
        let (dx, dgamma, dbeta) = train_backward(&x, &w, n, c, plane, &gamma, &mean, &var, eps);
        let loss = |x: &[f32], gamma: &[f32], beta: &[f32]| -> f64 {
            naive(x, n, c, plane, gamma, beta, eps).0.iter().zip(&w).map(|(y, &w)| y * w as f64).sum()
        };
        let h = 1e-3f32;
        let fd = |f: &dyn Fn(f32) -> f64| (f(h) - f(-h)) / (2.0 * h as f64);
        for i in [0, 7, 13, 29] {
            let num = fd(&|d| {
                let mut xp = x.clone();
                xp[i] += d;
                loss(&xp, &gamma, &beta)
            });
            assert!((dx[i] as f64 - num).abs() < 2e-3, "dx[{i}] {} vs {num}", dx[i]);
        }
        for ch in 0..c {
            let ng = fd(&|d| {
                let mut g = gamma.clone();
                g[ch] += d;
                loss(&x, &g, &beta)
            });
            let nb = fd(&|d| {
                let mut b = beta.clone();
                b[ch] += d;
                loss(&x, &gamma, &b)
            });
            assert!((dgamma[ch] as f64 - ng).abs() < 2e-3, "dgamma[{ch}] {} vs {ng}", dgamma[ch]);
            assert!((dbeta[ch] as f64 - nb).abs() < 2e-3, "dbeta[{ch}] {} vs {nb}", dbeta[ch]);
        }
    }
}
