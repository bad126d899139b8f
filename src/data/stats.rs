//! `meta/stats.json`: per-feature `min`, `max`, `mean`, `std`, `count` and the quantiles
//! `q01 q10 q50 q90 q99`, laid out as lerobot 0.4.4 does (`lerobot/datasets/compute_stats.py`:
//! `DEFAULT_QUANTILES`, `compute_episode_stats`): vectors per dimension (shape `[n]`), scalars as
//! shape `[1]`, images per channel on the [0, 1] scale with shape `[3, 1, 1]`, `count` = frames.
//!
//! lerobot approximates quantiles with 5000-bin histograms over sampled images; here they are
//! exact over every frame and pixel (numpy's default linear interpolation between order
//! statistics), which u8 images allow through a 256-bin histogram per channel. `std` is the
//! population standard deviation (`np.std`).

use crate::sim::interface::Image;
use serde_json::{json, Value};

/// lerobot's `DEFAULT_QUANTILES` and their stats.json keys.
pub const QUANTILES: [(f64, &str); 5] = [(0.01, "q01"), (0.10, "q10"), (0.50, "q50"), (0.90, "q90"), (0.99, "q99")];

/// Finished statistics of one feature, one value per dimension (channel for images).
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureStats {
    pub min: Vec<f64>,
    pub max: Vec<f64>,
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
    /// Per entry of [`QUANTILES`], one value per dimension.
    pub quantiles: Vec<Vec<f64>>,
    pub count: u64,
}

impl FeatureStats {
    /// The stats.json object; `image` nests each channel value as `[[v]]` (shape `[3, 1, 1]`).
    pub fn to_json(&self, image: bool) -> Value {
        let shape = |v: &[f64]| -> Value {
            if image {
                v.iter().map(|&x| json!([[x]])).collect()
            } else {
                json!(v)
            }
        };
        let mut obj = serde_json::Map::new();
        obj.insert("min".into(), shape(&self.min));
        obj.insert("max".into(), shape(&self.max));
        obj.insert("mean".into(), shape(&self.mean));
        obj.insert("std".into(), shape(&self.std));
        obj.insert("count".into(), json!([self.count]));
        for ((_, key), values) in QUANTILES.iter().zip(&self.quantiles) {
            obj.insert((*key).into(), shape(values));
        }
        Value::Object(obj)
    }
}

