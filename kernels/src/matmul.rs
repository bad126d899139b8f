//! Dense matrix products for the linear layers (`y = x Wᵀ`, `dx = dy W`, `dW = dyᵀ x`) on the
//! 6x16 micro-kernel of [`crate::gemm`].
//!
//! C = A · B, with A and B read through [`View`]s (any row and column stride, so the transposes
//! of the three products cost nothing but a strided pack). A is packed MR rows at a time, as
//! the tile wants it; B is read in place when its rows are contiguous, otherwise copied once to
//! row-major. Blocks of [`BLOCK_ROWS`] rows of C are independent jobs: each packs its A panels
//! once and runs them against every 16-column strip of B, so a strip (K x 16) is read from L1
//! six-by-eight times in a row and a panel block stays in L2. Each element of C is one sum over
//! the inner index in order, whatever the thread count: the same bits on every run.

use crate::gemm::{self, RowTable, DC, DR, LANES, MR, NR};
use rayon::prelude::*;

/// Rows of C per job: eight A panels.
pub const BLOCK_ROWS: usize = 8 * MR;

/// Up to this many rows of C, a product `X Wᵀ` of two row-major operands runs as dot products
/// of their rows ([`gemm::dot_tile`]) instead of packing W: at batch 1 the packing of the
/// decoders' and the GMM head's weights cost more than the products.
pub const DOT_ROWS: usize = 2 * MR;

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
    if a.col == 1 && b.row == 1 && a.rows <= DOT_ROWS && a.cols > 0 {
        return matmul_dots(a, b);
    }
    run(a, &Strips::new(b), b.cols)
}

/// C = A · B for a B packed beforehand.
pub fn matmul_packed(a: View<'_>, b: &PackedB) -> Vec<f32> {
    assert!(a.cols == b.rows, "matmul_packed: A is {}x{}, B is {}x{}", a.rows, a.cols, b.rows, b.cols);
    assert!(a.fits(), "matmul_packed: A reaches past its data");
    run(a, &Strips::Packed(std::borrow::Cow::Borrowed(b)), b.cols)
}

fn run(a: View<'_>, strips: &Strips<'_>, n: usize) -> Vec<f32> {
    let (m, k) = (a.rows, a.cols);
    let mut c = vec![0.0f32; m * n];
    if m == 0 || n == 0 || k == 0 {
        return c;
    }
    c.par_chunks_mut(BLOCK_ROWS * n).enumerate().for_each(|(block, c_block)| {
        let rows = c_block.len() / n;
        let panels = pack_panels(&a, block * BLOCK_ROWS, rows);
        let mut tile = [0.0f32; MR * NR];
        for n0 in (0..n).step_by(NR) {
            let width = NR.min(n - n0);
            let (values, table, base) = strips.strip(n0);
            for (q, panel) in panels.chunks(k * MR).enumerate() {
                let live = MR.min(rows - q * MR);
                gemm::tile_rows(live, k, panel, values, table, base, &mut tile, false);
                for r in 0..live {
                    c_block[(q * MR + r) * n + n0..][..width].copy_from_slice(&tile[r * NR..][..width]);
                }
            }
        }
    });
    c
}

/// C = A · B for A with contiguous rows and B with contiguous columns (B = Wᵀ of a row-major W):
/// `C[i, j]` is the dot product of A's row i and W's row j, DR rows of W by DC rows of A per tile.
fn matmul_dots(a: View<'_>, b: View<'_>) -> Vec<f32> {
    let (m, k, n) = (a.rows, a.cols, b.cols);
    let clamp = |first: usize, count: usize, step: usize| move |r: usize| (first + r).min(count - 1) * step;
    let blocks: Vec<Vec<f32>> = (0..n.div_ceil(DR))
        .into_par_iter()
        .map(|jb| {
            let w_rows = gemm::DotRows { data: b.data, offsets: std::array::from_fn(clamp(jb * DR, n, b.col)), stride: 0 };
            let mut out = vec![0.0f32; m * DR];
            for i0 in (0..m).step_by(DC) {
                let x_rows = gemm::DotRows { data: a.data, offsets: std::array::from_fn(clamp(i0, m, a.row)), stride: 0 };
                let mut lanes = [0.0f32; DR * DC * LANES];
                gemm::dot_tile(k, 1, w_rows, x_rows, &mut lanes);
                let sums = gemm::dot_finish(&lanes);
                for q in 0..DC.min(m - i0) {
                    for r in 0..DR {
                        out[(i0 + q) * DR + r] = sums[r * DC + q];
                    }
                }
            }
            out
        })
        .collect();
    let mut c = vec![0.0f32; m * n];
    for (jb, block) in blocks.iter().enumerate() {
        let width = DR.min(n - jb * DR);
        for i in 0..m {
            c[i * n + jb * DR..][..width].copy_from_slice(&block[i * DR..][..width]);
        }
    }
    c
}

