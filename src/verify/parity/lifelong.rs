//! The Rust side of the `lifelong` case kind: the engine's algorithm hooks (src/lifelong/algorithms/)
//! against `reference_py/speci_ref/lifelong.py`, a compact loop over in-memory batches written
//! from reference_spec.md §4.
//!
//! The case runs two tasks. Each segment starts from the reference's state at that point, so
//! exact rules are compared exactly and arithmetic within the training tolerances:
//! 1. task 0's steps through the algorithm's step rule (PackNet: owner masks, frozen biases and
//!    norms, BatchNorm in eval mode) from `param.*`: losses and gradient norms per step
//!    ([`TRAIN_REL_TOL`]), every entry of the state after them ([`GRAD_TOL`] at unit scale), each
//!    arbitrated by the reference's float64 run of the segment (`exact.*`, as the training cases);
//! 2. PackNet / TSP: pruning of the reference's state after task 0: the owner masks and the
//!    pruned weights, exactly;
//! 3. EWC: task 0's Fisher diagonal at that state (the gradient bound carried through the square);
//! 4. task 1's codebook expansion from the reference's draws ([`FORWARD_TOL`]); then, the
//!    algorithm's state restored from the reference's (masks; Fisher and anchor) through its own
//!    `restore`, task 1's steps (ER: each batch followed by a replay batch of task 0, as the
//!    trainer appends replay windows): series and state as in 1, and the rows and slices task 1
//!    may not move bit-identical to where they started;
//! 5. PackNet / TSP: task 0's evaluation view of the reference's final state, exactly.

use super::case::Case;
use super::{ParityError, Record, FORWARD_TOL, GRAD_TOL, TRAIN_REL_TOL};
use crate::config::ResolvedConfig;
use crate::lifelong::algorithms::ewc::Ewc;
use crate::lifelong::algorithms::{new_algorithm, AlgoKind, AlgoState, Algorithm, Context, Phase};
use crate::lifelong::demos::SuiteData;
use crate::lifelong::learner::{new_learner, Learner};
use crate::lifelong::protocol::Protocol;
use crate::lifelong::windows::Batch;
use crate::model::codebook::slot_window;
use crate::model::layers::perception::Observation;
use crate::model::state::{HostData, HostTensor, StateDict};
use crate::model::train::{AdamW, AdamWConfig};
use burn::tensor::Tensor;

