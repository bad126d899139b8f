//! Dense matrix products for the linear layers (`y = x Wᵀ`, `dx = dy W`, `dW = dyᵀ x`) on the
//! 6x16 micro-kernel of [`crate::gemm`].
//!
//! C = A · B, with A and B read through [`View`]s (any row and column stride, so the transposes
//! of the three products cost nothing but a strided pack). A is packed MR rows at a time, as
//! the tile wants it; B is read in place when its rows are contiguous, otherwise packed strip by
//! strip ([`PackedB`], which a caller may keep: the eval path keeps each layer's weight). Blocks
//! of [`BLOCK_ROWS`] rows of C are independent jobs: each packs its A panels once and runs them
//! against every 16-column strip of B, so a strip (K x 16) is read from L1 six-by-eight times in
//! a row and a panel block stays in L2. Each element of C is the sum, in order, of partial sums
//! over [`KC`] inner indices, whatever the thread count: the same bits on every run.
//!
//! There is no separate path for a few rows (batch-1 inference): dot products of rows, summed
//! lane-wise, were no faster there once the weights' packing was kept, and their other rounding
//! flipped a near-tie of the skill selection in the multi-task training series (live parity
//! train_paper_task1: loss error 1.8e-7 -> 3.6e-6 relative, back with the tile).

use crate::gemm::{self, RowTable, MR, NR};
use rayon::prelude::*;

/// Rows of C per job: eight A panels.
pub const BLOCK_ROWS: usize = 8 * MR;

/// A read-only matrix: element (i, p) at `data[i·row + p·col]`.
#[derive(Debug, Clone, Copy)]
pub struct View<'a> {
    pub data: &'a [f32],
    pub rows: usize,
    pub cols: usize,
    /// Step between rows.
    pub row: usize,
    /// Step between columns.
    pub col: usize,
}

impl<'a> View<'a> {
    /// A row-major `rows x cols` matrix.
    pub fn row_major(data: &'a [f32], rows: usize, cols: usize) -> Self {
        View { data, rows, cols, row: cols, col: 1 }
    }

    /// The transpose (a view of the same values).
    pub fn t(self) -> Self {
        View { data: self.data, rows: self.cols, cols: self.rows, row: self.col, col: self.row }
    }

    fn at(&self, i: usize, p: usize) -> f32 {
        self.data[i * self.row + p * self.col]
    }

    /// Whether every element lies inside `data`.
    fn fits(&self) -> bool {
        self.rows == 0 || self.cols == 0 || (self.rows - 1) * self.row + (self.cols - 1) * self.col < self.data.len()
    }
}

/// C = A · B as a row-major `a.rows x b.cols` matrix.
///
/// # Panics
/// When the inner sizes differ or a view reaches past its data (a caller's bug: the burn glue
/// passes the shapes it checked).
pub fn matmul(a: View<'_>, b: View<'_>) -> Vec<f32> {
    assert!(a.cols == b.rows, "matmul: A is {}x{}, B is {}x{}", a.rows, a.cols, b.rows, b.cols);
    assert!(a.fits() && b.fits(), "matmul: a view reaches past its data");
    run(a, &Strips::new(b), b.cols)
}

/// C = A · B for a B packed beforehand.
pub fn matmul_packed(a: View<'_>, b: &PackedB) -> Vec<f32> {
    assert!(a.cols == b.rows, "matmul_packed: A is {}x{}, B is {}x{}", a.rows, a.cols, b.rows, b.cols);
    assert!(a.fits(), "matmul_packed: A reaches past its data");
    run(a, &Strips::Packed(std::borrow::Cow::Borrowed(b)), b.cols)
}

/// Inner indices per partial sum: each element of C is the sum, in order, of its blocks' sums,
/// each block's a plain FMA chain over KC products. One chain over a long inner dimension (the
/// GMM head's 1024, the weight gradients' 800-1,600 tokens) rounds worse (160x1024x1024: max
/// error 5.7e-5 as one chain, 2.1e-5 blocked, burn's GEMM 3.3e-5).
pub const KC: usize = 256;

