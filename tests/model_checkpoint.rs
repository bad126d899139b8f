//! Checkpoints in both directions (issue 5, item 1): state dicts written by `reference_py` load
//! in Rust and give the reference's outputs; state dicts saved by Rust load in PyTorch with
//! `strict=True` and give Rust's outputs; the `official` variant takes a state dict with exactly the
//! authors' keys and shapes (`reference_py/tests/data/authors_speci_state_dict.json`, dumped from
//! their `BCHierarchicalTransformerCPPromptPolicy` at paper size, CLIP width 512) and gives it back
//! unchanged; a checkpoint of the other variant is named and not loaded; every missing, extra and
//! mis-shaped tensor is listed with its expected and found shape, and a second name of a shared
//! tensor that carries other values is refused.

mod golden_support;

use burn::tensor::{Device, Tensor};
use golden_support::{case_config, Case, FORWARD_TOL};
use speci::config::{Ablation, ResolvedConfig};
use speci::model::layers::perception::Observation;
use speci::model::speci::{checkpoint_variant, LatentQueue, SpeciPolicy};
use speci::model::state::{to_vec_f32, HostData, HostTensor, StateDict};
use speci::model::ModelError;
use std::path::PathBuf;

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The reference's state dict of a golden case as training left it: `param.*` with BatchNorm's
/// running statistics replaced by the ones the case's training forward produced (`output.bn_after.*`).
fn reference_state_after_forward(case: &Case) -> StateDict {
    let mut state = case.tensors.strip_prefix("param.");
    for (name, t) in case.tensors.strip_prefix("output.bn_after.").tensors {
        assert!(state.tensors.insert(name.clone(), t).is_some(), "{}: `{name}` is not a parameter", case.name);
    }
    state
}

#[test]
fn reference_checkpoints_load_and_give_the_reference_eval_outputs() {
    for variant in ["paper", "official"] {
        for tasks in 0..3 {
            let name = format!("speci_{variant}_task{tasks}");
            let mut case = Case::open(&name);
            let cfg = case_config(&name);
            let state = reference_state_after_forward(&case);
            assert_eq!(checkpoint_variant(&state), Some(variant));
            let (policy, _) =
                SpeciPolicy::load(state, &cfg, tasks, &case.device).unwrap_or_else(|e| panic!("{name}: {e}"));
            let mut queue = LatentQueue::new(cfg.size.seq_len, cfg.switches.queue_padding);
            case.check_act_steps(|obs, emb| policy.step(&mut queue, obs, emb));
            let worst = case.lines.iter().map(|l| l.1).fold(0.0, f64::max);
            println!("{name}: loaded from the reference's state dict, 3 eval steps, max err {worst:.3e} <= {FORWARD_TOL:.0e}");
        }
    }
}

fn host<const D: usize>(t: &Tensor<D>) -> HostTensor {
    HostTensor::f32(t.dims().to_vec(), to_vec_f32(t))
}

fn venv_python() -> PathBuf {
    std::env::var_os("VENV").map(PathBuf::from).unwrap_or_else(|| repo().join(".venv")).join("bin").join("python")
}

/// One Rust checkpoint for PyTorch: its config, the state dict, one eval forward's inputs and outputs.
struct RustCheckpoint {
    config: PathBuf,
    state: PathBuf,
    io: PathBuf,
    tasks: usize,
}

