//! Golden parity of the whole tiny SPECI policy (both variants, after 0, 1 and 2 codebook
//! expansions): the training loss, the hooked outputs of every stage, the selection weights, and
//! the gradients of the loss w.r.t. every parameter and the low-dimensional inputs.
//!
//! Tolerances as in golden_layers.rs (forward 1e-5, gradients 1e-4, at unit scale).

mod golden_support;

use golden_support::{case_config, case_field, Case, FORWARD_TOL, GRAD_TOL};
use speci::model::speci::{LatentQueue, SpeciPolicy};

fn speci_case(variant: &str, tasks: usize) {
    let name = format!("speci_{variant}_task{tasks}");
    let mut case = Case::open(&name);
    let cfg = case_config(&name);
    assert_eq!(case_field(&name, "tasks_expanded"), tasks);
    let vb = case.params("");
    let mut policy = SpeciPolicy::new(&vb, &cfg).unwrap_or_else(|e| panic!("{name}: {e}"));
    let table = vb.finish().unwrap_or_else(|e| panic!("{name}: {e}"));
    policy.set_task(tasks).unwrap();

    let obs = case.observation();
    let task_emb = case.input::<2>("task_emb");
    let out = policy.forward(&obs, task_emb, true);
    let (loss, nll) = policy.loss(&out, case.constant::<3>("input.actions"));

    case.check("output.hook.encoders.0", out.encoded.cameras[0].clone(), FORWARD_TOL);
    case.check("output.hook.encoders.1", out.encoded.cameras[1].clone(), FORWARD_TOL);
    case.check("output.hook.language_encoder", out.encoded.language.clone(), FORWARD_TOL);
    case.check("output.hook.extra_encoder", out.encoded.extra.clone(), FORWARD_TOL);
    let first_hook = if cfg.ablation.hier { "output.hook.temporal_transformer_skill" } else { "output.hook.temporal_transformer" };
    case.check(first_hook, out.first.clone(), FORWARD_TOL);
    if let Some(action) = &out.action {
        case.check("output.hook.temporal_transformer_action", action.clone(), FORWARD_TOL);
    }
    for (i, alpha) in out.alphas.iter().enumerate() {
        case.check(&format!("output.alpha.{i}"), alpha.clone(), FORWARD_TOL);
    }
    case.check("output.prompt_loss", out.prompt_loss.clone(), FORWARD_TOL);
    case.check_head(&out.head, nll, loss.clone());

    let grads = loss.backward();
    case.check_grads(&table, &grads, GRAD_TOL);

    // The training forward updated BatchNorm's running statistics (momentum 0.1, unbiased variance).
    for (i, enc) in policy.perception.encoders.iter().enumerate() {
        case.check_batch_norms(&format!("encoders.{i}"), enc.batch_norms());
    }

    // Inference: three eval-mode control steps through the latent queue.
    let mut queue = LatentQueue::new(cfg.size.seq_len, cfg.switches.queue_padding);
    case.check_act_steps(|obs, emb| policy.step(&mut queue, obs, emb));
    case.report();
}

#[test]
fn speci_paper_task0() {
    speci_case("paper", 0);
}

#[test]
fn speci_paper_task1() {
    speci_case("paper", 1);
}

#[test]
fn speci_paper_task2() {
    speci_case("paper", 2);
}

#[test]
fn speci_official_task0() {
    speci_case("official", 0);
}

#[test]
fn speci_official_task1() {
    speci_case("official", 1);
}

#[test]
fn speci_official_task2() {
    speci_case("official", 2);
}
