//! Parity of the Rust model with the PyTorch reference: one comparison engine for the golden
//! files (`golden/`, tests/golden_*.rs), live cases built through pyo3 (tests/parity_live.rs)
//! and the `speci parity` reports.
//!
//! * here: the tolerances, the [`Record`] of one compared tensor and its arbitration against the
//!   exact (float64) trajectory ([`ExactCheck`], [`ControlCheck`]), and the error measures;
//! * [`case`]: a reference case's tensors and the comparisons made so far ([`case::Case`]);
//! * [`cases`]: the Rust side of every case kind, module by module and policy by policy
//!   ([`cases::run`]);
//! * [`lifelong`]: the lifelong engine's algorithm hooks across a task boundary ([`lifelong::lifelong`]);
//! * [`golden`]: the stored cases of `golden/` (written by `reference_py/speci_ref/golden.py`);
//! * [`live`]: the cases the reference builds in the embedded interpreter (feature `python`) and
//!   the full live set `speci parity` runs;
//! * [`report`]: the per-case and per-layer tables and the Markdown reports;
//! * [`run`]: whole sets as `speci parity` runs them (every golden case, the live set at one seed
//!   or many).
//!
//! A case's tensors are named as `reference_py/speci_ref/golden.py` writes them: `input.<name>`,
//! `param.<state-dict key>`, `output.<name>`, `input.cotangent.<output>`, `grad.input.<name>`,
//! `grad.param.<key>`. [`cases::run`] builds the Rust module from the case's parameters, feeds it
//! the same inputs, and records one [`Record`] per compared tensor. Module cases differentiate
//! loss = sum_k sum(output_k * cotangent_k); whole policies their training loss (GMM NLL + prompt
//! loss); training cases replay 20 AdamW steps.
//!
//! Tolerances (architecture.md "Parity contract"), the same for every layer and never loosened
//! per case:
//! * forward outputs and BatchNorm statistics: max |rust - torch| <= [`FORWARD_TOL`] x max(1, max |torch|);
//! * gradients (and parameters after training): the same with [`GRAD_TOL`];
//! * training loss and gradient norm: <= [`TRAIN_REL_TOL`] relative, every step;
//! * masks: exact.

pub mod case;
pub mod cases;
pub mod golden;
pub mod lifelong;
pub mod live;
pub mod report;
pub mod run;

use crate::model::state::ModelError;

/// Forward outputs: max-abs error bound at unit scale.
pub const FORWARD_TOL: f64 = 1e-5;
/// Gradients: max-abs error bound at unit scale.
pub const GRAD_TOL: f64 = 1e-4;
/// Training: loss and pre-clipping gradient norm, relative, per step.
pub const TRAIN_REL_TOL: f64 = 1e-4;

/// One compared tensor (or, for training, one per-step series).
#[derive(Debug, Clone, serde::Serialize)]
pub struct Record {
    pub case: String,
    /// The tensor's key in the case (`output.hook.encoders.0`, `grad.param.CP_U.weight`, ...).
    pub name: String,
    pub max_abs: f64,
    /// max |rust - torch| / max |torch| (scale-relative; per step for training series).
    pub max_rel: f64,
    /// The stated tolerance (unit-scale for tensors, relative for training series).
    pub tolerance: f64,
    /// The absolute bound applied: tolerance x max(1, max |torch|) (training: = tolerance).
    pub bound: f64,
    pub pass: bool,
    /// Training records: the distances to the reference's float64 run of the same steps.
    pub exact: Option<ExactCheck>,
}

