//! Softmax along the last dimension, `y = exp(x - max) / Σ exp(x - max)` per row, and its
//! backward `dx = y · (dy - Σ dy·y)`, one pass per row each after the row's max.
//!
//! burn Flex's row kernel calls the scalar libm `expf` per value and adds the exponentials in one
//! serial chain (~8% of a quick-size batch-1 control step, perf 2026-12-18). Here the exponential
//! is [`crate::activation`]'s branch-free `exp_neg` (x - max <= 0) and the sums run in
//! [`LANES`] partial sums (value t of a row goes to sum t mod LANES), added pairwise at the end:
//! straight-line code that vectorises, with the same bits from the AVX2 + FMA build and the
//! portable one, and a fixed order whatever the threads. `exp_neg` gives 0 below x - max = -87
//! (exp(-87) ≈ 1.6e-38) where PyTorch's exp goes on into f32's subnormals: those weights are
//! below every tolerance here.

use crate::activation::exp_neg;
use rayon::prelude::*;

/// Partial sums per row (one AVX2 register of f32).
pub const LANES: usize = 8;

/// Rows per parallel task: small rows are cheap, so a task takes many.
const ROWS_PER_TASK: usize = 64;

/// `Σ lanes`, pairwise in a fixed order.
#[inline(always)]
fn finish(l: [f32; LANES]) -> f32 {
    ((l[0] + l[4]) + (l[1] + l[5])) + ((l[2] + l[6]) + (l[3] + l[7]))
}

/// exp(z) for z <= 0, NaN kept (`exp_neg` clamps its argument).
#[inline(always)]
fn exp_or_nan(z: f32) -> f32 {
    if z.is_nan() {
        z
    } else {
        exp_neg(z)
    }
}

/// max with NaN winning (a NaN anywhere in a row makes the whole row NaN, as in PyTorch).
#[inline(always)]
fn max_nan(m: f32, v: f32) -> f32 {
    if v > m || v.is_nan() {
        v
    } else {
        m
    }
}

/// Whole groups of [`LANES`] values as fixed-size arrays (so the loops over them unroll and
/// vectorise), then the tail; value t of the row is in lane t mod LANES either way.
#[inline(always)]
fn groups(x: &[f32]) -> (impl Iterator<Item = &[f32; LANES]>, &[f32]) {
    let whole = x.len() / LANES * LANES;
    (x[..whole].chunks_exact(LANES).map(|c| c.try_into().expect("LANES values")), &x[whole..])
}

#[inline(always)]
fn forward_row(x: &[f32], y: &mut [f32]) {
    let (body, tail) = groups(x);
    let mut maxes = [f32::NEG_INFINITY; LANES];
    for g in body {
        for l in 0..LANES {
            maxes[l] = max_nan(maxes[l], g[l]);
        }
    }
    let max = tail.iter().fold(maxes.iter().fold(f32::NEG_INFINITY, |m, &v| max_nan(m, v)), |m, &v| max_nan(m, v));
    // The exponentials as a plain map (it vectorises like the GELU's), then their lane sums.
    for (out, &v) in y.iter_mut().zip(x) {
        // A row of -inf only (everything masked) has max -inf: x - max is NaN, as in PyTorch.
        *out = exp_or_nan(v - max);
    }
    let (body, tail) = groups(y);
    let mut sums = [0.0f32; LANES];
    for g in body {
        for l in 0..LANES {
            sums[l] += g[l];
        }
    }
    for (l, &e) in tail.iter().enumerate() {
        sums[l] += e;
    }
    let inv = 1.0 / finish(sums);
    for v in y.iter_mut() {
        *v *= inv;
    }
}

