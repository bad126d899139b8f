//! The variant switches: one per item of reference_spec.md section 7.
//!
//! Each field says what the paper describes, what the authors' code does, and the item it
//! comes from. `configs/variants/paper.toml` and `official.toml` are presets over them.

use super::ConfigError;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// §7.1: which codebook slots a forward pass reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PromptTaskCount {
    /// Paper / CODA-Prompt: at task k read slots [0, (k+1)M), train [kM, (k+1)M), detach the rest.
    Actual,
    /// Authors' code: `forward` forces task_count = 1, so always slots [0, 2M), [0, M) detached.
    Hardcoded,
}

/// §7.8: the shape of the mode-approximation update.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MaForm {
    /// Paper Eq. (10): sum_r lambda_r u_r o v_r o q_r (a diagonal core).
    Cp,
    /// Authors' code: a full R x R x R core contracted with per-layer factors (Tucker-2).
    Tucker,
}

/// §7.11: initialisation of the mode-approximation factors.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MaInit {
    /// Paper: U and Q Gaussian, lambda random, V zero.
    Paper,
    /// Code: U kaiming-uniform (nn.Linear default), V zero, core and factors xavier-uniform.
    Code,
}

/// §7.13: the mask of the prompt cross-attention over [prefix | tokens].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PromptMask {
    /// Prefix n and token n both sit at time floor(n / M): no leak from the future.
    Aligned,
    /// The code's mask: column j treated as time floor(j / 2M).
    Misaligned,
}

/// §7.14: how many prefix keys/values the prompt attention gets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Prefix {
    /// Code: one prefix per query token (T*M of them, masked like the tokens).
    PerToken,
    /// Paper's p_K, p_V in R^{B x 1 x d}: one prefix per sample, selected from the token mean.
    Pooled,
}

/// §7.15: the query of skill selection.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PromptQuery {
    /// Code: each skill layer's residual stream before its attention.
    Residual,
    /// Paper's wording: the state embedding s_t^e (the skill decoder's input) at every layer.
    StateEmbedding,
}

/// §7.26: how the inference queue is filled at the first control step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum QueuePadding {
    /// SPECI: T copies of the first latent.
    RepeatFirst,
    /// Upstream LIBERO baselines: the sequence grows from 1 to T.
    Grow,
}

/// §7.29: the text that is embedded for a task (also `speci demo --instruction-text`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum InstructionText {
    /// Derived from the BDDL file name (what the code embeds).
    Filename,
    /// The BDDL `(:language ...)` string.
    Bddl,
}

/// §7.19: what ER keeps of earlier tasks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ErBuffer {
    /// Paper: `er_memories` trajectories.
    Trajectories,
    /// Code: the first `er_memories` length-T windows of each earlier task.
    Windows,
}

/// §7.20: early stopping of a task's training.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EarlyStop {
    /// Paper: stop when success declined twice in a row after reaching 95%.
    Paper,
    /// Code: stop at the 3rd evaluation counting from the first with best >= 0.95.
    Code,
}

/// §7.21: which success rate is c_kk in NBT.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CKk {
    /// Paper: the maximum of the training curve.
    CurveMax,
    /// Code: a fresh evaluation after the task ends.
    Reevaluated,
}

/// Model switches (reference_spec.md section 7).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Switches {
    /// §7.1
    pub prompt_task_count: PromptTaskCount,
    /// §7.2: whether K, A, P are stepped by the optimizer (code: never, outside PackNet/TSP post-prune).
    pub optimize_prompts: bool,
    /// §7.6: weight of the orthogonality penalty on K, A, P (paper 0, code 0.1).
    pub ortho_mu: f64,
    /// §7.7: mode-approximation rank R (paper 64, code 16).
    pub ma_rank: usize,
    /// §7.8
    pub ma_form: MaForm,
    /// §7.9: mode approximation also on the MLP fc1/fc2 (code) or attention only (paper).
    pub ma_on_mlp: bool,
    /// §7.10: the model holds Q^k, lambda^k per task (paper) or one shared set (code).
    pub ma_task_specific: bool,
    /// §7.11
    pub ma_init: MaInit,
    /// §7.12: dropout on the MLP's CP branch (code: nn.Dropout() default 0.5).
    pub cp_mlp_dropout: f64,
    /// §7.13
    pub prompt_mask: PromptMask,
    /// §7.14
    pub prefix: Prefix,
    /// §7.15
    pub prompt_query: PromptQuery,
    /// §7.17: ImageNet-pretrained ResNet-18 trunk. Weights cannot be downloaded here: off.
    pub pretrained: bool,
    /// §7.26
    pub queue_padding: QueuePadding,
    /// §7.28: ResNet-RNN keeps its LSTM state across control steps (code: it does not).
    pub rnn_stateful_eval: bool,
    /// §7.29
    pub instruction_text: InstructionText,
}

/// Lifelong-protocol switches (used by the trainer and the metrics).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LifelongSwitches {
    /// §7.19
    pub er_buffer: ErBuffer,
    pub er_memories: usize,
    /// §7.20
    pub early_stop: EarlyStop,
    /// §7.21
    pub c_kk: CKk,
    /// §7.27: biases, LayerNorm and BatchNorm are never trained under PackNet/TSP.
    pub packnet_freeze_bias_norm: bool,
    /// §7.22: the seeds a full reproduction runs.
    pub seeds: Vec<u64>,
}

impl Switches {
    pub(super) fn validate(&self, path: &Path) -> Result<(), ConfigError> {
        let bad = |field, message: String| Err(ConfigError::Invalid { path: path.to_owned(), field, message });
        if self.ortho_mu < 0.0 {
            return bad("ortho_mu", format!("must be >= 0, got {}", self.ortho_mu));
        }
        if self.ma_rank == 0 {
            return bad("ma_rank", "must be positive".into());
        }
        if !(0.0..1.0).contains(&self.cp_mlp_dropout) {
            return bad("cp_mlp_dropout", format!("must be in [0, 1), got {}", self.cp_mlp_dropout));
        }
        if self.pretrained {
            return bad("pretrained", "ImageNet weights cannot be obtained offline; set pretrained = false".into());
        }
        if self.prefix == Prefix::Pooled && self.prompt_mask == PromptMask::Misaligned {
            // The code's mask reads its 2N columns as one prefix per token (§7.13, §7.14).
            return bad(
                "prefix",
                "`pooled` needs prompt_mask = \"aligned\": the code's misaligned mask assumes one prefix per token"
                    .into(),
            );
        }
        Ok(())
    }
}
