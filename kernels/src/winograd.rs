//! Winograd's minimal filtering F(2x2, 3x3) (Lavin & Gray, "Fast Algorithms for Convolutional
//! Neural Networks", 2016) for the trunk's 3x3, stride-1, padding-1 convolutions at inference.
//!
//! Each 2x2 block of outputs comes from a 4x4 patch of the input: `Y = Aᵀ [(G g Gᵀ) ⊙ (Bᵀ d B)] A`.
//! Summed over the input channels, the element-wise product becomes 16 matrix products (one per
//! position ξ of the 4x4 transform), `M_ξ (C_out x tiles) = U_ξ (C_out x C_in) · V_ξ (C_in x tiles)`,
//! with 16/36 of the direct convolution's multiplications. The transforms' coefficients are 0,
//! ±1 and ±1/2, so the result differs from the direct sum by rounding only (checked against the
//! definition in f64 below). The transforms run along a whole row of tiles at a time (the loops
//! over the tiles vectorise); every sum has a fixed order: the same input gives the same bits.

use crate::conv::Geometry;
use crate::matmul::{matmul, View};

/// Fewest 2x2 output tiles per image for the Winograd path (16x16 outputs): below it the
/// transformed weights (16/9 of the weights) cost more to stream than the products save.
pub const MIN_TILES: usize = 64;
/// Fewest input channels: the products' inner dimension. Measured (`kernels/examples/conv_speed.rs
/// winograd`, one thread, 2026-12-18): at batch 1, 64 ch 32² 0.85 against the direct kernel's
/// 1.03 ms and 128 ch 16² 0.94 against 1.19, but 32 ch 16² 0.11 against 0.08.
pub const MIN_CHANNELS: usize = 64;

/// Whether `g` is a convolution this path computes, and one it computes faster.
pub fn applies(g: &Geometry) -> bool {
    (g.kh, g.kw) == (3, 3)
        && g.stride == [1, 1]
        && g.pad == [1, 1]
        && g.c_in >= MIN_CHANNELS
        && g.c_out > 0
        && g.ho.div_ceil(2) * g.wo.div_ceil(2) >= MIN_TILES
}

/// U_ξ = (G g Gᵀ)_ξ for every (co, ci), as 16 row-major `C_out x C_in` matrices. G's rows:
/// (1, 0, 0), (1/2, 1/2, 1/2), (1/2, -1/2, 1/2), (0, 0, 1).
fn transform_weights(w: &[f32], c_out: usize, c_in: usize) -> Vec<f32> {
    let step = |a: f32, b: f32, c: f32| [a, 0.5 * (a + b + c), 0.5 * (a - b + c), c];
    let mut u = vec![0.0f32; 16 * c_out * c_in];
    for (k, g) in w.chunks_exact(9).enumerate() {
        let gg: [[f32; 4]; 3] = std::array::from_fn(|j| step(g[j], g[3 + j], g[6 + j]));
        for i in 0..4 {
            for (j, v) in step(gg[0][i], gg[1][i], gg[2][i]).into_iter().enumerate() {
                u[(i * 4 + j) * c_out * c_in + k] = v;
            }
        }
    }
    u
}

/// y (N, C_out, H, W) of a 3x3, stride-1, padding-1 convolution without bias ([`applies`]).
pub fn conv3x3_forward(x: &[f32], w: &[f32], g: &Geometry) -> Vec<f32> {
    assert!(
        (g.kh, g.kw) == (3, 3) && g.stride == [1, 1] && g.pad == [1, 1],
        "winograd: not a 3x3 stride-1 padding-1 convolution: {g:?}"
    );
    let (image, l) = (g.c_in * g.h * g.w, g.ho * g.wo);
    assert!(x.len() == g.n * image && w.len() == g.c_out * g.c_in * 9, "winograd: x or w does not match {g:?}");
    let (th, tw) = (g.ho.div_ceil(2), g.wo.div_ceil(2));
    let tiles = th * tw;
    let u = transform_weights(w, g.c_out, g.c_in);
    let mut y = vec![0.0f32; g.n * g.c_out * l];
    let mut v = vec![0.0f32; 16 * g.c_in * tiles];
    for (x_img, y_img) in x.chunks_exact(image).zip(y.chunks_exact_mut(g.c_out * l)) {
        transform_input(x_img, g, th, tw, &mut v);
        let m: Vec<Vec<f32>> = (0..16)
            .map(|xi| {
                let u_xi = View::row_major(&u[xi * g.c_out * g.c_in..][..g.c_out * g.c_in], g.c_out, g.c_in);
                matmul(u_xi, View::row_major(&v[xi * g.c_in * tiles..][..g.c_in * tiles], g.c_in, tiles))
            })
            .collect();
        for (co, y_plane) in y_img.chunks_exact_mut(l).enumerate() {
            transform_output(&m, co, g, th, tw, y_plane);
        }
    }
    y
}

