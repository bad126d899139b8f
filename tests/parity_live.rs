//! Live parity through pyo3 (issue 5 item 3): Rust builds each reference case in the embedded
//! PyTorch (`reference_py/speci_ref/live.py`) for shapes, seeds, batch sizes, tasks learned so
//! far and top-C drawn by proptest, runs the same inputs through the Rust module, and compares
//! outputs and all gradients (src/verify/parity/); SPECI also under every Table III ablation and
//! the switch values no preset uses. Also: Rust-drawn weights loaded strictly by the reference,
//! and 20 AdamW steps of the whole tiny SPECI in both variants.
//!
//! Tolerances (stated once, in src/verify/parity/mod.rs, the same for every layer): forward max-abs
//! <= 1e-5 and gradients <= 1e-4 at unit scale; training loss and grad norm <= 1e-4 relative per
//! step, a record that misses PyTorch's f32 run judged against its float64 run (`ExactCheck`);
//! masks exact. Few proptest cases (CI budget); `speci parity` runs the full set.
#![cfg(feature = "python")]

use proptest::prelude::*;
use serde_json::{json, Value};
use speci::model::StateDict;
use speci::verify::parity::case::Case;
use speci::verify::parity::cases::run;
use speci::verify::parity::live::{live_case, live_rust_init_case};

fn config(cases: u32) -> ProptestConfig {
    ProptestConfig { cases, failure_persistence: None, max_shrink_iters: 8, ..ProptestConfig::default() }
}

/// Build, compare, and fail the test (as a proptest failure) on any out-of-tolerance tensor.
fn check(case: Result<Case, speci::verify::parity::ParityError>) -> Result<(), TestCaseError> {
    let mut case = case.map_err(|e| TestCaseError::fail(e.to_string()))?;
    run(&mut case).map_err(|e| TestCaseError::fail(e.to_string()))?;
    let worst = case.records.iter().map(|r| r.max_abs).fold(0.0, f64::max);
    println!("{:<28} {} tensors, worst max-abs {worst:.2e}", case.name, case.records.len());
    let failures: Vec<String> = case
        .failures()
        .iter()
        .map(|r| format!("{}: max abs {:.3e} > bound {:.3e}", r.name, r.max_abs, r.bound))
        .collect();
    prop_assert!(failures.is_empty(), "case {} ({}): {failures:?}", case.name, case.params);
    Ok(())
}

fn live(name: &str, args: Value) -> Result<(), TestCaseError> {
    check(live_case(name, &args, &StateDict::default()))
}

/// Tiny size overrides: width E (heads 2), window T, top-C.
fn size(embed: usize, seq_len: usize, top_c: usize) -> Value {
    json!({"embed_size": embed, "head_output_size": embed / 2, "mlp_hidden_size": 4 * embed, "seq_len": seq_len, "top_c": top_c})
}

proptest! {
    #![proptest_config(config(4))]

    /// Every module kind at drawn shapes: perception, attention (all forms, both masks),
    /// feed-forwards, dW reconstruction, PE and masks, Gram-Schmidt, top-C (with ties), GMM head.
    #[test]
    fn modules_match_reference(
        seed in 0u64..1_000_000,
        batch in 1usize..=3,
        embed in prop::sample::select(vec![16usize, 32]),
        seq_len in 2usize..=4,
        form in prop::sample::select(vec!["tucker", "cp", "none"]),
        mask in prop::sample::select(vec!["aligned", "misaligned"]),
        (channels, height, width, num_kp) in (1usize..=6, 2usize..=5, 2usize..=5, 1usize..=4),
        (slots, top_c, ties) in (2usize..=8, 1usize..=6, any::<bool>()),
        (gs_rows, gs_start, gs_len) in (4usize..=9, 0usize..=3, 1usize..=3),
    ) {
        let sz = size(embed, seq_len, 3);
        live("temporal", json!({"kind": "temporal", "seed": seed, "size": sz}))?;
        live("resnet_encoder", json!({"kind": "resnet_encoder", "seed": seed, "batch": batch, "size": sz}))?;
        live("spatial_softmax", json!({"kind": "spatial_softmax", "seed": seed, "batch": batch,
            "channels": channels, "height": height, "width": width, "num_kp": num_kp}))?;
        let attn = |kind: &str| json!({"kind": kind, "seed": seed, "batch": batch, "form": form, "mask": mask, "size": sz});
        live("self_attention", attn("self_attention"))?;
        live("prompt_attention", attn("prompt_attention"))?;
        if form != "none" {
            live("ff_mode_approx", attn("ff_mode_approx"))?;
            live("delta_w", attn("delta_w"))?;
        }
        live("ff_plain", json!({"kind": "ff_plain", "seed": seed, "batch": batch, "size": sz}))?;
        let end = (gs_start + gs_len).min(gs_rows);
        live("gram_schmidt", json!({"kind": "gram_schmidt", "seed": seed, "rows": gs_rows, "cols": 6, "start": gs_start, "end": end}))?;
        live("select_top_c", json!({"kind": "select_top_c", "seed": seed, "batch": batch, "tokens": 5, "slots": slots,
            "dim": 8, "top_c": top_c, "ties": ties}))?;
        live("ortho_penalty", json!({"kind": "ortho_penalty", "seed": seed, "rows": slots, "dim": 8}))?;
        live("gmm_head", json!({"kind": "gmm_head", "seed": seed, "batch": batch, "size": sz}))?;
    }
}

