//! The LeRobot v3.0 layout shared by [`DatasetWriter`] and [`DatasetReader`] (lerobot 0.4.4,
//! `lerobot/datasets/utils.py`: `DEFAULT_*_PATH`, `create_empty_dataset_info`,
//! `get_hf_features_from_features`; data_scope.md §1):
//!
//! ```text
//! meta/info.json                                  codebase_version "v3.0", fps, totals, features
//! meta/stats.json                                 per-feature min/max/mean/std/count/q01..q99
//! meta/tasks.parquet                              task_index + pandas index of task strings
//! meta/episodes/chunk-000/file-000.parquet        one row per episode (length, tasks, frame range)
//! data/chunk-{c:03d}/file-{f:03d}.parquet         frames; PNG images in struct<bytes, path>
//! ```
//!
//! Feature names go through [`FeatureNames`], so one reader serves our datasets and the hub's
//! LIBERO conversions (data_scope.md §1 "LIBERO in LeRobot form"). What a frame holds:
//! `agentview` / `eye_in_hand` RGB images, `state` (8 = LIBERO `ee_states` 6 + `gripper_states` 2,
//! the LeRobot LIBERO convention), optionally `joint_state` (7), and `action` (7), all float32.

pub use super::reader::{DatasetReader, Episode, EpisodeMeta};
pub use super::writer::{DatasetWriter, EpisodeSummary};
use super::{DataError, Result};
use crate::sim::interface::{Image, ACTION_DIM, CONTROL_HZ, JOINT_DIM};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The format version written and read (lerobot's `CODEBASE_VERSION`).
pub const CODEBASE_VERSION: &str = "v3.0";
/// Data/episode files per chunk folder (lerobot's `DEFAULT_CHUNK_SIZE`).
pub const CHUNK_SIZE: usize = 1000;
/// A data file is closed once it holds this much (lerobot's `DEFAULT_DATA_FILE_SIZE_IN_MB`).
pub const DATA_FILE_SIZE_MB: f64 = 100.0;
/// lerobot's `DEFAULT_VIDEO_FILE_SIZE_IN_MB` (recorded in info.json; we write no videos).
pub const VIDEO_FILE_SIZE_MB: f64 = 200.0;
/// `observation.state`: end-effector position (3) and axis-angle (3), gripper fingers (2).
pub const STATE_DIM: usize = 8;
pub const DATA_PATH: &str = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet";
pub const EPISODES_PATH: &str = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet";
/// The five columns lerobot adds to every dataset.
pub const DEFAULT_FEATURES: [(&str, &str); 5] = [
    ("timestamp", "float32"),
    ("frame_index", "int64"),
    ("episode_index", "int64"),
    ("index", "int64"),
    ("task_index", "int64"),
];

/// Which dataset feature holds which part of a frame. A config struct (serde), so a run can name
/// any mapping; the presets cover the known layouts.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FeatureNames {
    /// Third-person camera (LIBERO `agentview_rgb`).
    pub agentview: String,
    /// Wrist camera (LIBERO `eye_in_hand_rgb`).
    pub eye_in_hand: String,
    /// 8-D state: `ee_states` (6) then `gripper_states` (2).
    pub state: String,
    /// 7-D joint positions, where the dataset has them (required when `Some`).
    pub joint_state: Option<String>,
    /// 7-D action.
    pub action: String,
}

impl FeatureNames {
    /// What [`DatasetWriter`] writes: the names of the IPEC-COMMUNITY LIBERO conversions
    /// (`observation.images.image`, `observation.images.wrist_image`, `observation.state`) plus
    /// their `observation.states.joint_state`.
    pub fn speci() -> Self {
        FeatureNames {
            agentview: "observation.images.image".into(),
            eye_in_hand: "observation.images.wrist_image".into(),
            state: "observation.state".into(),
            joint_state: Some("observation.states.joint_state".into()),
            action: "action".into(),
        }
    }

    /// `HuggingFaceVLA/libero` (v3.0) and lerobot's own LIBERO env: `image` / `image2`.
    pub fn huggingface_vla() -> Self {
        FeatureNames {
            agentview: "observation.images.image".into(),
            eye_in_hand: "observation.images.image2".into(),
            state: "observation.state".into(),
            joint_state: None,
            action: "action".into(),
        }
    }

