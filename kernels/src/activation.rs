//! The exact (erf) GELU, `y = x·Φ(x) = x/2·(1 + erf(x/√2))`, and its derivative
//! `Φ(x) + x·φ(x)`, in one pass each.
//!
//! erf is Abramowitz & Stegun's formula 7.1.26 (|error| <= 1.5e-7), the one PyTorch's vectorised
//! CPU GELU uses (`Vectorized<float>::erf`): `erf(a) = 1 - t·P(t)·exp(-a²)`, `t = 1/(1 + p·a)`
//! for a = |x|, odd in x. exp is a Cephes-style range reduction (2ⁿ · exp(r), |r| <= ln2/2) with a
//! degree-6 polynomial. Both are branch-free straight-line code, so the loops vectorise (the AVX2
//! + FMA build of the same code runs when the CPU has them); every product-sum is an explicit
//! `mul_add` (one rounding, in hardware or in libm), so the two builds give the same bits.

/// erf's A&S 7.1.26 constants.
const P: f32 = 0.327_591_1;
const A: [f32; 5] = [0.254_829_592, -0.284_496_736, 1.421_413_741, -1.453_152_027, 1.061_405_429];
const FRAC_1_SQRT_2: f32 = std::f32::consts::FRAC_1_SQRT_2;
/// 1/√(2π), φ(0).
const FRAC_1_SQRT_2PI: f32 = 0.398_942_28;

/// exp(z) for z <= 0; 0 below -87 (exp(-87) is ~1.6e-38, near f32's smallest normal). A NaN
/// argument gives exp(-87): callers that can see NaN test for it ([`crate::softmax`]).
#[inline(always)]
pub(crate) fn exp_neg(z: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_375;
    const LN2_LO: f32 = -2.121_944_4e-4;
    const C: [f32; 6] = [1.987_569_1e-4, 1.398_199_9e-3, 8.333_452e-3, 4.166_579_6e-2, 1.666_666_5e-1, 5.000_000_1e-1];
    let underflow = z < -87.0;
    let z = z.max(-87.0);
    let n = z.mul_add(LOG2E, 0.5).floor();
    let r = n.mul_add(-LN2_LO, n.mul_add(-LN2_HI, z));
    let poly = C[1..].iter().fold(C[0], |acc, &c| acc.mul_add(r, c));
    let e = (poly * r).mul_add(r, r) + 1.0;
    // n is in [-126, 0], so 2ⁿ is normal; its exponent field n + 127 is read off the mantissa of
    // 2²³ + n + 127 (an `as i32` cast would be saturating, and not vectorise).
    const TWO_23: f32 = 8_388_608.0;
    let biased = (n + (TWO_23 + 127.0)).to_bits().wrapping_sub(TWO_23.to_bits());
    let value = e * f32::from_bits(biased << 23);
    if underflow {
        0.0
    } else {
        value
    }
}

/// (Φ(x), exp(-x²/2)) for the forward and the derivative.
#[inline(always)]
fn phi(x: f32) -> (f32, f32) {
    let a = (x * FRAC_1_SQRT_2).abs();
    let t = 1.0 / P.mul_add(a, 1.0);
    let poly = A[..4].iter().rev().fold(A[4], |acc, &c| acc.mul_add(t, c)) * t;
    let gauss = exp_neg(-(a * a));
    let erf_abs = (-poly).mul_add(gauss, 1.0);
    let erf = erf_abs.copysign(x);
    (0.5 * (1.0 + erf), gauss)
}

#[inline(always)]
fn gelu_one(x: f32) -> f32 {
    x * phi(x).0
}

#[inline(always)]
fn gelu_grad_one(x: f32, dy: f32) -> f32 {
    let (cdf, gauss) = phi(x);
    dy * (x * FRAC_1_SQRT_2PI).mul_add(gauss, cdf)
}

