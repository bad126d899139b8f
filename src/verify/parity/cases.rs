//! The Rust side of every case kind: build the module or policy from the case's parameters, run
//! it on the case's inputs, and compare what the reference stored ([`run`] dispatches on the
//! case's `kind`). Modules: temporal masks and encodings, attention (both mode-approximation forms
//! and none, both prompt masks), feed-forwards, the codebook's Gram-Schmidt, top-C and
//! orthogonality penalty, the GMM head, spatial softmax, the ResNet encoder. Whole policies:
//! SPECI and the three baselines (forward hooks, loss, gradients, BatchNorm statistics, control
//! steps with and without autodiff). Training: 20 AdamW steps of SPECI.

use super::case::Case;
use super::{ParityError, FORWARD_TOL, GRAD_TOL, TRAIN_REL_TOL};
use crate::config::{PromptMask, ResolvedConfig};
use crate::model::codebook::{gram_schmidt, ortho_penalty, select_top_c, slot_window};
use crate::model::layers::perception::Observation;
use crate::model::layers::{
    block_causal_mask, gmm_log_prob, gmm_nll, inv_freq, position_encoding, prompt_mask, AttentionDims, FeedForward,
    GmmHead, ModeApproxFeedForward, PromptAttention, ResnetEncoder, SelfAttention, SpatialSoftmax,
};
use crate::model::mode_approx::ModeApprox;
use crate::model::resnet_rnn::ResnetRnnPolicy;
use crate::model::resnet_t::ResnetTPolicy;
use crate::model::speci::{LatentQueue, SpeciPolicy, TOKENS_PER_STEP};
use crate::model::state::{named_values, HostTensor, IntoAny, ParamTable, VarBuilder};
use crate::model::train::{AdamW, AdamWConfig, Membership};
use crate::model::vit_t::VitTPolicy;
use burn::tensor::Tensor;

/// Run the Rust side of `case` (by `params.kind`) and record every comparison. Errors only when
/// the case cannot be compared (missing tensor, shape mismatch, unloadable parameters, a tensor
/// left uncompared); out-of-tolerance values are records with `pass = false`.
pub fn run(case: &mut Case) -> Result<(), ParityError> {
    let kind = case.param_str("kind")?.to_owned();
    match kind.as_str() {
        "temporal" => temporal(case),
        "self_attention" => self_attention(case),
        "prompt_attention" => prompt_attention(case),
        "ff_mode_approx" => ff_mode_approx(case),
        "ff_plain" => ff_plain(case),
        "delta_w" => delta_w(case),
        "gram_schmidt" => gram_schmidt_case(case),
        "select_top_c" => select_top_c_case(case),
        "ortho_penalty" => ortho_penalty_case(case),
        "gmm_head" => gmm_head(case),
        "spatial_softmax" => spatial_softmax(case),
        "resnet_encoder" => resnet_encoder(case),
        "model" => match case.config()?.policy.as_str() {
            "speci" => speci_model(case),
            "resnet_t" => resnet_t(case),
            "resnet_rnn" => resnet_rnn(case),
            "vit_t" => vit_t(case),
            other => Err(case.fail(format!("config.policy: unknown policy `{other}`"))),
        },
        "train" => train(case),
        "lifelong" => super::lifelong::lifelong(case),
        other => Err(case.fail(format!("parameter `kind`: unknown case kind `{other}`"))),
    }?;
    let unchecked = case.unchecked();
    if !unchecked.is_empty() {
        return Err(case.fail(format!("tensors never compared: {unchecked:?}")));
    }
    Ok(())
}

// -------------------------------------------------------------------------------------------
// modules
// -------------------------------------------------------------------------------------------

fn dims(cfg: &ResolvedConfig) -> AttentionDims {
    let s = &cfg.size;
    AttentionDims { dim: s.embed_size, heads: s.num_heads, head_size: s.head_output_size, dropout: s.dropout }
}

/// The mode approximation of an attention case: `ma.*` in its state dict, none for form `none`.
fn mode_approx(case: &Case, cfg: &ResolvedConfig, vb: &VarBuilder) -> Result<Option<ModeApprox>, ParityError> {
    Ok((case.param_str("form")? != "none").then(|| ModeApprox::new(&vb.pp("ma"), cfg)))
}

