//! Live cases: the reference builds a case in the embedded interpreter (feature `python`,
//! `reference_py/speci_ref/live.py`) from a JSON description and a seed, Rust compares against it
//! in the same process. [`live_suite`] is the full set `speci parity` runs; [`parse_seeds`] reads
//! its `--seeds` lists.

#[cfg(feature = "python")]
use super::case::Case;
#[cfg(feature = "python")]
use super::{cases, ParityError, Record};
use crate::config::ResolvedConfig;
use crate::model::resnet_rnn::ResnetRnnPolicy;
use crate::model::resnet_t::ResnetTPolicy;
use crate::model::speci::SpeciPolicy;
use crate::model::state::{ModelError, StateDict, VarBuilder};
use crate::model::vit_t::VitTPolicy;
#[cfg(feature = "python")]
use crate::verify::python;

#[cfg(feature = "python")]
static LIVE: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Build the reference case `args` (see `reference_py/speci_ref/live.py`) in the embedded
/// interpreter, handing it `tensors` (e.g. `param.*` Rust initialised), and wrap it as a [`Case`].
#[cfg(feature = "python")]
pub fn live_case(name: &str, args: &serde_json::Value, tensors: &StateDict) -> Result<Case, ParityError> {
    let fail = |message: String| ParityError::Case { case: name.to_owned(), message };
    // One case at a time: the reference seeds torch's global RNG and sets its thread count, and
    // torch releases the GIL inside ops, so two threads building cases would interleave draws.
    let _guard = LIVE.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    let (tensors, meta) = python::with_python(|py| python::call_json(py, "speci_ref.live", "case", args, tensors))
        .map_err(|e| fail(e.to_string()))?;
    let config = match &meta["config"] {
        serde_json::Value::Null => None,
        cfg => Some(serde_json::from_value(cfg.clone()).map_err(|e| fail(format!("reference config: {e}")))?),
    };
    let mut params = meta["args"].clone();
    for field in ["tasks_expanded", "steps", "lr", "prune_fraction", "ewc_lambda", "ewc_gamma"] {
        if !meta[field].is_null() {
            params[field] = meta[field].clone();
        }
    }
    Ok(Case::new(name, tensors, config, params))
}

/// A live whole-policy case whose weights Rust draws (`rust_init_state`) and the reference loads
/// strictly: besides the usual comparisons, the state dict must come back bit for bit.
#[cfg(feature = "python")]
pub fn live_rust_init_case(name: &str, args: &serde_json::Value) -> Result<Case, ParityError> {
    let fail = |message: String| ParityError::Case { case: name.to_owned(), message };
    let cfg_json = python::with_python(|py| {
        let live = python::import(py, "speci_ref.live")?;
        let json = python::import(py, "json")?;
        let to_py = || -> pyo3::PyResult<String> {
            use pyo3::types::PyAnyMethods;
            let py_args = json.call_method1("loads", (args.to_string(),))?;
            let cfg = live.call_method1("config", (py_args,))?.call_method0("to_json")?;
            cfg.extract()
        };
        to_py().map_err(|e| python::PythonError::from_py(py, "speci_ref.live.config", e))
    })
    .map_err(|e| fail(e.to_string()))?;
    let cfg: ResolvedConfig = serde_json::from_str(&cfg_json).map_err(|e| fail(format!("reference config: {e}")))?;
    let seed = args["seed"].as_u64().ok_or_else(|| fail("args.seed: expected an integer".into()))?;
    let state = rust_init_state(&cfg, seed).map_err(|source| ParityError::Model { case: name.to_owned(), source })?;
    let mut sent = StateDict::default();
    for (k, v) in &state.tensors {
        sent.tensors.insert(format!("param.{k}"), v.clone());
    }
    let mut case = live_case(name, args, &sent)?;
    for (key, value) in &sent.tensors {
        if !matches!(value.data, crate::model::state::HostData::F32(_)) {
            continue; // bookkeeping counters: torch keeps its own
        }
        case.check_host(key, value, 0.0)?;
    }
    Ok(case)
}

/// One entry of the full live set `speci parity` runs: a name, the reference args, and whether
/// Rust draws the initial weights.
#[derive(Debug, Clone)]
pub struct LiveSpec {
    pub name: String,
    pub args: serde_json::Value,
    pub rust_init: bool,
}