macro_rules! dispatched {
    ($(#[$doc:meta])* $name:ident, $avx:ident, ($($arg:ident),+), $one:expr) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma")]
        unsafe fn $avx(out: &mut [f32], $($arg: &[f32]),+) {
            for (i, o) in out.iter_mut().enumerate() {
                *o = $one($($arg[i]),+);
            }
        }

        $(#[$doc])*
        pub fn $name($($arg: &[f32]),+) -> Vec<f32> {
            let len = [$($arg.len()),+][0];
            assert!([$($arg.len()),+].iter().all(|&l| l == len), concat!(stringify!($name), ": inputs of different lengths"));
            let mut out = vec![0.0f32; len];
            #[cfg(target_arch = "x86_64")]
            if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                // SAFETY: the CPU has AVX2 and FMA; the slices are bounds-checked.
                unsafe { $avx(&mut out, $($arg),+) };
                return out;
            }
            for (i, o) in out.iter_mut().enumerate() {
                *o = $one($($arg[i]),+);
            }
            out
        }
    };
}

dispatched!(
    /// GELU of every value.
    gelu, gelu_avx2, (x), gelu_one);
dispatched!(
    /// dx = dy · GELU'(x), elementwise.
    gelu_backward, gelu_backward_avx2, (x, dy), gelu_grad_one);

#[cfg(test)]
mod tests {
    use super::*;

    /// erf in f64 (A&S 7.1.28 is too coarse; this is the series / continued fraction pair).
    fn erf64(x: f64) -> f64 {
        if x.abs() < 3.0 {
            // Maclaurin series: converges fast for |x| < 3.
            let (mut term, mut sum, x2) = (x, x, x * x);
            for n in 1..200 {
                term *= -x2 / n as f64;
                let add = term / (2 * n + 1) as f64;
                sum += add;
                if add.abs() < 1e-17 {
                    break;
                }
            }
            sum * 2.0 / std::f64::consts::PI.sqrt()
        } else {
            // erfc by its continued fraction (Lentz), good for |x| >= 3.
            let a = x.abs();
            let mut f = a;
            for k in (1..60).rev() {
                f = a + (k as f64 / 2.0) / f;
            }
            let erfc = (-a * a).exp() / (f * std::f64::consts::PI.sqrt());
            (1.0 - erfc).copysign(x)
        }
    }

    fn gelu64(x: f64) -> f64 {
        0.5 * x * (1.0 + erf64(x / std::f64::consts::SQRT_2))
    }

    fn gelu_grad64(x: f64) -> f64 {
        0.5 * (1.0 + erf64(x / std::f64::consts::SQRT_2))
            + x * (-0.5 * x * x).exp() / (2.0 * std::f64::consts::PI).sqrt()
    }

    fn grid() -> Vec<f32> {
        let mut xs: Vec<f32> = (-2000..=2000).map(|i| i as f32 * 0.01).collect();
        xs.extend([0.0, -0.0, 1e-30, -1e-30, 1e-8, -1e-8, 40.0, -40.0, 1e4, -1e4, f32::MAX, f32::MIN]);
        xs
    }

    /// Against f64 erf: erf's 1.5e-7 bound gives |error| <= 0.75e-7·|x| (+ rounding) for GELU and
    /// <= 1e-7 + rounding for its derivative.
    #[test]
    fn gelu_and_its_derivative_match_the_f64_definition() {
        let xs = grid();
        let ones = vec![1.0f32; xs.len()];
        let (y, dy) = (gelu(&xs), gelu_backward(&xs, &ones));
        for ((&x, &y), &d) in xs.iter().zip(&y).zip(&dy) {
            let x64 = x as f64;
            let (want, want_d) = (gelu64(x64), gelu_grad64(x64));
            let tol = 1.5e-7 * (1.0 + x64.abs()) + 2.0 * f32::EPSILON as f64 * want.abs();
            assert!((y as f64 - want).abs() <= tol, "gelu({x}) = {y}, want {want}");
            assert!((d as f64 - want_d).abs() <= 4e-7, "gelu'({x}) = {d}, want {want_d}");
        }
    }

    /// The derivative agrees with a central difference of the f32 GELU, and is scaled by dy.
    #[test]
    fn the_backward_is_the_derivative_times_dy() {
        let xs: Vec<f32> = (-300..=300).map(|i| i as f32 * 0.02 + 0.005).collect();
        let dys: Vec<f32> = xs.iter().map(|x| 0.5 - x * 0.1).collect();
        let dx = gelu_backward(&xs, &dys);
        for ((&x, &dy), &d) in xs.iter().zip(&dys).zip(&dx) {
            let h = 1e-3f64;
            let numeric = (gelu64(x as f64 + h) - gelu64(x as f64 - h)) / (2.0 * h);
            assert!((d as f64 - dy as f64 * numeric).abs() <= 1e-6, "x {x}: {d} vs {}", dy as f64 * numeric);
        }
    }

    /// The AVX2 build and the portable loop give the same bits (explicit mul_add everywhere).
    #[test]
    fn both_builds_give_the_same_bits() {
        let xs = grid();
        let portable: Vec<u32> = xs.iter().map(|&x| gelu_one(x).to_bits()).collect();
        let fast: Vec<u32> = gelu(&xs).iter().map(|v| v.to_bits()).collect();
        assert_eq!(portable, fast);
        let grads: Vec<u32> = xs.iter().map(|&x| gelu_grad_one(x, 0.75).to_bits()).collect();
        let fast: Vec<u32> = gelu_backward(&xs, &vec![0.75; xs.len()]).iter().map(|v| v.to_bits()).collect();
        assert_eq!(grads, fast);
    }

    #[test]
    fn special_values_pass_through() {
        let y = gelu(&[f32::NAN, f32::INFINITY, f32::NEG_INFINITY]);
        assert!(y[0].is_nan());
        assert_eq!(y[1], f32::INFINITY);
        // -inf · Φ(-inf) = -inf · 0, as in x/2·(1 + erf(x/√2)) evaluated by PyTorch.
        assert!(y[2].is_nan(), "{}", y[2]);
    }
}
