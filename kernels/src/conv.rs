//! A 2-D convolution without groups or dilation over NCHW images: forward, input gradient and
//! weight gradient as GEMMs over the column matrix of PyTorch's `slow_conv2d` (row (ci, i, j),
//! one column per output position), read in place from shifted copies of each image
//! ([`Planes`]) on the micro-kernels of [`crate::gemm`].

use crate::gemm::{self, RowTable, DC, DR, LANES, MR, NR};
use rayon::prelude::*;

/// Shapes of one convolution: input (n, c_in, h, w), weight (c_out, c_in, kh, kw), output
/// (n, c_out, ho, wo), symmetric padding `pad` and `stride` per axis (rows, columns).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Geometry {
    pub n: usize,
    pub c_in: usize,
    pub h: usize,
    pub w: usize,
    pub c_out: usize,
    pub kh: usize,
    pub kw: usize,
    pub ho: usize,
    pub wo: usize,
    pub stride: [usize; 2],
    pub pad: [usize; 2],
}

impl Geometry {
    /// The output size follows from the input, kernel, stride and padding (`None` when the
    /// kernel does not fit the padded input or a stride is 0).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        n: usize,
        c_in: usize,
        h: usize,
        w: usize,
        c_out: usize,
        kh: usize,
        kw: usize,
        stride: [usize; 2],
        pad: [usize; 2],
    ) -> Option<Self> {
        let out = |size: usize, k: usize, i: usize| -> Option<usize> {
            if stride[i] == 0 || size + 2 * pad[i] < k {
                return None;
            }
            Some((size + 2 * pad[i] - k) / stride[i] + 1)
        };
        Some(Geometry { n, c_in, h, w, c_out, kh, kw, ho: out(h, kh, 0)?, wo: out(w, kw, 1)?, stride, pad })
    }

    /// Rows of the column matrix: (c_in, kh, kw), torch's weight layout flattened.
    pub fn ckk(&self) -> usize {
        self.c_in * self.kh * self.kw
    }

    /// Output positions per image.
    pub fn positions(&self) -> usize {
        self.ho * self.wo
    }

    /// For kernel offset `k` along an axis of input size `size`: output positions `o` whose input
    /// index `o * stride + k - pad` lies inside the image, as a half-open range.
    fn valid(&self, k: usize, size: usize, out: usize, axis: usize) -> (usize, usize) {
        valid_outputs(k, size, out, self.stride[axis], self.pad[axis])
    }
}

/// For kernel offset `k` along an axis of input size `size` (`out` outputs, stride `s`, padding
/// `p`): the output positions `o` whose input index `o·s + k - p` lies inside, half-open.
pub(crate) fn valid_outputs(k: usize, size: usize, out: usize, s: usize, p: usize) -> (usize, usize) {
    let lo = p.saturating_sub(k).div_ceil(s);
    let hi = if size + p > k { ((size + p - k - 1) / s + 1).min(out) } else { 0 };
    (lo.min(hi), hi)
}

/// The shifted planes of one image: the column matrix without its kh·kw-fold repetition.
///
/// Plane (a, j, ci), for a < stride_h and j < kw, holds `P[r][ow] = x[ci][r·s_h + a - pad_h]
/// [ow·s_w + j - pad_w]` (0 in the padding), for rows r < `rows` and output columns ow < wo,
/// row-major. Tap (ci, i, j) at output position l = oh·wo + ow then reads
/// `P_(i mod s_h, j, ci)[l + (i div s_h)·wo]`: for every tap, the output positions in order are
/// one contiguous run of a plane. So the GEMMs read the column matrix in place — a row per tap
/// at the offsets in `taps` — from s_h·kw copies of the image instead of kh·kw.
#[derive(Debug, Clone)]
pub struct Planes {
    rows: usize,
    plane: usize,
    /// Values in all planes, plus NR of slack: a tile of the last positions reads NR columns.
    pub len: usize,
    /// Offset of tap (ci, i, j)'s run, in the weight's flattened tap order.
    pub taps: RowTable,
}

