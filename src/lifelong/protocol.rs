//! Training and evaluation protocols (`configs/protocols/<name>.toml`): how much data, how many
//! epochs, the optimiser, augmentation, the rollouts, and the PackNet / EWC settings
//! (reference_spec.md §4-§5). A protocol names the model size it runs; every value the trainer
//! uses comes from here or from the variant's switches, never from constants in the loop.
//!
//! `paper` is the spec's protocol (a GPU or a cluster); `cpu` is what runs every table cell on
//! a 2-core machine; `smoke` is minutes, for CI and `make reproduce`. Each file says why each
//! value was chosen; configs/README.md documents the fields.

use crate::config::ConfigError;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The protocols shipped in `configs/protocols/`.
pub const PROTOCOLS: [&str; 3] = ["paper", "cpu", "smoke"];

/// One protocol file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Protocol {
    /// The protocol's name (the file name without `.toml`).
    pub protocol: String,
    /// The model size preset (`configs/model/<size>.toml`); its `image_size` is the size the
    /// cameras render at, for the demonstrations and the rollouts alike.
    pub size: String,
    pub data: DataProtocol,
    pub train: TrainProtocol,
    pub augmentation: Augmentation,
    pub eval: EvalProtocol,
    pub packnet: PackNetProtocol,
    pub ewc: EwcProtocol,
}

/// The demonstrations (§5.4 "Data": LIBERO has 50 human demonstrations per task).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataProtocol {
    /// Successful scripted-expert demonstrations per task.
    pub demos_per_task: usize,
    /// The first layout seed of the demonstrations; failed expert episodes move on to the next
    /// seed. Evaluation states come from a disjoint range (`eval::eval_seeds`, from
    /// `demos::DEMO_SEED_LIMIT` on).
    pub first_demo_seed: u64,
    /// DART-style recovery data (`speci demo --dart-std`): the perturbation added to the
    /// executed actions while the experts' own actions are recorded; 0 (the default, when the
    /// field is absent) records the executed actions, as LIBERO's demonstrations are.
    #[serde(default)]
    pub dart_std: f64,
}

/// Optimisation (§5.1) and the within-task evaluation grid (§5.2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainProtocol {
    /// Training epochs per task (epoch 0 only evaluates): n_epochs.
    pub epochs: usize,
    /// Evaluate every this many epochs (epochs 0, e, 2e, ..., `epochs`): the metrics' grid.
    pub eval_every: usize,
    /// At most this many windows per epoch (drawn without replacement from the task's windows
    /// in the epoch's order); 0 = every window (the spec).
    pub max_windows_per_epoch: usize,
    /// Windows per batch of the current task.
    pub batch_size: usize,
    /// Replay windows concatenated to each batch under ER (§4.2).
    pub replay_batch_size: usize,
    /// AdamW learning rate at the start of each task's schedule.
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    pub weight_decay: f64,
    /// Global L2 norm the gradients are clipped to.
    pub grad_clip_norm: f64,
    /// CosineAnnealingLR's eta_min; T_max is `epochs`, stepped once per epoch.
    pub eta_min: f64,
    /// Stop a task's training by the variant's early-stopping rule (§5.3, §7.20).
    pub early_stopping: bool,
}

/// Training-time image augmentation (§1.3): one colour-jitter draw and one translation per
/// sample, shared by both cameras and all T frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Augmentation {
    pub enabled: bool,
    /// Probability that a sample gets a colour jitter (1 - epsilon; the spec's 0.9).
    pub jitter_probability: f64,
    /// Brightness, contrast and saturation factors are drawn from U[1 - x, 1 + x].
    pub brightness: f64,
    pub contrast: f64,
    pub saturation: f64,
    /// Hue shift drawn from U[-x, x] (fraction of the colour circle).
    pub hue: f64,
    /// Replicate padding on every side before a random crop back to the image size: the image
    /// moves by up to this many pixels (the spec's 4 at 128 px).
    pub translate_px: usize,
}

