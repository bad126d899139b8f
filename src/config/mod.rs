//! Model configuration shared with the PyTorch reference (`reference_py/speci_ref/config.py`).
//!
//! A resolved configuration is a size preset (`configs/model/<size>.toml`: widths, depths,
//! codebook sizes) plus a variant (`configs/variants/<variant>.toml`: one switch per item of
//! reference_spec.md section 7), plus the three ablation switches of the paper's Table III.
//! Resolution order: variant switches, then the size preset's overrides (only `ma_rank`).
//! Both sides reject unknown fields and invalid values with an error naming file and field.

mod switches;

pub use switches::{
    CKk, EarlyStop, ErBuffer, InstructionText, LifelongSwitches, MaForm, MaInit, Prefix, PromptMask, PromptQuery,
    PromptTaskCount, QueuePadding, Switches,
};

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Errors from reading or validating a configuration. Each names the file and the field.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{path}: cannot read: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("{path}: field `{field}`: {message}")]
    Invalid { path: PathBuf, field: &'static str, message: String },
    #[error("unknown {kind} `{name}`: expected one of {expected}")]
    Unknown { kind: &'static str, name: String, expected: String },
}

/// Sizes of one preset (`tiny`, `quick`, `paper`). Field docs: configs/README.md.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelSize {
    pub size: String,
    pub embed_size: usize,
    pub num_heads: usize,
    pub head_output_size: usize,
    pub mlp_hidden_size: usize,
    pub num_layers: usize,
    pub dropout: f64,
    pub seq_len: usize,
    pub image_size: usize,
    pub resnet_width: usize,
    pub text_dim: usize,
    pub skills_per_task: usize,
    pub n_tasks: usize,
    pub prompt_length: usize,
    pub top_c: usize,
    pub gmm_hidden: usize,
    pub gmm_layers: usize,
    pub gmm_modes: usize,
    pub gmm_min_std: f64,
    /// Overrides the variant's `ma_rank` when present (tiny models).
    #[serde(default)]
    pub ma_rank: Option<usize>,
    pub rnn_hidden: usize,
    pub rnn_layers: usize,
    pub rnn_image_dim: usize,
    pub rnn_lang_dim: usize,
    pub resnet_t_layers: usize,
    pub vit_patch_embed: usize,
    pub vit_spatial_layers: usize,
    pub vit_spatial_heads: usize,
    pub vit_spatial_head_size: usize,
    pub vit_spatial_mlp: usize,
    pub vit_temporal_embed: usize,
    pub vit_temporal_layers: usize,
    pub vit_temporal_heads: usize,
    pub vit_temporal_head_size: usize,
    pub vit_temporal_mlp: usize,
}

/// A variant file: a named preset over the switches.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Variant {
    pub variant: String,
    pub switches: Switches,
    pub lifelong: LifelongSwitches,
}

/// The paper's Table III ablation switches: which SPECI modules are present.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ablation {
    /// Two decoders (skill inference, action execution) instead of one.
    pub hier: bool,
    /// The expandable skill codebook with prefix-tuning.
    pub codebook: bool,
    /// Mode approximation of the decoder weights.
    pub mode_approx: bool,
}

impl Default for Ablation {
    fn default() -> Self {
        Ablation { hier: true, codebook: true, mode_approx: true }
    }
}

/// Everything a model needs, fully resolved. This is what a run records.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ResolvedConfig {
    pub policy: String,
    pub size: ModelSize,
    pub variant: String,
    pub switches: Switches,
    pub lifelong: LifelongSwitches,
    pub ablation: Ablation,
}

/// Policies the project implements (one file each under `model/`).
pub const POLICIES: [&str; 4] = ["speci", "resnet_t", "resnet_rnn", "vit_t"];
pub const SIZES: [&str; 4] = ["tiny", "quick", "cpu", "paper"];
pub const VARIANTS: [&str; 2] = ["paper", "official"];

fn read_toml<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io { path: path.to_owned(), source })?;
    toml::from_str(&text).map_err(|e| ConfigError::Parse { path: path.to_owned(), message: e.to_string() })
}

fn check_name(kind: &'static str, name: &str, expected: &[&str]) -> Result<(), ConfigError> {
    if expected.contains(&name) {
        Ok(())
    } else {
        Err(ConfigError::Unknown { kind, name: name.to_owned(), expected: expected.join(", ") })
    }
}