/// Run the case (see the module doc).
pub fn lifelong(case: &mut Case) -> Result<(), ParityError> {
    let cfg = case.config()?.clone();
    let algo_name = case.param_str("algo")?.to_owned();
    let kind = match algo_name.as_str() {
        "sequential" => AlgoKind::Sequential,
        "er" => AlgoKind::Er,
        "packnet" => AlgoKind::Packnet,
        "tsp" => AlgoKind::Tsp,
        "ewc" => AlgoKind::Ewc,
        other => return Err(case.fail(format!("parameter `algo`: unknown algorithm `{other}`"))),
    };
    let steps = case.param_usize("steps")?;
    let number = |field: &str| {
        case.params[field].as_f64().ok_or_else(|| case.fail(format!("parameter `{field}`: expected a number")))
    };
    let lr = number("lr")?;
    let mut protocol =
        Protocol::load(&crate::config::default_configs_dir(), "smoke").map_err(|e| case.fail(e.to_string()))?;
    protocol.packnet.prune_fraction = number("prune_fraction")?;
    protocol.ewc.lambda = number("ewc_lambda")?;
    protocol.ewc.gamma = number("ewc_gamma")?;
    let data = SuiteData { image_size: cfg.size.image_size, tasks: Vec::new() };
    let ctx = Context { data: &data, protocol: &protocol, seed: 0 };
    let batches = [[batch(case, 0, 0)?, batch(case, 0, 1)?], [batch(case, 1, 0)?, batch(case, 1, 1)?]];

    let mut learner = new_learner(&cfg, 0, &case.device).map_err(|e| case.fail(e.to_string()))?;
    set_state(case, learner.as_mut(), "param.")?;
    let mut algo = new_algorithm(kind, learner.as_ref(), &protocol);
    let fail = |e: crate::lifelong::LifelongError| e.to_string();

    // 1. Task 0.
    algo.start_task(learner.as_mut(), 0, &ctx).map_err(|e| case.fail(fail(e)))?;
    let series = run_steps(learner.as_mut(), algo.as_ref(), &batches[0], None, steps, lr);
    check_segment(case, "task0", learner.as_ref(), &series)?;

    // 2-3. Task 0's end, from the reference's state.
    set_state(case, learner.as_mut(), "output.task0.end.")?;
    let mut start_of_task1 = case.tensors.strip_prefix("output.task0.end.");
    if matches!(kind, AlgoKind::Packnet | AlgoKind::Tsp) {
        algo.after_main(learner.as_mut(), 0).map_err(|e| case.fail(fail(e)))?;
        check_masks(case, algo.as_ref())?;
        check_exact_state(case, "output.pruned.", &learner.state())?;
        start_of_task1.tensors.extend(case.tensors.strip_prefix("output.pruned.").tensors);
    }
    if kind == AlgoKind::Ewc {
        let fisher = Ewc::fisher_of(learner.as_mut(), batches[0].iter().cloned());
        check_fisher(case, &fisher)?;
    }

    // 4. Task 1 from the reference's state and algorithm state.
    learner.set_state(start_of_task1).map_err(|e| case.fail(format!("loading task 1's start: {e}")))?;
    restore_reference_algo(case, kind, algo.as_mut(), learner.as_ref(), &ctx)?;
    let draws = case.host("input.draws")?.to_f32();
    learner.begin_task_with_draws(1, &draws).map_err(|e| case.fail(fail(e)))?;
    let expanded = learner.state();
    let expanded_keys: Vec<String> =
        case.tensors.tensors.keys().filter_map(|k| k.strip_prefix("output.expanded.").map(str::to_owned)).collect();
    for key in expanded_keys {
        let got = expanded.get(&key).map_err(|e| case.fail(e.to_string()))?.clone();
        case.check_host(&format!("output.expanded.{key}"), &got, FORWARD_TOL)?;
    }
    algo.start_task(learner.as_mut(), 1, &ctx).map_err(|e| case.fail(fail(e)))?;
    let replay = (kind == AlgoKind::Er).then_some(&batches[0]);
    let before = learner.state();
    let series = run_steps(learner.as_mut(), algo.as_ref(), &batches[1], replay, steps, lr);
    check_segment(case, "task1", learner.as_ref(), &series)?;
    check_frozen_rows(case, &cfg, &before, &learner.state())?;

    // 5. Task 0's evaluation view of the reference's final state.
    if matches!(kind, AlgoKind::Packnet | AlgoKind::Tsp) {
        let final_state = case.tensors.strip_prefix("output.task1.end.");
        let view = algo.eval_view(final_state, 0).map_err(|e| case.fail(fail(e)))?;
        check_exact_state(case, "output.view0.", &view)?;
    }
    Ok(())
}

/// Batch `i` of task `k` (`input.task<k>.batch<i>.*`).
fn batch(case: &Case, k: usize, i: usize) -> Result<Batch, ParityError> {
    let (obs, task_emb, actions) = case.stored_batch(&format!("input.task{k}.batch{i}."))?;
    Ok(Batch { obs, task_emb, actions, windows: Vec::new() })
}

/// `a` followed by `b` along the batch axis.
fn concat(a: &Batch, b: &Batch) -> Batch {
    let cat5 = |x: &Tensor<5>, y: &Tensor<5>| Tensor::cat(vec![x.clone(), y.clone()], 0);
    let cat3 = |x: &Tensor<3>, y: &Tensor<3>| Tensor::cat(vec![x.clone(), y.clone()], 0);
    Batch {
        obs: Observation {
            agentview: cat5(&a.obs.agentview, &b.obs.agentview),
            eye_in_hand: cat5(&a.obs.eye_in_hand, &b.obs.eye_in_hand),
            joint_states: cat3(&a.obs.joint_states, &b.obs.joint_states),
            gripper_states: cat3(&a.obs.gripper_states, &b.obs.gripper_states),
        },
        task_emb: Tensor::cat(vec![a.task_emb.clone(), b.task_emb.clone()], 0),
        actions: cat3(&a.actions, &b.actions),
        windows: Vec::new(),
    }
}

fn set_state(case: &Case, learner: &mut dyn Learner, prefix: &str) -> Result<(), ParityError> {
    learner.set_state(case.tensors.strip_prefix(prefix)).map_err(|e| case.fail(format!("loading `{prefix}*`: {e}")))
}