impl Planes {
    pub fn new(g: &Geometry) -> Self {
        let rows = g.ho + (g.kh - 1) / g.stride[0];
        let plane = rows * g.wo;
        let index = |ci: usize, i: usize, j: usize| {
            (((i % g.stride[0]) * g.kw + j) * g.c_in + ci) * plane + (i / g.stride[0]) * g.wo
        };
        let taps = (0..g.c_in)
            .flat_map(|ci| (0..g.kh).flat_map(move |i| (0..g.kw).map(move |j| (ci, i, j))))
            .map(|(ci, i, j)| index(ci, i, j))
            .collect();
        Planes { rows, plane, len: g.stride[0] * g.kw * g.c_in * plane + NR, taps: RowTable::new(taps) }
    }

    /// Per kernel column j: (offset of column j's planes, lo, hi, index in the split row of
    /// output column lo's input), for the output columns lo..hi (lo <= hi) whose inputs lie
    /// inside the image. The same for every row.
    fn columns(&self, g: &Geometry, phases: &Phases) -> Vec<(usize, usize, usize, usize)> {
        (0..g.kw)
            .map(|j| {
                let (lo, hi) = g.valid(j, g.w, g.wo, 1);
                let at = if lo < hi { phases.index(lo * g.stride[1] + j - g.pad[1]) } else { 0 };
                (j * g.c_in * self.plane, lo, hi, at)
            })
            .collect()
    }

    /// Start of row r of plane (a, 0, ci); plane (a, j, ci) is `j·C_in·plane` further.
    fn row_start(&self, g: &Geometry, a: usize, ci: usize, r: usize) -> usize {
        (a * g.kw * g.c_in + ci) * self.plane + r * g.wo
    }

    /// The input row (ci, ·) that row r of the planes with row phase a copies, if inside.
    fn input_row(&self, g: &Geometry, a: usize, r: usize) -> Option<usize> {
        let ih = (r * g.stride[0] + a).checked_sub(g.pad[0])?;
        (ih < g.h).then_some(ih)
    }

    /// Calls `f(start, input)` for every plane row of one image, channel by channel and row phase
    /// by phase, the order [`Planes::fill`] and [`Planes::fold`] walk them in: the start of row r
    /// of plane (a, 0, ci), and the image row `ci·H + ih` it copies, or `None` in the padding.
    /// (Nested loops around a closure: as a `flat_map` iterator, stepping it cost a quarter of
    /// the fill, 2.5% of a quick train step.)
    fn for_each_plane_row(&self, g: &Geometry, mut f: impl FnMut(usize, Option<usize>)) {
        for ci in 0..g.c_in {
            for a in 0..g.stride[0] {
                for r in 0..self.rows {
                    f(self.row_start(g, a, ci, r), self.input_row(g, a, r).map(|ih| ci * g.h + ih));
                }
            }
        }
    }

    /// The planes of one image (C_in, H, W) into `out` (`len` values, overwritten), in one pass:
    /// row r of plane (a, j, ci) is the run of `wo` values of the padded, phase-split input row
    /// that starts at kernel column j ([`PaddedRow::run`]), or zeros in the padding rows.
    pub fn fill(&self, g: &Geometry, image: &[f32], out: &mut [f32]) {
        let mut row = PaddedRow::new(g);
        let plane_of = |j: usize| j * g.c_in * self.plane;
        self.for_each_plane_row(g, |start, input| {
            let Some(ih) = input else {
                for j in 0..g.kw {
                    zero_run(&mut out[start + plane_of(j)..][..g.wo]);
                }
                return;
            };
            row.load(&image[ih * g.w..][..g.w]);
            for j in 0..g.kw {
                copy_run(&mut out[start + plane_of(j)..][..g.wo], row.run(j, g.wo));
            }
        });
        out[self.len - NR..self.len].fill(0.0);
    }

