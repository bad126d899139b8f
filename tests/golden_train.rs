//! Golden parity of training: 20 AdamW steps (the reference's settings, lr 1e-3) of the whole tiny
//! SPECI from the golden initial state, alternating two batches; per-step loss and pre-clipping
//! gradient norm, and the final values of four tracked parameters.
//!
//! Tolerances: loss and gradient norm <= 1e-4 relative per step (issue 5, item 3). Final
//! parameters: 1e-4 at unit scale, the gradient bound, since each step moves a parameter by an
//! Adam-normalised function of its gradient. Measured: `paper` agrees to <= 2e-6 throughout; in
//! `official` the f32 rounding differences grow after ~15 steps (grad norm up to 6e-5 relative at
//! step 17, loss 3e-6): Adam divides by sqrt(v), which amplifies differences in small gradients,
//! and the official prompts' gradients are summed over steps (never zeroed, as in the code).

mod golden_support;

use burn::tensor::Tensor;
use golden_support::{case_config, case_field, Case, GRAD_TOL};
use speci::model::codebook::slot_window;
use speci::model::layers::perception::Observation;
use speci::model::speci::SpeciPolicy;
use speci::model::state::{to_vec_f32, HostTensor, VarBuilder};
use speci::model::train::{AdamW, AdamWConfig, Membership};

const REL_TOL: f64 = 1e-4;

fn batch(case: &Case, i: usize) -> (Observation, Tensor<2>, Tensor<3>) {
    let key = |k: &str| format!("input.batch{i}.{k}");
    let obs = Observation {
        agentview: case.constant::<5>(&key("agentview_rgb_u8")) / 255.0,
        eye_in_hand: case.constant::<5>(&key("eye_in_hand_rgb_u8")) / 255.0,
        joint_states: case.constant::<3>(&key("joint_states")),
        gripper_states: case.constant::<3>(&key("gripper_states")),
    };
    (obs, case.constant::<2>(&key("task_emb")), case.constant::<3>(&key("actions")))
}

/// Per-step relative error <= REL_TOL; the worst step goes into the case's table.
fn check_relative(case: &mut Case, key: &str, got: &[f64]) {
    let want = case.host(key).to_f32();
    assert_eq!(want.len(), got.len(), "{key}: number of steps");
    let mut worst = 0.0f64;
    for (step, (g, w)) in got.iter().zip(&want).enumerate() {
        let rel = (g - *w as f64).abs() / (*w as f64).abs().max(1e-12);
        println!("{:<22} {key:<18} step {step:>2}: rust {g:.7e} torch {w:.7e} rel {rel:.2e}", case.name);
        assert!(rel <= REL_TOL, "golden {}: `{key}` step {step}: {g} vs {w} (rel {rel:.2e} > {REL_TOL:e})", case.name);
        worst = worst.max(rel);
    }
    case.lines.push((key.to_owned(), worst, REL_TOL));
}

fn train_case(variant: &str, tasks: usize) {
    let name = format!("train_{variant}_task{tasks}");
    let mut case = Case::open(&name);
    let cfg = case_config(&name);
    assert_eq!(case_field(&name, "steps"), 20);
    let init = Case::open(&format!("speci_{variant}_task{tasks}"));
    let vb = VarBuilder::load(init.tensors.strip_prefix("param."), &case.device);
    let mut policy = SpeciPolicy::new(&vb, &cfg).unwrap();
    let table = vb.finish().unwrap_or_else(|e| panic!("{name}: {e}"));
    policy.set_task(tasks).unwrap();

    let frozen = slot_window(cfg.switches.prompt_task_count, tasks, cfg.size.skills_per_task, true).frozen;
    let mut membership = Membership::for_codebook(&table, cfg.switches.optimize_prompts, frozen);
    if cfg.switches.ma_task_specific {
        membership = membership.with_task_factors(&table, tasks);
    }
    let mut opt = AdamW::new(AdamWConfig { lr: 1e-3, ..AdamWConfig::default() }, membership);
    let batches = [batch(&case, 0), batch(&case, 1)];
    let (mut losses, mut norms) = (Vec::new(), Vec::new());
    for step in 0..20 {
        let (obs, emb, actions) = &batches[step % 2];
        let out = policy.forward(obs, emb.clone(), true);
        let (loss, _) = policy.loss(&out, actions.clone());
        losses.push(loss.clone().into_scalar::<f32>() as f64);
        let grads = loss.backward();
        let (next, norm) = opt.step(policy, &grads);
        policy = next;
        norms.push(norm);
    }
    check_relative(&mut case, "output.losses", &losses);
    check_relative(&mut case, "output.grad_norms", &norms);

    // The tracked parameters, read back from the trained module by their state-dict names.
    let by_name: std::collections::HashMap<String, HostTensor> = collect_named(&policy, &table);
    let finals: Vec<String> = case.tensors.tensors.keys().filter_map(|k| k.strip_prefix("output.final.").map(str::to_owned)).collect();
    assert_eq!(finals.len(), 4);
    for key in finals {
        let got = by_name.get(&key).unwrap_or_else(|| panic!("{name}: no parameter `{key}`"));
        case.check_host(&format!("output.final.{key}"), got, GRAD_TOL);
    }
    case.report();
}

/// Current parameter values by state-dict name (ids recorded when the module was built).
fn collect_named(policy: &SpeciPolicy, table: &speci::model::ParamTable) -> std::collections::HashMap<String, HostTensor> {
    struct Named<'a> {
        table: &'a speci::model::ParamTable,
        out: std::collections::HashMap<String, HostTensor>,
    }
    impl burn::module::ModuleVisitor for Named<'_> {
        fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<Tensor<D>>) {
            if let Some(name) = self.table.names.get(&param.id) {
                let t = param.val();
                self.out.insert(name.clone(), HostTensor::f32(t.dims().to_vec(), to_vec_f32(&t)));
            }
        }
    }
    let mut v = Named { table, out: Default::default() };
    burn::module::Module::visit(policy, &mut v);
    v.out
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
    let before = collect_named(&policy, &table);
    let case = Case::open("train_paper_task1");
    let (obs, emb, actions) = batch(&case, 0);
    for _ in 0..3 {
        let out = policy.forward(&obs, emb.clone(), true);
        let (loss, _) = policy.loss(&out, actions.clone());
        policy = opt.step(policy, &loss.backward()).0;
    }
    let after = collect_named(&policy, &table);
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