#[inline(always)]
fn backward_row(y: &[f32], dy: &[f32], dx: &mut [f32]) {
    let mut sums = [0.0f32; LANES];
    let whole = y.len() / LANES * LANES;
    for (a, b) in groups(y).0.zip(groups(dy).0) {
        for l in 0..LANES {
            sums[l] = a[l].mul_add(b[l], sums[l]);
        }
    }
    for (l, (&a, &b)) in y[whole..].iter().zip(&dy[whole..]).enumerate() {
        sums[l] = a.mul_add(b, sums[l]);
    }
    let dot = finish(sums);
    for ((d, &a), &b) in dx.iter_mut().zip(y).zip(dy) {
        *d = a * (b - dot);
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn forward_rows_avx2(x: &[f32], y: &mut [f32], row: usize) {
    for (xr, yr) in x.chunks_exact(row).zip(y.chunks_exact_mut(row)) {
        forward_row(xr, yr);
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn backward_rows_avx2(y: &[f32], dy: &[f32], dx: &mut [f32], row: usize) {
    for ((yr, dr), xr) in y.chunks_exact(row).zip(dy.chunks_exact(row)).zip(dx.chunks_exact_mut(row)) {
        backward_row(yr, dr, xr);
    }
}

fn has_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    return std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma");
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// Softmax of every row of `row` values of `x` (the last dimension of a contiguous tensor).
pub fn softmax_rows(x: &[f32], row: usize) -> Vec<f32> {
    assert!(row > 0 && x.len() % row == 0, "softmax_rows: {} values are not rows of {row}", x.len());
    let mut y = vec![0.0f32; x.len()];
    let fast = has_avx2();
    y.par_chunks_mut(ROWS_PER_TASK * row).zip(x.par_chunks(ROWS_PER_TASK * row)).for_each(|(ys, xs)| {
        #[cfg(target_arch = "x86_64")]
        if fast {
            // SAFETY: the CPU has AVX2 and FMA; the slices are whole rows.
            unsafe { forward_rows_avx2(xs, ys, row) };
            return;
        }
        let _ = fast;
        for (xr, yr) in xs.chunks_exact(row).zip(ys.chunks_exact_mut(row)) {
            forward_row(xr, yr);
        }
    });
    y
}

/// dx = y · (dy - Σ dy·y) per row, from the forward's output `y`.
pub fn softmax_rows_backward(y: &[f32], dy: &[f32], row: usize) -> Vec<f32> {
    assert!(
        row > 0 && y.len() % row == 0 && dy.len() == y.len(),
        "softmax_rows_backward: y ({}) and dy ({}) are not rows of {row}",
        y.len(),
        dy.len()
    );
    let mut dx = vec![0.0f32; y.len()];
    let fast = has_avx2();
    let chunk = ROWS_PER_TASK * row;
    dx.par_chunks_mut(chunk).zip(y.par_chunks(chunk)).zip(dy.par_chunks(chunk)).for_each(|((xs, ys), ds)| {
        #[cfg(target_arch = "x86_64")]
        if fast {
            // SAFETY: the CPU has AVX2 and FMA; the slices are whole rows of equal length.
            unsafe { backward_rows_avx2(ys, ds, xs, row) };
            return;
        }
        let _ = fast;
        for ((yr, dr), xr) in ys.chunks_exact(row).zip(ds.chunks_exact(row)).zip(xs.chunks_exact_mut(row)) {
            backward_row(yr, dr, xr);
        }
    });
    dx
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_values::values;

    /// The definition in f64 from the f32 differences x - max (their rounding, up to half an
    /// ulp of |x - max|, is in every f32 softmax, PyTorch's included).
    fn softmax64(x: &[f32]) -> Vec<f64> {
        let max = x.iter().fold(f32::NEG_INFINITY, |m, &v| m.max(v));
        let e: Vec<f64> = x.iter().map(|&v| ((v - max) as f64).exp()).collect();
        let s: f64 = e.iter().sum();
        e.into_iter().map(|v| v / s).collect()
    }

    /// Rows of many lengths (shorter than a lane group, ragged tails) and scales, against f64.
    #[test]
    fn rows_match_the_f64_definition() {
        for row in [1usize, 3, 8, 13, 64, 100] {
            for scale in [0.1f32, 5.0, 60.0] {
                let x: Vec<f32> = values(row * 7, row as u64).iter().map(|v| v * scale).collect();
                let y = softmax_rows(&x, row);
                for (xr, yr) in x.chunks(row).zip(y.chunks(row)) {
                    for (&got, want) in yr.iter().zip(softmax64(xr)) {
                        assert!(
                            (got as f64 - want).abs() <= 4e-7 * want.max(1e-30) + 1e-37,
                            "row {row} scale {scale}: {got} vs {want}"
                        );
                    }
                }
            }
        }
    }

    /// Masked entries (-inf) get exactly 0; a row of -inf only is NaN, as PyTorch gives.
    #[test]
    fn masked_entries_are_zero_and_all_masked_rows_are_nan() {
        let inf = f32::NEG_INFINITY;
        let y = softmax_rows(&[0.5, inf, -1.0, inf, inf, inf], 3);
        assert_eq!(y[1], 0.0);
        assert!((y[0] + y[2] - 1.0).abs() < 1e-7);
        assert!(y[3..].iter().all(|v| v.is_nan()), "{y:?}");
        assert!(softmax_rows(&[f32::NAN, 1.0], 2).iter().all(|v| v.is_nan()));
    }

    /// The backward is the Jacobian-vector product of the f64 softmax.
    #[test]
    fn the_backward_is_the_jacobian_product() {
        let row = 19;
        let (x, dy) = (values(row * 4, 3), values(row * 4, 4));
        let y = softmax_rows(&x, row);
        let dx = softmax_rows_backward(&y, &dy, row);
        for r in 0..4 {
            let s = softmax64(&x[r * row..][..row]);
            let d = &dy[r * row..][..row];
            let dot: f64 = s.iter().zip(d).map(|(a, &b)| a * b as f64).sum();
            for i in 0..row {
                let want = s[i] * (d[i] as f64 - dot);
                assert!((dx[r * row + i] as f64 - want).abs() <= 1e-7, "row {r} {i}: {} vs {want}", dx[r * row + i]);
            }
        }
    }

    /// The AVX2 build and the portable loop give the same bits.
    #[test]
    fn both_builds_give_the_same_bits() {
        let row = 37;
        let (x, dy) = (values(row * 200, 9), values(row * 200, 10));
        let mut portable = vec![0.0f32; x.len()];
        for (xr, yr) in x.chunks(row).zip(portable.chunks_mut(row)) {
            forward_row(xr, yr);
        }
        let fast = softmax_rows(&x, row);
        assert_eq!(
            portable.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            fast.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        );
        let mut portable_dx = vec![0.0f32; x.len()];
        for ((yr, dr), xr) in fast.chunks(row).zip(dy.chunks(row)).zip(portable_dx.chunks_mut(row)) {
            backward_row(yr, dr, xr);
        }
        let fast_dx = softmax_rows_backward(&fast, &dy, row);
        assert_eq!(
            portable_dx.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            fast_dx.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        );
    }

    #[test]
    fn bad_lengths_are_named() {
        let e = std::panic::catch_unwind(|| softmax_rows(&[1.0; 5], 2)).unwrap_err();
        assert!(e.downcast_ref::<String>().is_some_and(|m| m.contains("5 values are not rows of 2")));
    }
}
