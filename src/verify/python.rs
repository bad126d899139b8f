//! The embedded PyTorch reference (feature `python`): start the interpreter once, make the venv's
//! packages and `reference_py` importable, and move tensors between Rust and torch.
//!
//! Used by live parity (`tests/parity_live.rs`, `speci parity`, src/verify/parity/) and by
//! same-process Rust-vs-PyTorch timing. Two embedding gotchas (research/data_scope.md §5):
//!
//! 1. libpython must be the interpreter the venv was made from: `scripts/cargo.sh` puts its
//!    `LIBDIR` on `LD_LIBRARY_PATH` (otherwise the loader may pick the system's libpython);
//! 2. an embedded interpreter does not read `pyvenv.cfg`, so it does not see the venv's
//!    site-packages: [`bootstrap`] adds them with `site.addsitedir`, then `reference_py`.
//!
//! Tensors cross the boundary as safetensors bytes (`safetensors.torch.save` / `load` on the
//! Python side, [`StateDict::from_safetensors_bytes`] / [`StateDict::to_safetensors_bytes`]
//! here): one copy, exact bits, f32 / i64 / u8 / bool, no numpy crate.

use crate::model::state::{HostTensor, ModelError, StateDict};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyModule};
use std::ffi::CString;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// What can go wrong talking to the reference.
#[derive(Debug, thiserror::Error)]
pub enum PythonError {
    #[error("python reference: {what} not found at {path} ({hint})")]
    Missing { what: &'static str, path: PathBuf, hint: &'static str },
    #[error("python reference: {context}: {message}")]
    Python { context: String, message: String },
    #[error("python reference: {context}: {source}")]
    Transfer { context: String, source: ModelError },
}

impl PythonError {
    /// A Python exception with its traceback, under `context` (the call that raised it).
    pub fn from_py(py: Python<'_>, context: impl Into<String>, err: PyErr) -> Self {
        let trace = err.traceback(py).and_then(|t| t.format().ok()).unwrap_or_default();
        PythonError::Python { context: context.into(), message: format!("{err}\n{trace}") }
    }
}

/// The venv holding torch: `$VENV`, else `./.venv`, else the repository's `.venv`.
pub fn venv_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os("VENV") {
        return PathBuf::from(dir);
    }
    let local = PathBuf::from(".venv");
    if local.exists() {
        return local;
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv")
}

/// The reference package's parent folder: `$SPECI_REFERENCE_PY`, else `./reference_py`, else
/// the repository's `reference_py`.
pub fn reference_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os("SPECI_REFERENCE_PY") {
        return PathBuf::from(dir);
    }
    let local = PathBuf::from("reference_py");
    if local.join("speci_ref").exists() {
        return local;
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join("reference_py")
}

/// Python side of the transfer: detached, contiguous CPU copies (safetensors refuses views
/// and shared storage), and the reverse.
const TRANSFER_PY: &str = r#"
import safetensors.torch as _st

def to_bytes(tensors):
    return _st.save({k: v.detach().cpu().contiguous().clone() for k, v in tensors.items()})

def from_bytes(data):
    return _st.load(data)
"#;

static BOOT: OnceLock<Result<(), String>> = OnceLock::new();
static TRANSFER: OnceLock<Py<PyModule>> = OnceLock::new();

/// Start the interpreter (idempotent, thread-safe) and make `torch`, `safetensors` and
/// `speci_ref` importable. Every other function here calls it first.
pub fn bootstrap() -> Result<(), PythonError> {
    let result = BOOT.get_or_init(|| boot().map_err(|e| e.to_string()));
    result.clone().map_err(|message| PythonError::Python { context: "bootstrap".into(), message })
}

