//! Golden parity of training: 20 AdamW steps (the reference's settings, lr 1e-3) of the whole tiny
//! SPECI from the golden initial state, alternating two batches; per-step loss and pre-clipping
//! gradient norm, and the final values of four tracked parameters (src/verify/parity/cases.rs, `train`).
//!
//! Tolerances: loss and gradient norm <= 1e-4 relative per step (issue 5, item 3). Final
//! parameters: 1e-4 at unit scale, the gradient bound, since each step moves a parameter by an
//! Adam-normalised function of its gradient. Each record that misses PyTorch's f32 run is judged
//! against the reference's float64 run of the same steps (`exact.*`): it passes when Rust is within
//! the bound of it, or no further from it than PyTorch's f32 run is (`ExactCheck`).
//!
//! Measured at the golden seed: `paper` agrees to <= 5e-6 throughout. In `official` PyTorch's f32
//! run drifts from the float64 one after ~15 steps (grad norm 5.8e-5 relative, CP_U 1.3e-5), Rust
//! stays within 1.1e-6 (grad norm) and 4e-7 (parameters) of it: Adam divides by sqrt(v), which
//! amplifies rounding in small gradients, and the official prompts' gradients are summed over
//! steps (never zeroed, as in the code).

mod golden_support;

use golden_support::{case_config, case_field, check_golden, Case};
use speci::model::codebook::slot_window;
use speci::model::speci::SpeciPolicy;
use speci::model::state::named_values;
use speci::model::train::{AdamW, AdamWConfig, Membership};
use speci::model::VarBuilder;
use speci::verify::parity::cases::training_batch;

fn train_case(variant: &str, tasks: usize) {
    let name = format!("train_{variant}_task{tasks}");
    assert_eq!(case_field(&name, "steps"), 20);
    let case = check_golden(&name);
    let finals = case.records.iter().filter(|r| r.name.starts_with("output.final.")).count();
    assert_eq!(finals, 4, "{name}: tracked parameters");
    let against_exact = case.records.iter().filter(|r| r.exact.is_some()).count();
    assert_eq!(against_exact, 6, "{name}: loss, grad norm and the 4 parameters against the float64 run");
}

#[test]
fn train_paper_task0() {
    train_case("paper", 0);
}

#[test]
fn train_paper_task1() {
    train_case("paper", 1);
}

#[test]
fn train_official_task0() {
    train_case("official", 0);
}

/// `paper` keeps Q^j, lambda^j of the other tasks bit-identical while task k trains, weight decay
/// included (the reference restores every row outside the active task's slice after a step).
#[test]
fn other_tasks_mode_factors_stay_bit_identical() {
    let name = "speci_paper_task1";
    let init = Case::open(name);
    let cfg = case_config(name);
    assert!(cfg.switches.ma_task_specific);
    let vb = VarBuilder::load(init.tensors.strip_prefix("param."), &init.device);
    let mut policy = SpeciPolicy::new(&vb, &cfg).unwrap();
    let table = vb.finish().unwrap();
    policy.set_task(1).unwrap();
    let frozen = slot_window(cfg.switches.prompt_task_count, 1, cfg.size.skills_per_task, true).frozen;
    let membership = Membership::for_codebook(&table, true, frozen).with_task_factors(&table, 1);
    let mut opt = AdamW::new(AdamWConfig { lr: 1e-2, ..AdamWConfig::default() }, membership);
    let before = named_values(&policy, &table);
    let case = Case::open("train_paper_task1");
    let (obs, emb, actions) = training_batch(&case, 0).unwrap();
    for _ in 0..3 {
        let out = policy.forward(&obs, emb.clone(), true);
        let (loss, _) = policy.loss(&out, actions.clone());
        policy = opt.step(policy, &loss.backward()).0;
    }
    let after = named_values(&policy, &table);
    let factor = "temporal_transformer_skill.layers.0.1.CP_attention";
    for key in ["CP_lambda", factor] {
        let (old, new) = (before[key].to_f32(), after[key].to_f32());
        let per_task = old.len() / cfg.size.n_tasks;
        for task in 0..cfg.size.n_tasks {
            let slice = task * per_task..(task + 1) * per_task;
            let same = old[slice.clone()] == new[slice];
            assert_eq!(same, task != 1, "{key}: task {task} slice {}", if same { "unchanged" } else { "moved" });
        }
    }
}