/// Row tables for the blocks of one B layout (rows `stride` apart): a whole block's and the last.
struct BlockTables {
    full: RowTable,
    last: RowTable,
}

impl BlockTables {
    fn new(k: usize, stride: usize) -> Self {
        let last = match k % KC {
            0 => KC.min(k),
            r => r,
        };
        BlockTables { full: RowTable::strided(KC.min(k), stride), last: RowTable::strided(last, stride) }
    }
}

fn run(a: View<'_>, strips: &Strips<'_>, n: usize) -> Vec<f32> {
    let (m, k) = (a.rows, a.cols);
    let mut c = vec![0.0f32; m * n];
    if m == 0 || n == 0 || k == 0 {
        return c;
    }
    let tables = |stride: usize| BlockTables::new(k, stride);
    let (in_place, packed) = (tables(strips.in_place_stride()), tables(NR));
    c.par_chunks_mut(BLOCK_ROWS * n).enumerate().for_each(|(block, c_block)| {
        let rows = c_block.len() / n;
        let panels = pack_panels(&a, block * BLOCK_ROWS, rows);
        let mut tile = [0.0f32; MR * NR];
        for n0 in (0..n).step_by(NR) {
            let width = NR.min(n - n0);
            let (values, stride, base) = strips.strip(n0);
            let t = if stride == NR { &packed } else { &in_place };
            for (q, panel) in panels.chunks(k * MR).enumerate() {
                let live = MR.min(rows - q * MR);
                for k0 in (0..k).step_by(KC) {
                    let table = if k0 + KC >= k { &t.last } else { &t.full };
                    gemm::tile_rows(
                        live,
                        table.len(),
                        &panel[k0 * MR..],
                        values,
                        table,
                        base + k0 * stride,
                        &mut tile,
                        false,
                    );
                    for r in 0..live {
                        let out = &mut c_block[(q * MR + r) * n + n0..][..width];
                        if k0 == 0 {
                            out.copy_from_slice(&tile[r * NR..][..width]);
                        } else {
                            for (o, v) in out.iter_mut().zip(&tile[r * NR..][..width]) {
                                *o += v;
                            }
                        }
                    }
                }
            }
        }
    });
    c
}

/// Rows `first..first + rows` of A as MR-row panels, `panel[p·MR + r] = A[first + q·MR + r, p]`
/// (zero past the last row).
fn pack_panels(a: &View<'_>, first: usize, rows: usize) -> Vec<f32> {
    interleave(a, first, rows, MR)
}

/// Rows `first..first + rows` of V in groups of `width`, each group stored by inner index:
/// `out[(q·K + p)·width + r] = V[first + q·width + r, p]`, zero past the last row. A's panels
/// (width MR) and B's strips (Bᵀ's rows, width NR) are both this.
fn interleave(v: &View<'_>, first: usize, rows: usize, width: usize) -> Vec<f32> {
    let k = v.cols;
    let mut out = vec![0.0f32; rows.div_ceil(width) * width * k];
    for (q, group) in out.chunks_mut((k * width).max(1)).enumerate() {
        let live = first + q * width..first + q * width + width.min(rows - q * width);
        if v.col == 1 {
            // Inner index outermost: the group is written in order, from `width` row streams
            // (a store per value `width` apart made this 2-5% of a step, perf 2026-12-18).
            let sources: Vec<&[f32]> = live.map(|i| &v.data[i * v.row..][..k]).collect();
            match (width, sources.len()) {
                (MR, MR) => interleave_full::<MR>(&sources, group),
                (NR, NR) => interleave_full::<NR>(&sources, group),
                _ => {
                    for (p, dst) in group.chunks_exact_mut(width).enumerate() {
                        for (d, src) in dst.iter_mut().zip(&sources) {
                            *d = src[p];
                        }
                    }
                }
            }
        } else if v.row == 1 {
            // A transposed row-major matrix: the group's values at inner index p are one run.
            let n = live.len();
            match (width, n) {
                (MR, MR) => columns_full::<MR>(v, live.start, group),
                (NR, NR) => columns_full::<NR>(v, live.start, group),
                _ => {
                    for (p, dst) in group.chunks_exact_mut(width).enumerate() {
                        dst[..n].copy_from_slice(&v.data[p * v.col + live.start..][..n]);
                    }
                }
            }
        } else {
            for (r, i) in live.enumerate() {
                for p in 0..k {
                    group[p * width + r] = v.at(i, p);
                }
            }
        }
    }
    out
}