    /// The adjoint of [`Planes::fill`]: adds each plane value onto the input value it was
    /// copied from (the padding's values are dropped).
    pub fn fold(&self, g: &Geometry, planes: &[f32], image: &mut [f32]) {
        let mut phases = Phases::new(g.w, g.stride[1]);
        let columns = self.columns(g, &phases);
        self.for_each_plane_row(g, |start, input| {
            let Some(row) = input else { return };
            let row = &mut image[row * g.w..][..g.w];
            let sums = phases.sums(row);
            for &(plane, lo, hi, at) in &columns {
                for (d, v) in sums[at..].iter_mut().zip(&planes[start + plane + lo..start + plane + hi]) {
                    *d += v;
                }
            }
            phases.merge_add(row);
        });
    }
}

/// Floats moved at a time by [`copy_run`] and [`zero_run`]: a run is one plane row (8-64
/// values in our trunks), too short for a `memcpy` / `memset` call per run to pay.
const RUN_CHUNK: usize = 8;

/// `dst` = `src[..dst.len()]`, in fixed-size chunks (inlined moves, no library call per run).
#[inline]
fn copy_run(dst: &mut [f32], src: &[f32]) {
    let mut d = dst.chunks_exact_mut(RUN_CHUNK);
    let mut s = src.chunks_exact(RUN_CHUNK);
    for (d, s) in (&mut d).zip(&mut s) {
        let s: &[f32; RUN_CHUNK] = s.try_into().expect("a chunk");
        d.copy_from_slice(s);
    }
    for (d, s) in d.into_remainder().iter_mut().zip(s.remainder()) {
        *d = *s;
    }
}

#[inline]
fn zero_run(dst: &mut [f32]) {
    let mut d = dst.chunks_exact_mut(RUN_CHUNK);
    for d in &mut d {
        d.copy_from_slice(&[0.0; RUN_CHUNK]);
    }
    for d in d.into_remainder() {
        *d = 0.0;
    }
}

/// One input row, zero-padded by `pad_w` on both sides and split by column phase for the column
/// stride s: phase q holds padded columns q, q + s, q + 2s, ... Output column ow of kernel column
/// j reads padded column `ow·s + j`, entry `ow + j div s` of phase `j mod s`: every kernel
/// column's inputs are one contiguous run, padding included, and the fill is one copy per run.
#[derive(Debug, Clone)]
struct PaddedRow {
    stride: usize,
    pad: usize,
    /// Values per phase: enough for the longest phase.
    phase_len: usize,
    buffer: Vec<f32>,
}

impl PaddedRow {
    fn new(g: &Geometry) -> Self {
        let (stride, pad) = (g.stride[1], g.pad[1]);
        let phase_len = (g.w + 2 * pad).div_ceil(stride);
        PaddedRow { stride, pad, phase_len, buffer: vec![0.0; stride * phase_len] }
    }

    /// The input row's values into their places (the padding's zeros stay).
    fn load(&mut self, row: &[f32]) {
        if self.stride == 1 {
            copy_run(&mut self.buffer[self.pad..][..row.len()], row);
            return;
        }
        for q in 0..self.stride {
            // Phase q's entry i is padded column q + s·i, input column q + s·i - pad.
            let first = self.pad.saturating_sub(q).div_ceil(self.stride);
            let phase = &mut self.buffer[q * self.phase_len + first..(q + 1) * self.phase_len];
            for (d, &v) in
                phase.iter_mut().zip(row.iter().skip(q + first * self.stride - self.pad).step_by(self.stride))
            {
                *d = v;
            }
        }
    }

    /// The `wo` inputs of kernel column j.
    fn run(&self, j: usize, wo: usize) -> &[f32] {
        &self.buffer[(j % self.stride) * self.phase_len + j / self.stride..][..wo]
    }
}

/// One input row split by column phase for a column stride s: phase q holds columns q, q + s,
/// q + 2s, ..., the phases one after another. The inputs of consecutive output columns (s
/// apart) are then consecutive: the fold sums each kernel column's run into them, and the stem's
/// max pooling compares them as slices. At s = 1 the split row is the row itself.
#[derive(Debug, Clone)]
pub(crate) struct Phases {
    stride: usize,
    /// Where each phase starts in the split row.
    starts: Vec<usize>,
    buffer: Vec<f32>,
}

