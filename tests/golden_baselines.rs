//! Golden parity of the three baselines (ResNet-T, ResNet-RNN, ViT-T; tiny, `paper` variant):
//! loss, hooked outputs, the gradients of the loss w.r.t. every parameter and the low-dimensional
//! inputs, BatchNorm statistics after the training forward, and three eval-mode control steps.
//!
//! Tolerances as in golden_layers.rs (forward 1e-5, gradients 1e-4, at unit scale).

mod golden_support;

use golden_support::{case_config, Case, FORWARD_TOL, GRAD_TOL};
use speci::model::resnet_rnn::ResnetRnnPolicy;
use speci::model::state::HostTensor;
use speci::model::resnet_t::ResnetTPolicy;
use speci::model::vit_t::VitTPolicy;

/// The baselines have no auxiliary loss: the reference stores a zero prompt loss.
fn no_aux_loss(case: &mut Case) {
    case.check_host("output.prompt_loss", &HostTensor::f32(vec![1], vec![0.0]), 0.0);
}

#[test]
fn resnet_t() {
    let mut case = Case::open("resnet_t");
    let cfg = case_config("resnet_t");
    let vb = case.params("");
    let policy = ResnetTPolicy::new(&vb, &cfg).unwrap();
    let table = vb.finish().unwrap_or_else(|e| panic!("resnet_t: {e}"));
    let obs = case.observation();
    let out = policy.forward(&obs, case.input::<2>("task_emb"), true);
    let loss = policy.loss(&out, case.constant::<3>("input.actions"));
    case.check("output.hook.encoders.0", out.encoded.cameras[0].clone(), FORWARD_TOL);
    case.check("output.hook.encoders.1", out.encoded.cameras[1].clone(), FORWARD_TOL);
    case.check("output.hook.language_encoder", out.encoded.language.clone(), FORWARD_TOL);
    case.check("output.hook.extra_encoder", out.encoded.extra.clone(), FORWARD_TOL);
    case.check("output.hook.temporal_transformer", out.decoded.clone(), FORWARD_TOL);
    case.check_head(&out.head, loss.clone(), loss.clone());
    no_aux_loss(&mut case);
    case.check_grads(&table, &loss.backward(), GRAD_TOL);
    for (i, enc) in policy.perception.encoders.iter().enumerate() {
        case.check_batch_norms(&format!("encoders.{i}"), enc.batch_norms());
    }
    let mut queue = ResnetTPolicy::queue(&cfg);
    case.check_act_steps(|obs, emb| policy.step(&mut queue, obs, emb));
    case.report();
}

#[test]
fn resnet_rnn() {
    let mut case = Case::open("resnet_rnn");
    let cfg = case_config("resnet_rnn");
    let vb = case.params("");
    let policy = ResnetRnnPolicy::new(&vb, &cfg);
    let table = vb.finish().unwrap_or_else(|e| panic!("resnet_rnn: {e}"));
    let obs = case.observation();
    let out = policy.forward(&obs, case.input::<2>("task_emb"), true);
    let loss = policy.loss(&out, case.constant::<3>("input.actions"));
    case.check("output.hook.encoders.0", out.cameras[0].clone(), FORWARD_TOL);
    case.check("output.hook.encoders.1", out.cameras[1].clone(), FORWARD_TOL);
    case.check("output.hook.language_encoder", out.language.clone(), FORWARD_TOL);
    case.check("output.hook.rnn", out.rnn.clone(), FORWARD_TOL);
    case.check_head(&out.head, loss.clone(), loss.clone());
    no_aux_loss(&mut case);
    case.check_grads(&table, &loss.backward(), GRAD_TOL);
    for (i, enc) in policy.encoders.iter().enumerate() {
        case.check_batch_norms(&format!("encoders.{i}"), enc.batch_norms());
    }
    let mut state = None;
    case.check_act_steps(|obs, emb| policy.step(&mut state, obs, emb));
    case.report();
}

#[test]
fn vit_t() {
    let mut case = Case::open("vit_t");
    let cfg = case_config("vit_t");
    let vb = case.params("");
    let policy = VitTPolicy::new(&vb, &cfg).unwrap();
    let table = vb.finish().unwrap_or_else(|e| panic!("vit_t: {e}"));
    let obs = case.observation();
    let out = policy.forward(&obs, case.input::<2>("task_emb"), true);
    let loss = policy.loss(&out, case.constant::<3>("input.actions"));
    case.check("output.hook.encoders.0", out.patches[0].clone(), FORWARD_TOL);
    case.check("output.hook.encoders.1", out.patches[1].clone(), FORWARD_TOL);
    case.check("output.hook.spatial_transformer", out.spatial.clone(), FORWARD_TOL);
    case.check("output.hook.extra_encoder", out.extra.clone(), FORWARD_TOL);
    case.check("output.hook.temporal_transformer", out.temporal.clone(), FORWARD_TOL);
    case.check_head(&out.head, loss.clone(), loss.clone());
    no_aux_loss(&mut case);
    case.check_grads(&table, &loss.backward(), GRAD_TOL);
    for (i, enc) in policy.encoders.iter().enumerate() {
        case.check_batch_norms(&format!("encoders.{i}"), vec![("conv.1".to_owned(), &enc.conv_bn), ("bn".to_owned(), &enc.bn)]);
    }
    let mut queue = VitTPolicy::queue(&cfg);
    case.check_act_steps(|obs, emb| policy.step(&mut queue, obs, emb));
    case.report();
}