proptest! {
    #![proptest_config(config(4))]

    /// The whole tiny SPECI: outputs of every stage, loss, every gradient, BN statistics and three
    /// control steps, for drawn variant, tasks learned so far, batch, window, width, top-C.
    #[test]
    fn speci_matches_reference(
        seed in 0u64..1_000_000,
        variant in prop::sample::select(vec!["paper", "official"]),
        tasks in 0usize..=2,
        batch in 1usize..=2,
        seq_len in 3usize..=4,
        embed in prop::sample::select(vec![16usize, 32]),
        top_c in 1usize..=4,
    ) {
        live("speci", json!({"kind": "model", "policy": "speci", "variant": variant, "tasks": tasks, "seed": seed,
            "batch": batch, "size": size(embed, seq_len, top_c)}))?;
    }
}

proptest! {
    #![proptest_config(config(4))]

    /// SPECI under every Table III ablation (`hier`, `codebook`, `mode_approx`) and the switch
    /// values no preset uses (a pooled prefix, the state embedding as the prompt query, a growing
    /// queue, the aligned mask in `official`), for drawn variant, tasks learned so far, depth and
    /// seed.
    #[test]
    fn ablations_and_non_preset_switches_match_reference(
        seed in 0u64..1_000_000,
        variant in prop::sample::select(vec!["paper", "official"]),
        tasks in 0usize..=2,
        (hier, codebook, mode_approx) in (any::<bool>(), any::<bool>(), any::<bool>()),
        prefix in prop::sample::select(vec!["per_token", "pooled"]),
        prompt_query in prop::sample::select(vec!["residual", "state_embedding"]),
        queue_padding in prop::sample::select(vec!["repeat_first", "grow"]),
        prompt_mask in prop::sample::select(vec!["aligned", "misaligned"]),
        num_layers in 1usize..=2,
    ) {
        // The code's misaligned mask needs one prefix per token (the config refuses the pair).
        let prompt_mask = if prefix == "pooled" { "aligned" } else { prompt_mask };
        // Two layers per decoder: at the first, the state embedding is the residual stream.
        live("speci_switches", json!({"kind": "model", "policy": "speci", "variant": variant, "tasks": tasks, "seed": seed, "batch": 2,
            "size": {"num_layers": num_layers},
            "ablation": {"hier": hier, "codebook": codebook, "mode_approx": mode_approx},
            "switches": {"prefix": prefix, "prompt_query": prompt_query, "queue_padding": queue_padding, "prompt_mask": prompt_mask}}))?;
    }
}

proptest! {
    #![proptest_config(config(2))]

    /// The three baselines at a drawn seed, batch, window (>= 3: the case runs three control
    /// steps from one window) and image size; ResNet-RNN also with its LSTM state carried
    /// across control steps (`rnn_stateful_eval`, the switch the code leaves off).
    #[test]
    fn baselines_match_reference(seed in 0u64..1_000_000, batch in 1usize..=2, seq_len in 3usize..=4, image_size in prop::sample::select(vec![16usize, 32])) {
        let sz = json!({"seq_len": seq_len, "image_size": image_size});
        for policy in ["resnet_t", "resnet_rnn", "vit_t"] {
            live(policy, json!({"kind": "model", "policy": policy, "variant": "paper", "seed": seed, "batch": batch, "size": sz}))?;
        }
        live("resnet_rnn_stateful", json!({"kind": "model", "policy": "resnet_rnn", "variant": "paper", "seed": seed, "batch": batch, "size": sz,
            "switches": {"rnn_stateful_eval": true}}))?;
    }
}

/// Rust draws the weights (SPECI both variants, the baselines); the reference loads them strictly,
/// hands them back bit for bit, and the two forward / backward passes agree.
#[test]
fn rust_initialised_weights_load_into_reference() {
    let mut specs = vec![("speci", "paper"), ("speci", "official")];
    specs.extend(["resnet_t", "resnet_rnn", "vit_t"].map(|p| (p, "paper")));
    for (policy, variant) in specs {
        let args = json!({"kind": "model", "policy": policy, "variant": variant, "tasks": 0, "seed": 7, "batch": 2});
        check(live_rust_init_case(&format!("{policy}_{variant}_rust_init"), &args)).unwrap();
    }
}

