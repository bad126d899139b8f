//! Training-time image augmentation (reference_spec.md §1.3; LIBERO's `DataAugGroup`):
//! torchvision's `ColorJitter` (brightness, contrast, saturation, hue in a random order) with
//! probability p per sample, then a random translation (replicate padding and a random crop
//! back to the original size). One draw per sample covers both cameras and all T frames.
//!
//! Images are CHW planes of f32 in [0, 1], one frame after another (`frames` x 3 x S x S).

use super::protocol::Augmentation;
use crate::util::rng::SplitMix64;

/// One sample's draw: the jitter (factors in application order) and the crop offset.
#[derive(Debug, Clone, PartialEq)]
pub struct SampleAugment {
    /// `None` when the sample is left unjittered (probability 1 - p).
    pub jitter: Option<Vec<Jitter>>,
    /// Crop offset (dy, dx) in the padded image, each in [0, 2 * translate_px].
    pub crop: (usize, usize),
}

/// One colour operation with its factor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Jitter {
    Brightness(f32),
    Contrast(f32),
    Saturation(f32),
    Hue(f32),
}

impl SampleAugment {
    /// Draw one sample's augmentation (torchvision's order of draws: the permutation, then
    /// each factor).
    pub fn draw(cfg: &Augmentation, rng: &mut SplitMix64) -> Self {
        let jitter = (rng.next_f64() < cfg.jitter_probability).then(|| {
            let mut order = [0usize, 1, 2, 3];
            for i in (1..4).rev() {
                order.swap(i, rng.index(i + 1));
            }
            let mut factor = |x: f64| rng.uniform(1.0 - x, 1.0 + x) as f32;
            let (b, c, s) = (factor(cfg.brightness), factor(cfg.contrast), factor(cfg.saturation));
            let h = rng.uniform(-cfg.hue, cfg.hue) as f32;
            order
                .iter()
                .map(|&k| [Jitter::Brightness(b), Jitter::Contrast(c), Jitter::Saturation(s), Jitter::Hue(h)][k])
                .collect()
        });
        let span = 2 * cfg.translate_px + 1;
        let crop = (rng.index(span), rng.index(span));
        SampleAugment { jitter, crop }
    }

    /// Apply to `frames` CHW images of side `side`, in place.
    pub fn apply(&self, images: &mut [f32], side: usize, translate_px: usize) {
        let plane = side * side;
        for frame in images.chunks_exact_mut(3 * plane) {
            if let Some(ops) = &self.jitter {
                for op in ops {
                    match *op {
                        Jitter::Brightness(f) => brightness(frame, f),
                        Jitter::Contrast(f) => contrast(frame, plane, f),
                        Jitter::Saturation(f) => saturation(frame, plane, f),
                        Jitter::Hue(h) => hue(frame, plane, h),
                    }
                }
            }
            if translate_px > 0 {
                translate(frame, side, translate_px, self.crop);
            }
        }
    }
}

fn gray(r: f32, g: f32, b: f32) -> f32 {
    0.2989 * r + 0.587 * g + 0.114 * b
}

fn brightness(frame: &mut [f32], f: f32) {
    frame.iter_mut().for_each(|x| *x = (*x * f).clamp(0.0, 1.0));
}

/// Blend with the mean of the frame's grayscale image.
fn contrast(frame: &mut [f32], plane: usize, f: f32) {
    let (r, rest) = frame.split_at(plane);
    let (g, b) = rest.split_at(plane);
    let mean = (0..plane).map(|i| gray(r[i], g[i], b[i]) as f64).sum::<f64>() as f32 / plane as f32;
    frame.iter_mut().for_each(|x| *x = (f * *x + (1.0 - f) * mean).clamp(0.0, 1.0));
}

/// Blend each pixel with its grayscale value.
fn saturation(frame: &mut [f32], plane: usize, f: f32) {
    for i in 0..plane {
        let y = gray(frame[i], frame[plane + i], frame[2 * plane + i]);
        for c in 0..3 {
            let x = &mut frame[c * plane + i];
            *x = (f * *x + (1.0 - f) * y).clamp(0.0, 1.0);
        }
    }
}

/// Rotate the hue by `h` of the colour circle (torchvision's `_rgb2hsv` / `_hsv2rgb`).
fn hue(frame: &mut [f32], plane: usize, h: f32) {
    for i in 0..plane {
        let (r, g, b) = (frame[i], frame[plane + i], frame[2 * plane + i]);
        let (hh, s, v) = rgb_to_hsv(r, g, b);
        let (r, g, b) = hsv_to_rgb((hh + h).rem_euclid(1.0), s, v);
        frame[i] = r;
        frame[plane + i] = g;
        frame[2 * plane + i] = b;
    }
}

