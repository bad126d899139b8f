//! Differential check of the lifelong engine's PackNet hooks against the reference's compact
//! loop (reference_py/speci_ref/lifelong.py, written from reference_spec.md §4), without torch:
//! two tasks of the tiny SPECI (paper variant), each segment from the reference's state
//! (src/verify/parity/lifelong.rs). Sequential, ER, TSP, EWC and the official variant run as
//! live cases (tests/parity_live.rs, `lifelong_hooks_match_reference`); golden/ holds PackNet
//! only, to stay within its size budget.
//!
//! Tolerances, the model's: losses and gradient norms <= 1e-4 relative per step; parameters after
//! the steps 1e-4 at unit scale, both arbitrated by the reference's float64 run of the segment;
//! the codebook expansion 1e-5; owner masks, pruned weights, the evaluation view and the rows a
//! task may not move: exact.

mod golden_support;

use golden_support::check_golden;

#[test]
fn packnet_masks_prune_views_and_frozen_rows() {
    let name = "lifelong_packnet_paper";
    let case = check_golden(name);
    let count = |prefix: &str| case.records.iter().filter(|r| r.name.starts_with(prefix)).count();
    assert!(count("frozen.") > 0, "no frozen rows were checked");
    for segment in ["output.task0.losses", "output.task1.losses", "output.expanded."] {
        assert!(count(segment) > 0, "{segment} was not compared");
    }
    let (masks, views) = (count("output.prune.mask."), count("output.view0."));
    assert!(masks > 0 && masks == views, "masks {masks}, views {views}");
}
