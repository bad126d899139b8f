//! 2-D max pooling over NCHW planes with the argmax of every window, and its backward: the
//! ResNet trunk's `MaxPool2d(3, stride 2, padding 1)` after the stem.
//!
//! The window rule is PyTorch's CPU kernel (`aten/src/ATen/native/cpu/MaxPoolKernel.cpp`): the
//! windows are scanned row by row, and a value replaces the running maximum when it is greater
//! or NaN, so ties keep the first maximum and a NaN wins (the last NaN, if several). The
//! padding never wins: it is not part of any window's values.

use crate::conv::{valid_outputs, Phases};
use rayon::prelude::*;

/// Shapes of one pooling: `planes` = N·C planes of h x w, a square window `kernel`, `stride`
/// and symmetric padding `pad`, which only shifts the windows (PyTorch pads with -inf).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PoolGeometry {
    pub planes: usize,
    pub h: usize,
    pub w: usize,
    pub kernel: usize,
    pub stride: usize,
    pub pad: usize,
    pub ho: usize,
    pub wo: usize,
}

impl PoolGeometry {
    /// `None` when the window does not fit the padded plane, the stride is 0, or the padding is
    /// more than half the window (PyTorch's rule, which keeps every window on the plane).
    pub fn new(planes: usize, h: usize, w: usize, kernel: usize, stride: usize, pad: usize) -> Option<Self> {
        if stride == 0 || kernel == 0 || 2 * pad > kernel || h + 2 * pad < kernel || w + 2 * pad < kernel {
            return None;
        }
        let out = |size: usize| (size + 2 * pad - kernel) / stride + 1;
        Some(PoolGeometry { planes, h, w, kernel, stride, pad, ho: out(h), wo: out(w) })
    }

    /// The input rows (or columns) of output row `o`: a half-open range inside the plane.
    fn window(&self, o: usize, size: usize) -> (usize, usize) {
        let start = (o * self.stride).saturating_sub(self.pad);
        let end = (o * self.stride + self.kernel - self.pad).min(size);
        (start, end)
    }
}

/// y (planes, ho, wo) and the argmax of each window as an index into its plane (h·w).
///
/// Per output row, the window taps (i, j) are visited in row-major order, each over all the
/// row's outputs at once: the inputs of tap j for consecutive outputs are `stride` apart in the
/// input row, so each input row is first split by column phase (as in `conv::Planes`) and
/// every tap reads one contiguous run, compared and selected without branches (vectorised).
pub fn max_pool2d_forward(x: &[f32], g: &PoolGeometry) -> (Vec<f32>, Vec<u32>) {
    let (plane_in, plane_out) = (g.h * g.w, g.ho * g.wo);
    assert!(
        x.len() == g.planes * plane_in,
        "max_pool2d_forward: x holds {} values, {g:?} needs {}",
        x.len(),
        g.planes * plane_in
    );
    assert!(plane_in <= u32::MAX as usize, "max_pool2d_forward: planes of {plane_in} values overflow a u32 index");
    // Per tap column j: the outputs lo..hi whose input column o·s + j - pad is inside the row,
    // and where output lo's input lies in the split row.
    let phases = Phases::new(g.w, g.stride);
    let taps: Vec<(usize, usize, usize)> = (0..g.kernel)
        .map(|j| {
            let (lo, hi) = valid_outputs(j, g.w, g.wo, g.stride, g.pad);
            (lo, hi, if lo < hi { phases.index(lo * g.stride + j - g.pad) } else { 0 })
        })
        .collect();
    // The column of each split-row entry.
    let mut columns = vec![0u32; g.w];
    phases.split_into(&(0..g.w as u32).collect::<Vec<_>>(), &mut columns);
    let mut y = vec![0.0f32; g.planes * plane_out];
    let mut idx = vec![0u32; g.planes * plane_out];
    y.par_chunks_mut(plane_out.max(1)).zip(idx.par_chunks_mut(plane_out.max(1))).enumerate().for_each(
        |(p, (y_p, idx_p))| {
            let x_p = &x[p * plane_in..][..plane_in];
            let mut split = vec![0.0f32; g.w];
            for oh in 0..g.ho {
                let (h0, h1) = g.window(oh, g.h);
                let (best, at) = (&mut y_p[oh * g.wo..][..g.wo], &mut idx_p[oh * g.wo..][..g.wo]);
                best.fill(f32::NEG_INFINITY);
                for (ow, a) in at.iter_mut().enumerate() {
                    *a = (h0 * g.w + g.window(ow, g.w).0) as u32;
                }
                for ih in h0..h1 {
                    phases.split_into(&x_p[ih * g.w..][..g.w], &mut split);
                    for &(lo, hi, first) in &taps {
                        let (values, cols) = (&split[first..first + hi - lo], &columns[first..first + hi - lo]);
                        max_run(&mut best[lo..hi], &mut at[lo..hi], values, cols, (ih * g.w) as u32);
                    }
                }
            }
        },
    );
    (y, idx)
}

/// best[o], at[o] := values[o], row + cols[o] where values[o] > best[o] or is NaN (PyTorch's rule),
/// compiled for AVX2 when the CPU has it: the crate's baseline (SSE2) has no blend, and the
/// loop then branches on every value.
fn max_run(best: &mut [f32], at: &mut [u32], values: &[f32], cols: &[u32], row: u32) {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2; the body is safe code.
        unsafe { max_run_avx2(best, at, values, cols, row) };
        return;
    }
    max_run_plain(best, at, values, cols, row);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn max_run_avx2(best: &mut [f32], at: &mut [u32], values: &[f32], cols: &[u32], row: u32) {
    max_run_plain(best, at, values, cols, row);
}