impl Phases {
    pub(crate) fn new(width: usize, stride: usize) -> Self {
        let starts = (0..stride)
            .scan(0, |at, q| Some(std::mem::replace(at, *at + width.saturating_sub(q).div_ceil(stride))))
            .collect();
        Phases { stride, starts, buffer: vec![0.0; width] }
    }

    /// Index in the split row of input column `col`.
    pub(crate) fn index(&self, col: usize) -> usize {
        self.starts[col % self.stride] + col / self.stride
    }

    /// `out` = the row, split.
    pub(crate) fn split_into<T: Copy>(&self, row: &[T], out: &mut [T]) {
        for (q, &start) in self.starts.iter().enumerate() {
            for (dst, &v) in out[start..].iter_mut().zip(row[q..].iter().step_by(self.stride)) {
                *dst = v;
            }
        }
    }

    /// Where to sum a row's gradient in split order: the row itself at stride 1, else the
    /// buffer, zeroed (then [`Phases::merge_add`] adds it onto the row).
    fn sums<'a>(&'a mut self, row: &'a mut [f32]) -> &'a mut [f32] {
        if self.stride == 1 {
            return row;
        }
        self.buffer.fill(0.0);
        &mut self.buffer
    }

    /// Adds the summed buffer back onto the row's columns (nothing to do at stride 1).
    fn merge_add(&self, row: &mut [f32]) {
        if self.stride == 1 {
            return;
        }
        for (q, &start) in self.starts.iter().enumerate() {
            for (d, &v) in row[q..].iter_mut().step_by(self.stride).zip(&self.buffer[start..]) {
                *d += v;
            }
        }
    }
}

/// The weight (C_out, C_in·kh·kw) as panels of [`MR`] output channels: panel q holds, for each
/// tap p, the weights of channels qMR.. at p (zero past C_out) — the A operand of the forward.
fn pack_weight_rows(w: &[f32], g: &Geometry) -> Vec<f32> {
    let (k, panels) = (g.ckk(), g.c_out.div_ceil(MR));
    let mut packed = vec![0.0f32; panels * k * MR];
    for (q, panel) in packed.chunks_mut(k * MR).enumerate() {
        for r in 0..MR.min(g.c_out - q * MR) {
            for (p, &v) in w[(q * MR + r) * k..][..k].iter().enumerate() {
                panel[p * MR + r] = v;
            }
        }
    }
    packed
}

/// Wᵀ as panels of [`MR`] taps: panel q holds, for each output channel co, the weights of taps
/// qMR.. of co (zero past the last tap) — the A operand of the input gradient.
fn pack_weight_taps(w: &[f32], g: &Geometry) -> Vec<f32> {
    let (k, panels) = (g.ckk(), g.ckk().div_ceil(MR));
    let mut packed = vec![0.0f32; panels * g.c_out * MR];
    for (q, panel) in packed.chunks_mut(g.c_out * MR).enumerate() {
        for co in 0..g.c_out {
            for r in 0..MR.min(k - q * MR) {
                panel[co * MR + r] = w[co * k + q * MR + r];
            }
        }
    }
    packed
}

