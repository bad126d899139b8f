//! The learnability probes of reports/learnability.md, run by hand (each is `#[ignore]`: they
//! train for minutes and print measurements rather than assert them):
//!
//! * `expert_actions_replay_open_loop`: the experts' actions, rounded to the dataset's f32 and
//!   replayed from the same layout seed (with and without the evaluator's settle steps), still
//!   succeed: the action semantics and the evaluator's start are those of the recording;
//! * `demonstration_statistics`: how much each camera changes over a demonstration and how the
//!   action dimensions are distributed (the scripted experts' actions are piecewise constant);
//! * `fit_demonstrations`: a policy trained on the first `DEMOS` demonstrations of libero_object
//!   task 0 for `STEPS` steps (`LR`, `MINSTD` overrides the GMM's min_std), then the error of
//!   its most likely mode's mean against the demonstrated actions, per dimension: in the
//!   training forward (train and eval mode), in control steps, and of sampled actions; with
//!   `EVAL=N`, N closed-loop episodes both with sampled actions and with the most likely mode's
//!   mean; `DART=s` trains on DART recovery data (`data.dart_std = s`); `IMAGE=px` records and
//!   trains at another camera size. The trained weights are cached; `SETTLE=n` and
//!   `QUEUE=grow` change the evaluation's settle steps and SPECI's queue padding.
//!
//! `SPECI_CACHE=... bash scripts/cargo.sh test --test learnability_probes -- --ignored --nocapture`

use burn::tensor::{Device, Tensor, TensorData};
use speci::config::{default_configs_dir, Ablation, ResolvedConfig};
use speci::lifelong::demos::{cache_dir, dataset_dir, load_suite, SuiteData};
use speci::lifelong::protocol::Protocol;
use speci::lifelong::windows::{assemble, epoch_order, task_windows, WindowRef};
use speci::model::layers::perception::Observation;
use speci::model::layers::GmmParams;
use speci::model::state::to_vec_f32;
use std::path::PathBuf;

fn env_or<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name).ok().and_then(|s| s.parse().ok()).unwrap_or(default)
}

/// libero_object task 0's 20 demonstrations at `cfg`'s image size (probe 1's protocol; `DART` sets its
/// `data.dart_std`), recorded into the cache first when missing.
fn probe_data(cfg: &ResolvedConfig) -> SuiteData {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("reports/learnability/probe1.toml");
    let mut protocol = Protocol::from_file(&path).unwrap();
    protocol.data.dart_std = env_or("DART", 0.0);
    let tasks = speci::lifelong::run::suite_tasks("libero_object", &[0]).unwrap();
    let text = cfg.switches.instruction_text;
    let px = cfg.size.image_size;
    let dir = dataset_dir(&cache_dir(), "libero_object", &protocol, px, text);
    // The whole suite, as `speci train` records it: the cache's folder names do not say which tasks.
    let all = speci::lifelong::run::suite_tasks("libero_object", &(0..10).collect::<Vec<_>>()).unwrap();
    speci::lifelong::demos::ensure_dataset(&dir, &all, &protocol, px, text).unwrap();
    load_suite(&dir, &tasks, text, px, &speci::model::text::default_cache_path()).unwrap()
}

/// The mean of each (batch, step)'s most likely mode.
fn best_mode_means(p: &GmmParams<3, 4>) -> Vec<[f32; 7]> {
    let [b, t, k, a] = p.means.dims();
    let (means, logits) = (to_vec_f32(&p.means), to_vec_f32(&p.logits));
    (0..b * t)
        .map(|i| {
            let l = &logits[i * k..(i + 1) * k];
            let m = (0..k).max_by(|&x, &y| l[x].total_cmp(&l[y])).unwrap();
            means[(i * k + m) * a..(i * k + m + 1) * a].try_into().unwrap()
        })
        .collect()
}

/// One closed-loop episode's path: the end effector, the object of interest's height, and
/// how many steps the policy asked to close the gripper.
#[derive(Clone, Default)]
struct Trace {
    ee: Vec<[f64; 3]>,
    object_z: Vec<f64>,
    closing: usize,
    /// Episode 0's first actions.
    first_actions: Vec<[f32; 7]>,
}

