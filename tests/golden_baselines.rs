//! Golden parity of the three baselines (ResNet-T, ResNet-RNN, ViT-T; tiny, `paper` variant):
//! loss, hooked outputs, the gradients of the loss w.r.t. every parameter and the low-dimensional
//! inputs, BatchNorm statistics after the training forward, three eval-mode control steps, and a
//! zero prompt loss (no auxiliary loss). The Rust side is in src/verify/parity/cases.rs.
//!
//! Tolerances as in golden_layers.rs (forward 1e-5, gradients 1e-4, at unit scale).

mod golden_support;

use golden_support::check_golden;

#[test]
fn resnet_t() {
    check_golden("resnet_t");
}

#[test]
fn resnet_rnn() {
    check_golden("resnet_rnn");
}

#[test]
fn vit_t() {
    check_golden("vit_t");
}
