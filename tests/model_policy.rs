//! The policies' shared interface (`speci::model::policy::Policy`): every policy samples
//! reproducible actions through its rollout memory, and resetting the memory replays an episode
//! exactly (issue 5, item 1: act with the latent queue, reset).

use burn::tensor::{Device, Distribution, Tensor};
use speci::config::{Ablation, ResolvedConfig};
use speci::model::layers::perception::Observation;
use speci::model::layers::ActionSampler;
use speci::model::policy::{Policy, RolloutMemory};
use speci::model::resnet_rnn::ResnetRnnPolicy;
use speci::model::resnet_t::ResnetTPolicy;
use speci::model::speci::SpeciPolicy;
use speci::model::state::{to_vec_f32, with_seed, VarBuilder};
use speci::model::vit_t::VitTPolicy;

fn tiny(policy: &str, variant: &str) -> ResolvedConfig {
    ResolvedConfig::resolve(&speci::config::default_configs_dir(), policy, "tiny", variant, Ablation::default())
        .unwrap()
}

/// `steps` control-step observations (B = 2, one time step each) and a task embedding.
fn episode(cfg: &ResolvedConfig, steps: usize, device: &Device) -> (Vec<Observation>, Tensor<2>) {
    let s = &cfg.size;
    with_seed(device, 77, || {
        let obs = (0..steps).map(|_| Observation::random(2, 1, s.image_size, device)).collect();
        (obs, Tensor::random([2, s.text_dim], Distribution::Normal(0.0, 1.0), device))
    })
}

/// The actions of one episode, from a fresh sampler seeded `seed`, through `memory`.
fn rollout<P: Policy>(
    policy: &P,
    memory: &mut P::Memory,
    episode: &(Vec<Observation>, Tensor<2>),
    seed: u64,
) -> Vec<Vec<f32>> {
    let mut sampler = ActionSampler::new(seed);
    episode
        .0
        .iter()
        .map(|obs| {
            let action = policy.act(memory, obs, episode.1.clone(), &mut sampler);
            assert_eq!(action.dims(), [2, 7]);
            to_vec_f32(&action)
        })
        .collect()
}

fn check_policy<P: Policy>(name: &str, policy: &P, cfg: &ResolvedConfig, device: &Device) {
    // Longer than the window, so the queue drops its oldest entries.
    let episode = episode(cfg, cfg.size.seq_len + 2, device);
    let mut memory = P::memory(cfg);
    let first = rollout(policy, &mut memory, &episode, 9);
    assert!(first.iter().flatten().all(|a| a.is_finite()), "{name}: {first:?}");
    memory.reset();
    assert_eq!(rollout(policy, &mut memory, &episode, 9), first, "{name}: a reset memory replays the episode");
    memory.reset();
    assert_ne!(rollout(policy, &mut memory, &episode, 10), first, "{name}: another sampler seed draws other actions");
    // Without a reset, the second pass starts from a full window: the GMM parameters differ.
    let mut fresh = P::memory(cfg);
    let first_step = to_vec_f32(&policy.step_params(&mut fresh, &episode.0[1], episode.1.clone()).means);
    let after_history = to_vec_f32(&policy.step_params(&mut memory, &episode.0[1], episode.1.clone()).means);
    assert_ne!(first_step, after_history, "{name}: the memory carries history");
}