/// `steps` steps of a fresh AdamW (the reference's settings at `lr`) through the algorithm's
/// main-phase rule, on `batches` in turn (each followed by `replay`'s batch of the same step).
fn run_steps(
    learner: &mut dyn Learner,
    algo: &dyn Algorithm,
    batches: &[Batch; 2],
    replay: Option<&[Batch; 2]>,
    steps: usize,
    lr: f64,
) -> (Vec<f64>, Vec<f64>) {
    let optimize_prompts = learner.cfg().switches.optimize_prompts;
    let mut opt = AdamW::new(AdamWConfig { lr, ..AdamWConfig::default() }, learner.membership(optimize_prompts));
    let rule = algo.step_rule(Phase::Main);
    let (mut losses, mut norms) = (Vec::new(), Vec::new());
    for step in 0..steps {
        let current = &batches[step % 2];
        let stats = match replay {
            Some(r) => learner.train_step(&concat(current, &r[step % 2]), &mut opt, &rule),
            None => learner.train_step(current, &mut opt, &rule),
        };
        losses.push(stats.loss);
        norms.push(stats.grad_norm);
    }
    (losses, norms)
}

/// A segment's losses and gradient norms, and every entry of the state after it.
fn check_segment(
    case: &mut Case,
    task: &str,
    learner: &dyn Learner,
    series: &(Vec<f64>, Vec<f64>),
) -> Result<(), ParityError> {
    case.check_training_series(&format!("{task}.losses"), &series.0, TRAIN_REL_TOL)?;
    case.check_training_series(&format!("{task}.grad_norms"), &series.1, TRAIN_REL_TOL)?;
    let state = learner.state();
    let prefix = format!("output.{task}.end.");
    let keys: Vec<String> =
        case.tensors.tensors.keys().filter_map(|k| k.strip_prefix(&prefix).map(str::to_owned)).collect();
    for key in keys {
        let got = state.get(&key).map_err(|e| case.fail(format!("state after {task}: {e}")))?;
        case.check_training_tensor(&format!("{task}.end.{key}"), &rank_one(got), GRAD_TOL)?;
    }
    Ok(())
}

/// The owner masks after pruning task 0, exactly, and no mask the reference does not have.
fn check_masks(case: &mut Case, algo: &dyn Algorithm) -> Result<(), ParityError> {
    let state = algo.save();
    let ours: Vec<(String, HostTensor)> = state
        .tensors
        .tensors
        .into_iter()
        .filter_map(|(k, t)| k.strip_prefix("mask.").map(|n| (n.to_owned(), t)))
        .collect();
    let theirs = case.tensors.tensors.keys().filter(|k| k.starts_with("output.prune.mask.")).count();
    if ours.len() != theirs {
        let names: Vec<&str> = ours.iter().map(|(n, _)| n.as_str()).collect();
        let missing: Vec<&String> = case
            .tensors
            .tensors
            .keys()
            .filter(|k| k.strip_prefix("output.prune.mask.").is_some_and(|n| !names.contains(&n)))
            .collect();
        return Err(case.fail(format!(
            "PackNet masks {} weights, the reference {theirs} (the reference's not masked here: {missing:?})",
            ours.len()
        )));
    }
    for (name, mut t) in ours {
        let key = format!("output.prune.mask.{name}");
        t.shape =
            case.host(&key).map_err(|_| case.fail(format!("the reference does not mask `{name}`")))?.shape.clone();
        case.check_host(&key, &t, 0.0)?;
    }
    Ok(())
}

/// A scalar (a BatchNorm's batch count) as shape [1], the way the comparison reads torch's scalars.
fn rank_one(t: &HostTensor) -> HostTensor {
    let mut t = t.clone();
    if t.shape.is_empty() {
        t.shape = vec![1];
    }
    t
}

/// Every entry `prefix*` of the reference equals `state`'s bit for bit.
fn check_exact_state(case: &mut Case, prefix: &str, state: &StateDict) -> Result<(), ParityError> {
    let keys: Vec<String> =
        case.tensors.tensors.keys().filter_map(|k| k.strip_prefix(prefix).map(str::to_owned)).collect();
    for key in keys {
        let got = state.get(&key).map_err(|e| case.fail(e.to_string()))?;
        case.check_host(&format!("{prefix}{key}"), &rank_one(got), 0.0)?;
    }
    Ok(())
}