    /// `physical-intelligence/libero`: un-prefixed keys (a v2.0 dataset: convert it to v3.0 first).
    pub fn physical_intelligence() -> Self {
        FeatureNames {
            agentview: "image".into(),
            eye_in_hand: "wrist_image".into(),
            state: "state".into(),
            joint_state: None,
            action: "actions".into(),
        }
    }

    /// A preset by name: `speci`, `huggingface-vla`, `physical-intelligence`.
    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "speci" => Some(Self::speci()),
            "huggingface-vla" => Some(Self::huggingface_vla()),
            "physical-intelligence" => Some(Self::physical_intelligence()),
            _ => None,
        }
    }
}

/// What a new dataset holds: rate, camera size, robot, feature names, file size.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetSpec {
    /// Frames per second (the benchmark's control rate, 20 Hz).
    pub fps: u32,
    pub image_height: usize,
    pub image_width: usize,
    /// info.json `robot_type`.
    pub robot_type: String,
    pub names: FeatureNames,
    /// A data file is closed before it would exceed this (MB, 10^6 bytes of encoded columns).
    pub data_file_size_mb: f64,
}

impl DatasetSpec {
    /// The benchmark's demonstrations: 20 Hz, square cameras of `image_size`, a Panda arm.
    pub fn libero(image_size: usize) -> Self {
        DatasetSpec {
            fps: CONTROL_HZ as u32,
            image_height: image_size,
            image_width: image_size,
            robot_type: "panda".into(),
            names: FeatureNames::speci(),
            data_file_size_mb: DATA_FILE_SIZE_MB,
        }
    }

    pub(crate) fn validate(&self) -> Result<()> {
        let bad = |what: &str| Err(DataError::Usage(format!("DatasetSpec: {what}")));
        if self.fps == 0 {
            return bad("fps must be positive");
        }
        if self.image_height == 0 || self.image_width == 0 {
            return bad("image_height and image_width must be positive");
        }
        if self.data_file_size_mb.is_nan() || self.data_file_size_mb <= 0.0 {
            return bad("data_file_size_mb must be positive");
        }
        let n = &self.names;
        let mut all = vec![&n.agentview, &n.eye_in_hand, &n.state, &n.action];
        all.extend(n.joint_state.as_ref());
        for (i, name) in all.iter().enumerate() {
            // lerobot refuses `/` in feature names (it would be a path separator in stats keys).
            if name.is_empty() || name.contains('/') {
                return bad(&format!("feature name {name:?} must be non-empty and contain no '/'"));
            }
            if DEFAULT_FEATURES.iter().any(|(d, _)| d == name) || all[..i].contains(name) {
                return bad(&format!("feature name {name:?} is used twice"));
            }
        }
        Ok(())
    }

    /// info.json `features`.
    pub(crate) fn features_json(&self) -> serde_json::Value {
        let image = |h: usize, w: usize| serde_json::json!({"dtype": "image", "shape": [h, w, 3], "names": ["height", "width", "channel"]});
        let vector =
            |names: Vec<String>| serde_json::json!({"dtype": "float32", "shape": [names.len()], "names": names});
        let numbered = |prefix: &str, n: usize| (0..n).map(|i| format!("{prefix}_{i}")).collect::<Vec<_>>();
        let mut f = serde_json::Map::new();
        let n = &self.names;
        f.insert(n.agentview.clone(), image(self.image_height, self.image_width));
        f.insert(n.eye_in_hand.clone(), image(self.image_height, self.image_width));
        let state = ["ee_x", "ee_y", "ee_z", "ee_ax", "ee_ay", "ee_az", "gripper_0", "gripper_1"];
        f.insert(n.state.clone(), vector(state.iter().map(|s| s.to_string()).collect()));
        if let Some(joint) = &n.joint_state {
            f.insert(joint.clone(), vector(numbered("joint", JOINT_DIM)));
        }
        let action = ["dx", "dy", "dz", "drx", "dry", "drz", "gripper"];
        debug_assert_eq!(action.len(), ACTION_DIM);
        f.insert(n.action.clone(), vector(action.iter().map(|s| s.to_string()).collect()));
        for (name, dtype) in DEFAULT_FEATURES {
            f.insert(name.into(), serde_json::json!({"dtype": dtype, "shape": [1], "names": null}));
        }
        serde_json::Value::Object(f)
    }
}