/// The full live set: every module (both mode-approximation forms and `none`, both prompt masks,
/// top-C with and without ties), SPECI in both variants after 0, 1, 2 expansions, SPECI under the
/// seven Table III ablations and the switch values no preset uses, the three baselines (ResNet-RNN
/// also with its state carried), Rust-initialised SPECI (both variants) and baselines, and 20 AdamW steps of
/// SPECI in both variants (paper also after one expansion), all from `seed`; with `control`, the
/// training cases also run PyTorch's f32 training without oneDNN ([`ControlCheck`]).
pub fn live_suite(seed: u64, control: bool) -> Vec<LiveSpec> {
    use serde_json::json;
    let mut out = Vec::new();
    let mut add = |name: String, args: serde_json::Value, rust_init: bool| out.push(LiveSpec { name, args, rust_init });
    add("temporal".into(), json!({"kind": "temporal", "seed": seed}), false);
    add("resnet_encoder".into(), json!({"kind": "resnet_encoder", "seed": seed, "batch": 3}), false);
    add(
        "spatial_softmax".into(),
        json!({"kind": "spatial_softmax", "seed": seed, "batch": 2, "channels": 6, "height": 4, "width": 5, "num_kp": 3}),
        false,
    );
    for form in ["tucker", "cp", "none"] {
        add(
            format!("self_attention_{form}"),
            json!({"kind": "self_attention", "seed": seed, "batch": 2, "form": form}),
            false,
        );
        for mask in ["aligned", "misaligned"] {
            add(
                format!("prompt_attention_{form}_{mask}"),
                json!({"kind": "prompt_attention", "seed": seed, "batch": 2, "form": form, "mask": mask}),
                false,
            );
        }
        if form != "none" {
            add(
                format!("ff_mode_approx_{form}"),
                json!({"kind": "ff_mode_approx", "seed": seed, "batch": 2, "form": form}),
                false,
            );
            add(format!("delta_w_{form}"), json!({"kind": "delta_w", "seed": seed, "batch": 1, "form": form}), false);
        }
    }
    add("ff_plain".into(), json!({"kind": "ff_plain", "seed": seed, "batch": 2}), false);
    add(
        "gram_schmidt".into(),
        json!({"kind": "gram_schmidt", "seed": seed, "rows": 9, "cols": 6, "start": 3, "end": 6}),
        false,
    );
    for (top_c, ties) in [(3, false), (3, true), (1, false), (9, false)] {
        let tag = if ties { "_ties" } else { "" };
        add(
            format!("select_top_c_{top_c}{tag}"),
            json!({"kind": "select_top_c", "seed": seed, "batch": 2, "tokens": 5, "slots": 7, "dim": 8, "top_c": top_c, "ties": ties}),
            false,
        );
    }
    add("ortho_penalty".into(), json!({"kind": "ortho_penalty", "seed": seed, "rows": 5, "dim": 8}), false);
    add("gmm_head".into(), json!({"kind": "gmm_head", "seed": seed, "batch": 2}), false);
    for variant in ["paper", "official"] {
        for tasks in 0..3 {
            add(
                format!("speci_{variant}_task{tasks}"),
                json!({"kind": "model", "policy": "speci", "variant": variant, "tasks": tasks, "seed": seed, "batch": 2}),
                false,
            );
        }
        add(
            format!("speci_{variant}_rust_init"),
            json!({"kind": "model", "policy": "speci", "variant": variant, "tasks": 0, "seed": seed, "batch": 2}),
            true,
        );
    }
    // Table III: every ablation (the name lists the modules taken out), after one expansion.
    for off in 1u8..8 {
        let (hier, codebook, mode_approx) = (off & 1 == 0, off & 2 == 0, off & 4 == 0);
        let names: Vec<&str> = [(hier, "hier"), (codebook, "codebook"), (mode_approx, "mode_approx")]
            .iter()
            .filter(|(on, _)| !on)
            .map(|(_, n)| *n)
            .collect();
        add(
            format!("speci_paper_without_{}", names.join("_")),
            json!({"kind": "model", "policy": "speci", "variant": "paper", "tasks": 1, "seed": seed, "batch": 2,
            "ablation": {"hier": hier, "codebook": codebook, "mode_approx": mode_approx}}),
            false,
        );
    }
    // The switch values no preset uses.
    for (name, variant, switches) in [
        ("speci_paper_pooled_prefix", "paper", json!({"prefix": "pooled"})),
        ("speci_paper_state_query", "paper", json!({"prompt_query": "state_embedding"})),
        ("speci_paper_growing_queue", "paper", json!({"queue_padding": "grow"})),
        ("speci_official_aligned_mask", "official", json!({"prompt_mask": "aligned"})),
    ] {
        // Two layers per decoder: at the first, the state embedding is the residual stream.
        add(
            name.into(),
            json!({"kind": "model", "policy": "speci", "variant": variant, "tasks": 1, "seed": seed, "batch": 2,
            "size": {"num_layers": 2}, "switches": switches}),
            false,
        );
    }
    add(
        "resnet_rnn_stateful".into(),
        json!({"kind": "model", "policy": "resnet_rnn", "variant": "paper", "seed": seed, "batch": 2,
        "switches": {"rnn_stateful_eval": true}}),
        false,
    );
    for policy in ["resnet_t", "resnet_rnn", "vit_t"] {
        add(
            policy.into(),
            json!({"kind": "model", "policy": policy, "variant": "paper", "seed": seed, "batch": 2}),
            false,
        );
        add(
            format!("{policy}_rust_init"),
            json!({"kind": "model", "policy": policy, "variant": "paper", "seed": seed, "batch": 2}),
            true,
        );
    }
    for (variant, tasks) in [("paper", 0), ("paper", 1), ("official", 0)] {
        add(
            format!("train_{variant}_task{tasks}"),
            json!({"kind": "train", "variant": variant, "tasks": tasks, "seed": seed, "batch": 2, "control": control}),
            false,
        );
    }
    // The official variant's TSP re-initialises the CP tensors from Rust's own draws at each task:
    // its hooks are compared in the paper variant (no re-initialisation there) and by the engine's tests.
    for variant in ["paper", "official"] {
        for algo in ["sequential", "er", "packnet", "tsp", "ewc"] {
            if variant == "official" && algo == "tsp" {
                continue;
            }
            add(
                format!("lifelong_{algo}_{variant}"),
                json!({"kind": "lifelong", "algo": algo, "variant": variant, "seed": seed, "batch": 2}),
                false,
            );
        }
    }
    out
}