/// F = mean of squared gradients: the gradient bound carried through the square,
/// |F' - F| <= 2 g (GRAD_TOL max(1, g)) with g = sqrt(max F) (a batch's largest gradient is at
/// most that times sqrt(batches), here 2: folded into the factor).
fn check_fisher(case: &mut Case, fisher: &std::collections::BTreeMap<String, Vec<f32>>) -> Result<(), ParityError> {
    let keys: Vec<String> =
        case.tensors.tensors.keys().filter_map(|k| k.strip_prefix("output.fisher.").map(str::to_owned)).collect();
    if keys.len() != fisher.len() {
        return Err(case.fail(format!(
            "EWC's Fisher covers {} parameters, the reference's {}",
            fisher.len(),
            keys.len()
        )));
    }
    for name in keys {
        let key = format!("output.fisher.{name}");
        let want = case.host(&key)?.to_f32();
        let got = fisher.get(&name).ok_or_else(|| case.fail(format!("no Fisher entry for `{name}`")))?;
        if got.len() != want.len() {
            return Err(case.fail(format!("`{key}`: {} entries, the reference {}", got.len(), want.len())));
        }
        let scale = want.iter().fold(0f64, |m, &x| m.max(x as f64));
        let err = got.iter().zip(&want).fold(0f64, |m, (&a, &b)| m.max((a as f64 - b as f64).abs()));
        let g = (2.0 * scale).sqrt();
        let bound = 2.0 * g * GRAD_TOL * g.max(1.0);
        case.records.push(Record {
            case: case.name.clone(),
            name: key,
            max_abs: err,
            max_rel: if scale > 0.0 { err / scale } else { err },
            tolerance: GRAD_TOL,
            bound,
            pass: err <= bound,
            exact: None,
        });
    }
    Ok(())
}

/// Give the Rust algorithm the reference's state at task 0's end through its own `restore`:
/// PackNet's masks, EWC's Fisher and anchor (the anchor: task 0's final parameters).
fn restore_reference_algo(
    case: &Case,
    kind: AlgoKind,
    algo: &mut dyn Algorithm,
    learner: &dyn Learner,
    ctx: &Context,
) -> Result<(), ParityError> {
    let mut state = AlgoState::default();
    match kind {
        AlgoKind::Packnet | AlgoKind::Tsp => {
            for (k, t) in &case.tensors.tensors {
                if let Some(name) = k.strip_prefix("output.prune.mask.") {
                    let m: Vec<u8> = t.to_f32().into_iter().map(|x| x as u8).collect();
                    state
                        .tensors
                        .tensors
                        .insert(format!("mask.{name}"), HostTensor { shape: vec![m.len()], data: HostData::U8(m) });
                }
            }
            state.json = serde_json::json!({ "task": 0 });
        }
        AlgoKind::Ewc => {
            let params = learner.param_names();
            for (k, t) in &case.tensors.tensors {
                if let Some(name) = k.strip_prefix("output.fisher.") {
                    state
                        .tensors
                        .tensors
                        .insert(format!("fisher.{name}"), HostTensor::f32(vec![t.to_f32().len()], t.to_f32()));
                }
                if let Some(name) = k.strip_prefix("output.task0.end.") {
                    if params.iter().any(|p| p == name) {
                        state
                            .tensors
                            .tensors
                            .insert(format!("anchor.{name}"), HostTensor::f32(vec![t.to_f32().len()], t.to_f32()));
                    }
                }
            }
        }
        _ => return Ok(()),
    }
    algo.restore(state, learner, ctx).map_err(|e| case.fail(format!("restoring the reference's algorithm state: {e}")))
}

/// The rows and slices task 1's steps may not move (the reference's `trainable_row_ranges`,
/// spelled out again): codebook rows of task 0, and the other tasks' slices of the task-specific
/// mode factors. Each such tensor is a record: the number of frozen rows that moved (must be 0).
fn check_frozen_rows(
    case: &mut Case,
    cfg: &ResolvedConfig,
    before: &StateDict,
    after: &StateDict,
) -> Result<(), ParityError> {
    let sw = &cfg.switches;
    let codebook_frozen = if sw.optimize_prompts {
        slot_window(sw.prompt_task_count, 1, cfg.size.skills_per_task, true).frozen
    } else {
        0
    };
    let factors = sw.ma_task_specific && cfg.ablation.mode_approx;
    for (name, t) in &before.tensors {
        let is_factor = name == "CP_lambda" || name.ends_with(".CP_attention") || name.ends_with(".mlp_CP");
        let rows: Vec<usize> = if name.starts_with("prompt.") {
            (0..codebook_frozen).collect()
        } else if factors && is_factor {
            (0..t.shape[0]).filter(|&r| r != 1).collect()
        } else {
            continue;
        };
        if rows.is_empty() {
            continue;
        }
        let (a, b) = (t.to_f32(), after.get(name).map_err(|e| case.fail(e.to_string()))?.to_f32());
        let per_row = a.len() / t.shape[0].max(1);
        let moved =
            rows.iter().filter(|&&r| a[r * per_row..(r + 1) * per_row] != b[r * per_row..(r + 1) * per_row]).count();
        case.records.push(Record {
            case: case.name.clone(),
            name: format!("frozen.{name}"),
            max_abs: moved as f64,
            max_rel: moved as f64,
            tolerance: 0.0,
            bound: 0.0,
            pass: moved == 0,
            exact: None,
        });
    }
    Ok(())
}