/// A whole group of `W` rows of equal length: `group[p·W + r] = rows[r][p]` (fixed width, so
/// the row loop unrolls and the bounds checks leave the loop).
fn interleave_full<const W: usize>(rows: &[&[f32]], group: &mut [f32]) {
    let rows: [&[f32]; W] = std::array::from_fn(|r| rows[r]);
    let k = rows[0].len();
    let rows = rows.map(|row| &row[..k]);
    for (p, dst) in group.chunks_exact_mut(W).take(k).enumerate() {
        let dst: &mut [f32; W] = dst.try_into().expect("a group of W");
        for r in 0..W {
            dst[r] = rows[r][p];
        }
    }
}

/// A whole group of `W` rows of a view with unit row step: `group[p·W + r] = V[first + r, p]`,
/// one fixed-size run per inner index (no `memcpy` call per run).
fn columns_full<const W: usize>(v: &View<'_>, first: usize, group: &mut [f32]) {
    for (p, dst) in group.chunks_exact_mut(W).take(v.cols).enumerate() {
        let dst: &mut [f32; W] = dst.try_into().expect("a group of W");
        *dst = v.data[p * v.col + first..][..W].try_into().expect("W values");
    }
}

/// B packed for the tile, strip by strip: strip s holds `[p·NR + j] = B[p, s·NR + j]` (zero
/// past the last column), one contiguous run per strip. Packing once and keeping it (a layer's
/// weight at inference) takes the copy out of every later product.
#[derive(Debug, Clone)]
pub struct PackedB {
    pub rows: usize,
    pub cols: usize,
    values: Vec<f32>,
}

impl PackedB {
    pub fn new(b: View<'_>) -> Self {
        assert!(b.fits(), "PackedB: the view reaches past its data");
        // Strip s is Bᵀ's rows s·NR.. interleaved: a transposed row-major W reads W's rows in runs.
        PackedB { rows: b.rows, cols: b.cols, values: interleave(&b.t(), 0, b.cols, NR) }
    }

    /// Memory held, in bytes.
    pub fn bytes(&self) -> usize {
        self.values.len() * std::mem::size_of::<f32>()
    }
}

