//! Throughput of burn-flex's matmul for the GEMM shapes of the conv kernels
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
        // The same product by matrixmultiply on plain slices (what input_grad runs).
        let (wv, dyv) = (w.clone().into_data().try_into_vec::<f32>().unwrap(), dy.clone().into_data().try_into_vec::<f32>().unwrap());
        let dcols = std::cell::RefCell::new(vec![0.0f32; ckk * nbl]);
        let mm = || {
            let mut out = dcols.borrow_mut();
            // SAFETY: A = Wᵀ (ckk x cout) over wv, B = dY (cout x nbl) over dyv, C = out (ckk x nbl).
            unsafe { matrixmultiply::sgemm(ckk, cout, nbl, 1.0, wv.as_ptr(), 1, ckk as isize, dyv.as_ptr(), nbl as isize, 1, 0.0, out.as_mut_ptr(), nbl as isize, 1) };
            Tensor::<2>::zeros([1, 1], &burn::tensor::Device::flex())
        };
        time("dx   matrixmultiply Wᵀ·dY", mm, fl);
        let colsv = cols.clone().into_data().try_into_vec::<f32>().unwrap();
        let out2 = std::cell::RefCell::new(vec![0.0f32; nbl * cout]);
        let fwd_mm = || {
            let mut out = out2.borrow_mut();
            // SAFETY: A = colsᵀ (nbl x ckk) over colsv, B = Wᵀ (ckk x cout) over wv, C = out (nbl x cout).
            unsafe { matrixmultiply::sgemm(nbl, ckk, cout, 1.0, colsv.as_ptr(), 1, nbl as isize, wv.as_ptr(), 1, ckk as isize, 0.0, out.as_mut_ptr(), cout as isize, 1) };
            Tensor::<2>::zeros([1, 1], &burn::tensor::Device::flex())
        };
        time("fwd  matrixmultiply colsᵀ·Wᵀ", fwd_mm, fl);
        let out3 = std::cell::RefCell::new(vec![0.0f32; ckk * cout]);
        let dw_mm = || {
            let mut out = out3.borrow_mut();
            // SAFETY: A = cols (ckk x nbl) over colsv, B = dYᵀ (nbl x cout) over dyv, C = out (ckk x cout).
            unsafe { matrixmultiply::sgemm(ckk, nbl, cout, 1.0, colsv.as_ptr(), nbl as isize, 1, dyv.as_ptr(), 1, nbl as isize, 0.0, out.as_mut_ptr(), cout as isize, 1) };
            Tensor::<2>::zeros([1, 1], &burn::tensor::Device::flex())
        };
        time("dw   matrixmultiply cols·dYᵀ", dw_mm, fl);
        let out4 = std::cell::RefCell::new(vec![0.0f32; cout * nbl]);
        let fwd_mm2 = || {
            let mut out = out4.borrow_mut();
            // SAFETY: A = W (cout x ckk) over wv, B = cols (ckk x nbl) over colsv, C = out (cout x nbl).
            unsafe { matrixmultiply::sgemm(cout, ckk, nbl, 1.0, wv.as_ptr(), ckk as isize, 1, colsv.as_ptr(), nbl as isize, 1, 0.0, out.as_mut_ptr(), nbl as isize, 1) };
            Tensor::<2>::zeros([1, 1], &burn::tensor::Device::flex())
        };
        time("fwd  matrixmultiply W·cols", fwd_mm2, fl);
        let wtc = t([ckk, cout]);
        time("dx'  Wᵀcontig(ckk,co)·dY", || wtc.clone().matmul(dy.clone()), fl);
        let dyt = t([nbl, cout]);
        time("dx'' dYᵀcontig(nbL,co)·W(co,ckk)", || dyt.clone().matmul(w.clone()), fl);
        time("dw   dY(co,nbL)·colsᵀ(nbL,ckk)", || dy.clone().matmul(cols.clone().transpose()), fl);
        time("dw'  cols(ckk,nbL)·dYᵀ(nbL,co)", || cols.clone().matmul(dy.clone().transpose()), fl);
    }
}