fn prompt_mask_kind(case: &Case) -> Result<PromptMask, ParityError> {
    match case.param_str("mask")? {
        "aligned" => Ok(PromptMask::Aligned),
        "misaligned" => Ok(PromptMask::Misaligned),
        other => Err(case.fail(format!("parameter `mask`: expected aligned or misaligned, got `{other}`"))),
    }
}

/// Differentiate sum(y * cotangent) and compare `output.y` and every gradient.
fn check_y<const D: usize>(case: &mut Case, table: &ParamTable, y: Tensor<D>) -> Result<(), ParityError>
where
    Tensor<D>: IntoAny,
{
    case.check("output.y", y.clone(), FORWARD_TOL)?;
    let grads = case.cotangent_loss(vec![("y", y.into_any())])?.backward();
    case.check_grads(table, &grads, GRAD_TOL)
}

fn temporal(case: &mut Case) -> Result<(), ParityError> {
    let cfg = case.config()?.clone();
    let (t, e, m) = (cfg.size.seq_len, cfg.size.embed_size, TOKENS_PER_STEP);
    let pe = position_encoding(&inv_freq(e, 10.0), t, &case.device);
    case.check("output.position_encoding", pe, FORWARD_TOL)?;
    let bad = |e: String| ParityError::Case { case: case.name.clone(), message: e };
    let masks = [
        ("output.block_causal_mask", block_causal_mask(t, m)),
        (
            "output.prompt_mask_misaligned",
            prompt_mask(t, m, t * m, PromptMask::Misaligned).map_err(|e| bad(e.to_string()))?,
        ),
        ("output.prompt_mask_aligned", prompt_mask(t, m, t * m, PromptMask::Aligned).map_err(|e| bad(e.to_string()))?),
        ("output.prompt_mask_pooled", prompt_mask(t, m, 1, PromptMask::Aligned).map_err(|e| bad(e.to_string()))?),
    ];
    for (key, mask) in masks {
        let got = HostTensor::f32(vec![mask.rows, mask.cols], mask.allowed.iter().map(|&a| a as u8 as f32).collect());
        case.check_host(key, &got, 0.0)?; // masks are exact
    }
    Ok(())
}

fn self_attention(case: &mut Case) -> Result<(), ParityError> {
    let cfg = case.config()?.clone();
    let vb = case.var_builder();
    let ma = mode_approx(case, &cfg, &vb)?;
    let block = SelfAttention::new(&vb.pp("block"), dims(&cfg), ma.as_ref());
    let table = case.finish_builder(vb)?;
    let x = case.input::<3>("x")?;
    let mask = block_causal_mask(cfg.size.seq_len, TOKENS_PER_STEP).to_tensor(&case.device);
    let y = block.forward(x, Some(&mask), ma.as_ref(), true);
    check_y(case, &table, y)
}

fn prompt_attention(case: &mut Case) -> Result<(), ParityError> {
    let cfg = case.config()?.clone();
    let kind = prompt_mask_kind(case)?;
    let vb = case.var_builder();
    let ma = mode_approx(case, &cfg, &vb)?;
    let block = PromptAttention::new(&vb.pp("block"), dims(&cfg), ma.as_ref());
    let table = case.finish_builder(vb)?;
    let (x, pk, pv) = (case.input::<3>("x")?, case.input::<4>("pk")?, case.input::<4>("pv")?);
    let n = cfg.size.seq_len * TOKENS_PER_STEP;
    let mask = prompt_mask(cfg.size.seq_len, TOKENS_PER_STEP, n, kind)
        .map_err(|e| case.fail(e.to_string()))?
        .to_tensor(&case.device);
    let y = block.forward(x, Some(&mask), ma.as_ref(), Some((pk, pv)), true);
    check_y(case, &table, y)
}

fn ff_mode_approx(case: &mut Case) -> Result<(), ParityError> {
    let cfg = case.config()?.clone();
    let vb = case.var_builder();
    let ma = ModeApprox::new(&vb.pp("ma"), &cfg);
    let e = cfg.size.embed_size;
    let block =
        ModeApproxFeedForward::new(&vb.pp("block"), e, 4 * e, cfg.size.dropout, cfg.switches.cp_mlp_dropout, &ma)
            .map_err(|e| case.fail(e.to_string()))?;
    let table = case.finish_builder(vb)?;
    let y = block.forward(case.input::<3>("x")?, &ma, true);
    check_y(case, &table, y)
}