/// V_ξ[ci][t] = (Bᵀ d B)_ξ of tile t's 4x4 patch of channel ci, from a zero-padded copy of the
/// channel. Bᵀ's rows: (1, 0, -1, 0), (0, 1, 1, 0), (0, -1, 1, 0), (0, 1, 0, -1), applied down the
/// 4 rows of a row of tiles (whole padded rows at once), then across each tile's 4 columns.
fn transform_input(x: &[f32], g: &Geometry, th: usize, tw: usize, v: &mut [f32]) {
    let tiles = th * tw;
    let (ph, pw) = (2 * th + 2, 2 * tw + 2);
    let mut padded = vec![0.0f32; ph * pw];
    // down[i·pw + c]: row i of Bᵀ d at padded column c.
    let mut down = vec![0.0f32; 4 * pw];
    for ci in 0..g.c_in {
        for (r, row) in x[ci * g.h * g.w..][..g.h * g.w].chunks_exact(g.w).enumerate() {
            padded[(r + 1) * pw + 1..][..g.w].copy_from_slice(row);
        }
        for ty in 0..th {
            let rows = &padded[2 * ty * pw..][..4 * pw];
            let (d0, d1, d2, d3) = (&rows[..pw], &rows[pw..2 * pw], &rows[2 * pw..3 * pw], &rows[3 * pw..]);
            let (a0, rest) = down.split_at_mut(pw);
            let (a1, rest) = rest.split_at_mut(pw);
            let (a2, a3) = rest.split_at_mut(pw);
            for c in 0..pw {
                a0[c] = d0[c] - d2[c];
                a1[c] = d1[c] + d2[c];
                a2[c] = d2[c] - d1[c];
                a3[c] = d1[c] - d3[c];
            }
            for i in 0..4 {
                let a = &down[i * pw..][..pw];
                let at = |j: usize| ((i * 4 + j) * g.c_in + ci) * tiles + ty * tw;
                for (j, op) in [(0usize, 0u8), (1, 1), (2, 2), (3, 3)] {
                    let out = &mut v[at(j)..][..tw];
                    for (tx, o) in out.iter_mut().enumerate() {
                        let (c0, c1, c2, c3) = (a[2 * tx], a[2 * tx + 1], a[2 * tx + 2], a[2 * tx + 3]);
                        *o = match op {
                            0 => c0 - c2,
                            1 => c1 + c2,
                            2 => c2 - c1,
                            _ => c1 - c3,
                        };
                    }
                }
            }
        }
    }
}

