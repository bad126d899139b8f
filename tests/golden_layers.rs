//! Golden parity of the model's building blocks: every module case in golden/ (forward outputs
//! and the gradients of loss = sum(output * cotangent) w.r.t. every parameter and input),
//! computed by burn (Flex backend, autodiff) against the PyTorch reference. No Python needed.
//!
//! Tolerances (f32, architecture.md "Parity contract"): forward max-abs <= 1e-5 and gradients
//! <= 1e-4, both at unit scale (the bound is tol x max(1, max |expected|), so a tensor of
//! magnitude 16 gets 16x the bound, the same relative precision). Every case uses exactly these
//! bounds; none needed a looser one. Run with `-- --nocapture` for the per-tensor table.

mod golden_support;

use burn::tensor::Tensor;
use golden_support::{case_config, case_field, Case, FORWARD_TOL, GRAD_TOL};
use speci::config::{PromptMask, ResolvedConfig};
use speci::model::codebook::{gram_schmidt, ortho_penalty, select_top_c};
use speci::model::layers::{
    block_causal_mask, gmm_log_prob, gmm_nll, inv_freq, position_encoding, prompt_mask, AttentionDims,
    FeedForward, GmmHead, ModeApproxFeedForward, PromptAttention, ResnetEncoder, SelfAttention, SpatialSoftmax,
};
use speci::model::mode_approx::ModeApprox;
use speci::model::state::{HostTensor, IntoAny};

/// Tokens per step of the SPECI decoders: [lang, joint, gripper, agentview, eye_in_hand].
const M: usize = 5;

fn dims(cfg: &ResolvedConfig) -> AttentionDims {
    let s = &cfg.size;
    AttentionDims { dim: s.embed_size, heads: s.num_heads, head_size: s.head_output_size, dropout: s.dropout }
}

/// Mode approximation of a golden module case: `ma.*` in the case's state dict, none for form `none`.
fn mode_approx(cfg: &ResolvedConfig, form: &str, vb: &speci::model::VarBuilder) -> Option<ModeApprox> {
    (form != "none").then(|| ModeApprox::new(&vb.pp("ma"), cfg))
}

#[test]
fn temporal_position_encoding_and_masks() {
    let mut case = Case::open("temporal");
    let cfg = case_config("temporal");
    let (t, e) = (cfg.size.seq_len, cfg.size.embed_size);
    let pe = position_encoding(&inv_freq(e, 10.0), t, &case.device);
    case.check("output.position_encoding", pe, FORWARD_TOL);
    let masks = [
        ("output.block_causal_mask", block_causal_mask(t, M)),
        ("output.prompt_mask_misaligned", prompt_mask(t, M, t * M, PromptMask::Misaligned).unwrap()),
        ("output.prompt_mask_aligned", prompt_mask(t, M, t * M, PromptMask::Aligned).unwrap()),
        ("output.prompt_mask_pooled", prompt_mask(t, M, 1, PromptMask::Aligned).unwrap()),
    ];
    for (key, mask) in masks {
        let got = HostTensor::f32(vec![mask.rows, mask.cols], mask.allowed.iter().map(|&a| a as u8 as f32).collect());
        // Masks are exact: zero tolerance.
        case.check_host(key, &got, 0.0);
    }
    assert!(prompt_mask(t, M, 1, PromptMask::Misaligned).is_err(), "misaligned mask needs one prefix per token");
    case.report();
}

fn self_attention_case(form: &str) {
    let name = format!("self_attention_{form}");
    let mut case = Case::open(&name);
    let cfg = case_config(&name);
    let vb = case.params("");
    let ma = mode_approx(&cfg, form, &vb);
    let block = SelfAttention::new(&vb.pp("block"), dims(&cfg), ma.as_ref());
    let table = vb.finish().unwrap_or_else(|e| panic!("{name}: {e}"));
    let x = case.input::<3>("x");
    let mask = block_causal_mask(cfg.size.seq_len, M).to_tensor(&case.device);
    let y = block.forward(x, Some(&mask), ma.as_ref(), true);
    case.check("output.y", y.clone(), FORWARD_TOL);
    let grads = case.cotangent_loss(vec![("y", y.into_any())]).backward();
    case.check_grads(&table, &grads, GRAD_TOL);
    case.report();
}

#[test]
fn self_attention_tucker() {
    self_attention_case("tucker");
}

#[test]
fn self_attention_cp() {
    self_attention_case("cp");
}

#[test]
fn self_attention_none() {
    self_attention_case("none");
}