fn ff_plain(case: &mut Case) -> Result<(), ParityError> {
    let cfg = case.config()?.clone();
    let vb = case.var_builder();
    let block = FeedForward::new(&vb, cfg.size.embed_size, cfg.size.mlp_hidden_size, cfg.size.dropout);
    let table = case.finish_builder(vb)?;
    let y = block.forward(case.input::<3>("x")?, true);
    check_y(case, &table, y)
}

fn delta_w(case: &mut Case) -> Result<(), ParityError> {
    let cfg = case.config()?.clone();
    let vb = case.var_builder();
    let ma = ModeApprox::new(&vb.pp("ma"), &cfg);
    let block = SelfAttention::new(&vb.pp("block"), dims(&cfg), Some(&ma));
    case.finish_builder(vb)?;
    let factor =
        block.cp_attention.as_ref().ok_or_else(|| case.fail("the attention block has no CP_attention factor"))?;
    let delta = ma.reconstruct_delta(factor);
    case.check("output.delta_w", delta, FORWARD_TOL)
}

fn gram_schmidt_case(case: &mut Case) -> Result<(), ParityError> {
    let (start, end) = (case.param_usize("start")?, case.param_usize("end")?);
    let rows = case.host("input.rows")?.clone();
    let draws = case.host("input.draws")?.to_f32();
    let cols = *rows.shape.get(1).ok_or_else(|| case.fail("input.rows: expected rank 2"))?;
    let mut next = draws.chunks_exact(cols).map(|c| c.to_vec());
    let mut wrong_width = false;
    let out = gram_schmidt(&rows.to_f32(), cols, start, end, |d| {
        wrong_width |= d != cols;
        next.next().unwrap_or_else(|| vec![0.0; d])
    })
    .map_err(|e| case.fail(e.to_string()))?;
    let unused = next.count();
    if wrong_width || unused != 0 {
        return Err(case.fail(format!("Rust used a different number of draws than the reference ({unused} left over)")));
    }
    case.check_host("output.rows", &HostTensor::f32(rows.shape.clone(), out), FORWARD_TOL)
}

fn select_top_c_case(case: &mut Case) -> Result<(), ParityError> {
    let top_c = case.param_usize("top_c")?;
    let (q, k, a) = (case.input::<3>("query")?, case.input::<2>("keys")?, case.input::<2>("attn")?);
    let alpha = select_top_c(q, k, a, top_c);
    case.check("output.alpha", alpha.clone(), FORWARD_TOL)?;
    let grads = case.cotangent_loss(vec![("alpha", alpha.into_any())])?.backward();
    case.check_grads(&ParamTable::default(), &grads, GRAD_TOL)
}

fn ortho_penalty_case(case: &mut Case) -> Result<(), ParityError> {
    let p = ortho_penalty(case.input::<2>("x")?);
    case.check("output.penalty", p.clone(), FORWARD_TOL)?;
    let grads = case.cotangent_loss(vec![("penalty", p.into_any())])?.backward();
    case.check_grads(&ParamTable::default(), &grads, GRAD_TOL)
}

fn gmm_head(case: &mut Case) -> Result<(), ParityError> {
    let cfg = case.config()?.clone();
    let s = &cfg.size;
    let vb = case.var_builder();
    let head = GmmHead::new(&vb, s.embed_size, 7, s.gmm_hidden, s.gmm_layers, s.gmm_modes, s.gmm_min_std);
    let table = case.finish_builder(vb)?;
    let (x, action) = (case.input::<3>("x")?, case.input::<3>("action")?);
    let p = head.forward(x);
    let log_prob = gmm_log_prob(&p, action.clone());
    let nll = gmm_nll(&p, action);
    case.check("output.means", p.means.clone(), FORWARD_TOL)?;
    case.check("output.stds", p.stds.clone(), FORWARD_TOL)?;
    case.check("output.logits", p.logits.clone(), FORWARD_TOL)?;
    case.check("output.log_prob", log_prob.clone(), FORWARD_TOL)?;
    case.check("output.nll", nll.clone(), FORWARD_TOL)?;
    let outputs = vec![
        ("means", p.means.into_any()),
        ("stds", p.stds.into_any()),
        ("logits", p.logits.into_any()),
        ("log_prob", log_prob.into_any()),
        ("nll", nll.into_any()),
    ];
    let grads = case.cotangent_loss(outputs)?.backward();
    case.check_grads(&table, &grads, GRAD_TOL)
}