/// Channel `co` of y from the products: Aᵀ m A per tile, Aᵀ's rows (1, 1, 1, 0), (0, 1, -1, -1),
/// down the 4 rows of each tile (a row of tiles at once), then across its 4 columns.
fn transform_output(m: &[Vec<f32>], co: usize, g: &Geometry, th: usize, tw: usize, y: &mut [f32]) {
    let tiles = th * tw;
    let mut row = vec![0.0f32; 2 * tw];
    // down[(a·4 + j)·tw + tx] = (Aᵀ m)[a][j] of tile tx.
    let mut down = vec![0.0f32; 8 * tw];
    for ty in 0..th {
        let base = co * tiles + ty * tw;
        let (top, bottom) = down.split_at_mut(4 * tw);
        for j in 0..4 {
            let (m0, m1, m2, m3) =
                (&m[j][base..][..tw], &m[4 + j][base..][..tw], &m[8 + j][base..][..tw], &m[12 + j][base..][..tw]);
            let (t, b) = (&mut top[j * tw..][..tw], &mut bottom[j * tw..][..tw]);
            for tx in 0..tw {
                t[tx] = m0[tx] + m1[tx] + m2[tx];
                b[tx] = m1[tx] - m2[tx] - m3[tx];
            }
        }
        for a in 0..2 {
            let oh = 2 * ty + a;
            if oh >= g.ho {
                break;
            }
            let c = &down[a * 4 * tw..][..4 * tw];
            let (c0, c1, c2, c3) = (&c[..tw], &c[tw..2 * tw], &c[2 * tw..3 * tw], &c[3 * tw..]);
            for (tx, pair) in row.chunks_exact_mut(2).enumerate() {
                pair[0] = c0[tx] + c1[tx] + c2[tx];
                pair[1] = c1[tx] - c2[tx] - c3[tx];
            }
            y[oh * g.wo..][..g.wo].copy_from_slice(&row[..g.wo]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_values::values;

    fn direct64(x: &[f32], w: &[f32], g: &Geometry) -> Vec<f64> {
        let mut y = vec![0.0f64; g.n * g.c_out * g.ho * g.wo];
        for b in 0..g.n {
            for co in 0..g.c_out {
                for oh in 0..g.ho {
                    for ow in 0..g.wo {
                        let mut s = 0.0f64;
                        for ci in 0..g.c_in {
                            for i in 0..3 {
                                for j in 0..3 {
                                    let (ih, iw) = ((oh + i) as isize - 1, (ow + j) as isize - 1);
                                    if ih >= 0 && iw >= 0 && (ih as usize) < g.h && (iw as usize) < g.w {
                                        s += x[((b * g.c_in + ci) * g.h + ih as usize) * g.w + iw as usize] as f64
                                            * w[((co * g.c_in + ci) * 3 + i) * 3 + j] as f64;
                                    }
                                }
                            }
                        }
                        y[((b * g.c_out + co) * g.ho + oh) * g.wo + ow] = s;
                    }
                }
            }
        }
        y
    }

    /// Against the definition in f64, at even and odd sizes (partial tiles) and several widths:
    /// within the rounding of a sum of C_in·9 products, 1e-5 at the output's scale.
    #[test]
    fn matches_the_definition() {
        for (n, c_in, h, w, c_out) in [
            (1usize, 3usize, 16usize, 16usize, 5usize),
            (2, 16, 17, 19, 8),
            (1, 64, 32, 32, 64),
            (1, 1, 2, 3, 1),
            (1, 2, 1, 1, 3),
        ] {
            let g = Geometry::new(n, c_in, h, w, c_out, 3, 3, [1, 1], [1, 1]).unwrap();
            let (x, wt) = (values(n * c_in * h * w, 1), values(c_out * c_in * 9, 2));
            let (got, want) = (conv3x3_forward(&x, &wt, &g), direct64(&x, &wt, &g));
            let scale = want.iter().fold(1.0f64, |m, v| m.max(v.abs()));
            let err = got.iter().zip(&want).fold(0.0f64, |m, (a, b)| m.max((*a as f64 - b).abs()));
            assert!(err <= 1e-5 * scale, "{g:?}: max error {err:.3e} at scale {scale:.3}");
        }
    }

    /// The direct kernel and this one agree to rounding, and this one repeats its bits.
    #[test]
    fn agrees_with_the_direct_kernel_and_is_deterministic() {
        let g = Geometry::new(1, 64, 16, 16, 32, 3, 3, [1, 1], [1, 1]).unwrap();
        assert!(applies(&g));
        let (x, w) = (values(64 * 256, 3), values(32 * 64 * 9, 4));
        let (a, b) = (conv3x3_forward(&x, &w, &g), crate::conv::conv2d_forward(&x, &w, &g));
        let scale = b.iter().fold(1.0f32, |m, v| m.max(v.abs()));
        let err = a.iter().zip(&b).fold(0.0f32, |m, (p, q)| m.max((p - q).abs()));
        assert!(err <= 1e-5 * scale, "winograd vs direct: {err:.3e} at scale {scale}");
        assert_eq!(a, conv3x3_forward(&x, &w, &g));
    }

    #[test]
    fn only_large_enough_3x3_stride_1_convolutions_apply() {
        let geometry = |c: usize, h: usize, k: usize, s: usize, p: usize| {
            Geometry::new(1, c, h, h, 8, k, k, [s, s], [p, p]).unwrap()
        };
        assert!(applies(&geometry(64, 16, 3, 1, 1)));
        assert!(!applies(&geometry(32, 16, 3, 1, 1)), "32 input channels: too few");
        assert!(!applies(&geometry(64, 8, 3, 1, 1)), "16 tiles: too few");
        assert!(!applies(&geometry(64, 32, 3, 2, 1)));
        assert!(!applies(&geometry(64, 32, 7, 1, 3)));
    }
}