/// Closed-loop evaluation (§5.4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalProtocol {
    /// Episodes per task and evaluation (n_eval).
    pub episodes: usize,
    /// Control steps before an episode counts as failed.
    pub max_steps: usize,
    /// Zero-action steps after reset, before the policy acts ("physics settle").
    pub settle_steps: usize,
    /// Environments stepped in lockstep, one batched policy call per control step.
    pub envs: usize,
    /// How an action is drawn from the GMM head (absent = `sampled`).
    #[serde(default)]
    pub actions: EvalActions,
}

/// How closed-loop evaluation turns the GMM head's output into an action.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EvalActions {
    /// A sample from the mixture, as the reference evaluates (`low_eval_noise` false, §5.4).
    #[default]
    Sampled,
    /// The mean of the most likely mode: a diagnostic (reports/learnability.md §8), not the
    /// paper's protocol.
    ModeMean,
}

/// PackNet and TaskSpecificParameter (§4.3, §4.4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PackNetProtocol {
    /// Fraction of a task's free weights pruned at its end.
    pub prune_fraction: f64,
    /// Fine-tuning epochs after pruning (epochs 0..=N all train).
    pub post_prune_epochs: usize,
    pub post_eval_every: usize,
    /// Early-stop threshold of the post-prune phase: PackNet 0.90, TSP 0.95 in the code.
    pub packnet_post_threshold: f64,
    pub tsp_post_threshold: f64,
}

/// EWC (§4.5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EwcProtocol {
    /// Penalty weight lambda.
    pub lambda: f64,
    /// Fisher decay gamma: F <- gamma F + F_new.
    pub gamma: f64,
}

impl Protocol {
    /// `configs_dir/protocols/<name>.toml`, validated.
    pub fn load(configs_dir: &Path, name: &str) -> Result<Self, ConfigError> {
        if !PROTOCOLS.contains(&name) {
            return Err(ConfigError::Unknown { kind: "protocol", name: name.into(), expected: PROTOCOLS.join(", ") });
        }
        Self::from_file(&Self::path(configs_dir, name))
    }

    pub fn path(configs_dir: &Path, name: &str) -> PathBuf {
        configs_dir.join("protocols").join(format!("{name}.toml"))
    }