impl Trace {
    /// How far the episode got: the object's highest lift, the end effector's distance from
    /// the expert's path from the same layout (largest, and the first step past 3 cm).
    fn summary(&self, r: &speci::lifelong::eval::EpisodeRecord, expert: &[[f64; 3]]) -> String {
        let dist = |p: &[f64; 3]| {
            expert
                .iter()
                .map(|q| (0..3).map(|k| (p[k] - q[k]).powi(2)).sum::<f64>().sqrt())
                .fold(f64::INFINITY, f64::min)
        };
        let off: Vec<f64> = self.ee.iter().map(dist).collect();
        let first_off = off.iter().position(|&d| d > 0.03);
        let z0 = self.object_z.first().copied().unwrap_or(f64::NAN);
        let lift = self.object_z.iter().fold(f64::NEG_INFINITY, |m, &z| m.max(z - z0));
        format!(
            "success {} in {} steps; object lifted {:.1} cm at most; gripper closing asked in {} steps; \
             off the expert's path by {:.1} cm at most, first past 3 cm at step {:?}",
            r.success,
            r.steps,
            lift * 100.0,
            self.closing,
            off.iter().fold(0f64, |m, &d| m.max(d)) * 100.0,
            first_off
        )
    }
}

fn mean(x: &[f64]) -> f64 {
    x.iter().sum::<f64>() / x.len() as f64
}

fn std_dev(x: &[f64], m: f64) -> f64 {
    (x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / x.len() as f64).sqrt()
}

fn rounded(err: [f64; 7], n: usize) -> [f64; 7] {
    err.map(|e| (e / n as f64 * 1000.0).round() / 1000.0)
}

#[test]
#[ignore = "hand-run learnability probe (minutes of training or simulation): reports/learnability.md"]
fn expert_actions_replay_open_loop() {
    use speci::sim::env::{Env, EnvConfig, RapierEnv};
    use speci::sim::expert::run_episode;
    use speci::sim::suites::{LiberoFiles, SuiteId};
    let files = LiberoFiles::locate().unwrap();
    for suite in [SuiteId::LiberoObject, SuiteId::LiberoGoal, SuiteId::LiberoSpatial] {
        let task = files.load_task(suite, 0).unwrap();
        let mut env = RapierEnv::new(EnvConfig { image_size: 32, max_steps: 700, ..EnvConfig::default() }, None);
        for seed in 0..4u64 {
            let demo = run_episode(&mut env, &task, seed, Default::default(), |_, _, _| {}).unwrap();
            let mut replayed = Vec::new();
            for settle in [0usize, 5] {
                env.reset(&task, seed).unwrap();
                for _ in 0..settle {
                    env.step(&[0.0; 7]).unwrap();
                }
                for a in &demo.actions {
                    let a32: Vec<f64> = a.iter().map(|&x| x as f32 as f64).collect();
                    if env.step(&a32).unwrap().done {
                        break;
                    }
                }
                replayed.push(env.success().unwrap());
            }
            println!(
                "{suite:?} 0 seed {seed}: expert {} in {} steps | f32 replay: no settle {}, 5 settle steps {}",
                demo.success, demo.steps, replayed[0], replayed[1]
            );
        }
    }
}

#[test]
#[ignore = "hand-run learnability probe (minutes of training or simulation): reports/learnability.md"]
fn demonstration_statistics() {
    let cfg = ResolvedConfig::resolve(&default_configs_dir(), "speci", "cpu", "paper", Ablation::default()).unwrap();
    let data = probe_data(&cfg);
    let frame = 3 * 32 * 32;
    let mut all: Vec<[f32; 7]> = Vec::new();
    for (i, d) in data.tasks[0].demos.iter().enumerate() {
        let step_change = |img: &[u8]| {
            let s: f64 = (frame..d.len * frame).map(|p| (img[p] as f64 - img[p - frame] as f64).abs()).sum();
            s / ((d.len - 1) * frame) as f64
        };
        let first_to_last = |img: &[u8]| {
            let last = (d.len - 1) * frame;
            (0..frame).map(|p| (img[p] as f64 - img[last + p] as f64).abs()).sum::<f64>() / frame as f64
        };
        if i < 4 {
            println!(
                "demo {i}: {} steps; mean |pixel change| per step (0-255): agentview {:.2}, eye_in_hand {:.2}; \
                 first to last frame: agentview {:.2}, eye_in_hand {:.2}",
                d.len,
                step_change(&d.agentview),
                step_change(&d.eye_in_hand),
                first_to_last(&d.agentview),
                first_to_last(&d.eye_in_hand)
            );
        }
        all.extend_from_slice(&d.actions);
    }
    let n = all.len() as f64;
    for k in 0..7 {
        let mean = all.iter().map(|a| a[k] as f64).sum::<f64>() / n;
        let std = (all.iter().map(|a| (a[k] as f64 - mean).powi(2)).sum::<f64>() / n).sqrt();
        let small = all.iter().filter(|a| a[k].abs() < 0.01).count() as f64 / n;
        println!("action dim {k}: mean {mean:.3} std {std:.3}, |a| < 0.01 in {:.0}% of steps", small * 100.0);
    }
}