fn boot() -> Result<(), PythonError> {
    let venv = std::fs::canonicalize(venv_dir()).map_err(|_| PythonError::Missing {
        what: "the virtual environment",
        path: venv_dir(),
        hint: "set VENV or run scripts/setup.sh",
    })?;
    let reference = std::fs::canonicalize(reference_dir()).map_err(|_| PythonError::Missing {
        what: "reference_py",
        path: reference_dir(),
        hint: "set SPECI_REFERENCE_PY or run from the repository root",
    })?;
    Python::attach(|py| {
        let sys = py.import("sys").map_err(|e| PythonError::from_py(py, "import sys", e))?;
        let version: (u32, u32) = sys
            .getattr("version_info")
            .and_then(|v| Ok((v.getattr("major")?.extract()?, v.getattr("minor")?.extract()?)))
            .map_err(|e| PythonError::from_py(py, "sys.version_info", e))?;
        let site_packages = venv.join(format!("lib/python{}.{}/site-packages", version.0, version.1));
        if !site_packages.is_dir() {
            return Err(PythonError::Missing {
                what: "the venv's site-packages for the embedded interpreter's version",
                path: site_packages,
                hint: "the venv must be made by the python whose libpython is linked (PYO3_PYTHON)",
            });
        }
        let site = py.import("site").map_err(|e| PythonError::from_py(py, "import site", e))?;
        site.call_method1("addsitedir", (site_packages.to_string_lossy().into_owned(),))
            .map_err(|e| PythonError::from_py(py, "site.addsitedir", e))?;
        let path = sys.getattr("path").map_err(|e| PythonError::from_py(py, "sys.path", e))?;
        path.call_method1("insert", (0, reference.to_string_lossy().into_owned()))
            .map_err(|e| PythonError::from_py(py, "sys.path.insert", e))?;
        let code = CString::new(TRANSFER_PY).expect("no NUL in the transfer module");
        let module = PyModule::from_code(py, &code, c"speci_transfer.py", c"speci_transfer")
            .map_err(|e| PythonError::from_py(py, "transfer module (is safetensors installed in the venv?)", e))?;
        let _ = TRANSFER.set(module.unbind());
        Ok(())
    })
}

/// Run `f` with the interpreter attached, after [`bootstrap`].
pub fn with_python<R>(f: impl for<'py> FnOnce(Python<'py>) -> Result<R, PythonError>) -> Result<R, PythonError> {
    bootstrap()?;
    Python::attach(f)
}

/// Import a module of the venv or of `reference_py` (e.g. `torch`, `speci_ref.live`).
pub fn import<'py>(py: Python<'py>, name: &str) -> Result<Bound<'py, PyModule>, PythonError> {
    bootstrap()?;
    py.import(name).map_err(|e| PythonError::from_py(py, format!("import {name}"), e))
}

/// `torch.set_num_threads(n)`; returns the previous count. Live parity runs torch on one thread
/// (as golden.py does) so its bits do not depend on the machine.
pub fn set_torch_threads(py: Python<'_>, n: usize) -> Result<usize, PythonError> {
    let torch = import(py, "torch")?;
    let call = || -> PyResult<usize> {
        let old = torch.call_method0("get_num_threads")?.extract()?;
        torch.call_method1("set_num_threads", (n,))?;
        Ok(old)
    };
    call().map_err(|e| PythonError::from_py(py, "torch.set_num_threads", e))
}

fn transfer<'py>(py: Python<'py>) -> Result<&'py Bound<'py, PyModule>, PythonError> {
    bootstrap()?;
    Ok(TRANSFER.get().expect("bootstrap sets the transfer module").bind(py))
}

/// A state dict as a Python `dict[str, torch.Tensor]` (fresh CPU tensors, exact values).
pub fn to_torch<'py>(py: Python<'py>, state: &StateDict) -> Result<Bound<'py, PyDict>, PythonError> {
    let bytes = state
        .to_safetensors_bytes()
        .map_err(|source| PythonError::Transfer { context: "encode for torch".into(), source })?;
    let dict = transfer(py)?
        .call_method1("from_bytes", (PyBytes::new(py, &bytes),))
        .map_err(|e| PythonError::from_py(py, "safetensors.torch.load", e))?;
    dict.cast_into::<PyDict>()
        .map_err(|e| PythonError::Python { context: "safetensors.torch.load".into(), message: e.to_string() })
}