/// `python -m speci_ref.checkpoint`: PyTorch loads each checkpoint strictly and re-runs its forward.
fn pytorch_check(checkpoints: &[RustCheckpoint]) -> String {
    let mut cmd = std::process::Command::new(venv_python());
    cmd.args(["-m", "speci_ref.checkpoint", "--tol", &FORWARD_TOL.to_string()])
        .current_dir(repo().join("reference_py"));
    for c in checkpoints {
        cmd.arg("--case").arg(&c.config).arg(&c.state).arg(&c.io).arg(c.tasks.to_string());
    }
    let out = cmd.output().unwrap_or_else(|e| panic!("{}: {e} (run `make setup`)", venv_python().display()));
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "PyTorch check failed ({}):\n{stdout}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

#[test]
fn rust_checkpoints_load_in_pytorch_and_give_the_same_outputs() {
    let dir = tempfile::tempdir().unwrap();
    let mut checkpoints = Vec::new();
    for variant in ["paper", "official"] {
        let name = format!("speci_{variant}_task1");
        let mut case = Case::open(&name);
        let cfg = case_config(&name);
        let (policy, table) = SpeciPolicy::load(case.tensors.strip_prefix("param."), &cfg, 1, &case.device).unwrap();
        // One AdamW step in Rust, so the checkpoint holds Rust's own parameters and statistics.
        let obs = case.observation();
        let emb = case.constant::<2>("input.task_emb");
        let out = policy.forward(&obs, emb.clone(), true);
        let (loss, _) = policy.loss(&out, case.constant::<3>("input.actions"));
        let membership = speci::model::train::Membership::for_codebook(&table, cfg.switches.optimize_prompts, 0);
        let mut opt = speci::model::train::AdamW::new(Default::default(), membership);
        let (trained, _) = opt.step(policy, &loss.backward());

        let path = |ext: &str| dir.path().join(format!("{variant}.{ext}"));
        let c =
            RustCheckpoint { config: path("json"), state: path("safetensors"), io: path("io.safetensors"), tasks: 1 };
        std::fs::write(&c.config, cfg.to_json()).unwrap();
        table.export(&trained).save(&c.state).unwrap();
        let head = trained.forward(&obs, emb.clone(), false).head;
        let io = StateDict {
            tensors: [
                ("input.agentview_rgb", host(&obs.agentview)),
                ("input.eye_in_hand_rgb", host(&obs.eye_in_hand)),
                ("input.joint_states", host(&obs.joint_states)),
                ("input.gripper_states", host(&obs.gripper_states)),
                ("input.task_emb", host(&emb)),
                ("output.means", host(&head.means)),
                ("output.stds", host(&head.stds)),
                ("output.logits", host(&head.logits)),
            ]
            .into_iter()
            .map(|(k, v)| (k.to_owned(), v))
            .collect(),
        };
        io.save(&c.io).unwrap();
        checkpoints.push(c);
    }
    let errors = pytorch_check(&checkpoints);
    println!("Rust checkpoints in PyTorch (strict load), |torch - rust|:\n{}", errors.trim());
}

/// A state dict with exactly the authors' keys and shapes, deterministic pseudo-random values
/// (variances positive, `num_batches_tracked` an i64 scalar as torch writes it).
fn authors_state() -> StateDict {
    let path = repo().join("reference_py/tests/data/authors_speci_state_dict.json");
    let shapes: std::collections::BTreeMap<String, Vec<usize>> =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap())
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
    let mut uniform = move || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        (x >> 40) as f32 / (1u64 << 24) as f32
    };
    let tensors = shapes
        .into_iter()
        .map(|(name, shape)| {
            let n = shape.iter().product::<usize>();
            let t = if name.ends_with("num_batches_tracked") {
                HostTensor { shape, data: HostData::I64(vec![7]) }
            } else if name.ends_with("running_var") {
                HostTensor::f32(shape, (0..n).map(|_| 0.5 + uniform()).collect())
            } else {
                HostTensor::f32(shape, (0..n).map(|_| 0.1 * (uniform() - 0.5)).collect())
            };
            (name, t)
        })
        .collect();
    let mut state = StateDict { tensors };
    // The authors' `proprio_mlp` attribute is a second name of `encoders.1` (one tensor in torch).
    let aliases: Vec<String> = state.tensors.keys().filter(|k| k.starts_with(PROPRIO_ALIAS)).cloned().collect();
    for alias in aliases {
        let target = alias.replacen(PROPRIO_ALIAS, "extra_encoder.encoders.1.", 1);
        let value = state.tensors[&target].clone();
        state.tensors.insert(alias, value);
    }
    state
}

const PROPRIO_ALIAS: &str = "extra_encoder.proprio_mlp.";