fn spatial_softmax(case: &mut Case) -> Result<(), ParityError> {
    let (c, h, w, k) = (
        case.param_usize("channels")?,
        case.param_usize("height")?,
        case.param_usize("width")?,
        case.param_usize("num_kp")?,
    );
    let vb = case.var_builder();
    let ss = SpatialSoftmax::new(&vb, c, h, w, k);
    let table = case.finish_builder(vb)?;
    // The coordinate grids Rust computes equal the reference's buffers.
    let (px, py) = crate::model::layers::resnet::spatial_grid(h, w);
    case.check_host("param.pos_x", &HostTensor::f32(vec![1, h * w], px), FORWARD_TOL)?;
    case.check_host("param.pos_y", &HostTensor::f32(vec![1, h * w], py), FORWARD_TOL)?;
    let y = ss.forward(case.input::<4>("x")?);
    check_y(case, &table, y)
}

fn resnet_encoder(case: &mut Case) -> Result<(), ParityError> {
    let cfg = case.config()?.clone();
    let s = &cfg.size;
    let vb = case.var_builder();
    let enc = ResnetEncoder::new(&vb, s.image_size, s.resnet_width, s.text_dim, s.embed_size);
    let table = case.finish_builder(vb)?;
    let (x, lang) = (case.input::<4>("x")?, case.input::<2>("lang")?);
    let y: Tensor<2> = enc.forward(x, lang, true);
    check_y(case, &table, y)
}

// -------------------------------------------------------------------------------------------
// whole policies
// -------------------------------------------------------------------------------------------

fn speci_model(case: &mut Case) -> Result<(), ParityError> {
    let cfg = case.config()?.clone();
    let tasks = case.param_usize("tasks_expanded")?;
    let vb = case.var_builder();
    let mut policy = SpeciPolicy::new(&vb, &cfg).map_err(|e| case.model_err(e))?;
    let table = case.finish_builder(vb)?;
    policy.set_task(tasks).map_err(|e| case.model_err(e))?;

    let obs = case.observation()?;
    let task_emb = case.input::<2>("task_emb")?;
    let out = policy.forward(&obs, task_emb, true);
    let (loss, nll) = policy.loss(&out, case.constant::<3>("input.actions")?);

    case.check("output.hook.encoders.0", out.encoded.cameras[0].clone(), FORWARD_TOL)?;
    case.check("output.hook.encoders.1", out.encoded.cameras[1].clone(), FORWARD_TOL)?;
    case.check("output.hook.language_encoder", out.encoded.language.clone(), FORWARD_TOL)?;
    case.check("output.hook.extra_encoder", out.encoded.extra.clone(), FORWARD_TOL)?;
    let first_hook =
        if cfg.ablation.hier { "output.hook.temporal_transformer_skill" } else { "output.hook.temporal_transformer" };
    case.check(first_hook, out.first.clone(), FORWARD_TOL)?;
    if let Some(action) = &out.action {
        case.check("output.hook.temporal_transformer_action", action.clone(), FORWARD_TOL)?;
    }
    for (i, alpha) in out.alphas.iter().enumerate() {
        case.check(&format!("output.alpha.{i}"), alpha.clone(), FORWARD_TOL)?;
    }
    case.check("output.prompt_loss", out.prompt_loss.clone(), FORWARD_TOL)?;
    case.check_head(&out.head, nll, loss.clone())?;
    case.check_grads(&table, &loss.backward(), GRAD_TOL)?;
    // The training forward updated BatchNorm's running statistics (momentum 0.1, unbiased variance).
    for (i, enc) in policy.perception.encoders.iter().enumerate() {
        case.check_batch_norms(&format!("encoders.{i}"), enc.batch_norms())?;
    }
    let mut queue = LatentQueue::new(cfg.size.seq_len, cfg.switches.queue_padding);
    case.check_act_steps(|obs, emb| policy.step(&mut queue, obs, emb))?;
    case.check_act_steps_plain(table.export(&policy), |vb| {
        let mut plain = SpeciPolicy::new(vb, &cfg)?;
        plain.set_task(tasks)?;
        Ok(plain)
    })
}