/// Rows `first..first + rows` of A as MR-row panels, `panel[p·MR + r] = A[first + q·MR + r, p]`
/// (zero past the last row).
fn pack_panels(a: &View<'_>, first: usize, rows: usize) -> Vec<f32> {
    let k = a.cols;
    let mut out = vec![0.0f32; rows.div_ceil(MR) * MR * k];
    for (q, panel) in out.chunks_mut(k * MR).enumerate() {
        for r in 0..MR.min(rows - q * MR) {
            let i = first + q * MR + r;
            if a.col == 1 {
                for (p, v) in a.data[i * a.row..][..k].iter().enumerate() {
                    panel[p * MR + r] = *v;
                }
            } else {
                for p in 0..k {
                    panel[p * MR + r] = a.at(i, p);
                }
            }
        }
    }
    out
}

/// B packed for the tile, strip by strip: strip s holds `[p·NR + j] = B[p, s·NR + j]` (zero
/// past the last column), one contiguous run per strip. Packing once and keeping it (a layer's
/// weight at inference) takes the copy out of every later product.
#[derive(Debug, Clone)]
pub struct PackedB {
    pub rows: usize,
    pub cols: usize,
    values: Vec<f32>,
    table: RowTable,
}

impl PackedB {
    pub fn new(b: View<'_>) -> Self {
        assert!(b.fits(), "PackedB: the view reaches past its data");
        let (k, n) = (b.rows, b.cols);
        let mut values = vec![0.0f32; n.div_ceil(NR) * k * NR];
        for (s, strip) in values.chunks_mut((k * NR).max(1)).enumerate() {
            for j in 0..NR.min(n - s * NR) {
                let column = s * NR + j;
                if b.row == 1 {
                    // A transposed row-major W: column j of B is row j of W, one run.
                    for (p, v) in b.data[column * b.col..][..k].iter().enumerate() {
                        strip[p * NR + j] = *v;
                    }
                } else {
                    for p in 0..k {
                        strip[p * NR + j] = b.at(p, column);
                    }
                }
            }
        }
        PackedB { rows: k, cols: n, values, table: RowTable::strided(k, NR) }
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
    InPlace { b: &'a [f32], rows: RowTable, tail: Option<(Vec<f32>, RowTable, usize)> },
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
            (strip, RowTable::strided(k, NR), first)
        });
        Strips::InPlace { b: b.data, rows: RowTable::strided(k, b.row), tail }
    }

    /// (values, row table, base) of the strip starting at column n0.
    fn strip(&self, n0: usize) -> (&[f32], &RowTable, usize) {
        match self {
            Strips::InPlace { tail: Some((values, rows, first)), .. } if n0 >= *first => (values, rows, 0),
            Strips::InPlace { b, rows, .. } => (b, rows, n0),
            Strips::Packed(p) => (&p.values, &p.table, n0 * p.rows),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn values(n: usize, seed: u64) -> Vec<f32> {
        let mut state = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (0..n)
            .map(|_| {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                ((state >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
            })
            .collect()
    }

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
        let shapes = [(1, 1, 1), (1, 384, 7), (2, 9, 13), (7, 3, 17), (12, 40, 6), (50, 128, 384), (6, 16, 16), (97, 33, 45), (13, 1, 5), (5, 70, 1)];
        for (case, &(m, k, n)) in shapes.iter().enumerate() {
            let (a_values, b_values) = (values(m * k, 2 * case as u64), values(k * n, 2 * case as u64 + 1));
            let a_plain = View::row_major(&a_values, m, k);
            let a_t = View::row_major(&a_values, k, m).t();
            let b_plain = View::row_major(&b_values, k, n);
            let b_t = View::row_major(&b_values, n, k).t();
            for (a, b, what) in [(a_plain, b_plain, "A B"), (a_t, b_plain, "Aᵀ B"), (a_plain, b_t, "A Bᵀ"), (a_t, b_t, "Aᵀ Bᵀ")] {
                let want = naive(&a, &b);
                for (how, got) in [("", matmul(a, b)), (" packed", matmul_packed(a, &PackedB::new(b)))] {
                    assert_eq!(got.len(), m * n, "case {case} {what}{how}");
                    for (x, y) in got.iter().zip(&want) {
                        assert!((*x as f64 - y).abs() <= 1e-5 * (1.0 + y.abs()) * (k as f64).sqrt(), "case {case} {what}{how} ({m}x{k}x{n}): {x} vs {y}");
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