/// The names whose tensors differ between two state dicts (missing, extra, other shape or bits);
/// empty when they are equal. (Printing 24M floats on failure would take minutes.)
fn differences(a: &StateDict, b: &StateDict) -> Vec<String> {
    let mut out: Vec<String> =
        a.tensors.keys().filter(|k| !b.tensors.contains_key(*k)).map(|k| format!("only left: {k}")).collect();
    out.extend(b.tensors.keys().filter(|k| !a.tensors.contains_key(*k)).map(|k| format!("only right: {k}")));
    for (k, x) in &a.tensors {
        match b.tensors.get(k) {
            Some(y) if x.shape != y.shape => out.push(format!("{k}: shape {:?} vs {:?}", x.shape, y.shape)),
            Some(y) if x.data != y.data => out.push(format!("{k}: values differ")),
            _ => {}
        }
    }
    out
}

/// Paper size with the authors' CLIP text width (512), in `variant`.
fn authors_config(variant: &str) -> ResolvedConfig {
    let mut cfg =
        ResolvedConfig::resolve(&speci::config::default_configs_dir(), "speci", "paper", variant, Ablation::default())
            .unwrap();
    cfg.size.text_dim = 512;
    cfg
}

#[test]
fn official_variant_loads_the_authors_state_dict_unchanged_and_runs() {
    let state = authors_state();
    assert_eq!(state.tensors.len(), 336);
    assert_eq!(checkpoint_variant(&state), Some("official"));
    let cfg = authors_config("official");
    let device = Device::flex();
    let (policy, table) = SpeciPolicy::load(state.clone(), &cfg, 0, &device).unwrap_or_else(|e| panic!("{e}"));
    let params: usize = table.params.values().map(|t| t.shape().iter().product::<usize>()).sum();
    assert_eq!(params, 24_224_843, "the authors' trainable parameter count");
    let diff = differences(&table.export(&policy), &state);
    assert!(diff.is_empty(), "loaded and exported must be unchanged (names, shapes, bits): {diff:#?}");
    // One eval-mode control step at paper size gives finite GMM parameters.
    let s = &cfg.size;
    let image = || Tensor::<5>::full([1, 1, 3, s.image_size, s.image_size], 0.5, &device);
    let obs = Observation {
        agentview: image(),
        eye_in_hand: image(),
        joint_states: Tensor::zeros([1, 1, 7], &device),
        gripper_states: Tensor::zeros([1, 1, 2], &device),
    };
    let mut queue = LatentQueue::new(s.seq_len, cfg.switches.queue_padding);
    let p = policy.step(&mut queue, &obs, Tensor::ones([1, 512], &device));
    assert_eq!(p.means.dims(), [1, s.gmm_modes, 7]);
    assert!(to_vec_f32(&p.means).iter().chain(&to_vec_f32(&p.stds)).all(|v| v.is_finite()));
    // The same step on the autodiff device, whose convolutions (direct kernel) the golden and live
    // parity check against PyTorch: the plain device's (Winograd at 64 ch 32² and 128 ch 16²)
    // agree to rounding.
    let tracked = Device::flex().autodiff();
    let (policy_t, _) = SpeciPolicy::load(state, &cfg, 0, &tracked).unwrap_or_else(|e| panic!("{e}"));
    let obs_t = Observation {
        agentview: Tensor::<5>::full([1, 1, 3, s.image_size, s.image_size], 0.5, &tracked),
        eye_in_hand: Tensor::<5>::full([1, 1, 3, s.image_size, s.image_size], 0.5, &tracked),
        joint_states: Tensor::zeros([1, 1, 7], &tracked),
        gripper_states: Tensor::zeros([1, 1, 2], &tracked),
    };
    let mut queue_t = LatentQueue::new(s.seq_len, cfg.switches.queue_padding);
    let q = policy_t.step(&mut queue_t, &obs_t, Tensor::ones([1, 512], &tracked));
    let values =
        |g: &speci::model::layers::GmmParams<2, 3>| [to_vec_f32(&g.means), to_vec_f32(&g.stds), to_vec_f32(&g.logits)];
    for ((what, a), b) in ["means", "stds", "logits"].into_iter().zip(values(&p)).zip(values(&q)) {
        let scale = b.iter().fold(1.0f32, |m, v| m.max(v.abs()));
        let err = a.iter().zip(&b).fold(0.0f32, |m, (x, y)| m.max((x - y).abs()));
        assert!(err <= 1e-5 * scale, "{what}: plain and autodiff devices differ by {err:.3e} at scale {scale}");
    }
}