/// Fills lerobot's path templates (`{chunk_index:03d}`, `{file_index:03d}`).
pub(crate) fn format_path(template: &str, chunk_index: usize, file_index: usize) -> String {
    let mut out = String::with_capacity(template.len());
    let mut rest = template;
    while let Some(open) = rest.find('{') {
        out.push_str(&rest[..open]);
        let Some(close) = rest[open..].find('}') else { break };
        let field = &rest[open + 1..open + close];
        let (name, spec) = field.split_once(':').unwrap_or((field, ""));
        let value = match name {
            "chunk_index" => chunk_index,
            "file_index" => file_index,
            _ => {
                out.push_str(&rest[open..=open + close]);
                rest = &rest[open + close + 1..];
                continue;
            }
        };
        let width: usize = spec.trim_start_matches('0').trim_end_matches('d').parse().unwrap_or(0);
        out.push_str(&format!("{value:0width$}"));
        rest = &rest[open + close + 1..];
    }
    out.push_str(rest);
    out
}

/// The (chunk, file) after `(chunk, file)` (lerobot's `update_chunk_file_indices`).
pub(crate) fn next_file(chunk: usize, file: usize) -> (usize, usize) {
    if file + 1 == CHUNK_SIZE {
        (chunk + 1, 0)
    } else {
        (chunk, file + 1)
    }
}

/// PNG bytes of an RGB image (8-bit, default compression: deterministic).
pub(crate) fn encode_png(image: &Image) -> Vec<u8> {
    let mut out = Vec::new();
    let mut encoder = png::Encoder::new(&mut out, image.width as u32, image.height as u32);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().expect("writing to a Vec cannot fail");
    writer.write_image_data(&image.rgb).expect("buffer length checked by the caller");
    writer.finish().expect("writing to a Vec cannot fail");
    out
}

/// Decodes an embedded image (PNG; 8-bit RGB, or RGBA with the alpha dropped).
pub(crate) fn decode_png(bytes: &[u8], path: &Path, field: &str) -> Result<Image> {
    let bad = |found: String| DataError::mismatch(path, field, found, "an 8-bit RGB PNG");
    let mut decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    decoder.set_transformations(png::Transformations::EXPAND);
    let mut reader = decoder.read_info().map_err(|e| bad(format!("undecodable image ({e})")))?;
    let size = reader.output_buffer_size().ok_or_else(|| bad("an image too large to decode".into()))?;
    let mut buf = vec![0; size];
    let info = reader.next_frame(&mut buf).map_err(|e| bad(format!("undecodable image ({e})")))?;
    buf.truncate(info.buffer_size());
    let rgb = match (info.color_type, info.bit_depth) {
        (png::ColorType::Rgb, png::BitDepth::Eight) => buf,
        (png::ColorType::Rgba, png::BitDepth::Eight) => buf.chunks_exact(4).flat_map(|p| [p[0], p[1], p[2]]).collect(),
        (c, d) => return Err(bad(format!("a {c:?} {d:?} PNG"))),
    };
    Ok(Image { height: info.height as usize, width: info.width as usize, rgb })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn path_templates_are_filled_like_python_format() {
        assert_eq!(format_path(DATA_PATH, 0, 7), "data/chunk-000/file-007.parquet");
        assert_eq!(format_path(EPISODES_PATH, 12, 345), "meta/episodes/chunk-012/file-345.parquet");
        assert_eq!(format_path("x/{chunk_index}/{other}", 3, 0), "x/3/{other}");
        assert_eq!(next_file(0, 998), (0, 999));
        assert_eq!(next_file(0, 999), (1, 0));
    }

    #[test]
    fn png_round_trips_bit_exactly() {
        let mut image = Image::new(5, 7);
        for (i, v) in image.rgb.iter_mut().enumerate() {
            *v = (i * 31 % 256) as u8;
        }
        let bytes = encode_png(&image);
        assert_eq!(decode_png(&bytes, Path::new("x"), "img").unwrap(), image);
        let e = decode_png(&bytes[..20], Path::new("x.parquet"), "img").unwrap_err().to_string();
        assert!(e.contains("x.parquet") && e.contains("img") && e.contains("8-bit RGB PNG"), "{e}");
    }

    #[test]
    fn bad_specs_are_rejected() {
        let mut spec = DatasetSpec::libero(32);
        spec.validate().unwrap();
        spec.names.action = "observation.state".into();
        assert!(spec.validate().unwrap_err().to_string().contains("used twice"));
        let mut spec = DatasetSpec::libero(32);
        spec.names.state = "a/b".into();
        assert!(spec.validate().is_err());
        let mut spec = DatasetSpec::libero(0);
        spec.image_width = 4;
        assert!(spec.validate().is_err());
    }
}