/// The baselines have no auxiliary loss: the reference stores a zero prompt loss.
fn no_aux_loss(case: &mut Case) -> Result<(), ParityError> {
    case.check_host("output.prompt_loss", &HostTensor::f32(vec![1], vec![0.0]), 0.0)
}

fn resnet_t(case: &mut Case) -> Result<(), ParityError> {
    let cfg = case.config()?.clone();
    let vb = case.var_builder();
    let policy = ResnetTPolicy::new(&vb, &cfg).map_err(|e| case.model_err(e))?;
    let table = case.finish_builder(vb)?;
    let obs = case.observation()?;
    let out = policy.forward(&obs, case.input::<2>("task_emb")?, true);
    let loss = policy.loss(&out, case.constant::<3>("input.actions")?);
    case.check("output.hook.encoders.0", out.encoded.cameras[0].clone(), FORWARD_TOL)?;
    case.check("output.hook.encoders.1", out.encoded.cameras[1].clone(), FORWARD_TOL)?;
    case.check("output.hook.language_encoder", out.encoded.language.clone(), FORWARD_TOL)?;
    case.check("output.hook.extra_encoder", out.encoded.extra.clone(), FORWARD_TOL)?;
    case.check("output.hook.temporal_transformer", out.decoded.clone(), FORWARD_TOL)?;
    case.check_head(&out.head, loss.clone(), loss.clone())?;
    no_aux_loss(case)?;
    case.check_grads(&table, &loss.backward(), GRAD_TOL)?;
    for (i, enc) in policy.perception.encoders.iter().enumerate() {
        case.check_batch_norms(&format!("encoders.{i}"), enc.batch_norms())?;
    }
    let mut queue = ResnetTPolicy::queue(&cfg);
    case.check_act_steps(|obs, emb| policy.step(&mut queue, obs, emb))?;
    case.check_act_steps_plain(table.export(&policy), |vb| ResnetTPolicy::new(vb, &cfg))
}

fn resnet_rnn(case: &mut Case) -> Result<(), ParityError> {
    let cfg = case.config()?.clone();
    let vb = case.var_builder();
    let policy = ResnetRnnPolicy::new(&vb, &cfg);
    let table = case.finish_builder(vb)?;
    let obs = case.observation()?;
    let out = policy.forward(&obs, case.input::<2>("task_emb")?, true);
    let loss = policy.loss(&out, case.constant::<3>("input.actions")?);
    case.check("output.hook.encoders.0", out.cameras[0].clone(), FORWARD_TOL)?;
    case.check("output.hook.encoders.1", out.cameras[1].clone(), FORWARD_TOL)?;
    case.check("output.hook.language_encoder", out.language.clone(), FORWARD_TOL)?;
    case.check("output.hook.rnn", out.rnn.clone(), FORWARD_TOL)?;
    case.check_head(&out.head, loss.clone(), loss.clone())?;
    no_aux_loss(case)?;
    case.check_grads(&table, &loss.backward(), GRAD_TOL)?;
    for (i, enc) in policy.encoders.iter().enumerate() {
        case.check_batch_norms(&format!("encoders.{i}"), enc.batch_norms())?;
    }
    let mut state = None;
    case.check_act_steps(|obs, emb| policy.step(&mut state, obs, emb))?;
    case.check_act_steps_plain(table.export(&policy), |vb| Ok(ResnetRnnPolicy::new(vb, &cfg)))
}