fn prompt_attention_case(form: &str, kind: PromptMask) {
    let kind_name = match kind { PromptMask::Aligned => "aligned", PromptMask::Misaligned => "misaligned" };
    let name = format!("prompt_attention_{form}_{kind_name}");
    let mut case = Case::open(&name);
    let cfg = case_config(&name);
    let vb = case.params("");
    let ma = mode_approx(&cfg, form, &vb);
    let block = PromptAttention::new(&vb.pp("block"), dims(&cfg), ma.as_ref());
    let table = vb.finish().unwrap_or_else(|e| panic!("{name}: {e}"));
    let (x, pk, pv) = (case.input::<3>("x"), case.input::<4>("pk"), case.input::<4>("pv"));
    let n = cfg.size.seq_len * M;
    let mask = prompt_mask(cfg.size.seq_len, M, n, kind).unwrap().to_tensor(&case.device);
    let y = block.forward(x, Some(&mask), ma.as_ref(), Some((pk, pv)), true);
    case.check("output.y", y.clone(), FORWARD_TOL);
    let grads = case.cotangent_loss(vec![("y", y.into_any())]).backward();
    case.check_grads(&table, &grads, GRAD_TOL);
    case.report();
}

#[test]
fn prompt_attention_tucker_aligned() {
    prompt_attention_case("tucker", PromptMask::Aligned);
}

#[test]
fn prompt_attention_tucker_misaligned() {
    prompt_attention_case("tucker", PromptMask::Misaligned);
}

#[test]
fn prompt_attention_cp_aligned() {
    prompt_attention_case("cp", PromptMask::Aligned);
}

#[test]
fn prompt_attention_cp_misaligned() {
    prompt_attention_case("cp", PromptMask::Misaligned);
}

#[test]
fn prompt_attention_none_aligned() {
    prompt_attention_case("none", PromptMask::Aligned);
}

#[test]
fn prompt_attention_none_misaligned() {
    prompt_attention_case("none", PromptMask::Misaligned);
}

fn ff_mode_approx_case(form: &str) {
    let name = format!("ff_mode_approx_{form}");
    let mut case = Case::open(&name);
    let cfg = case_config(&name);
    let vb = case.params("");
    let ma = ModeApprox::new(&vb.pp("ma"), &cfg);
    let e = cfg.size.embed_size;
    let block = ModeApproxFeedForward::new(&vb.pp("block"), e, 4 * e, cfg.size.dropout, cfg.switches.cp_mlp_dropout, &ma).unwrap();
    let table = vb.finish().unwrap_or_else(|err| panic!("{name}: {err}"));
    let x = case.input::<3>("x");
    let y = block.forward(x, &ma, true);
    case.check("output.y", y.clone(), FORWARD_TOL);
    let grads = case.cotangent_loss(vec![("y", y.into_any())]).backward();
    case.check_grads(&table, &grads, GRAD_TOL);
    case.report();
}

#[test]
fn ff_mode_approx_tucker() {
    ff_mode_approx_case("tucker");
}

#[test]
fn ff_mode_approx_cp() {
    ff_mode_approx_case("cp");
}

#[test]
fn ff_plain() {
    let mut case = Case::open("ff_plain");
    let cfg = case_config("ff_plain");
    let vb = case.params("");
    let block = FeedForward::new(&vb, cfg.size.embed_size, cfg.size.mlp_hidden_size, cfg.size.dropout);
    let table = vb.finish().unwrap_or_else(|e| panic!("ff_plain: {e}"));
    let x = case.input::<3>("x");
    let y = block.forward(x, true);
    case.check("output.y", y.clone(), FORWARD_TOL);
    let grads = case.cotangent_loss(vec![("y", y.into_any())]).backward();
    case.check_grads(&table, &grads, GRAD_TOL);
    case.report();
}

fn delta_w_case(form: &str) {
    let name = format!("delta_w_{form}");
    let mut case = Case::open(&name);
    let cfg = case_config(&name);
    let vb = case.params("");
    let ma = ModeApprox::new(&vb.pp("ma"), &cfg);
    let block = SelfAttention::new(&vb.pp("block"), dims(&cfg), Some(&ma));
    vb.finish().unwrap_or_else(|e| panic!("{name}: {e}"));
    let delta = ma.reconstruct_delta(block.cp_attention.as_ref().unwrap());
    case.check("output.delta_w", delta, FORWARD_TOL);
    case.report();
}

#[test]
fn delta_w_tucker() {
    delta_w_case("tucker");
}

#[test]
fn delta_w_cp() {
    delta_w_case("cp");
}

#[test]
fn gram_schmidt_from_recorded_draws() {
    let mut case = Case::open("gram_schmidt");
    let (start, end) = (case_field("gram_schmidt", "start"), case_field("gram_schmidt", "end"));
    let rows = case.host("input.rows").clone();
    let draws = case.host("input.draws").to_f32();
    let cols = rows.shape[1];
    let mut next = draws.chunks_exact(cols).map(|c| c.to_vec());
    let out = gram_schmidt(&rows.to_f32(), cols, start, end, |d| {
        assert_eq!(d, cols);
        next.next().expect("the reference drew exactly the recorded vectors")
    })
    .unwrap();
    assert!(next.next().is_none(), "Rust used fewer draws than the reference");
    case.check_host("output.rows", &HostTensor::f32(rows.shape.clone(), out), FORWARD_TOL);
    case.report();
}

