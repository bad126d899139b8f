//! GFLOP/s of the fused conv kernels at the quick and paper trunks' shapes (one thread unless
//! RAYON_NUM_THREADS says otherwise); arguments pick the passes (`forward`, `input`, `weight`):
//!   SPECI_CARGO_FEATURES= bash scripts/cargo.sh build -p speci-kernels --example conv_speed
//!   RAYON_NUM_THREADS=1 target/debug/examples/conv_speed [forward] [input] [weight]
use speci_kernels::conv::{conv2d_forward, conv2d_input_grad, conv2d_weight_grad, Geometry};
use speci_kernels::winograd;
use std::time::Instant;

fn time(label: &str, flops: f64, f: impl Fn() -> Vec<f32>) {
    let _ = f();
    let reps = 5;
    let start = Instant::now();
    for _ in 0..reps {
        std::hint::black_box(f());
    }
    let s = start.elapsed().as_secs_f64() / reps as f64;
    println!("{label:12} {:8.2} ms {:6.1} GFLOP/s", s * 1e3, flops / s / 1e9);
}

fn main() {
    // Inside the pool, as the `speci` binary runs its work (from outside, every parallel call
    // would be injected into the pool and the caller would wait for it).
    let threads = std::env::var("RAYON_NUM_THREADS").ok().and_then(|t| t.parse().ok()).unwrap_or(0);
    rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("a rayon pool").install(run_all);
}

fn run_all() {
    let picked: Vec<String> = std::env::args().skip(1).collect();
    let runs = |pass: &str| picked.is_empty() || picked.iter().any(|p| p == pass);
    raw();
    // (n, c_in, h = w, c_out, kernel, stride, pad): the convolutions of the quick trunk (one
    // camera, B = 16 x T = 10 images), then of the paper trunk (B = 4 x T = 10).
    let quick = [
        (160usize, 3usize, 64usize, 32usize, 7usize, 2usize, 3usize),
        (160, 32, 16, 32, 3, 1, 1),
        (160, 32, 16, 64, 3, 2, 1),
        (160, 32, 16, 64, 1, 2, 0),
        (160, 64, 8, 64, 3, 1, 1),
    ];
    let paper = [
        (40, 3, 128, 64, 7, 2, 3),
        (40, 64, 32, 64, 3, 1, 1),
        (40, 64, 32, 128, 3, 2, 1),
        (40, 64, 32, 128, 1, 2, 0),
        (40, 128, 16, 128, 3, 1, 1),
    ];
    let batch1 = [(1, 32, 16, 32, 3, 1, 1), (1, 64, 32, 64, 3, 1, 1), (1, 128, 16, 128, 3, 1, 1)];
    let extra: &[(usize, usize, usize, usize, usize, usize, usize)] = if runs("winograd") { &batch1 } else { &[] };
    for (n, ci, h, co, k, s, p) in quick.into_iter().chain(paper).chain(extra.iter().copied()) {
        let g = Geometry::new(n, ci, h, h, co, k, k, [s, s], [p, p]).unwrap();
        let x: Vec<f32> = (0..n * ci * h * h).map(|i| (i % 17) as f32 * 0.1).collect();
        let w: Vec<f32> = (0..co * g.ckk()).map(|i| (i % 13) as f32 * 0.1).collect();
        let dy: Vec<f32> = (0..n * co * g.positions()).map(|i| (i % 11) as f32 * 0.1).collect();
        let flops = 2.0 * (n * co * g.positions() * g.ckk()) as f64;
        println!("n {n} c_in {ci} {h}x{h} c_out {co} k {k} s {s}");
        if runs("forward") {
            time("forward", flops, || conv2d_forward(&x, &w, &g));
        }
        if runs("input") {
            time("input grad", flops, || conv2d_input_grad(&w, &dy, &g));
        }
        if runs("weight") {
            time("weight grad", flops, || conv2d_weight_grad(&x, &dy, &g));
        }
        if picked.iter().any(|p| p == "winograd") && winograd::applies(&g) {
            time("direct", flops, || conv2d_forward(&x, &w, &g));
            time("winograd", flops, || winograd::conv3x3_forward(&x, &w, &g));
        }
    }
}

#[allow(dead_code)]
fn raw() {
    use speci_kernels::gemm::{tile, RowTable, MR, NR};
    let kc = 288;
    let a = vec![0.5f32; kc * MR];
    let b = vec![0.25f32; kc * NR];
    let mut c = [0.0f32; MR * NR];
    let rows = RowTable::strided(kc, NR);
    let reps = 200_000;
    let start = Instant::now();
    for _ in 0..reps {
        tile(kc, std::hint::black_box(&a), &b, &rows, 0, &mut c, false);
        std::hint::black_box(&c);
    }
    let s = start.elapsed().as_secs_f64();
    println!("raw tile: {:.1} GFLOP/s", 2.0 * (kc * MR * NR * reps) as f64 / s / 1e9);
}
