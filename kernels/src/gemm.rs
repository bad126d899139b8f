//! The GEMM micro-kernel of the convolutions in [`crate::conv`]: one MR x NR tile of C,
//! `C (+)= Σ_p A[p, ·] ⊗ B[p, ·]`, over an A panel packed as MR values per inner index and B rows
//! of NR values at any offsets ([`RowTable`]); and the weight gradient's dot-product tile.
//!
//! The shape is the classic AVX2 one (BLIS's Haswell kernel): 6 rows x 16 columns, twelve 8-wide
//! accumulators, per inner index two loads of B, six broadcasts of A and twelve FMAs, so the two
//! FMA ports stay busy instead of waiting on loads (an 8 x 8 tile needs nine loads per eight FMAs).
//! With AVX2 and FMA detected at run time it runs on intrinsics, otherwise as plain scalar loops
//! (same sums, rounded once more per product).

/// Rows of C per tile (rows of A per packed panel).
pub const MR: usize = 6;
/// Columns of C per tile (values of B read per inner index).
pub const NR: usize = 16;

/// Where the B rows of a tile lie: row p at `base + offsets[p]` of one slice (a gathered GEMM,
/// "indirect" in XNNPACK's terms: B is read in place, not packed). `max` bounds every offset.
#[derive(Debug, Clone)]
pub struct RowTable {
    offsets: Vec<usize>,
    max: usize,
}

impl RowTable {
    pub fn new(offsets: Vec<usize>) -> Self {
        let max = offsets.iter().copied().max().unwrap_or(0);
        RowTable { offsets, max }
    }

    /// Rows p·stride: a plain row-major B of row stride `stride`.
    pub fn strided(rows: usize, stride: usize) -> Self {
        RowTable::new((0..rows).map(|p| p * stride).collect())
    }

    pub fn offset(&self, row: usize) -> usize {
        self.offsets[row]
    }

    pub fn len(&self) -> usize {
        self.offsets.len()
    }

    pub fn is_empty(&self) -> bool {
        self.offsets.is_empty()
    }
}

/// One tile: `c[r·NR + j] (+)= Σ_{p < kc} a[p·MR + r] · b[base + rows[p] + j]` for r < MR,
/// j < NR, over the first kc rows of `rows`; `c` is overwritten unless `accumulate`. The sums run
/// over p in order, the same bits on every call.
pub fn tile(kc: usize, a: &[f32], b: &[f32], rows: &RowTable, base: usize, c: &mut [f32; MR * NR], accumulate: bool) {
    tile_rows(MR, kc, a, b, rows, base, c, accumulate);
}

/// [`tile`] for the first `live` rows of C only (1 <= live <= MR; C's other rows are left as
/// they were): the last panel of a matrix whose rows are not a multiple of MR (32 channels are
/// five panels and two rows) skips the products of its zero rows. Same sums as [`tile`].
#[allow(clippy::too_many_arguments)]
pub fn tile_rows(
    live: usize,
    kc: usize,
    a: &[f32],
    b: &[f32],
    rows: &RowTable,
    base: usize,
    c: &mut [f32; MR * NR],
    accumulate: bool,
) {
    assert!((1..=MR).contains(&live), "gemm::tile_rows: {live} rows, expected 1..={MR}");
    assert!(
        a.len() >= kc * MR && kc <= rows.len(),
        "gemm::tile: {kc} inner steps, A panel {} values, {} B rows",
        a.len(),
        rows.len()
    );
    assert!(
        kc == 0 || base + rows.max + NR <= b.len(),
        "gemm::tile: B rows reach {}, B holds {}",
        base + rows.max + NR,
        b.len()
    );
    let offsets = &rows.offsets[..kc];
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
        let (a, b) = (a.as_ptr(), b[base..].as_ptr());
        // SAFETY: the CPU has AVX2 and FMA (checked above); the asserts keep every read of A
        // (kc·MR values) and of B (NR values from base + each offset) in bounds.
        unsafe {
            match live {
                1 => tile_fma::<1>(a, b, offsets, c, accumulate),
                2 => tile_fma::<2>(a, b, offsets, c, accumulate),
                3 => tile_fma::<3>(a, b, offsets, c, accumulate),
                4 => tile_fma::<4>(a, b, offsets, c, accumulate),
                5 => tile_fma::<5>(a, b, offsets, c, accumulate),
                _ => tile_fma::<MR>(a, b, offsets, c, accumulate),
            }
        }
        return;
    }
    tile_scalar(live, a, &b[base..], offsets, c, accumulate);
}

fn tile_scalar(live: usize, a: &[f32], b: &[f32], offsets: &[usize], c: &mut [f32; MR * NR], accumulate: bool) {
    if !accumulate {
        c[..live * NR].fill(0.0);
    }
    for (p, &off) in offsets.iter().enumerate() {
        let (ap, bp) = (&a[p * MR..][..live], &b[off..][..NR]);
        for (r, &av) in ap.iter().enumerate() {
            for (cv, &bv) in c[r * NR..][..NR].iter_mut().zip(bp) {
                *cv += av * bv;
            }
        }
    }
}