impl ModelSize {
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let size: ModelSize = read_toml(path)?;
        size.validate(path)?;
        Ok(size)
    }

    fn validate(&self, path: &Path) -> Result<(), ConfigError> {
        let bad = |field, message: String| Err(ConfigError::Invalid { path: path.to_owned(), field, message });
        if self.num_heads * self.head_output_size != self.embed_size {
            return bad(
                "head_output_size",
                format!(
                    "num_heads ({}) x head_output_size ({}) must equal embed_size ({})",
                    self.num_heads, self.head_output_size, self.embed_size
                ),
            );
        }
        if !self.embed_size.is_multiple_of(2) {
            return bad(
                "embed_size",
                format!("must be even (sinusoidal encoding, keypoints), got {}", self.embed_size),
            );
        }
        if self.prompt_length != 2 {
            return bad(
                "prompt_length",
                format!("must be 2 (one key and one value prefix), got {}", self.prompt_length),
            );
        }
        if self.top_c == 0 || self.skills_per_task == 0 || self.n_tasks == 0 {
            return bad("top_c", "top_c, skills_per_task and n_tasks must be positive".into());
        }
        // The codebook's Gram-Schmidt (§2.8) keeps every task's key and attention rows
        // orthonormal in embed_size dimensions: the last task's rows exist only if all fit.
        if self.n_tasks * self.skills_per_task > self.embed_size {
            return bad(
                "embed_size",
                format!(
                    "n_tasks ({}) x skills_per_task ({}) orthonormal codebook rows do not fit in embed_size ({}) \
                     dimensions",
                    self.n_tasks, self.skills_per_task, self.embed_size
                ),
            );
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return bad("dropout", format!("must be in [0, 1), got {}", self.dropout));
        }
        if self.image_size < 16 || !self.image_size.is_multiple_of(16) {
            return bad("image_size", format!("must be a positive multiple of 16, got {}", self.image_size));
        }
        Ok(())
    }
}

impl Variant {
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let variant: Variant = read_toml(path)?;
        variant.switches.validate(path)?;
        Ok(variant)
    }
}

impl ResolvedConfig {
    /// Resolve `policy` at `size` in `variant` from the files under `configs_dir`.
    pub fn resolve(
        configs_dir: &Path,
        policy: &str,
        size: &str,
        variant: &str,
        ablation: Ablation,
    ) -> Result<Self, ConfigError> {
        check_name("policy", policy, &POLICIES)?;
        check_name("size", size, &SIZES)?;
        check_name("variant", variant, &VARIANTS)?;
        let size_path = configs_dir.join("model").join(format!("{size}.toml"));
        let variant_path = configs_dir.join("variants").join(format!("{variant}.toml"));
        let model_size = ModelSize::load(&size_path)?;
        let mut variant_file = Variant::load(&variant_path)?;
        if let Some(rank) = model_size.ma_rank {
            variant_file.switches.ma_rank = rank;
        }
        let resolved = ResolvedConfig {
            policy: policy.to_owned(),
            size: model_size,
            variant: variant_file.variant,
            switches: variant_file.switches,
            lifelong: variant_file.lifelong,
            ablation,
        };
        resolved.validate(&size_path)?;
        Ok(resolved)
    }

    fn validate(&self, size_path: &Path) -> Result<(), ConfigError> {
        let s = &self.size;
        if self.ablation.mode_approx && self.switches.ma_on_mlp && s.mlp_hidden_size != 4 * s.embed_size {
            return Err(ConfigError::Invalid {
                path: size_path.to_owned(),
                field: "mlp_hidden_size",
                message: format!(
                    "mode approximation on the MLPs needs mlp_hidden_size = 4 x embed_size = {}, got {}",
                    4 * s.embed_size,
                    s.mlp_hidden_size
                ),
            });
        }
        Ok(())
    }

    /// Slots in the whole codebook pool (paper: grows by M per task up to n_tasks * M).
    pub fn pool_size(&self) -> usize {
        self.size.skills_per_task * self.size.n_tasks
    }

    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("a resolved config always serialises")
    }
}

/// The repository's `configs/` directory (compile-time location; override with `SPECI_CONFIGS`).
pub fn default_configs_dir() -> PathBuf {
    std::env::var_os("SPECI_CONFIGS")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("configs"))
}

#[cfg(test)]
mod tests;