#[test]
#[ignore = "hand-run learnability probe (minutes of training or simulation): reports/learnability.md"]
fn fit_demonstrations() {
    let policy = std::env::var("POLICY").unwrap_or_else(|_| "speci".into());
    let (steps, lr, demos) = (env_or("STEPS", 300usize), env_or("LR", 1e-3f64), env_or("DEMOS", 1usize));
    let mut cfg =
        ResolvedConfig::resolve(&default_configs_dir(), &policy, "cpu", "paper", Ablation::default()).unwrap();
    cfg.size.gmm_min_std = env_or("MINSTD", cfg.size.gmm_min_std);
    cfg.size.image_size = env_or("IMAGE", cfg.size.image_size);
    if std::env::var("QUEUE").as_deref() == Ok("grow") {
        cfg.switches.queue_padding = speci::config::QueuePadding::Grow;
    }
    let data = probe_data(&cfg);
    let device = Device::flex();
    let mut learner = speci::lifelong::learner::new_learner(&cfg, 1, &device).unwrap();
    let windows: Vec<WindowRef> = task_windows(&data, 0).into_iter().filter(|w| (w.demo as usize) < demos).collect();
    let config = speci::model::train::AdamWConfig { lr, ..Default::default() };
    let mut opt = speci::model::train::AdamW::new(config, learner.membership(true));
    let t = cfg.size.seq_len;
    // The trained weights are cached by what trains them, so the evaluation knobs (SETTLE,
    // QUEUE) can be varied on one model.
    let dart: f64 = env_or("DART", 0.0);
    let saved = cache_dir().join("probes").join(format!(
        "fit-{policy}-{steps}steps-{demos}demos-lr{lr}-minstd{}-dart{dart}{}.safetensors",
        cfg.size.gmm_min_std,
        if cfg.size.image_size == 32 { String::new() } else { format!("-{}px", cfg.size.image_size) }
    ));
    if saved.exists() {
        learner.set_state(speci::model::state::StateDict::load(&saved).unwrap()).unwrap();
        println!("trained weights from {}", saved.display());
    } else {
        for step in 0..steps {
            let order = epoch_order(&windows, step as u64, 32);
            let batch = assemble(&data, &order, t, None, learner.device());
            let s = learner.train_step(&batch, &mut opt, &Default::default());
            if step % 50 == 0 || step + 1 == steps {
                println!("step {step}: loss {:.3} grad norm {:.1}", s.loss, s.grad_norm);
            }
        }
        std::fs::create_dir_all(saved.parent().unwrap()).unwrap();
        learner.state().save(&saved).unwrap();
    }
    let demo = &data.tasks[0].demos[0];
    if policy == "speci" {
        use speci::model::speci::SpeciPolicy;
        let (model, _) = SpeciPolicy::load(learner.state(), &cfg, 0, &device).unwrap();
        let starts: Vec<usize> = (0..demo.len).step_by(t).collect();
        let refs: Vec<WindowRef> = starts.iter().map(|&s| WindowRef { task: 0, demo: 0, start: s as u32 }).collect();
        let batch = assemble(&data, &refs, t, None, &device);
        for train in [true, false] {
            let means = best_mode_means(&model.forward(&batch.obs, batch.task_emb.clone(), train).head);
            let (mut err, mut n) = ([0f64; 7], 0);
            for (w, &s) in starts.iter().enumerate() {
                for k in (0..t).filter(|k| s + k < demo.len) {
                    (0..7).for_each(|d| err[d] += (means[w * t + k][d] - demo.actions[s + k][d]).abs() as f64);
                    n += 1;
                }
            }
            println!("training forward (train mode {train}): |best-mode mean - action| {:?}", rounded(err, n));
        }
        // What does the policy use? The training forward's error on windows of every
        // demonstration when the cameras (or the proprioception) come from the next
        // demonstration's window at the same step: an input the policy ignores changes nothing.
        let n_demos = data.tasks[0].demos.len().min(demos);
        let mut own = Vec::new();
        let mut other = Vec::new();
        for d in 0..n_demos {
            let next = (d + 1) % n_demos;
            let len = data.tasks[0].demos[d].len.min(data.tasks[0].demos[next].len);
            for start in (0..len.saturating_sub(t)).step_by(10) {
                own.push(WindowRef { task: 0, demo: d as u32, start: start as u32 });
                other.push(WindowRef { task: 0, demo: next as u32, start: start as u32 });
            }
        }
        let (a, b) = (assemble(&data, &own, t, None, &device), assemble(&data, &other, t, None, &device));
        let actions = to_vec_f32(&a.actions);
        let swapped = [
            ("as recorded", a.obs.clone()),
            (
                "cameras of another demonstration",
                Observation {
                    agentview: b.obs.agentview.clone(),
                    eye_in_hand: b.obs.eye_in_hand.clone(),
                    ..a.obs.clone()
                },
            ),
            (
                "proprioception of another demonstration",
                Observation {
                    joint_states: b.obs.joint_states.clone(),
                    gripper_states: b.obs.gripper_states.clone(),
                    ..a.obs.clone()
                },
            ),
        ];
        let mut recorded: Option<Vec<f32>> = None;
        for (what, obs) in swapped {
            let head = model.forward(&obs, a.task_emb.clone(), false).head;
            let means = best_mode_means(&head);
            let mut err = [0f64; 7];
            for (i, m) in means.iter().enumerate() {
                (0..7).for_each(|k| err[k] += (m[k] - actions[i * 7 + k]).abs() as f64);
            }
            let all = to_vec_f32(&head.means);
            let moved =
                recorded.as_ref().map_or(0.0, |r| r.iter().zip(&all).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max));
            recorded.get_or_insert(all);
            println!(
                "training windows ({} of them), {what}: |best-mode mean - action| {:?}; every mode's mean moved by {moved:.2e} at most",
                own.len(),
                rounded(err, means.len())
            );
        }
        // Does the policy read the layout? Every demonstration starts from the same arm pose,
        // so only the cameras say where the object is: the first action of each
        // demonstration (window 0, position 0, eval mode) against the policy's.
        let firsts: Vec<WindowRef> = (0..n_demos).map(|d| WindowRef { task: 0, demo: d as u32, start: 0 }).collect();
        let batch = assemble(&data, &firsts, t, None, &device);
        let means = best_mode_means(&model.forward(&batch.obs, batch.task_emb.clone(), false).head);
        for dim in [0usize, 1, 2, 5] {
            let shown: Vec<f64> = (0..n_demos).map(|d| data.tasks[0].demos[d].actions[0][dim] as f64).collect();
            let predicted: Vec<f64> = (0..n_demos).map(|d| means[d * t][dim] as f64).collect();
            let (ms, mp) = (mean(&shown), mean(&predicted));
            let (ss, sp) = (std_dev(&shown, ms), std_dev(&predicted, mp));
            let cov = shown.iter().zip(&predicted).map(|(a, b)| (a - ms) * (b - mp)).sum::<f64>() / n_demos as f64;
            let err = shown.iter().zip(&predicted).map(|(a, b)| (a - b).abs()).sum::<f64>() / n_demos as f64;
            println!(
                "first action, dim {dim}, over {n_demos} demonstrations: demonstrated std {ss:.3}, predicted std {sp:.3}, \
                 correlation {:.2}, mean |error| {err:.3}",
                cov / (ss * sp)
            );
        }
    }
    let mut rollout = learner.rollout(learner.state(), 0).unwrap();
    let emb = Tensor::<2>::from_data(TensorData::new(data.tasks[0].embedding.clone(), [1, 384]), &device);
    let mut sampler = speci::model::layers::ActionSampler::new(0);
    let mut err = [0f64; 7];
    for s in 0..demo.len {
        let one = assemble(&data, &[WindowRef { task: 0, demo: 0, start: s as u32 }], 1, None, &device);
        let a = rollout.act(&one.obs, emb.clone(), &mut sampler)[0];
        (0..7).for_each(|d| err[d] += (a[d] - demo.actions[s][d]).abs() as f64);
    }
    println!("{policy}: control steps, sampled actions: |action - demonstrated| {:?}", rounded(err, demo.len));
    let episodes = env_or("EVAL", 0usize);
    if episodes > 0 {
        let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("reports/learnability/probe3.toml");
        let mut protocol = Protocol::from_file(&path).unwrap().eval;
        protocol.episodes = episodes;
        protocol.settle_steps = env_or("SETTLE", protocol.settle_steps);
        println!("evaluation: {} settle steps, queue padding {:?}", protocol.settle_steps, cfg.switches.queue_padding);
        protocol.envs = episodes;
        let task = speci::lifelong::run::suite_tasks("libero_object", &[0]).unwrap().remove(0);
        let mut evaluator = speci::lifelong::eval::Evaluator::new(&protocol, cfg.size.image_size).unwrap();
        let embedding = &data.tasks[0].embedding;
        let mut rollout = learner.rollout(learner.state(), 0).unwrap();
        let sampled = evaluator.evaluate(rollout.as_mut(), &task, embedding, 0).unwrap();
        let mut mean = speci::lifelong::learner::ModeMean(rollout.as_mut());
        let greedy = evaluator.evaluate(&mut mean, &task, embedding, 0).unwrap();
        let wins = |r: &[speci::lifelong::eval::EpisodeRecord]| r.iter().filter(|e| e.success).count();
        println!(
            "{policy}: closed loop, {episodes} episodes of at most {} steps: sampled {}/{episodes}, most likely mode's mean {}/{episodes}",
            protocol.max_steps,
            wins(&sampled),
            wins(&greedy)
        );
        let bits = |r: &[speci::lifelong::eval::EpisodeRecord]| {
            r.iter().map(|e| if e.success { '1' } else { '0' }).collect::<String>()
        };
        println!(
            "held-out successes by seed (from {}): sampled {}, mode mean {}",
            sampled[0].seed,
            bits(&sampled),
            bits(&greedy)
        );
        // The same from the layouts the demonstrations were recorded in (the recorder takes
        // seeds from 0 and skips those the expert failed; the expert is rerun to say which),
        // traced: how far each episode got, against the expert's path from the same layout.
        let trained_on = episodes.min(demos);
        let train_seeds: Vec<u64> = (0..trained_on as u64).collect();
        let mut env = speci::sim::env::RapierEnv::new(speci::sim::env::EnvConfig::default(), None);
        let expert = speci::sim::expert::ExpertConfig::default();
        let expert_paths: Vec<(bool, Vec<[f64; 3]>)> = train_seeds
            .iter()
            .map(|&s| {
                let mut path = Vec::new();
                let d = speci::sim::expert::run_episode(&mut env, &task, s, expert, |o, _, _| {
                    path.push([o.ee_states[0], o.ee_states[1], o.ee_states[2]])
                })
                .unwrap();
                (d.success, path)
            })
            .collect();
        let solved: Vec<bool> = expert_paths.iter().map(|p| p.0).collect();
        for greedy in [false, true] {
            let mut traces: Vec<Trace> = vec![Trace::default(); trained_on];
            let target = task.obj_of_interest[0].clone();
            let mut observe = |v: speci::lifelong::eval::StepView| {
                let z =
                    speci::sim::env::Env::world_state(v.env).map(|w| w.bodies[&target].pose.pos[2]).unwrap_or(f64::NAN);
                let t = &mut traces[v.episode];
                t.object_z.push(z);
                t.ee.push([v.obs.ee_states[0], v.obs.ee_states[1], v.obs.ee_states[2]]);
                t.closing += (v.action[6] > 0.0) as usize;
                if v.episode == 0 && v.step <= 8 {
                    t.first_actions.push(*v.action);
                }
            };
            let records = if greedy {
                let mut mean = speci::lifelong::learner::ModeMean(rollout.as_mut());
                evaluator.evaluate_observed(&mut mean, &task, embedding, 0, &train_seeds, &mut observe).unwrap()
            } else {
                evaluator.evaluate_observed(rollout.as_mut(), &task, embedding, 0, &train_seeds, &mut observe).unwrap()
            };
            let how = if greedy { "most likely mode's mean" } else { "sampled" };
            println!(
                "{policy}: closed loop from demonstration layouts (seeds 0-{}, expert solved {solved:?}), {how}: {}/{trained_on}",
                trained_on - 1,
                wins(&records)
            );
            for ((r, t), (_, path)) in records.iter().zip(&traces).zip(&expert_paths) {
                println!("  seed {}: {}", r.seed, t.summary(r, path));
            }
            let fmt = |a: &[f32; 7]| a.iter().map(|x| format!("{x:+.2}")).collect::<Vec<_>>().join(" ");
            for (k, a) in traces[0].first_actions.iter().enumerate() {
                println!("  seed 0 step {k}: policy {}   demonstration {}", fmt(a), fmt(&demo.actions[k]));
            }
        }
    }
}