#[test]
fn select_top_c_weights() {
    let mut case = Case::open("select_top_c");
    let top_c = case_field("select_top_c", "top_c");
    let (q, k, a) = (case.input::<3>("query"), case.input::<2>("keys"), case.input::<2>("attn"));
    let alpha = select_top_c(q, k, a, top_c);
    case.check("output.alpha", alpha.clone(), FORWARD_TOL);
    let grads = case.cotangent_loss(vec![("alpha", alpha.into_any())]).backward();
    case.check_grads(&Default::default(), &grads, GRAD_TOL);
    case.report();
}

#[test]
fn ortho_penalty_value_and_grad() {
    let mut case = Case::open("ortho_penalty");
    let x = case.input::<2>("x");
    let p = ortho_penalty(x);
    case.check("output.penalty", p.clone(), FORWARD_TOL);
    let grads = case.cotangent_loss(vec![("penalty", p.into_any())]).backward();
    case.check_grads(&Default::default(), &grads, GRAD_TOL);
    case.report();
}

#[test]
fn gmm_head_and_nll() {
    let mut case = Case::open("gmm_head");
    let cfg = case_config("gmm_head");
    let s = &cfg.size;
    let vb = case.params("");
    let head = GmmHead::new(&vb, s.embed_size, 7, s.gmm_hidden, s.gmm_layers, s.gmm_modes, s.gmm_min_std);
    let table = vb.finish().unwrap_or_else(|e| panic!("gmm_head: {e}"));
    let (x, action) = (case.input::<3>("x"), case.input::<3>("action"));
    let p = head.forward(x);
    let log_prob = gmm_log_prob(&p, action.clone());
    let nll = gmm_nll(&p, action);
    case.check("output.means", p.means.clone(), FORWARD_TOL);
    case.check("output.stds", p.stds.clone(), FORWARD_TOL);
    case.check("output.logits", p.logits.clone(), FORWARD_TOL);
    case.check("output.log_prob", log_prob.clone(), FORWARD_TOL);
    case.check("output.nll", nll.clone(), FORWARD_TOL);
    let outputs = vec![("means", p.means.into_any()), ("stds", p.stds.into_any()), ("logits", p.logits.into_any()),
        ("log_prob", log_prob.into_any()), ("nll", nll.into_any())];
    let grads = case.cotangent_loss(outputs).backward();
    case.check_grads(&table, &grads, GRAD_TOL);
    case.report();
}

#[test]
fn spatial_softmax_non_square() {
    let mut case = Case::open("spatial_softmax");
    let vb = case.params("");
    // The case: 6 channels, a 4 x 5 map, 3 keypoints (so the 1x1 conv is used).
    let ss = SpatialSoftmax::new(&vb, 6, 4, 5, 3);
    let table = vb.finish().unwrap_or_else(|e| panic!("spatial_softmax: {e}"));
    // The coordinate grids Rust computes equal the reference's buffers (loaded above).
    let (px, py) = speci::model::layers::resnet::spatial_grid(4, 5);
    case.check_host("param.pos_x", &HostTensor::f32(vec![1, 20], px), FORWARD_TOL);
    case.check_host("param.pos_y", &HostTensor::f32(vec![1, 20], py), FORWARD_TOL);
    let x = case.input::<4>("x");
    let y = ss.forward(x);
    case.check("output.y", y.clone(), FORWARD_TOL);
    let grads = case.cotangent_loss(vec![("y", y.into_any())]).backward();
    case.check_grads(&table, &grads, GRAD_TOL);
    case.report();
}

#[test]
fn resnet_encoder_with_film() {
    let mut case = Case::open("resnet_encoder");
    let cfg = case_config("resnet_encoder");
    let s = &cfg.size;
    let vb = case.params("");
    let enc = ResnetEncoder::new(&vb, s.image_size, s.resnet_width, s.text_dim, s.embed_size);
    let table = vb.finish().unwrap_or_else(|e| panic!("resnet_encoder: {e}"));
    let (x, lang) = (case.input::<4>("x"), case.input::<2>("lang"));
    let y: Tensor<2> = enc.forward(x, lang, true);
    case.check("output.y", y.clone(), FORWARD_TOL);
    let grads = case.cotangent_loss(vec![("y", y.into_any())]).backward();
    case.check_grads(&table, &grads, GRAD_TOL);
    case.report();
}