/// Build and compare one live case; the records on success.
#[cfg(feature = "python")]
pub fn run_live(spec: &LiveSpec) -> Result<Vec<Record>, ParityError> {
    let mut case = if spec.rust_init {
        live_rust_init_case(&spec.name, &spec.args)?
    } else {
        live_case(&spec.name, &spec.args, &StateDict::default())?
    };
    cases::run(&mut case)?;
    Ok(case.records)
}

/// A policy's initial state dict drawn by Rust from `seed` (SPECI: codebook expanded for task
/// 0), for live cases where the reference loads Rust's weights.
pub fn rust_init_state(cfg: &ResolvedConfig, seed: u64) -> Result<StateDict, ModelError> {
    let device = super::case::device();
    if cfg.policy == "speci" {
        let (policy, table) = SpeciPolicy::init(cfg, seed, &device)?;
        return Ok(table.export(&policy));
    }
    crate::model::state::with_seed(&device, seed, || {
        let vb = VarBuilder::init(seed, &device);
        Ok(match cfg.policy.as_str() {
            "resnet_t" => {
                let p = ResnetTPolicy::new(&vb, cfg)?;
                vb.finish()?.export(&p)
            }
            "resnet_rnn" => {
                let p = ResnetRnnPolicy::new(&vb, cfg);
                vb.finish()?.export(&p)
            }
            "vit_t" => {
                let p = VitTPolicy::new(&vb, cfg)?;
                vb.finish()?.export(&p)
            }
            other => {
                return Err(ModelError::Invalid {
                    what: "config.policy".into(),
                    message: format!("unknown policy `{other}`"),
                })
            }
        })
    })
}

/// `1-20,312315`: seeds and inclusive ranges, comma-separated, each seed once.
pub fn parse_seeds(text: &str) -> Result<Vec<u64>, String> {
    let number = |t: &str| t.trim().parse::<u64>().map_err(|_| format!("`{t}` is not a seed (a non-negative integer)"));
    let mut seeds = Vec::new();
    for part in text.split(',') {
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b) = (number(a)?, number(b)?);
                if a > b || b - a >= 10_000 {
                    return Err(format!("`{part}`: expected a range `low-high` with low <= high, at most 10000 seeds"));
                }
                seeds.extend(a..=b);
            }
            None => seeds.push(number(part)?),
        }
    }
    let mut seen = std::collections::BTreeSet::new();
    if let Some(twice) = seeds.iter().find(|s| !seen.insert(**s)) {
        return Err(format!("seed {twice} is listed twice"));
    }
    Ok(seeds)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `--seeds` lists: single seeds and inclusive ranges; bad parts named.
    #[test]
    fn seed_lists_parse_and_name_what_is_wrong() {
        assert_eq!(parse_seeds("1-3,312315").unwrap(), vec![1, 2, 3, 312315]);
        assert_eq!(parse_seeds("7").unwrap(), vec![7]);
        for (bad, says) in [
            ("3-1", "low <= high"),
            ("a", "`a` is not a seed"),
            ("1,2-4,3", "seed 3 is listed twice"),
            ("0-20000", "at most"),
        ] {
            let e = parse_seeds(bad).unwrap_err();
            assert!(e.contains(says), "{bad}: {e}");
        }
    }
}