#[inline(always)]
fn max_run_plain(best: &mut [f32], at: &mut [u32], values: &[f32], cols: &[u32], row: u32) {
    for (((b, a), &v), &c) in best.iter_mut().zip(at.iter_mut()).zip(values).zip(cols) {
        // `|`, not `||`: no branch, so the loop vectorises (compare + blend).
        let take = (v > *b) | v.is_nan();
        *b = if take { v } else { *b };
        *a = if take { row + c } else { *a };
    }
}

/// dx (planes, h, w): each output's gradient added onto its window's argmax, in output order.
pub fn max_pool2d_backward(dy: &[f32], idx: &[u32], g: &PoolGeometry) -> Vec<f32> {
    let (plane_in, plane_out) = (g.h * g.w, g.ho * g.wo);
    assert!(
        dy.len() == g.planes * plane_out && idx.len() == dy.len(),
        "max_pool2d_backward: dy / indices do not match {g:?}"
    );
    let mut dx = vec![0.0f32; g.planes * plane_in];
    dx.par_chunks_mut(plane_in.max(1)).enumerate().for_each(|(p, dx_p)| {
        for (&d, &i) in dy[p * plane_out..][..plane_out].iter().zip(&idx[p * plane_out..][..plane_out]) {
            dx_p[i as usize] += d;
        }
    });
    dx
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_maximum_of_each_window_and_where_it_is() {
        // One 4x4 plane, 3x3 windows, stride 2, padding 1: outputs (0,0) over rows/cols 0..2,
        // (0,1) over rows 0..2 / cols 1..4, and so on.
        let x: Vec<f32> = [1., 5., 2., 0., 3., 4., 9., 1., 7., 8., 6., 2., 0., 1., 2., 3.].to_vec();
        let g = PoolGeometry::new(1, 4, 4, 3, 2, 1).unwrap();
        assert_eq!((g.ho, g.wo), (2, 2));
        let (y, idx) = max_pool2d_forward(&x, &g);
        assert_eq!(y, vec![5., 9., 8., 9.]);
        assert_eq!(idx, vec![1, 6, 9, 6]);
        let dx = max_pool2d_backward(&[1., 2., 3., 4.], &idx, &g);
        let mut want = vec![0.0f32; 16];
        (want[1], want[6], want[9]) = (1., 6., 3.);
        assert_eq!(dx, want);
    }

    #[test]
    fn ties_keep_the_first_maximum_and_nan_wins() {
        let g = PoolGeometry::new(2, 2, 2, 2, 1, 0).unwrap();
        let (y, idx) = max_pool2d_forward(&[3., 3., 1., 3., 1., f32::NAN, 2., 9.], &g);
        assert_eq!((y[0], idx[0]), (3., 0));
        assert!(y[1].is_nan() && idx[1] == 1);
    }

    #[test]
    fn geometry_follows_torchs_rules() {
        assert!(PoolGeometry::new(1, 4, 4, 3, 2, 2).is_none(), "padding over half the window");
        assert!(PoolGeometry::new(1, 1, 1, 3, 1, 0).is_none(), "window larger than the plane");
        assert_eq!(PoolGeometry::new(1, 32, 32, 3, 2, 1).map(|g| (g.ho, g.wo)), Some((16, 16)));
    }

    /// The row-at-a-time kernel against a plain scan of each window in PyTorch's order, on
    /// data full of ties (ReLU zeros, repeated values) and a few NaNs, for several geometries.
    #[test]
    fn the_vectorised_scan_matches_the_plain_one() {
        let plain = |x: &[f32], g: &PoolGeometry| -> (Vec<f32>, Vec<u32>) {
            let (mut y, mut idx) = (Vec::new(), Vec::new());
            for p in 0..g.planes {
                for oh in 0..g.ho {
                    for ow in 0..g.wo {
                        let ((h0, h1), (w0, w1)) = (g.window(oh, g.h), g.window(ow, g.w));
                        let (mut best, mut at) = (f32::NEG_INFINITY, h0 * g.w + w0);
                        for ih in h0..h1 {
                            for iw in w0..w1 {
                                let v = x[p * g.h * g.w + ih * g.w + iw];
                                if v > best || v.is_nan() {
                                    (best, at) = (v, ih * g.w + iw);
                                }
                            }
                        }
                        y.push(best);
                        idx.push(at as u32);
                    }
                }
            }
            (y, idx)
        };
        for (case, &(h, w, k, s, p)) in
            [(8, 8, 3, 2, 1), (7, 9, 3, 2, 1), (6, 5, 2, 2, 0), (5, 5, 3, 1, 1), (9, 7, 5, 3, 2)].iter().enumerate()
        {
            let g = PoolGeometry::new(3, h, w, k, s, p).unwrap();
            let x: Vec<f32> = (0..3 * h * w)
                .map(|i| match (i * 7919 + case) % 11 {
                    0 if i % 5 == 0 => f32::NAN,
                    v if v < 5 => 0.0,
                    v => (v % 3) as f32,
                })
                .collect();
            let ((y0, i0), (y1, i1)) = (plain(&x, &g), max_pool2d_forward(&x, &g));
            assert_eq!(i1, i0, "case {case}: argmax");
            assert!(y0.iter().zip(&y1).all(|(a, b)| a == b || (a.is_nan() && b.is_nan())), "case {case}: values");
        }
    }
}