/// y (N, C_out, Ho, Wo) = W · cols(x): per image (in parallel) its [`Planes`], then per block
/// of [`NR`] output positions one tile per [`MR`] output channels, the block's tap rows read
/// in place from the planes.
pub fn conv2d_forward(x: &[f32], w: &[f32], g: &Geometry) -> Vec<f32> {
    let (k, l, image) = (g.ckk(), g.positions(), g.c_in * g.h * g.w);
    assert!(x.len() == g.n * image && w.len() == g.c_out * k, "conv2d_forward: x or w does not match {g:?}");
    let (planes, a) = (Planes::new(g), pack_weight_rows(w, g));
    let mut y = vec![0.0f32; g.n * g.c_out * l];
    y.par_chunks_mut((g.c_out * l).max(1)).enumerate().for_each_init(
        || vec![0.0f32; planes.len],
        |values, (b, y_img)| {
            planes.fill(g, &x[b * image..][..image], values);
            let mut tile = [0.0f32; MR * NR];
            for l0 in (0..l).step_by(NR) {
                let width = NR.min(l - l0);
                for (q, a_panel) in a.chunks(k * MR).enumerate() {
                    let live = MR.min(g.c_out - q * MR);
                    gemm::tile_rows(live, k, a_panel, values, &planes.taps, l0, &mut tile, false);
                    for r in 0..live {
                        y_img[(q * MR + r) * l + l0..][..width].copy_from_slice(&tile[r * NR..][..width]);
                    }
                }
            }
        },
    );
    y
}

/// At stride 1 (and padding < kernel), the input gradient is itself a convolution: of dY,
/// padded by kernel - 1 - padding, with the weight's channels swapped and its taps flipped. Its
/// inner dimension is then C_out·kh·kw instead of C_out, and it runs at the forward's speed.
fn transposed(w: &[f32], g: &Geometry) -> Option<(Geometry, Vec<f32>)> {
    if g.stride != [1, 1] || g.pad[0] >= g.kh || g.pad[1] >= g.kw {
        return None;
    }
    let pad = [g.kh - 1 - g.pad[0], g.kw - 1 - g.pad[1]];
    let g_t = Geometry::new(g.n, g.c_out, g.ho, g.wo, g.c_in, g.kh, g.kw, [1, 1], pad)?;
    debug_assert_eq!((g_t.ho, g_t.wo), (g.h, g.w));
    let mut w_t = vec![0.0f32; w.len()];
    for co in 0..g.c_out {
        for ci in 0..g.c_in {
            for i in 0..g.kh {
                for j in 0..g.kw {
                    w_t[((ci * g.c_out + co) * g.kh + g.kh - 1 - i) * g.kw + g.kw - 1 - j] =
                        w[((co * g.c_in + ci) * g.kh + i) * g.kw + j];
                }
            }
        }
    }
    Some((g_t, w_t))
}

/// dx (N, C_in, H, W) = the adjoint of the forward: per image (in parallel) and block of [`NR`]
/// output positions, each [`MR`]-tap tile of Wᵀ · dY is added onto its rows of the planes'
/// gradient, which is then folded back onto the image, all in a fixed order.
pub fn conv2d_input_grad(w: &[f32], dy: &[f32], g: &Geometry) -> Vec<f32> {
    let (k, l, image) = (g.ckk(), g.positions(), g.c_in * g.h * g.w);
    assert!(dy.len() == g.n * g.c_out * l && w.len() == g.c_out * k, "conv2d_input_grad: dy or w does not match {g:?}");
    if let Some((g_t, w_t)) = transposed(w, g) {
        return conv2d_forward(dy, &w_t, &g_t);
    }
    let (planes, a, dy_rows) = (Planes::new(g), pack_weight_taps(w, g), RowTable::strided(g.c_out, NR));
    let mut dx = vec![0.0f32; g.n * image];
    dx.par_chunks_mut(image.max(1)).enumerate().for_each_init(
        || (vec![0.0f32; planes.len], vec![0.0f32; g.c_out * NR]),
        |(d_planes, panel), (b, dx_img)| {
            let dy_img = &dy[b * g.c_out * l..][..g.c_out * l];
            d_planes.fill(0.0);
            let mut tile = [0.0f32; MR * NR];
            for l0 in (0..l).step_by(NR) {
                let width = NR.min(l - l0);
                for (co, row) in panel.chunks_mut(NR).enumerate() {
                    row[..width].copy_from_slice(&dy_img[co * l + l0..][..width]);
                    row[width..].fill(0.0);
                }
                for (q, a_panel) in a.chunks(g.c_out * MR).enumerate() {
                    let live = MR.min(k - q * MR);
                    gemm::tile_rows(live, g.c_out, a_panel, panel, &dy_rows, 0, &mut tile, false);
                    for r in 0..live {
                        let dst = &mut d_planes[planes.taps.offset(q * MR + r) + l0..][..width];
                        for (d, v) in dst.iter_mut().zip(&tile[r * NR..][..width]) {
                            *d += v;
                        }
                    }
                }
            }
            planes.fold(g, d_planes, dx_img);
        },
    );
    dx
}