pub fn rgb_to_hsv(r: f32, g: f32, b: f32) -> (f32, f32, f32) {
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let delta = max - min;
    let s = if max > 0.0 { delta / max } else { 0.0 };
    if delta <= 0.0 {
        return (0.0, s, max);
    }
    let h = if max == r {
        ((g - b) / delta).rem_euclid(6.0)
    } else if max == g {
        (b - r) / delta + 2.0
    } else {
        (r - g) / delta + 4.0
    };
    (h / 6.0, s, max)
}

pub fn hsv_to_rgb(h: f32, s: f32, v: f32) -> (f32, f32, f32) {
    let h6 = h * 6.0;
    let i = h6.floor();
    let f = h6 - i;
    let (p, q, t) = (v * (1.0 - s), v * (1.0 - s * f), v * (1.0 - s * (1.0 - f)));
    match (i as i32).rem_euclid(6) {
        0 => (v, t, p),
        1 => (q, v, p),
        2 => (p, v, t),
        3 => (p, q, v),
        4 => (t, p, v),
        _ => (v, p, q),
    }
}

/// Replicate-pad by `pad` on every side, then crop the original size at `(dy, dx)`.
fn translate(frame: &mut [f32], side: usize, pad: usize, (dy, dx): (usize, usize)) {
    let plane = side * side;
    let src: Vec<f32> = frame.to_vec();
    let at = |v: usize| v.saturating_sub(pad).min(side - 1);
    for c in 0..3 {
        for y in 0..side {
            let sy = at(y + dy);
            for x in 0..side {
                frame[c * plane + y * side + x] = src[c * plane + sy * side + at(x + dx)];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> Augmentation {
        Augmentation {
            enabled: true,
            jitter_probability: 0.9,
            brightness: 0.3,
            contrast: 0.3,
            saturation: 0.3,
            hue: 0.3,
            translate_px: 2,
        }
    }

    #[test]
    fn hsv_round_trips() {
        let mut rng = SplitMix64::new(3);
        for _ in 0..1000 {
            let (r, g, b) = (rng.next_f64() as f32, rng.next_f64() as f32, rng.next_f64() as f32);
            let (h, s, v) = rgb_to_hsv(r, g, b);
            let (r2, g2, b2) = hsv_to_rgb(h, s, v);
            assert!(
                (r - r2).abs() < 1e-5 && (g - g2).abs() < 1e-5 && (b - b2).abs() < 1e-5,
                "{r} {g} {b} -> {r2} {g2} {b2}"
            );
        }
    }

    #[test]
    fn the_centre_crop_without_jitter_is_the_identity_and_shifts_move_pixels() {
        let side = 6;
        let img: Vec<f32> = (0..3 * side * side).map(|i| i as f32 / 200.0).collect();
        let mut same = img.clone();
        SampleAugment { jitter: None, crop: (2, 2) }.apply(&mut same, side, 2);
        assert_eq!(same, img);
        let mut shifted = img.clone();
        SampleAugment { jitter: None, crop: (2, 3) }.apply(&mut shifted, side, 2);
        // one pixel to the left: column x shows column x + 1 (the last column is replicated)
        assert_eq!(shifted[0], img[1]);
        assert_eq!(shifted[side - 1], img[side - 1]);
    }

    #[test]
    fn jitter_keeps_values_in_range_and_draws_are_seeded() {
        let draws = |seed| (0..20).map(|_| SampleAugment::draw(&cfg(), &mut SplitMix64::new(seed))).collect::<Vec<_>>();
        assert_eq!(draws(1), draws(1));
        let mut rng = SplitMix64::new(9);
        let mut jittered = 0;
        for _ in 0..200 {
            let a = SampleAugment::draw(&cfg(), &mut rng);
            jittered += a.jitter.is_some() as usize;
            assert!(a.crop.0 <= 4 && a.crop.1 <= 4);
            let mut img: Vec<f32> = (0..3 * 16).map(|i| (i % 7) as f32 / 6.0).collect();
            a.apply(&mut img, 4, 2);
            assert!(img.iter().all(|x| (0.0..=1.0).contains(x)));
        }
        assert!((160..=195).contains(&jittered), "p = 0.9: {jittered} of 200");
    }

    #[test]
    fn grey_pixels_ignore_hue_and_saturation() {
        let mut img = vec![0.5f32; 3 * 4];
        hue(&mut img, 4, 0.25);
        saturation(&mut img, 4, 1.3);
        // torchvision's grey weights sum to 0.9999, so a grey pixel moves by at most 1.5e-5.
        assert!(img.iter().all(|&x| (x - 0.5).abs() < 2e-5), "{img:?}");
    }
}
