//! Throughput of burn-flex's matmul and of matrixmultiply for the GEMM shapes of the conv kernels
//! (`src/model/layers/conv.rs`) at the quick size, in each operand layout: which way round
//! each of the forward, input-gradient and weight-gradient products runs fastest.
//!
//!   bash scripts/cargo.sh build --example gemm_shapes && RAYON_NUM_THREADS=1 target/debug/examples/gemm_shapes
//!
//! Prints milliseconds and GFLOP/s per product (the median machine noise here is +-15%, so
//! compare layouts within one run).
use burn::tensor::{Distribution, Tensor};
use std::time::Instant;

fn t(shape: [usize; 2]) -> Tensor<2> {
    Tensor::<2>::random(shape, Distribution::Default, &burn::tensor::Device::flex())
}

fn time(label: &str, f: impl Fn() -> Tensor<2>, flops: f64) {
    let _ = f().into_data();
    let start = Instant::now();
    let reps = 5;
    for _ in 0..reps {
        let _ = f().into_data();
    }
    let s = start.elapsed().as_secs_f64() / reps as f64;
    println!("{label:40} {:8.2} ms {:6.1} GFLOP/s", s * 1e3, flops / s / 1e9);
}

fn main() {
    for (cin, cout, l) in [(32usize, 32usize, 256usize), (32, 64, 64), (64, 64, 64), (3, 32, 1024)] {
        let k = if cin == 3 { 49 } else { 9 };
        let ckk = cin * k;
        let nbl = ((2usize << 20) / (ckk * l)).clamp(1, 160) * l;
        let fl = 2.0 * (cout * ckk * nbl) as f64;
        println!("cin {cin} cout {cout} L {l}: ckk {ckk}, nbL {nbl}");
        let (w, cols, dy) = (t([cout, ckk]), t([ckk, nbl]), t([cout, nbl]));
        time("fwd  W(co,ckk)·cols(ckk,nbL)", || w.clone().matmul(cols.clone()), fl);
        time("fwd' colsᵀ(nbL,ckk)·Wᵀ(ckk,co)", || cols.clone().transpose().matmul(w.clone().transpose()), fl);
        let cols_nm = t([nbl, ckk]);
        time("fwd'' colsNM(nbL,ckk)·Wᵀ(ckk,co)", || cols_nm.clone().matmul(w.clone().transpose()), fl);
        let wt = t([cout, ckk]);
        time("dx   Wᵀ(ckk,co)·dY(co,nbL)", || wt.clone().transpose().matmul(dy.clone()), fl);
        // The products by matrixmultiply on plain slices (what the forward and input_grad run).
        let values = |t: &Tensor<2>| t.clone().into_data().try_into_vec::<f32>().unwrap();
        let (wv, dyv, colsv) = (values(&w), values(&dy), values(&cols));
        let mm_timed = |label: &str, (m, k, n): (usize, usize, usize), a: (&[f32], isize, isize), b: (&[f32], isize, isize)| {
            let out = std::cell::RefCell::new(vec![0.0f32; m * n]);
            let run = || {
                let mut c = out.borrow_mut();
                // SAFETY: A (m x k) and B (k x n) lie within their slices with these strides
                // (they are the whole matrices above); C is m x n, row-major.
                unsafe { matrixmultiply::sgemm(m, k, n, 1.0, a.0.as_ptr(), a.1, a.2, b.0.as_ptr(), b.1, b.2, 0.0, c.as_mut_ptr(), n as isize, 1) };
                Tensor::<2>::zeros([1, 1], &burn::tensor::Device::flex())
            };
            time(label, run, fl);
        };
        let (ckk_s, nbl_s) = (ckk as isize, nbl as isize);
        mm_timed("dx   matrixmultiply Wᵀ·dY", (ckk, cout, nbl), (&wv, 1, ckk_s), (&dyv, nbl_s, 1));
        mm_timed("fwd  matrixmultiply colsᵀ·Wᵀ", (nbl, ckk, cout), (&colsv, 1, nbl_s), (&wv, 1, ckk_s));
        mm_timed("dw   matrixmultiply cols·dYᵀ", (ckk, nbl, cout), (&colsv, nbl_s, 1), (&dyv, 1, nbl_s));
        mm_timed("fwd  matrixmultiply W·cols", (cout, ckk, nbl), (&wv, ckk_s, 1), (&colsv, nbl_s, 1));
        let wtc = t([ckk, cout]);
        time("dx'  Wᵀcontig(ckk,co)·dY", || wtc.clone().matmul(dy.clone()), fl);
        let dyt = t([nbl, cout]);
        time("dx'' dYᵀcontig(nbL,co)·W(co,ckk)", || dyt.clone().matmul(w.clone()), fl);
        time("dw   dY(co,nbL)·colsᵀ(nbL,ckk)", || dy.clone().matmul(cols.clone().transpose()), fl);
        time("dw'  cols(ckk,nbL)·dYᵀ(nbL,co)", || cols.clone().matmul(dy.clone().transpose()), fl);
    }
}