/// The first `R` rows of a tile: 2·R accumulators, per inner index two loads of B, R broadcasts
/// of A and 2·R FMAs.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn tile_fma<const R: usize>(
    a: *const f32,
    b: *const f32,
    offsets: &[usize],
    c: &mut [f32; MR * NR],
    accumulate: bool,
) {
    use std::arch::x86_64::*;
    let c = c.as_mut_ptr();
    let mut acc = [_mm256_setzero_ps(); 2 * MR];
    if accumulate {
        for (i, v) in acc.iter_mut().enumerate().take(2 * R) {
            *v = _mm256_loadu_ps(c.add(i * 8));
        }
    }
    let mut ap = a;
    for &off in offsets {
        let bp = b.add(off);
        let b0 = _mm256_loadu_ps(bp);
        let b1 = _mm256_loadu_ps(bp.add(8));
        for r in 0..R {
            let av = _mm256_set1_ps(*ap.add(r));
            acc[2 * r] = _mm256_fmadd_ps(av, b0, acc[2 * r]);
            acc[2 * r + 1] = _mm256_fmadd_ps(av, b1, acc[2 * r + 1]);
        }
        ap = ap.add(MR);
    }
    for (i, v) in acc.iter().enumerate().take(2 * R) {
        _mm256_storeu_ps(c.add(i * 8), *v);
    }
}

/// Rows of A per dot tile. Six A rows against two B rows: twelve accumulators, two B registers
/// and one for A fit the 16 AVX2 registers (three by four needs a seventeenth and spills).
pub const DR: usize = 6;
/// Rows of B per dot tile.
pub const DC: usize = 2;

/// Lanes of a dot tile's accumulators.
pub const LANES: usize = 8;

/// Rows of one operand of a dot tile: row r of image i is `data[offsets[r] + i·stride ..]`.
#[derive(Debug, Clone, Copy)]
pub struct DotRows<'a, const R: usize> {
    pub data: &'a [f32],
    pub offsets: [usize; R],
    pub stride: usize,
}

impl<const R: usize> DotRows<'_, R> {
    /// Whether `len` values of every row of `images` images lie inside `data`.
    fn holds(&self, images: usize, len: usize) -> bool {
        images == 0 || len == 0 || self.offsets.iter().all(|&o| o + (images - 1) * self.stride + len <= self.data.len())
    }
}

/// A dot-product tile, accumulated lane-wise: `c[(r·DC + q)·LANES + t mod LANES] += a_i[r][t] ·
/// b_i[q][t]` for t < len and each of `images` images i in turn, the inner index running along
/// the rows (the weight gradient's positions). The accumulators stay in registers over all the
/// images' rows, and the lanes stay apart until [`dot_finish`]; the order of every sum is fixed.
pub fn dot_tile(len: usize, images: usize, a: DotRows<'_, DR>, b: DotRows<'_, DC>, c: &mut [f32; DR * DC * LANES]) {
    assert!(
        a.holds(images, len) && b.holds(images, len),
        "gemm::dot_tile: a row of {len} values of {images} images runs past its operand"
    );
    let whole = len / LANES * LANES;
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
        // SAFETY: AVX2 and FMA are there; `holds` keeps every row of every image in bounds.
        unsafe {
            let (ap, bp) = (a.data.as_ptr(), b.data.as_ptr());
            dot_fma(
                whole,
                images,
                (a.offsets.map(|o| ap.add(o)), a.stride),
                (b.offsets.map(|o| bp.add(o)), b.stride),
                c,
            );
        }
        if whole < len {
            for i in 0..images {
                dot_scalar(whole..len, i, &a, &b, c);
            }
        }
        return;
    }
    for i in 0..images {
        dot_scalar(0..len, i, &a, &b, c);
    }
}

/// The sums of a dot tile: `out[r·DC + q]` = the lanes of (r, q) added pairwise.
pub fn dot_finish(c: &[f32; DR * DC * LANES]) -> [f32; DR * DC] {
    std::array::from_fn(|i| {
        let l = &c[i * LANES..][..LANES];
        ((l[0] + l[4]) + (l[1] + l[5])) + ((l[2] + l[6]) + (l[3] + l[7]))
    })
}