#[test]
fn a_checkpoint_of_the_other_variant_is_named_and_never_half_loaded() {
    let device = Device::flex();
    match SpeciPolicy::load(authors_state(), &authors_config("paper"), 0, &device) {
        Err(ModelError::WrongVariant { expected, found, problems }) => {
            assert_eq!((expected.as_str(), found.as_str()), ("paper", "official"));
            assert!(problems.missing.iter().any(|(n, _)| n == "CP_lambda"), "{problems}");
            assert!(problems.extra.iter().any(|(n, _)| n == "CP_C"), "{problems}");
            assert!(problems.extra.iter().any(|(n, _)| n.ends_with(".mlp_CP")), "{problems}");
        }
        Err(other) => panic!("expected WrongVariant, got {other}"),
        Ok(_) => panic!("the authors' (official) state dict must not load into the paper variant"),
    }
    let paper = Case::open("speci_paper_task0").tensors.strip_prefix("param.");
    match SpeciPolicy::load(paper, &case_config("speci_official_task0"), 0, &device) {
        Err(e @ ModelError::WrongVariant { .. }) => {
            let text = e.to_string();
            assert!(text.contains("`paper` SPECI state dict, the config asks for `official`"), "{text}");
        }
        Err(other) => panic!("expected WrongVariant, got {other}"),
        Ok(_) => panic!("a paper checkpoint must not load into the official variant"),
    }
}

#[test]
fn a_broken_authors_state_dict_lists_every_bad_tensor() {
    let mut state = authors_state();
    state.tensors.remove("CP_U.weight");
    state.tensors.insert("stray.weight".into(), HostTensor::f32(vec![2], vec![0.0; 2]));
    let head = "policy_head.mean_layer.weight";
    let want = state.tensors[head].shape.clone();
    state.tensors.insert(head.into(), HostTensor::f32(vec![3, 5], vec![0.0; 15]));
    match SpeciPolicy::load(state, &authors_config("official"), 0, &Device::flex()) {
        Err(ModelError::Load(problems)) => {
            assert_eq!(problems.missing, vec![("CP_U.weight".to_owned(), vec![16, 384])]);
            assert_eq!(problems.extra, vec![("stray.weight".to_owned(), vec![2])]);
            assert_eq!(problems.mismatched, vec![(head.to_owned(), want.clone(), vec![3, 5])]);
            assert!(problems.conflicting.is_empty());
            let text = problems.to_string();
            for line in [
                "missing    CP_U.weight: expected shape [16, 384]",
                "extra      stray.weight",
                &format!("mis-shaped {head}: expected shape {want:?}, found [3, 5]"),
            ] {
                assert!(text.contains(line), "error text lacks `{line}`:\n{text}");
            }
        }
        Err(other) => panic!("expected a load error listing three tensors, got {other}"),
        Ok(_) => panic!("a broken state dict must not load"),
    }
}

#[test]
fn an_alias_with_other_values_than_its_tensor_is_refused() {
    let mut state = authors_state();
    let alias = format!("{PROPRIO_ALIAS}0.bias");
    let HostData::F32(values) = &mut state.tensors.get_mut(&alias).unwrap().data else { panic!("{alias} is f32") };
    values[0] += 1.0;
    match SpeciPolicy::load(state, &authors_config("official"), 0, &Device::flex()) {
        Err(ModelError::Load(problems)) => {
            assert_eq!(
                problems.conflicting,
                vec![(alias.clone(), "extra_encoder.encoders.1.0.bias".to_owned())],
                "{problems}"
            );
            assert!(
                problems.missing.is_empty() && problems.extra.is_empty() && problems.mismatched.is_empty(),
                "{problems}"
            );
            assert!(
                problems
                    .to_string()
                    .contains(&format!("conflicting {alias}: other values than extra_encoder.encoders.1.0.bias")),
                "{problems}"
            );
        }
        Err(other) => panic!("expected a load error naming the alias, got {other}"),
        Ok(_) => panic!("a state dict whose alias disagrees with its tensor must not load"),
    }
}