/// A training record against the exact trajectory (the reference's float64 run, `exact.*`), in
/// the record's own measure: relative per step for the loss and gradient-norm series, max abs
/// for trained parameters. It passes a record the direct comparison fails when Rust is within
/// the tolerance of the exact values, or no further from them than PyTorch's own f32 run.
/// "Further" compares the two runs' errors in that measure, a max over steps or elements, as
/// the tolerance does: it is the accuracy of each run; element by element, two correct f32 runs
/// that part at a kink are off at different elements.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct ExactCheck {
    /// Rust's f32 run against the exact trajectory.
    pub rust: f64,
    /// PyTorch's f32 run (the case's `output.*`) against the exact trajectory.
    pub reference: f64,
    /// The bound in the same measure: the tolerance (series) or tolerance x max(1, max |exact|).
    pub bound: f64,
    /// PyTorch's f32 run without oneDNN (`control.*`, live cases asked for it), held to Rust's rule.
    pub control: Option<ControlCheck>,
}

/// The control of a training record: PyTorch's own f32 training with its native convolutions
/// (another summation order) judged by the rule Rust is judged by, so `speci parity --seeds`
/// can say how often the comparison would fail PyTorch against itself.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct ControlCheck {
    /// Against PyTorch's f32 run, in the direct comparison's measure.
    pub direct: f64,
    /// Against the float64 run.
    pub exact: f64,
    pub pass: bool,
}

impl ExactCheck {
    /// Rust is within the bound of the exact values, or at least as close to them as PyTorch.
    pub fn pass(&self) -> bool {
        self.rust <= self.bound.max(self.reference)
    }
}

impl Record {
    fn is_series(&self) -> bool {
        self.name == "output.losses" || self.name == "output.grad_norms"
    }

    /// The direct comparison's error over its bound (<= 1: within tolerance of PyTorch).
    fn direct_ratio(&self) -> f64 {
        if self.is_series() {
            ratio(self.max_rel, self.tolerance)
        } else {
            ratio(self.max_abs, self.bound)
        }
    }

    /// Passed through the exact trajectory, not the direct comparison.
    pub fn decided_by_exact(&self) -> bool {
        self.pass && self.exact.is_some() && self.direct_ratio() > 1.0
    }

    /// The error over what it was allowed, in the measure that decided `pass` (<= 1: pass).
    pub fn margin(&self) -> f64 {
        match self.exact {
            Some(e) if self.direct_ratio() > 1.0 => ratio(e.rust, e.bound.max(e.reference)),
            _ => self.direct_ratio(),
        }
    }
}

fn ratio(err: f64, bound: f64) -> f64 {
    if bound > 0.0 {
        err / bound
    } else if err > 0.0 {
        f64::INFINITY
    } else {
        0.0
    }
}

/// A case that cannot be compared at all (as opposed to one that compares and fails).
#[derive(Debug, thiserror::Error)]
pub enum ParityError {
    #[error("parity case `{case}`: {message}")]
    Case { case: String, message: String },
    #[error("parity case `{case}`: {source}")]
    Model { case: String, source: ModelError },
    #[error("at seed {seed}: {source}")]
    AtSeed { seed: u64, source: Box<ParityError> },
}

/// (max |got - want|, max |got - want| / |want|) over the steps of a series.
pub fn series_error(got: &[f64], want: &[f64]) -> (f64, f64) {
    got.iter().zip(want).fold((0.0f64, 0.0f64), |(abs, rel), (&g, &w)| {
        let e = distance(g, w);
        (abs.max(e), rel.max(e / w.abs().max(1e-12)))
    })
}

/// |x - y|; a NaN against a number (or infinities apart) is infinitely far, so that it fails
/// every bound (`f64::max` would drop a NaN error), and equal values, NaN with NaN included, are 0.
pub fn distance(x: f64, y: f64) -> f64 {
    if x == y || (x.is_nan() && y.is_nan()) {
        return 0.0;
    }
    let d = (x - y).abs();
    if d.is_nan() {
        f64::INFINITY
    } else {
        d
    }
}

/// (max |a - b|, max |b|), [`distance`] per element.
pub fn max_abs_diff(a: &[f32], b: &[f32]) -> (f64, f64) {
    let err = a.iter().zip(b).map(|(x, y)| distance(*x as f64, *y as f64)).fold(0.0, f64::max);
    let scale = b.iter().map(|y| (*y as f64).abs()).fold(0.0, f64::max);
    (err, scale)
}