#[test]
fn every_policy_acts_reproducibly_and_resets() {
    let device = Device::flex();
    for variant in ["paper", "official"] {
        let cfg = tiny("speci", variant);
        let (policy, _) = SpeciPolicy::init(&cfg, 3, &device).unwrap();
        check_policy(&format!("speci {variant}"), &policy, &cfg, &device);
    }
    let cfg = tiny("resnet_t", "paper");
    // Built under the RNG lock, as SpeciPolicy::init builds: the other test checks seeded dropout bit for bit.
    check_policy(
        "resnet_t",
        &with_seed(&device, 3, || ResnetTPolicy::new(&VarBuilder::init(3, &device), &cfg)).unwrap(),
        &cfg,
        &device,
    );
    let cfg = tiny("vit_t", "paper");
    check_policy(
        "vit_t",
        &with_seed(&device, 3, || VitTPolicy::new(&VarBuilder::init(3, &device), &cfg)).unwrap(),
        &cfg,
        &device,
    );
    // The code's ResNet-RNN restarts its LSTM at every step; with `rnn_stateful_eval` it carries it.
    let mut cfg = tiny("resnet_rnn", "paper");
    cfg.switches.rnn_stateful_eval = true;
    check_policy(
        "resnet_rnn (stateful)",
        &with_seed(&device, 3, || ResnetRnnPolicy::new(&VarBuilder::init(3, &device), &cfg)),
        &cfg,
        &device,
    );
}

/// The training loss through the trait is the policy's own (NLL + prompt loss for SPECI) and
/// reaches every trained module.
#[test]
fn the_training_loss_is_the_policys_own() {
    let device = Device::flex().autodiff();
    let cfg = tiny("speci", "paper");
    let (policy, table) = SpeciPolicy::init(&cfg, 4, &device).unwrap();
    let s = &cfg.size;
    let (obs, emb, actions) = with_seed(&device, 5, || {
        let obs = Observation::random(2, s.seq_len, s.image_size, &device);
        (
            obs,
            Tensor::random([2, s.text_dim], Distribution::Normal(0.0, 1.0), &device),
            Tensor::<3>::random([2, s.seq_len, 7], Distribution::Uniform(-0.9, 0.9), &device),
        )
    });
    // Dropout is on in training mode: the same seeded section gives the same masks.
    let via_trait = with_seed(&device, 6, || policy.training_loss(&obs, emb.clone(), actions.clone()));
    let direct = with_seed(&device, 6, || policy.loss(&policy.forward(&obs, emb.clone(), true), actions.clone()).0);
    assert_eq!(to_vec_f32(&via_trait), to_vec_f32(&direct));
    let grads = table.grads(&policy, &via_trait.backward());
    assert!(
        grads.contains_key("prompt.e_k_0") && grads.contains_key("policy_head.logits_layer.weight"),
        "{:?}",
        grads.keys().take(5).collect::<Vec<_>>()
    );
}

/// Steps `from..=to` of `episode` as one window (B, t, ...), oldest first.
fn window(episode: &[Observation], steps: &[usize]) -> Observation {
    let pick = |f: &dyn Fn(&Observation) -> Tensor<5>| Tensor::cat(steps.iter().map(|&k| f(&episode[k])).collect(), 1);
    let pick3 = |f: &dyn Fn(&Observation) -> Tensor<3>| Tensor::cat(steps.iter().map(|&k| f(&episode[k])).collect(), 1);
    Observation {
        agentview: pick(&|o| o.agentview.clone()),
        eye_in_hand: pick(&|o| o.eye_in_hand.clone()),
        joint_states: pick3(&|o| o.joint_states.clone()),
        gripper_states: pick3(&|o| o.gripper_states.clone()),
    }
}

/// The newest position of a window forward's GMM parameters, as (means, stds, logits).
fn newest(head: &speci::model::layers::GmmParams<3, 4>) -> [Vec<f32>; 3] {
    let [b, t, k, a] = head.means.dims();
    let at = |v: Vec<f32>, width: usize| -> Vec<f32> {
        (0..b).flat_map(|i| v[(i * t + t - 1) * width..(i * t + t) * width].to_vec()).collect()
    };
    [at(to_vec_f32(&head.means), k * a), at(to_vec_f32(&head.stds), k * a), at(to_vec_f32(&head.logits), k)]
}

