//! Golden parity of the whole tiny SPECI policy (both variants, after 0, 1 and 2 codebook
//! expansions): the training loss, the hooked outputs of every stage, the selection weights, and
//! the gradients of the loss w.r.t. every parameter and the low-dimensional inputs.
//!
//! Tolerances as in golden_layers.rs (forward 1e-5, gradients 1e-4, at unit scale).

mod golden_support;

use golden_support::{case_config, case_field, Case, FORWARD_TOL, GRAD_TOL};
use speci::model::layers::perception::Observation;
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

    // Images are stored as uint8 like the simulator's; the model sees u8 / 255.
    let image = |cam: &str| case.constant::<5>(&format!("input.{cam}_u8")) / 255.0;
    let (agentview, eye_in_hand) = (image("agentview_rgb"), image("eye_in_hand_rgb"));
    let obs = Observation {
        agentview,
        eye_in_hand,
        joint_states: case.input::<3>("joint_states"),
        gripper_states: case.input::<3>("gripper_states"),
    };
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
    case.check("output.hook.policy_head", out.head.means.clone(), FORWARD_TOL);
    case.check("output.means", out.head.means.clone(), FORWARD_TOL);
    case.check("output.stds", out.head.stds.clone(), FORWARD_TOL);
    case.check("output.logits", out.head.logits.clone(), FORWARD_TOL);
    case.check("output.prompt_loss", out.prompt_loss.clone(), FORWARD_TOL);
    case.check("output.nll", nll, FORWARD_TOL);
    case.check("output.loss", loss.clone(), FORWARD_TOL);

    let grads = loss.backward();
    case.check_grads(&table, &grads, GRAD_TOL);

    // The training forward updated BatchNorm's running statistics (momentum 0.1, unbiased variance).
    for (i, enc) in policy.perception.encoders.iter().enumerate() {
        let mut bns = vec![("resnet18_base.1".to_owned(), &enc.bn1)];
        for (j, block) in enc.blocks.iter().enumerate() {
            bns.push((format!("block_{}.bn1", j + 1), &block.bn1));
            bns.push((format!("block_{}.bn2", j + 1), &block.bn2));
            if let Some((_, bn)) = &block.downsample {
                bns.push((format!("block_{}.downsample.1", j + 1), bn));
            }
        }
        for (name, bn) in bns {
            let key = format!("output.bn_after.encoders.{i}.{name}");
            case.check(&format!("{key}.running_mean"), bn.running_mean.value_sync(), FORWARD_TOL);
            case.check(&format!("{key}.running_var"), bn.running_var.value_sync(), FORWARD_TOL);
        }
    }

    // Inference: three eval-mode control steps through the latent queue.
    let mut queue = LatentQueue::new(cfg.size.seq_len, cfg.switches.queue_padding);
    let act_emb = case.constant::<2>("input.act.task_emb");
    for t in 0..3 {
        let step5 = |key: &str| {
            let x = case.constant::<5>(key) / 255.0;
            x.narrow(1, t, 1)
        };
        let step3 = |key: &str| case.constant::<3>(key).narrow(1, t, 1);
        let obs = Observation {
            agentview: step5("input.act.agentview_rgb_u8"),
            eye_in_hand: step5("input.act.eye_in_hand_rgb_u8"),
            joint_states: step3("input.act.joint_states"),
            gripper_states: step3("input.act.gripper_states"),
        };
        let p = policy.step(&mut queue, &obs, act_emb.clone());
        case.check(&format!("output.act.{t}.means"), p.means, FORWARD_TOL);
        case.check(&format!("output.act.{t}.stds"), p.stds, FORWARD_TOL);
        case.check(&format!("output.act.{t}.logits"), p.logits, FORWARD_TOL);
    }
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