/// Linear-interpolated quantile `q` of sorted values (numpy's default method).
fn quantile_sorted(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// Statistics of a fixed-width float feature, accumulated frame by frame.
#[derive(Debug, Clone)]
pub struct VectorStats {
    /// Per dimension, every value seen (exact quantiles need them all; 4 bytes per value).
    columns: Vec<Vec<f32>>,
}

impl VectorStats {
    pub fn new(width: usize) -> Self {
        VectorStats { columns: vec![Vec::new(); width] }
    }

    pub fn push(&mut self, row: &[f32]) {
        assert_eq!(row.len(), self.columns.len(), "VectorStats::push: row width");
        for (column, &v) in self.columns.iter_mut().zip(row) {
            column.push(v);
        }
    }

    /// Adds every frame of `other` (same width).
    pub fn merge(&mut self, other: VectorStats) {
        assert_eq!(other.columns.len(), self.columns.len(), "VectorStats::merge: width");
        for (mine, theirs) in self.columns.iter_mut().zip(other.columns) {
            mine.extend(theirs);
        }
    }

    /// `None` before the first frame.
    pub fn finish(&self) -> Option<FeatureStats> {
        let n = self.columns.first()?.len();
        if n == 0 {
            return None;
        }
        let mut stats = FeatureStats {
            min: vec![],
            max: vec![],
            mean: vec![],
            std: vec![],
            quantiles: vec![vec![]; QUANTILES.len()],
            count: n as u64,
        };
        for column in &self.columns {
            let mut sorted: Vec<f64> = column.iter().map(|&v| v as f64).collect();
            let mean = sorted.iter().sum::<f64>() / n as f64;
            let var = sorted.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n as f64;
            sorted.sort_by(f64::total_cmp);
            stats.min.push(sorted[0]);
            stats.max.push(sorted[n - 1]);
            stats.mean.push(mean);
            stats.std.push(var.sqrt());
            for (out, (q, _)) in stats.quantiles.iter_mut().zip(QUANTILES) {
                out.push(quantile_sorted(&sorted, q));
            }
        }
        Some(stats)
    }
}

/// Per-channel statistics of RGB images on the [0, 1] scale, from exact 256-bin histograms.
#[derive(Debug, Clone)]
pub struct ImageStats {
    histogram: [[u64; 256]; 3],
    frames: u64,
}

impl Default for ImageStats {
    fn default() -> Self {
        ImageStats { histogram: [[0; 256]; 3], frames: 0 }
    }
}

impl ImageStats {
    pub fn push(&mut self, image: &Image) {
        for pixel in image.rgb.chunks_exact(3) {
            for (channel, &v) in pixel.iter().enumerate() {
                self.histogram[channel][v as usize] += 1;
            }
        }
        self.frames += 1;
    }

    /// Adds every frame of `other`.
    pub fn merge(&mut self, other: &ImageStats) {
        for (mine, theirs) in self.histogram.iter_mut().zip(&other.histogram) {
            for (a, b) in mine.iter_mut().zip(theirs) {
                *a += b;
            }
        }
        self.frames += other.frames;
    }

    /// `None` before the first frame.
    pub fn finish(&self) -> Option<FeatureStats> {
        let n: u64 = self.histogram[0].iter().sum();
        if n == 0 {
            return None;
        }
        let mut stats = FeatureStats {
            min: vec![],
            max: vec![],
            mean: vec![],
            std: vec![],
            quantiles: vec![vec![]; QUANTILES.len()],
            count: self.frames,
        };
        for hist in &self.histogram {
            let level = |v: usize| v as f64 / 255.0;
            let mean = hist.iter().enumerate().map(|(v, &c)| c as f64 * level(v)).sum::<f64>() / n as f64;
            let var =
                hist.iter().enumerate().map(|(v, &c)| c as f64 * (level(v) - mean).powi(2)).sum::<f64>() / n as f64;
            stats.min.push(level(hist.iter().position(|&c| c > 0).expect("n > 0")));
            stats.max.push(level(hist.iter().rposition(|&c| c > 0).expect("n > 0")));
            stats.mean.push(mean);
            stats.std.push(var.sqrt());
            for (out, (q, _)) in stats.quantiles.iter_mut().zip(QUANTILES) {
                out.push(histogram_quantile(hist, n, q) / 255.0);
            }
        }
        Some(stats)
    }
}

/// The `k`-th smallest value (0-based) of the multiset a histogram describes.
fn order_statistic(hist: &[u64; 256], k: u64) -> f64 {
    let mut seen = 0;
    for (v, &c) in hist.iter().enumerate() {
        seen += c;
        if k < seen {
            return v as f64;
        }
    }
    unreachable!("k < total count")
}

fn histogram_quantile(hist: &[u64; 256], n: u64, q: f64) -> f64 {
    let pos = q * (n - 1) as f64;
    let (lo, hi) = (pos.floor() as u64, pos.ceil() as u64);
    let (a, b) = (order_statistic(hist, lo), order_statistic(hist, hi));
    a + (b - a) * (pos - lo as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vector_stats_match_numpy_definitions() {
        let mut s = VectorStats::new(2);
        for (a, b) in [(1.0, 10.0), (2.0, 10.0), (3.0, 10.0), (4.0, 14.0)] {
            s.push(&[a, b]);
        }
        let st = s.finish().unwrap();
        assert_eq!(st.min, vec![1.0, 10.0]);
        assert_eq!(st.max, vec![4.0, 14.0]);
        assert_eq!(st.mean, vec![2.5, 11.0]);
        // np.std([1,2,3,4]) = sqrt(1.25); np.quantile([1,2,3,4], 0.5) = 2.5, 0.1 -> 1.3.
        assert_eq!(st.std[0], 1.25f64.sqrt());
        assert_eq!(st.quantiles[2], vec![2.5, 10.0]);
        assert!((st.quantiles[1][0] - 1.3).abs() < 1e-12);
        assert_eq!(st.count, 4);
    }

    #[test]
    fn image_stats_equal_vector_stats_of_the_scaled_pixels() {
        let mut image = Image::new(3, 5);
        for (i, v) in image.rgb.iter_mut().enumerate() {
            *v = ((i * 37) % 256) as u8;
        }
        let mut img = ImageStats::default();
        img.push(&image);
        img.push(&image);
        let mut vec = VectorStats::new(3);
        for _ in 0..2 {
            for p in image.rgb.chunks_exact(3) {
                vec.push(&p.iter().map(|&v| v as f32).collect::<Vec<_>>());
            }
        }
        let (a, b) = (img.finish().unwrap(), vec.finish().unwrap());
        assert_eq!(a.count, 2);
        for c in 0..3 {
            assert_eq!(a.min[c], b.min[c] / 255.0);
            assert_eq!(a.max[c], b.max[c] / 255.0);
            assert!((a.mean[c] - b.mean[c] / 255.0).abs() < 1e-12);
            assert!((a.std[c] - b.std[c] / 255.0).abs() < 1e-12);
            for q in 0..QUANTILES.len() {
                assert!((a.quantiles[q][c] - b.quantiles[q][c] / 255.0).abs() < 1e-12);
            }
        }
        let json = a.to_json(true);
        assert_eq!(json["min"].as_array().unwrap().len(), 3);
        assert!(json["q99"][2][0][0].is_number());
    }

    #[test]
    fn empty_stats_are_none() {
        assert!(VectorStats::new(3).finish().is_none());
        assert!(ImageStats::default().finish().is_none());
    }
}