/// Every control step of a policy (eval mode, through its rollout memory) gives the GMM
/// parameters that the training-shaped forward gives at the newest position of the window the
/// memory holds: `window_of(k)` lists the episode steps of that window. The two paths run the
/// same arithmetic in other batch shapes, so they agree to f32 rounding: 1e-5 at unit scale
/// (the forward parity contract of docs/architecture.md).
fn check_control_steps<P: Policy>(
    name: &str,
    policy: &P,
    cfg: &ResolvedConfig,
    device: &Device,
    forward: impl Fn(&Observation, Tensor<2>) -> speci::model::layers::GmmParams<3, 4>,
    window_of: impl Fn(usize) -> Vec<usize>,
) {
    let (steps, emb) = episode(cfg, cfg.size.seq_len + 3, device);
    let mut memory = P::memory(cfg);
    for (k, obs) in steps.iter().enumerate() {
        let step = policy.step_params(&mut memory, obs, emb.clone());
        let live = [to_vec_f32(&step.means), to_vec_f32(&step.stds), to_vec_f32(&step.logits)];
        let want = newest(&forward(&window(&steps, &window_of(k)), emb.clone()));
        for ((what, a), b) in ["means", "stds", "logits"].iter().zip(&live).zip(&want) {
            assert_eq!(a.len(), b.len(), "{name} step {k}: {what} sizes");
            let worst = a.iter().zip(b).map(|(x, y)| (x - y).abs() / y.abs().max(1.0)).fold(0f32, f32::max);
            assert!(worst <= 1e-5, "{name} step {k}: {what} differ by {worst:e} (scaled)");
        }
    }
}

#[test]
fn every_control_step_is_the_window_forwards_newest_step() {
    let device = Device::flex();
    let t = |cfg: &ResolvedConfig| cfg.size.seq_len;
    // A growing queue holds the last T steps; SPECI's padded one starts with T copies of step 0.
    let growing = |t: usize| move |k: usize| (k.saturating_sub(t - 1)..=k).collect::<Vec<_>>();
    let padded = |t: usize| {
        move |k: usize| {
            if k + 1 >= t {
                (k + 1 - t..=k).collect()
            } else {
                [vec![0; t - k], (1..=k).collect()].concat()
            }
        }
    };
    for (variant, padding) in
        [("paper", speci::config::QueuePadding::RepeatFirst), ("paper", speci::config::QueuePadding::Grow)]
    {
        let mut cfg = tiny("speci", variant);
        cfg.switches.queue_padding = padding;
        let (policy, _) = SpeciPolicy::init(&cfg, 3, &device).unwrap();
        let fwd = |o: &Observation, e: Tensor<2>| policy.forward(o, e, false).head;
        let name = format!("speci ({padding:?} queue)");
        match padding {
            speci::config::QueuePadding::RepeatFirst => {
                check_control_steps(&name, &policy, &cfg, &device, fwd, padded(t(&cfg)))
            }
            speci::config::QueuePadding::Grow => {
                check_control_steps(&name, &policy, &cfg, &device, fwd, growing(t(&cfg)))
            }
        }
    }
    let cfg = tiny("resnet_t", "paper");
    let policy = with_seed(&device, 3, || ResnetTPolicy::new(&VarBuilder::init(3, &device), &cfg)).unwrap();
    let fwd = |o: &Observation, e: Tensor<2>| policy.forward(o, e, false).head;
    check_control_steps("resnet_t", &policy, &cfg, &device, fwd, growing(t(&cfg)));
    let cfg = tiny("vit_t", "paper");
    let policy = with_seed(&device, 3, || VitTPolicy::new(&VarBuilder::init(3, &device), &cfg)).unwrap();
    let fwd = |o: &Observation, e: Tensor<2>| policy.forward(o, e, false).head;
    check_control_steps("vit_t", &policy, &cfg, &device, fwd, growing(t(&cfg)));
    // The code's ResNet-RNN restarts its LSTM at every step: each step is a window of itself.
    let cfg = tiny("resnet_rnn", "paper");
    let policy = with_seed(&device, 3, || ResnetRnnPolicy::new(&VarBuilder::init(3, &device), &cfg));
    let fwd = |o: &Observation, e: Tensor<2>| policy.forward(o, e, false).head;
    check_control_steps("resnet_rnn", &policy, &cfg, &device, fwd, |k| vec![k]);
}