fn dot_scalar(
    range: std::ops::Range<usize>,
    image: usize,
    a: &DotRows<'_, DR>,
    b: &DotRows<'_, DC>,
    c: &mut [f32; DR * DC * LANES],
) {
    for (r, &ao) in a.offsets.iter().enumerate() {
        for (q, &bo) in b.offsets.iter().enumerate() {
            for t in range.clone() {
                c[(r * DC + q) * LANES + t % LANES] +=
                    a.data[ao + image * a.stride + t] * b.data[bo + image * b.stride + t];
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn dot_fma(
    whole: usize,
    images: usize,
    a: ([*const f32; DR], usize),
    b: ([*const f32; DC], usize),
    c: &mut [f32; DR * DC * LANES],
) {
    use std::arch::x86_64::*;
    let c = c.as_mut_ptr();
    let mut acc: [__m256; DR * DC] = std::array::from_fn(|i| _mm256_loadu_ps(c.add(i * LANES)));
    for i in 0..images {
        let (ar, br) = (a.0.map(|p| p.add(i * a.1)), b.0.map(|p| p.add(i * b.1)));
        for t in (0..whole).step_by(LANES) {
            let bv = br.map(|p| _mm256_loadu_ps(p.add(t)));
            for r in 0..DR {
                let av = _mm256_loadu_ps(ar[r].add(t));
                for q in 0..DC {
                    acc[r * DC + q] = _mm256_fmadd_ps(av, bv[q], acc[r * DC + q]);
                }
            }
        }
    }
    for (i, v) in acc.iter().enumerate() {
        _mm256_storeu_ps(c.add(i * LANES), *v);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn values(n: usize, seed: u32) -> Vec<f32> {
        (0..n).map(|i| ((i as u32).wrapping_mul(2654435761).wrapping_add(seed) % 1000) as f32 / 500.0 - 1.0).collect()
    }

    /// The dispatched kernel (AVX2 here when the CPU has it) against the scalar one, with B
    /// rows at a stride wider than a tile, at scattered offsets, with accumulation, and for every
    /// number of live rows (the rows past them untouched).
    #[test]
    fn the_tile_matches_the_scalar_sums() {
        for (kc, ldb) in [(0usize, NR), (1, NR), (7, 40), (300, NR)] {
            let (a, b) = (values(kc * MR, 1), values(kc.max(1) * ldb + NR + 5, 2));
            let strided = RowTable::strided(kc, ldb);
            let scattered = RowTable::new((0..kc).map(|p| (p * 7919) % (kc.max(1) * ldb)).collect());
            for live in 1..=MR {
                for (rows, accumulate) in [(&strided, false), (&strided, true), (&scattered, false)] {
                    let start: [f32; MR * NR] = std::array::from_fn(|i| i as f32 * 0.01);
                    let (mut fast, mut slow) = (start, start);
                    tile_rows(live, kc, &a, &b, rows, 5, &mut fast, accumulate);
                    tile_scalar(live, &a, &b[5..], &rows.offsets[..kc], &mut slow, accumulate);
                    for (x, y) in fast.iter().zip(&slow) {
                        assert!(
                            (x - y).abs() <= 1e-4 * (1.0 + y.abs()),
                            "kc {kc} ldb {ldb} live {live} accumulate {accumulate}: {x} vs {y}"
                        );
                    }
                    assert_eq!(
                        fast[live * NR..],
                        start[live * NR..],
                        "kc {kc} live {live}: rows past the live ones changed"
                    );
                    if kc == 0 && !accumulate {
                        assert!(fast[..live * NR].iter().all(|&v| v == 0.0));
                    }
                }
            }
            if kc > 0 {
                // Fewer live rows give the live rows' values of the full tile, bit for bit.
                let mut full = [0.0f32; MR * NR];
                tile(kc, &a, &b, &strided, 5, &mut full, false);
                for live in 1..MR {
                    let mut part = [0.0f32; MR * NR];
                    tile_rows(live, kc, &a, &b, &strided, 5, &mut part, false);
                    assert_eq!(part[..live * NR], full[..live * NR], "kc {kc} live {live}");
                }
            }
        }
    }

    #[test]
    fn the_dot_tile_matches_the_plain_sums() {
        for (len, images) in [(0usize, 1usize), (5, 1), (8, 3), (67, 2), (1024, 1)] {
            // Rows of image i at stride `len + 3`: the rows of DR + DC channels, then a gap.
            let stride = (DR + DC) * len + 3;
            let data = values(images * stride, 10);
            let a = DotRows { data: &data, offsets: std::array::from_fn(|r| r * len), stride };
            let b = DotRows { data: &data, offsets: std::array::from_fn(|q| (DR + q) * len), stride };
            let mut lanes = [0.0f32; DR * DC * LANES];
            // Two calls accumulate: the sums of both.
            dot_tile(len, images, a, b, &mut lanes);
            dot_tile(len, images, a, b, &mut lanes);
            let got = dot_finish(&lanes);
            for r in 0..DR {
                for q in 0..DC {
                    let at = |o: usize, i: usize, t: usize| data[o + i * stride + t] as f64;
                    let want: f64 = 2.0
                        * (0..images)
                            .flat_map(|i| (0..len).map(move |t| (i, t)))
                            .map(|(i, t)| at(a.offsets[r], i, t) * at(b.offsets[q], i, t))
                            .sum::<f64>();
                    let x = got[r * DC + q] as f64;
                    assert!(
                        (x - want).abs() <= 1e-4 * (1.0 + want.abs()),
                        "len {len} images {images} ({r}, {q}): {x} vs {want}"
                    );
                }
            }
        }
    }

    #[test]
    #[should_panic(expected = "B rows reach")]
    fn a_row_past_the_end_of_b_is_refused() {
        let (a, b) = (vec![0.0f32; MR], vec![0.0f32; NR]);
        tile(1, &a, &b, &RowTable::new(vec![1]), 0, &mut [0.0; MR * NR], false);
    }
}