/// A Python mapping `str -> torch.Tensor` (any device, with or without grad) as a state dict.
pub fn from_torch(py: Python<'_>, tensors: &Bound<'_, PyAny>) -> Result<StateDict, PythonError> {
    let bytes = transfer(py)?
        .call_method1("to_bytes", (tensors,))
        .map_err(|e| PythonError::from_py(py, "safetensors.torch.save", e))?;
    let bytes = bytes
        .cast::<PyBytes>()
        .map_err(|e| PythonError::Python { context: "safetensors.torch.save".into(), message: e.to_string() })?;
    StateDict::from_safetensors_bytes(bytes.as_bytes(), Path::new("<torch>"))
        .map_err(|source| PythonError::Transfer { context: "decode from torch".into(), source })
}

/// One host tensor as a torch tensor.
pub fn tensor_to_torch<'py>(py: Python<'py>, tensor: &HostTensor) -> Result<Bound<'py, PyAny>, PythonError> {
    let mut state = StateDict::default();
    state.tensors.insert("t".into(), tensor.clone());
    let dict = to_torch(py, &state)?;
    dict.get_item("t").ok().flatten().ok_or_else(|| PythonError::Python {
        context: "tensor_to_torch".into(),
        message: "tensor lost in transfer".into(),
    })
}

/// One torch tensor as a host tensor.
pub fn tensor_from_torch(py: Python<'_>, tensor: &Bound<'_, PyAny>) -> Result<HostTensor, PythonError> {
    let dict = PyDict::new(py);
    dict.set_item("t", tensor).map_err(|e| PythonError::from_py(py, "tensor_from_torch", e))?;
    let mut state = from_torch(py, dict.as_any())?;
    Ok(state.tensors.remove("t").expect("the one tensor comes back"))
}

/// Call `module.function(args, tensors)` where `args` is JSON (passed as a Python object via
/// `json.loads`) and `tensors` a state dict; the function returns `(dict[str, Tensor], dict)`,
/// which comes back as (state dict, JSON). The calling convention of `speci_ref.live`.
pub fn call_json(
    py: Python<'_>,
    module: &str,
    function: &str,
    args: &serde_json::Value,
    tensors: &StateDict,
) -> Result<(StateDict, serde_json::Value), PythonError> {
    let context = format!("{module}.{function}");
    let json = import(py, "json")?;
    let py_args = json.call_method1("loads", (args.to_string(),)).map_err(|e| PythonError::from_py(py, &context, e))?;
    let py_tensors = to_torch(py, tensors)?;
    let result = import(py, module)?
        .call_method1(function, (py_args, py_tensors))
        .map_err(|e| PythonError::from_py(py, &context, e))?;
    let (out_tensors, out_meta): (Bound<'_, PyAny>, Bound<'_, PyAny>) =
        result.extract().map_err(|e| PythonError::from_py(py, format!("{context}: expected (tensors, meta)"), e))?;
    let state = from_torch(py, &out_tensors)?;
    let meta_text: String = json
        .call_method1("dumps", (out_meta,))
        .and_then(|s| s.extract())
        .map_err(|e| PythonError::from_py(py, format!("{context}: meta is not JSON"), e))?;
    let meta = serde_json::from_str(&meta_text)
        .map_err(|e| PythonError::Python { context: format!("{context}: meta"), message: e.to_string() })?;
    Ok((state, meta))
}

/// `torch.__version__` of the embedded reference (recorded in reports).
pub fn torch_version() -> Result<String, PythonError> {
    with_python(|py| {
        import(py, "torch")?
            .getattr("__version__")
            .and_then(|v| v.str())
            .map(|s| s.to_string())
            .map_err(|e| PythonError::from_py(py, "torch.__version__", e))
    })
}