/// 20 AdamW steps from the same init and data: loss and grad norm per step (<= 1e-4 relative)
/// and the tracked parameters, both variants, each also against the reference's float64 run.
#[test]
fn twenty_adamw_steps_match_reference() {
    for (variant, tasks) in [("paper", 1), ("official", 0)] {
        let args = json!({"kind": "train", "variant": variant, "tasks": tasks, "seed": 11, "batch": 2});
        let mut case = live_case(&format!("train_{variant}_task{tasks}"), &args, &StateDict::default()).unwrap();
        run(&mut case).unwrap();
        assert_eq!(
            case.records.iter().filter(|r| r.exact.is_some()).count(),
            6,
            "{variant}: every training record has its float64 check"
        );
        let failures: Vec<String> = case.failures().iter().map(|r| format!("{}: {r:?}", r.name)).collect();
        assert!(failures.is_empty(), "{variant}: {failures:?}");
    }
}

/// The comparison can fail: nudging one reference value just past its bound (forward 1e-5,
/// gradient 1e-4 at unit scale) is reported against exactly that tensor.
#[test]
fn a_perturbed_reference_is_caught() {
    use speci::model::state::HostData;
    let args = json!({"kind": "self_attention", "seed": 3, "batch": 2, "form": "cp"});
    for (key, nudge) in [("output.y", 3e-5f32), ("grad.param.block.qkv.weight", 3e-4)] {
        let mut case = live_case("perturbed", &args, &StateDict::default()).unwrap();
        let t = case.tensors.tensors.get_mut(key).unwrap_or_else(|| panic!("no `{key}`"));
        let HostData::F32(values) = &mut t.data else { panic!("`{key}` is f32") };
        let scale = values.iter().fold(1.0f32, |m, v| m.max(v.abs()));
        values[0] += nudge * scale;
        run(&mut case).unwrap();
        let failed: Vec<&str> = case.failures().iter().map(|r| r.name.as_str()).collect();
        assert_eq!(failed, vec![key], "nudging `{key}`");
    }
}

/// Regression: this draw put one trunk activation 4e-7 from a ReLU's kink, on one side of 0 in
/// PyTorch and the other in Rust, so every gradient upstream differed by ~3e-2. The reference now
/// redraws inputs within `live.KINK_MARGIN` of a kink (the gradient there is rounding).
#[test]
fn resnet_inputs_near_a_relu_kink_are_redrawn() {
    let sz = json!({"embed_size": 32, "head_output_size": 16, "mlp_hidden_size": 128, "seq_len": 2, "top_c": 3});
    live("resnet_encoder", json!({"kind": "resnet_encoder", "seed": 312315, "batch": 3, "size": sz})).unwrap();
}

/// Regression: this draw put two values of one max-pool window within rounding of each other, so
/// the window's gradient went to a different input on each side (stem weight gradient off by
/// 5.5e-2). The kink check now also redraws such near-ties.
#[test]
fn resnet_inputs_near_a_max_pool_tie_are_redrawn() {
    live("resnet_encoder", json!({"kind": "resnet_encoder", "seed": 255723, "batch": 3, "size": size(32, 4, 3)}))
        .unwrap();
}

/// The lifelong engine's hooks (src/lifelong/algorithms/) against the reference's compact loop
/// (speci_ref/lifelong.py) across a task boundary, at a seed the golden cases do not use, both
/// variants: losses, gradient norms and states per task, PackNet / TSP masks, pruning and views,
/// EWC's Fisher, the codebook expansion and the rows task 1 may not move
/// (src/verify/parity/lifelong.rs). Official TSP re-initialises its CP tensors from Rust's own
/// draws, so it is compared in the paper variant only.
#[test]
fn lifelong_hooks_match_reference() {
    for variant in ["paper", "official"] {
        for algo in ["sequential", "er", "packnet", "tsp", "ewc"] {
            if variant == "official" && algo == "tsp" {
                continue;
            }
            let args = json!({"kind": "lifelong", "algo": algo, "variant": variant, "seed": 5, "batch": 2});
            check(live_case(&format!("lifelong_{algo}_{variant}"), &args, &StateDict::default()))
                .unwrap_or_else(|e| panic!("{algo} ({variant}): {e:?}"));
        }
    }
}

/// The lifelong comparison can fail: one owner-mask entry of the reference changed is reported
/// against exactly that mask.
#[test]
fn a_changed_reference_mask_is_caught() {
    use speci::model::state::HostData;
    let args = json!({"kind": "lifelong", "algo": "packnet", "variant": "paper", "seed": 5, "batch": 2});
    let mut case = live_case("lifelong_packnet_paper", &args, &StateDict::default()).unwrap();
    let key = "output.prune.mask.policy_head.mean_layer.weight";
    let t = case.tensors.tensors.get_mut(key).unwrap_or_else(|| panic!("no `{key}`"));
    match &mut t.data {
        HostData::U8(m) => m[0] = if m[0] == 0 { 1 } else { 0 },
        HostData::F32(m) => m[0] = if m[0] == 0.0 { 1.0 } else { 0.0 },
        HostData::I64(m) => m[0] = if m[0] == 0 { 1 } else { 0 },
    }
    run(&mut case).unwrap();
    let failed: Vec<&str> = case.failures().iter().map(|r| r.name.as_str()).collect();
    assert!(failed.contains(&key), "changing `{key}`: failures {failed:?}");
}