/// Output positions per weight-gradient step, so that a step's dY rows stay in L2.
const WEIGHT_GRAD_POSITIONS: usize = 256;
/// Plane-row floats of one tap group that a dot tile's images read together: half of a 32 KiB L1.
const DOT_L1_FLOATS: usize = 4096;
/// Floats of planes and dY per group of images in the weight gradient (1 MiB): the group's
/// rows are read once per tap group, from L2.
const WEIGHT_GRAD_GROUP_FLOATS: usize = 1 << 18;

/// dW (C_out, C_in·kh·kw) = dY · cols(x)ᵀ as dot products along the output positions: per group
/// of images and block of positions (in order: the sums' order is fixed, whatever the threads),
/// each [`DR`]-tap group of plane rows against every [`DC`] channels of dY, over all the group's
/// images at once, in parallel over the tap groups. Taps and channels past the last of a
/// partial group repeat the last one and are dropped.
pub fn conv2d_weight_grad(x: &[f32], dy: &[f32], g: &Geometry) -> Vec<f32> {
    let (k, l, image) = (g.ckk(), g.positions(), g.c_in * g.h * g.w);
    assert!(
        x.len() == g.n * image && dy.len() == g.n * g.c_out * l,
        "conv2d_weight_grad: x or dy does not match {g:?}"
    );
    let (planes, channel_groups) = (Planes::new(g), g.c_out.div_ceil(DC));
    let group = (WEIGHT_GRAD_GROUP_FLOATS / (planes.len + g.c_out * l)).clamp(1, g.n.max(1));
    // acc[t·channel_groups + c]: taps tDR.., channels cDC..
    let mut acc = vec![[0.0f32; DR * DC * LANES]; k.div_ceil(DR) * channel_groups];
    let mut values = vec![0.0f32; group * planes.len];
    for n0 in (0..g.n).step_by(group) {
        let nb = group.min(g.n - n0);
        values
            .par_chunks_mut(planes.len)
            .take(nb)
            .enumerate()
            .for_each(|(i, v)| planes.fill(g, &x[(n0 + i) * image..][..image], v));
        let dy_group = &dy[n0 * g.c_out * l..(n0 + nb) * g.c_out * l];
        for l0 in (0..l).step_by(WEIGHT_GRAD_POSITIONS) {
            let width = WEIGHT_GRAD_POSITIONS.min(l - l0);
            acc.par_chunks_mut(channel_groups).enumerate().for_each(|(t, acc_t)| {
                // A few images at a time, so that the tap group's plane rows (DR x width values
                // per image) stay in L1 while every channel pair reads them; over all the group's
                // images at once they were re-read from L2 for each pair. The lanes' sums run in
                // the same order either way (images, then positions).
                let step = (DOT_L1_FLOATS / (DR * width)).clamp(1, nb);
                for i0 in (0..nb).step_by(step) {
                    let images = step.min(nb - i0);
                    let offsets =
                        std::array::from_fn(|r| planes.taps.offset((t * DR + r).min(k - 1)) + l0 + i0 * planes.len);
                    let a = gemm::DotRows { data: &values, offsets, stride: planes.len };
                    for (c, lanes) in acc_t.iter_mut().enumerate() {
                        let offsets = std::array::from_fn(|q| (i0 * g.c_out + (c * DC + q).min(g.c_out - 1)) * l + l0);
                        gemm::dot_tile(
                            width,
                            images,
                            a,
                            gemm::DotRows { data: dy_group, offsets, stride: g.c_out * l },
                            lanes,
                        );
                    }
                }
            });
        }
    }
    let mut dw = vec![0.0f32; g.c_out * k];
    for (idx, lanes) in acc.iter().enumerate() {
        let (t, c, tile) = (idx / channel_groups, idx % channel_groups, gemm::dot_finish(lanes));
        for r in 0..DR.min(k - t * DR) {
            for q in 0..DC.min(g.c_out - c * DC) {
                dw[(c * DC + q) * k + t * DR + r] = tile[r * DC + q];
            }
        }
    }
    dw
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_values::values;

    #[test]
    fn geometry_rejects_a_kernel_larger_than_the_padded_input() {
        assert!(Geometry::new(1, 1, 2, 2, 1, 7, 7, [1, 1], [1, 1]).is_none());
        assert_eq!(Geometry::new(2, 3, 64, 64, 32, 7, 7, [2, 2], [3, 3]).map(|g| (g.ho, g.wo)), Some((32, 32)));
    }

    /// y, dx and dW by the definition of the convolution, one product at a time (f64 sums).
    fn naive(x: &[f32], w: &[f32], dy: &[f32], g: &Geometry) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        let (mut y, mut dx, mut dw) =
            (vec![0.0f64; g.n * g.c_out * g.positions()], vec![0.0f64; x.len()], vec![0.0f64; w.len()]);
        for b in 0..g.n {
            for co in 0..g.c_out {
                for oh in 0..g.ho {
                    for ow in 0..g.wo {
                        let out = ((b * g.c_out + co) * g.ho + oh) * g.wo + ow;
                        for ci in 0..g.c_in {
                            for i in 0..g.kh {
                                for j in 0..g.kw {
                                    let (ih, iw) = (
                                        (oh * g.stride[0] + i) as isize - g.pad[0] as isize,
                                        (ow * g.stride[1] + j) as isize - g.pad[1] as isize,
                                    );
                                    if ih < 0 || iw < 0 || ih >= g.h as isize || iw >= g.w as isize {
                                        continue;
                                    }
                                    let xi = ((b * g.c_in + ci) * g.h + ih as usize) * g.w + iw as usize;
                                    let wi = ((co * g.c_in + ci) * g.kh + i) * g.kw + j;
                                    y[out] += x[xi] as f64 * w[wi] as f64;
                                    dx[xi] += dy[out] as f64 * w[wi] as f64;
                                    dw[wi] += dy[out] as f64 * x[xi] as f64;
                                }
                            }
                        }
                    }
                }
            }
        }
        let f = |v: Vec<f64>| v.into_iter().map(|v| v as f32).collect();
        (f(y), f(dx), f(dw))
    }

    /// Every value of the planes is the definition's (the input value, or 0 in the padding),
    /// bit for bit; the fold is the fill's adjoint (integer values: the sums are exact).
    #[test]
    fn planes_hold_the_shifted_image_and_fold_is_their_adjoint() {
        let shapes = [
            (1, 2, 5, 7, 3, 3, [1, 1], [1, 1]),
            (1, 3, 9, 11, 7, 7, [2, 2], [3, 3]),
            (1, 2, 6, 7, 3, 3, [2, 2], [2, 2]),
            (1, 2, 7, 7, 2, 3, [3, 1], [0, 2]),
            (1, 3, 9, 8, 3, 2, [1, 2], [1, 0]),
            (1, 4, 7, 9, 1, 1, [2, 2], [0, 0]),
            (1, 2, 16, 16, 3, 3, [1, 1], [1, 1]),
        ];
        for (case, &(n, ci, h, w, kh, kw, s, p)) in shapes.iter().enumerate() {
            let g = Geometry::new(n, ci, h, w, 1, kh, kw, s, p).unwrap();
            let planes = Planes::new(&g);
            let x: Vec<f32> = (0..ci * h * w).map(|i| (i % 97) as f32 - 40.0).collect();
            let mut out = vec![f32::NAN; planes.len];
            planes.fill(&g, &x, &mut out);
            for c in 0..ci {
                for i in 0..kh {
                    for j in 0..kw {
                        let run = planes.taps.offset((c * kh + i) * kw + j);
                        for (l, &got) in out[run..][..g.positions()].iter().enumerate() {
                            let (ih, iw) = (
                                (l / g.wo * s[0] + i) as isize - p[0] as isize,
                                (l % g.wo * s[1] + j) as isize - p[1] as isize,
                            );
                            let inside = ih >= 0 && iw >= 0 && (ih as usize) < h && (iw as usize) < w;
                            let want = if inside { x[(c * h + ih as usize) * w + iw as usize] } else { 0.0 };
                            assert_eq!(got.to_bits(), want.to_bits(), "case {case} tap ({c}, {i}, {j}) position {l}");
                        }
                    }
                }
            }
            assert!(out.iter().all(|v| !v.is_nan()), "case {case}: a plane value left unwritten");
            let weights: Vec<f32> = (0..planes.len).map(|i| (i % 13) as f32 - 6.0).collect();
            let mut folded = vec![0.0f32; x.len()];
            planes.fold(&g, &weights, &mut folded);
            let lhs: f64 = out.iter().zip(&weights).map(|(a, b)| (a * b) as f64).sum();
            let rhs: f64 = x.iter().zip(&folded).map(|(a, b)| (a * b) as f64).sum();
            assert_eq!(lhs, rhs, "case {case}: <fill x, P> != <x, fold P>");
        }
    }

    /// The fused GEMM kernels against the definition, on shapes with partial tiles (channels
    /// not a multiple of MR or NR, positions not a multiple of NR), strides, padding, 1x1 and
    /// 7x7 kernels, and more positions than one weight-gradient block.
    #[test]
    fn the_fused_kernels_match_the_definition() {
        // (n, c_in, h, w, c_out, kh, kw, stride, pad): stride 1 with padding < kernel takes the
        // transposed-convolution input gradient, the others the tile-and-fold one.
        let shapes = [
            (2, 3, 9, 11, 4, 3, 3, [1, 1], [1, 1]),
            (3, 3, 16, 16, 7, 7, 7, [2, 2], [3, 3]),
            (2, 4, 7, 9, 17, 1, 1, [2, 2], [0, 0]),
            (1, 2, 5, 5, 3, 3, 3, [1, 1], [0, 0]),
            (2, 5, 6, 4, 2, 1, 1, [1, 1], [0, 0]),
            (2, 2, 6, 7, 13, 3, 3, [2, 2], [2, 2]),
            (1, 3, 20, 18, 32, 3, 3, [1, 1], [1, 1]),
            (2, 3, 5, 6, 5, 1, 1, [1, 1], [1, 1]),
            (2, 3, 9, 8, 6, 3, 2, [1, 2], [1, 0]),
            (1, 2, 7, 7, 4, 2, 3, [3, 1], [0, 2]),
        ];
        for (case, &(n, ci, h, w, co, kh, kw, s, p)) in shapes.iter().enumerate() {
            let g = Geometry::new(n, ci, h, w, co, kh, kw, s, p).unwrap();
            let (x, wt, dy) = (
                values(n * ci * h * w, 3 * case as u64),
                values(co * g.ckk(), 3 * case as u64 + 1),
                values(n * co * g.positions(), 3 * case as u64 + 2),
            );
            let (y0, dx0, dw0) = naive(&x, &wt, &dy, &g);
            let checks = [
                ("y", conv2d_forward(&x, &wt, &g), y0),
                ("dx", conv2d_input_grad(&wt, &dy, &g), dx0),
                ("dw", conv2d_weight_grad(&x, &dy, &g), dw0),
            ];
            for (what, got, want) in checks {
                assert_eq!(got.len(), want.len(), "case {case} {what}");
                for (a, b) in got.iter().zip(&want) {
                    assert!(
                        (a - b).abs() <= 1e-5 * (1.0 + b.abs()) * (g.ckk().max(g.positions() * n) as f32).sqrt(),
                        "case {case} {what}: {a} vs {b}"
                    );
                }
            }
        }
    }
}