fn vit_t(case: &mut Case) -> Result<(), ParityError> {
    let cfg = case.config()?.clone();
    let vb = case.var_builder();
    let policy = VitTPolicy::new(&vb, &cfg).map_err(|e| case.model_err(e))?;
    let table = case.finish_builder(vb)?;
    let obs = case.observation()?;
    let out = policy.forward(&obs, case.input::<2>("task_emb")?, true);
    let loss = policy.loss(&out, case.constant::<3>("input.actions")?);
    case.check("output.hook.encoders.0", out.patches[0].clone(), FORWARD_TOL)?;
    case.check("output.hook.encoders.1", out.patches[1].clone(), FORWARD_TOL)?;
    case.check("output.hook.spatial_transformer", out.spatial.clone(), FORWARD_TOL)?;
    case.check("output.hook.extra_encoder", out.extra.clone(), FORWARD_TOL)?;
    case.check("output.hook.temporal_transformer", out.temporal.clone(), FORWARD_TOL)?;
    case.check_head(&out.head, loss.clone(), loss.clone())?;
    no_aux_loss(case)?;
    case.check_grads(&table, &loss.backward(), GRAD_TOL)?;
    for (i, enc) in policy.encoders.iter().enumerate() {
        case.check_batch_norms(
            &format!("encoders.{i}"),
            vec![("conv.1".to_owned(), &enc.conv_bn), ("bn".to_owned(), &enc.bn)],
        )?;
    }
    let mut queue = VitTPolicy::queue(&cfg);
    case.check_act_steps(|obs, emb| policy.step(&mut queue, obs, emb))?;
    case.check_act_steps_plain(table.export(&policy), |vb| VitTPolicy::new(vb, &cfg))
}

// -------------------------------------------------------------------------------------------
// training
// -------------------------------------------------------------------------------------------

/// Training batch `i` of a training case (`input.batch<i>.*`): observation, task embedding, actions.
pub fn training_batch(case: &Case, i: usize) -> Result<(Observation, Tensor<2>, Tensor<3>), ParityError> {
    case.stored_batch(&format!("input.batch{i}."))
}

/// `steps` AdamW steps (the reference's settings at `lr`) of the whole SPECI from the case's
/// `param.*`, alternating `input.batch0` / `input.batch1`: per-step loss and pre-clipping
/// gradient norm (relative), then the tracked parameters `output.final.*` (gradient bound:
/// each step moves a parameter by an Adam-normalised function of its gradient).
fn train(case: &mut Case) -> Result<(), ParityError> {
    let cfg = case.config()?.clone();
    let tasks = case.param_usize("tasks_expanded")?;
    let steps = case.param_usize("steps")?;
    let lr = case.params["lr"].as_f64().ok_or_else(|| case.fail("parameter `lr`: expected a number"))?;
    let vb = case.var_builder();
    let mut policy = SpeciPolicy::new(&vb, &cfg).map_err(|e| case.model_err(e))?;
    let table = case.finish_builder(vb)?;
    policy.set_task(tasks).map_err(|e| case.model_err(e))?;

    let frozen = slot_window(cfg.switches.prompt_task_count, tasks, cfg.size.skills_per_task, true).frozen;
    let mut membership = Membership::for_codebook(&table, cfg.switches.optimize_prompts, frozen);
    if cfg.switches.ma_task_specific {
        membership = membership.with_task_factors(&table, tasks);
    }
    let mut opt = AdamW::new(AdamWConfig { lr, ..AdamWConfig::default() }, membership);
    let batches = [training_batch(case, 0)?, training_batch(case, 1)?];
    let (mut losses, mut norms) = (Vec::new(), Vec::new());
    for step in 0..steps {
        let (obs, emb, actions) = &batches[step % 2];
        let out = policy.forward(obs, emb.clone(), true);
        let (loss, _) = policy.loss(&out, actions.clone());
        losses.push(loss.clone().into_scalar::<f32>() as f64);
        let grads = loss.backward();
        let (next, norm) = opt.step(policy, &grads);
        policy = next;
        norms.push(norm);
    }
    case.check_training_series("losses", &losses, TRAIN_REL_TOL)?;
    case.check_training_series("grad_norms", &norms, TRAIN_REL_TOL)?;
    let by_name = named_values(&policy, &table);
    let finals: Vec<String> =
        case.tensors.tensors.keys().filter_map(|k| k.strip_prefix("output.final.").map(str::to_owned)).collect();
    for key in finals {
        let got = by_name.get(&key).ok_or_else(|| case.fail(format!("no parameter `{key}`")))?.clone();
        case.check_training_tensor(&format!("final.{key}"), &got, GRAD_TOL)?;
    }
    Ok(())
}
