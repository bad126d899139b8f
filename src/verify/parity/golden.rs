//! The golden cases: tensors the reference stored in `golden/` (`reference_py/speci_ref/golden.py`,
//! one safetensors file per case and `manifest.json` with each case's config and fields), compared
//! by `cargo test` (tests/golden_*.rs) and `speci parity --golden`.

use super::case::Case;
use super::{cases, ParityError, Record};
use crate::model::state::StateDict;
use burn::tensor::Device;
use std::path::Path;

impl Case {
    /// A golden case `golden/<name>.safetensors` with its manifest entry (config and extras);
    /// `kind` and the kind's fields are derived from the case name (see [`golden_params`]).
    pub fn open_golden(dir: &Path, name: &str) -> Result<Case, ParityError> {
        let fail = |message: String| ParityError::Case { case: name.to_owned(), message };
        let tensors = StateDict::load(&dir.join(format!("{name}.safetensors")))
            .map_err(|source| ParityError::Model { case: name.to_owned(), source })?;
        let manifest_path = dir.join("manifest.json");
        let text =
            std::fs::read_to_string(&manifest_path).map_err(|e| fail(format!("{}: {e}", manifest_path.display())))?;
        let manifest: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| fail(format!("{}: not JSON: {e}", manifest_path.display())))?;
        let entry = &manifest["cases"][name];
        if entry.is_null() {
            return Err(fail(format!("{}: no entry `cases.{name}`", manifest_path.display())));
        }
        let config = match &entry["config"] {
            serde_json::Value::Null => None,
            cfg => Some(
                serde_json::from_value(cfg.clone())
                    .map_err(|e| fail(format!("{}: cases.{name}.config: {e}", manifest_path.display())))?,
            ),
        };
        let mut params = golden_params(name);
        for field in [
            "tasks_expanded",
            "steps",
            "lr",
            "top_c",
            "start",
            "end",
            "init_case",
            "algo",
            "prune_fraction",
            "ewc_lambda",
            "ewc_gamma",
        ] {
            if !entry[field].is_null() {
                params[field] = entry[field].clone();
            }
        }
        let mut case = Case::new(name, tensors, config, params);
        if let Some(init) = case.params["init_case"].as_str().map(str::to_owned) {
            // Training cases start from the state dict stored in their model case.
            let init_tensors = StateDict::load(&dir.join(format!("{init}.safetensors")))
                .map_err(|source| ParityError::Model { case: name.to_owned(), source })?;
            for (key, value) in init_tensors.tensors.into_iter().filter(|(k, _)| k.starts_with("param.")) {
                case.tensors.tensors.insert(key, value);
            }
        }
        Ok(case)
    }
}

/// `kind` and fixed fields of a golden case, from its name (golden.py's case list).
pub fn golden_params(name: &str) -> serde_json::Value {
    use serde_json::json;
    let form = |rest: &str| rest.split('_').next().unwrap_or_default().to_owned();
    if let Some(rest) = name.strip_prefix("self_attention_") {
        json!({"kind": "self_attention", "form": rest})
    } else if let Some(rest) = name.strip_prefix("prompt_attention_") {
        json!({"kind": "prompt_attention", "form": form(rest), "mask": rest.rsplit('_').next().unwrap_or_default()})
    } else if let Some(rest) = name.strip_prefix("ff_mode_approx_") {
        json!({"kind": "ff_mode_approx", "form": rest})
    } else if let Some(rest) = name.strip_prefix("delta_w_") {
        json!({"kind": "delta_w", "form": rest})
    } else if name == "spatial_softmax" {
        json!({"kind": "spatial_softmax", "channels": 6, "height": 4, "width": 5, "num_kp": 3})
    } else if name.starts_with("train_") {
        json!({"kind": "train"})
    } else if name.starts_with("lifelong_") {
        json!({"kind": "lifelong"})
    } else if name.starts_with("speci_") || ["resnet_t", "resnet_rnn", "vit_t"].contains(&name) {
        json!({"kind": "model", "tasks_expanded": 0})
    } else {
        json!({"kind": name})
    }
}

/// The checkout's golden/, unless `SPECI_GOLDEN` names another (like the configs' `SPECI_CONFIGS`).
pub fn default_golden_dir() -> std::path::PathBuf {
    std::env::var_os("SPECI_GOLDEN")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("golden"))
}

/// Names of the golden cases (`manifest.json`'s `cases`), sorted.
pub fn golden_case_names(dir: &Path) -> Result<Vec<String>, ParityError> {
    let path = dir.join("manifest.json");
    let fail = |message: String| ParityError::Case {
        case: "manifest".into(),
        message: format!("{}: {message}", path.display()),
    };
    let text = std::fs::read_to_string(&path).map_err(|e| fail(e.to_string()))?;
    let manifest: serde_json::Value = serde_json::from_str(&text).map_err(|e| fail(format!("not JSON: {e}")))?;
    let cases = manifest["cases"].as_object().ok_or_else(|| fail("no `cases` object".into()))?;
    Ok(cases.keys().cloned().collect())
}

/// Golden case `name` of `dir`, run on `device`: its records.
pub fn run_golden(dir: &Path, name: &str, device: &Device) -> Result<Vec<Record>, ParityError> {
    let mut case = Case::open_golden(dir, name)?.on_device(device);
    cases::run(&mut case)?;
    Ok(case.records)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::verify::parity::report::golden_report;

    /// `speci parity --golden` walks the manifest: every case is listed, and a case run on a
    /// named device compares every stored tensor within tolerance.
    #[test]
    fn golden_cases_are_listed_and_run_on_a_named_device() {
        let names = golden_case_names(&default_golden_dir()).unwrap();
        assert!(names.len() >= 30 && names.iter().any(|n| n == "gmm_head"), "{names:?}");
        let device = crate::model::device::parse("flex").unwrap();
        let records = run_golden(&default_golden_dir(), "gmm_head", &device).unwrap();
        assert!(
            !records.is_empty() && records.iter().all(|r| r.pass),
            "{:?}",
            records.iter().filter(|r| !r.pass).map(|r| &r.name).collect::<Vec<_>>()
        );
        let report = golden_report("speci parity --golden", "flex", &records, 3);
        assert!(report.contains("device `flex`") && report.contains("0 out of tolerance"), "{report}");
        let missing = golden_case_names(Path::new("/nonexistent")).unwrap_err().to_string();
        assert!(missing.contains("manifest.json"), "{missing}");
    }
}