    /// A protocol file anywhere (user protocols), validated.
    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io { path: path.to_owned(), source })?;
        let p: Protocol =
            toml::from_str(&text).map_err(|e| ConfigError::Parse { path: path.to_owned(), message: e.to_string() })?;
        p.validate(path)?;
        Ok(p)
    }

    fn validate(&self, path: &Path) -> Result<(), ConfigError> {
        let bad =
            |field: &'static str, message: String| Err(ConfigError::Invalid { path: path.to_owned(), field, message });
        let t = &self.train;
        if self.data.demos_per_task == 0 {
            return bad("data.demos_per_task", "must be at least 1".into());
        }
        if !(self.data.dart_std.is_finite() && (0.0..=1.0).contains(&self.data.dart_std)) {
            return bad("data.dart_std", format!("must be in [0, 1] (action units), got {}", self.data.dart_std));
        }
        if t.epochs == 0 || t.eval_every == 0 || !t.epochs.is_multiple_of(t.eval_every) {
            return bad(
                "train.eval_every",
                format!("epochs ({}) must be a positive multiple of eval_every ({})", t.epochs, t.eval_every),
            );
        }
        if t.batch_size == 0 {
            return bad("train.batch_size", "must be at least 1".into());
        }
        if t.lr <= 0.0 || !t.lr.is_finite() || !(0.0..=t.lr).contains(&t.eta_min) {
            return bad(
                "train.lr",
                format!("lr must be positive and eta_min in [0, lr]; got lr {}, eta_min {}", t.lr, t.eta_min),
            );
        }
        if !(0.0..1.0).contains(&t.beta1) || !(0.0..1.0).contains(&t.beta2) || t.eps <= 0.0 || t.weight_decay < 0.0 {
            return bad("train.beta1", "betas must be in [0, 1), eps positive, weight_decay >= 0".into());
        }
        if !(t.grad_clip_norm > 0.0) {
            return bad("train.grad_clip_norm", format!("must be positive, got {}", t.grad_clip_norm));
        }
        let a = &self.augmentation;
        if !(0.0..=1.0).contains(&a.jitter_probability)
            || [a.brightness, a.contrast, a.saturation].iter().any(|x| !(0.0..1.0).contains(x))
            || !(0.0..=0.5).contains(&a.hue)
        {
            return bad(
                "augmentation",
                "jitter_probability in [0, 1], brightness/contrast/saturation in [0, 1), hue in [0, 0.5]".into(),
            );
        }
        let e = &self.eval;
        if e.episodes == 0 || e.max_steps == 0 || e.envs == 0 {
            return bad("eval.episodes", "episodes, max_steps and envs must be positive".into());
        }
        let p = &self.packnet;
        if !(0.0..1.0).contains(&p.prune_fraction)
            || p.post_eval_every == 0
            || !p.post_prune_epochs.is_multiple_of(p.post_eval_every)
        {
            return bad(
                "packnet.prune_fraction",
                "prune_fraction in [0, 1); post_prune_epochs a multiple of post_eval_every (> 0)".into(),
            );
        }
        if self.ewc.lambda < 0.0 || !(0.0..=1.0).contains(&self.ewc.gamma) {
            return bad("ewc.lambda", "lambda >= 0 and gamma in [0, 1]".into());
        }
        Ok(())
    }

    /// The evaluation epochs of a task: 0, e, 2e, ..., epochs (11 points in the paper).
    pub fn eval_grid(&self) -> Vec<usize> {
        (0..=self.train.epochs).step_by(self.train.eval_every).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_protocols_load_and_keep_the_papers_grid() {
        let dir = crate::config::default_configs_dir();
        for name in PROTOCOLS {
            let p = Protocol::load(&dir, name).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!(p.protocol, name);
            if name != "smoke" {
                assert_eq!(p.eval_grid().len(), 11, "{name}: the metrics' 11-point grid");
            }
        }
        let paper = Protocol::load(&dir, "paper").unwrap();
        assert_eq!(
            (paper.data.demos_per_task, paper.train.epochs, paper.train.eval_every, paper.eval.episodes),
            (50, 50, 5, 20)
        );
        assert_eq!(
            (paper.train.lr, paper.train.weight_decay, paper.train.grad_clip_norm, paper.eval.max_steps),
            (1e-4, 1e-4, 100.0, 600)
        );
    }

    #[test]
    fn bad_protocols_name_the_field() {
        let dir = tempfile::tempdir().unwrap();
        let good = std::fs::read_to_string(Protocol::path(&crate::config::default_configs_dir(), "smoke")).unwrap();
        for (from, to, field) in [
            ("eval_every = ", "eval_every = 0 #", "train.eval_every"),
            ("batch_size = ", "batch_size = 0 #", "train.batch_size"),
            ("episodes = ", "episodes = 0 #", "eval.episodes"),
        ] {
            let path = dir.path().join("p.toml");
            std::fs::write(&path, good.replacen(from, to, 1)).unwrap();
            let err = Protocol::from_file(&path).unwrap_err().to_string();
            assert!(err.contains(field), "{err}");
        }
        let path = dir.path().join("q.toml");
        std::fs::write(&path, format!("{good}\nbogus = 1\n")).unwrap();
        assert!(Protocol::from_file(&path).unwrap_err().to_string().contains("bogus"));
        assert!(Protocol::load(&crate::config::default_configs_dir(), "gpu")
            .unwrap_err()
            .to_string()
            .contains("paper, cpu, smoke"));
    }
}
