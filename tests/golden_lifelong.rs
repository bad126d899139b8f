//! Differential check of the lifelong engine's algorithm hooks against the reference's compact
//! loop (reference_py/speci_ref/lifelong.py, written from reference_spec.md §4): two tasks of the
//! tiny SPECI (paper variant), each segment from the reference's state (src/verify/parity/lifelong.rs).
//! Sequential is ER without the replay; it and the official variant run as live cases
//! (tests/parity_live.rs, `lifelong_hooks_match_reference`).
//!
//! Tolerances, the model's: losses and gradient norms <= 1e-4 relative per step; parameters after
//! the steps 1e-4 at unit scale, both arbitrated by the reference's float64 run of the segment
//! (measured at the golden seed: worst 8.2e-5 on a FiLM projection weight after task 1, within
//! the bound without the arbitration); the codebook expansion 1e-5; the Fisher diagonal the gradient
//! bound carried through the square; owner masks, pruned weights, evaluation views and the rows
//! a task may not move: exact.

mod golden_support;

use golden_support::check_golden;

fn lifelong(algo: &str) {
    let name = format!("lifelong_{algo}_paper");
    let case = check_golden(&name);
    let frozen = case.records.iter().filter(|r| r.name.starts_with("frozen.")).count();
    assert!(frozen > 0, "{name}: no frozen rows were checked");
    for segment in ["task0", "task1"] {
        assert!(
            case.records.iter().any(|r| r.name == format!("output.{segment}.losses")),
            "{name}: {segment}'s losses were not compared"
        );
    }
}

#[test]
fn er_replays_the_earlier_task_in_the_same_batch() {
    lifelong("er");
}

#[test]
fn packnet_masks_prune_and_views() {
    lifelong("packnet");
    let case = check_golden("lifelong_packnet_paper");
    let masks = case.records.iter().filter(|r| r.name.starts_with("output.prune.mask.")).count();
    let views = case.records.iter().filter(|r| r.name.starts_with("output.view0.")).count();
    assert!(masks > 0 && masks == views, "masks {masks}, views {views}");
}

#[test]
fn tsp_leaves_the_cp_weights_unmasked() {
    lifelong("tsp");
    let case = check_golden("lifelong_tsp_paper");
    assert!(case.records.iter().all(|r| !(r.name.starts_with("output.prune.mask.") && r.name.contains("CP"))));
}

#[test]
fn ewc_fisher_and_penalty() {
    lifelong("ewc");
    let case = check_golden("lifelong_ewc_paper");
    assert!(case.records.iter().any(|r| r.name.starts_with("output.fisher.")));
}
