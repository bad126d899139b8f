//! The verification layer: everything that checks the model and the simulator against a
//! reference or measures them, and nothing the policies or the benchmark need to run.
//!
//! * [`parity`]: the Rust model against the PyTorch reference, on the stored golden cases and on
//!   live cases built in the embedded interpreter (`speci parity`, tests/golden_*.rs,
//!   tests/parity_live.rs);
//! * [`model_bench`]: `speci bench model`, the Rust SPECI against PyTorch in one process;
//! * [`sim_bench`]: `speci bench sim`, control steps per second of every physics backend;
//! * [`python`] (feature `python`): the embedded interpreter and the tensor transfer both the
//!   live cases and the model benchmark use.
//!
//! It sits above `model` and `sim` (docs/architecture.md): they never call it.

pub mod model_bench;
pub mod parity;
#[cfg(feature = "python")]
pub mod python;
pub mod sim_bench;
