//! Golden parity of the model's building blocks: every module case in golden/ (forward outputs
//! and the gradients of loss = sum(output * cotangent) w.r.t. every parameter and input),
//! computed by burn (Flex backend, autodiff) against the PyTorch reference. No Python needed.
//! The Rust side of each case is in src/verify/parity/cases.rs (shared with live parity).
//!
//! Tolerances (f32, architecture.md "Parity contract"): forward max-abs <= 1e-5 and gradients
//! <= 1e-4, both at unit scale (the bound is tol x max(1, max |expected|), so a tensor of
//! magnitude 16 gets 16x the bound, the same relative precision); masks exact. Every case uses
//! exactly these bounds; none needed a looser one. Run with `-- --nocapture` for the table.

mod golden_support;

use golden_support::{case_config, check_golden};
use speci::config::PromptMask;
use speci::model::layers::prompt_mask;

#[test]
fn temporal_position_encoding_and_masks() {
    check_golden("temporal");
    let t = case_config("temporal").size.seq_len;
    assert!(prompt_mask(t, 5, 1, PromptMask::Misaligned).is_err(), "misaligned mask needs one prefix per token");
}

#[test]
fn self_attention_tucker() {
    check_golden("self_attention_tucker");
}

#[test]
fn self_attention_cp() {
    check_golden("self_attention_cp");
}

#[test]
fn self_attention_none() {
    check_golden("self_attention_none");
}

#[test]
fn prompt_attention_tucker_aligned() {
    check_golden("prompt_attention_tucker_aligned");
}

#[test]
fn prompt_attention_tucker_misaligned() {
    check_golden("prompt_attention_tucker_misaligned");
}

#[test]
fn prompt_attention_cp_aligned() {
    check_golden("prompt_attention_cp_aligned");
}

#[test]
fn prompt_attention_cp_misaligned() {
    check_golden("prompt_attention_cp_misaligned");
}

#[test]
fn prompt_attention_none_aligned() {
    check_golden("prompt_attention_none_aligned");
}

#[test]
fn prompt_attention_none_misaligned() {
    check_golden("prompt_attention_none_misaligned");
}

#[test]
fn ff_mode_approx_tucker() {
    check_golden("ff_mode_approx_tucker");
}

#[test]
fn ff_mode_approx_cp() {
    check_golden("ff_mode_approx_cp");
}

#[test]
fn ff_plain() {
    check_golden("ff_plain");
}

#[test]
fn delta_w_tucker() {
    check_golden("delta_w_tucker");
}

#[test]
fn delta_w_cp() {
    check_golden("delta_w_cp");
}

/// Rows [start, end) re-initialised from the draws the reference recorded (Rust must use
/// exactly those draws).
#[test]
fn gram_schmidt_from_recorded_draws() {
    check_golden("gram_schmidt");
}

#[test]
fn select_top_c_weights() {
    check_golden("select_top_c");
}

#[test]
fn ortho_penalty_value_and_grad() {
    check_golden("ortho_penalty");
}

#[test]
fn gmm_head_and_nll() {
    check_golden("gmm_head");
}

/// Non-square 4 x 5 map, 6 channels, 3 keypoints (so the 1x1 conv is used); the coordinate
/// grids Rust computes equal the reference's buffers.
#[test]
fn spatial_softmax_non_square() {
    check_golden("spatial_softmax");
}

#[test]
fn resnet_encoder_with_film() {
    check_golden("resnet_encoder");
}