/// B as the tile reads it: rows of at least NR readable values from each strip's first column.
enum Strips<'a> {
    /// B's rows are contiguous: read in place, except a last partial strip (from column
    /// `first`), copied and padded with zeros so the tile's reads stay inside the slice.
    InPlace { b: &'a [f32], step: usize, tail: Option<(Vec<f32>, usize)> },
    /// Otherwise packed ([`PackedB`]), by the caller or here.
    Packed(std::borrow::Cow<'a, PackedB>),
}

impl<'a> Strips<'a> {
    fn new(b: View<'a>) -> Self {
        let (k, n) = (b.rows, b.cols);
        if b.col != 1 {
            return Strips::Packed(std::borrow::Cow::Owned(PackedB::new(b)));
        }
        let tail = (n % NR != 0).then(|| {
            let (first, width) = (n - n % NR, n % NR);
            let mut strip = vec![0.0f32; k * NR];
            for p in 0..k {
                strip[p * NR..][..width].copy_from_slice(&b.data[p * b.row + first..][..width]);
            }
            (strip, first)
        });
        Strips::InPlace { b: b.data, step: b.row, tail }
    }

    /// (values, row step, base) of the strip starting at column n0: row p of the strip is at
    /// `base + p·step`.
    fn strip(&self, n0: usize) -> (&[f32], usize, usize) {
        match self {
            Strips::InPlace { tail: Some((values, first)), .. } if n0 >= *first => (values, NR, 0),
            Strips::InPlace { b, step, .. } => (b, *step, n0),
            Strips::Packed(p) => (&p.values, NR, n0 * p.rows),
        }
    }

    /// The row step of B read in place (NR when everything is packed).
    fn in_place_stride(&self) -> usize {
        match self {
            Strips::InPlace { step, .. } => *step,
            Strips::Packed(_) => NR,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_values::values;

    fn naive(a: &View<'_>, b: &View<'_>) -> Vec<f64> {
        let mut c = vec![0.0f64; a.rows * b.cols];
        for i in 0..a.rows {
            for j in 0..b.cols {
                c[i * b.cols + j] = (0..a.cols).map(|p| a.at(i, p) as f64 * b.at(p, j) as f64).sum();
            }
        }
        c
    }

    /// Every combination of plain and transposed operands, on sizes with partial panels, partial
    /// strips, one row, one inner index and more rows than one job.
    #[test]
    fn products_of_plain_and_transposed_views_match_the_definition() {
        let shapes = [
            (1, 1, 1),
            (1, 384, 7),
            (2, 9, 13),
            (7, 3, 17),
            (12, 40, 6),
            (50, 128, 384),
            (6, 16, 16),
            (97, 33, 45),
            (13, 1, 5),
            (5, 70, 1),
            (20, 512, 20),
            (9, 600, 33),
        ];
        for (case, &(m, k, n)) in shapes.iter().enumerate() {
            let (a_values, b_values) = (values(m * k, 2 * case as u64), values(k * n, 2 * case as u64 + 1));
            let a_plain = View::row_major(&a_values, m, k);
            let a_t = View::row_major(&a_values, k, m).t();
            let b_plain = View::row_major(&b_values, k, n);
            let b_t = View::row_major(&b_values, n, k).t();
            for (a, b, what) in
                [(a_plain, b_plain, "A B"), (a_t, b_plain, "Aᵀ B"), (a_plain, b_t, "A Bᵀ"), (a_t, b_t, "Aᵀ Bᵀ")]
            {
                let want = naive(&a, &b);
                for (how, got) in [("", matmul(a, b)), (" packed", matmul_packed(a, &PackedB::new(b)))] {
                    assert_eq!(got.len(), m * n, "case {case} {what}{how}");
                    for (x, y) in got.iter().zip(&want) {
                        assert!(
                            (*x as f64 - y).abs() <= 1e-5 * (1.0 + y.abs()) * (k as f64).sqrt(),
                            "case {case} {what}{how} ({m}x{k}x{n}): {x} vs {y}"
                        );
                    }
                }
            }
        }
    }

    /// The same product twice gives the same bits, on one thread and on several.
    #[test]
    fn results_do_not_depend_on_the_thread_count() {
        let (m, k, n) = (200, 96, 40);
        let (a, b) = (values(m * k, 7), values(k * n, 8));
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| matmul(View::row_major(&a, m, k), View::row_major(&b, n, k).t()))
        };
        let one = run(1);
        assert_eq!(one, run(3));
        assert_eq!(one, run(1));
    }

    #[test]
    #[should_panic(expected = "matmul: A is 2x3, B is 4x5")]
    fn mismatched_inner_sizes_are_named() {
        let v = vec![0.0; 20];
        matmul(View::row_major(&v, 2, 3), View::row_major(&v, 4, 5));
    }
}
