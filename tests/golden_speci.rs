//! Golden parity of the whole tiny SPECI policy (both variants, after 0, 1 and 2 codebook
//! expansions): the training loss, the hooked outputs of every stage, the selection weights, the
//! gradients of the loss w.r.t. every parameter and the low-dimensional inputs, BatchNorm
//! statistics after the training forward, and three eval-mode control steps through the latent
//! queue (src/verify/parity/cases.rs, `speci_model`).
//!
//! Tolerances as in golden_layers.rs (forward 1e-5, gradients 1e-4, at unit scale).

mod golden_support;

use golden_support::{case_field, check_golden};

fn speci_case(variant: &str, tasks: usize) {
    let name = format!("speci_{variant}_task{tasks}");
    assert_eq!(case_field(&name, "tasks_expanded"), tasks);
    check_golden(&name);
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
