//! Golden cases (`golden/<case>.safetensors`, written by `reference_py/speci_ref/golden.py`) for
//! the integration tests. The comparison itself lives in the library (src/verify/parity/), shared
//! with the live pyo3 tests and `speci parity`; this module opens cases, runs them and fails the
//! test on any tensor out of tolerance.
#![allow(dead_code)]

use burn::tensor::Tensor;
use speci::model::state::IntoAny;
use speci::verify::parity::case::Case as ParityCase;
use speci::verify::parity::cases;
use std::ops::{Deref, DerefMut};
use std::path::PathBuf;

pub fn golden_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("golden")
}

#[allow(unused_imports)]
pub use speci::verify::parity::{FORWARD_TOL, GRAD_TOL};

/// A golden case with panicking accessors (tests want a failure, not a `Result`).
pub struct Case {
    pub inner: ParityCase,
    /// (key, max abs error, bound) of every comparison so far, updated by the checks below.
    pub lines: Vec<(String, f64, f64)>,
}

impl Deref for Case {
    type Target = ParityCase;
    fn deref(&self) -> &ParityCase {
        &self.inner
    }
}

impl DerefMut for Case {
    fn deref_mut(&mut self) -> &mut ParityCase {
        &mut self.inner
    }
}

impl Case {
    pub fn open(name: &str) -> Case {
        let inner = ParityCase::open_golden(&golden_dir(), name).unwrap_or_else(|e| panic!("{e}"));
        Case { inner, lines: Vec::new() }
    }

    /// Refresh `lines` from the engine's records and fail on any tensor out of tolerance.
    fn settle(&mut self) {
        self.lines = self.inner.records.iter().map(|r| (r.name.clone(), r.max_abs, r.bound)).collect();
        let failures: Vec<String> = self
            .inner
            .failures()
            .iter()
            .map(|r| format!("`{}` max abs {:.3e} > {:.3e} (tol {:e})", r.name, r.max_abs, r.bound, r.tolerance))
            .collect();
        assert!(failures.is_empty(), "golden {}: {failures:?}", self.inner.name);
    }

    /// Compare `actual` with the stored tensor `key` (bound tol x max(1, max |expected|)); the error.
    pub fn check<const D: usize>(&mut self, key: &str, actual: Tensor<D>, tol: f64) -> f64 {
        self.inner.check(key, actual, tol).unwrap_or_else(|e| panic!("{e}"));
        self.settle();
        self.lines.last().map(|l| l.1).unwrap_or_default()
    }

    /// The case's three eval-mode control steps against `output.act.<t>.*`.
    pub fn check_act_steps(
        &mut self,
        step: impl FnMut(&speci::model::layers::perception::Observation, Tensor<2>) -> speci::model::layers::GmmParams<2, 3>,
    ) {
        self.inner.check_act_steps(step).unwrap_or_else(|e| panic!("{e}"));
        self.settle();
    }

    /// `input.<name>` as a gradient-tracking leaf.
    pub fn input<const D: usize>(&mut self, name: &str) -> Tensor<D>
    where
        Tensor<D>: IntoAny,
    {
        self.inner.input::<D>(name).unwrap_or_else(|e| panic!("{e}"))
    }

    /// Any stored tensor as a constant.
    pub fn constant<const D: usize>(&self, key: &str) -> Tensor<D> {
        self.inner.constant::<D>(key).unwrap_or_else(|e| panic!("{e}"))
    }

    /// The training window of a whole-model case (images u8 / 255, proprio tracking gradients).
    pub fn observation(&mut self) -> speci::model::layers::perception::Observation {
        self.inner.observation().unwrap_or_else(|e| panic!("{e}"))
    }
}

/// Run golden case `name` through the library's comparison (every output and gradient of the
/// case, nothing left uncompared), print the per-tensor table (`-- --nocapture`) and fail on
/// any tensor out of tolerance.
pub fn check_golden(name: &str) -> Case {
    let mut case = Case::open(name);
    cases::run(&mut case.inner).unwrap_or_else(|e| panic!("{e}"));
    let (mut fwd, mut grad) = (0.0f64, 0.0f64);
    for r in &case.records {
        println!("{:<28} {:<60} {:>10.3e} <= {:.1e}", r.case, r.name, r.max_abs, r.bound);
        if r.name.starts_with("grad.") {
            grad = grad.max(r.max_abs)
        } else {
            fwd = fwd.max(r.max_abs)
        }
    }
    println!("SUMMARY {:<28} forward {:.3e} grad {:.3e}", name, fwd, grad);
    case.settle();
    case
}

/// The resolved config the case was generated with (manifest.json).
pub fn case_config(name: &str) -> speci::config::ResolvedConfig {
    Case::open(name).config.clone().unwrap_or_else(|| panic!("golden {name}: no config"))
}

/// An integer field of a case's manifest entry (e.g. `start`, `top_c`, `steps`).
pub fn case_field(name: &str, field: &str) -> usize {
    Case::open(name).param_usize(field).unwrap_or_else(|e| panic!("{e}"))
}
