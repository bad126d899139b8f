//! Closed-loop evaluation (reference_spec.md §5.4): the policy drives the simulator. All
//! episodes of a task step together, one batched policy call per control step through the
//! policy's rollout memory; each episode starts from a fixed initial state (a layout seed,
//! the same for every policy and algorithm, so comparisons are paired), takes the settle steps
//! with zero actions, then at most `max_steps` policy steps; it succeeds when the task's goal
//! holds at any step.

use super::demos::DEMO_SEED_LIMIT;
use super::learner::RolloutPolicy;
use super::protocol::EvalProtocol;
use super::windows::hwc_to_chw;
use super::LifelongError;
use crate::model::layers::perception::Observation;
use crate::model::layers::ActionSampler;
use crate::sim::env::{Env, EnvConfig, RapierEnv};
use crate::sim::interface::Observation as SimObservation;
use crate::sim::render::{RenderOptions, Renderer};
use crate::sim::suites::Task;
use burn::tensor::{Device, Tensor, TensorData};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// The evaluation layout seeds of a task: `n` seeds from [`DEMO_SEED_LIMIT`] on, never a
/// demonstration seed. A task's layout also depends on its name, so tasks differ.
pub fn eval_seeds(n: usize) -> Vec<u64> {
    (0..n as u64).map(|i| DEMO_SEED_LIMIT + i).collect()
}

/// One evaluation episode.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    pub seed: u64,
    pub success: bool,
    /// Policy steps taken (up to success or `max_steps`).
    pub steps: usize,
}

/// Where an evaluation's time went (seconds).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct EvalTiming {
    pub policy_s: f64,
    pub env_s: f64,
    pub env_steps: u64,
}

/// One policy step of an episode, as [`Evaluator::evaluate_observed`] shows it.
pub struct StepView<'a> {
    /// The episode's position in the seeds evaluated.
    pub episode: usize,
    /// Policy steps taken, this one included.
    pub step: usize,
    /// The simulator after the step (its world state, scene).
    pub env: &'a RapierEnv,
    /// The observation after the step.
    pub obs: &'a SimObservation,
    /// The action the policy chose (before clamping to [-1, 1]).
    pub action: &'a [f32; 7],
}

/// A pool of simulators with cameras at one image size, reused across evaluations.
pub struct Evaluator {
    envs: Vec<RapierEnv>,
    image_size: usize,
    pub protocol: EvalProtocol,
    pub timing: EvalTiming,
}

impl Evaluator {
    pub fn new(protocol: &EvalProtocol, image_size: usize) -> Result<Self, LifelongError> {
        let config =
            EnvConfig { image_size, max_steps: protocol.max_steps + protocol.settle_steps, ..EnvConfig::default() };
        let envs = (0..protocol.envs.min(protocol.episodes))
            .map(|_| {
                Ok(RapierEnv::new(
                    config,
                    Some(Box::new(
                        Renderer::new(RenderOptions::default()).map_err(|e| LifelongError::Sim(e.to_string()))?,
                    )),
                ))
            })
            .collect::<Result<Vec<_>, LifelongError>>()?;
        Ok(Evaluator { envs, image_size, protocol: protocol.clone(), timing: EvalTiming::default() })
    }

    /// `protocol.episodes` episodes of `task` at [`eval_seeds`], actions drawn from a sampler
    /// seeded with `sampler_seed`.
    pub fn evaluate(
        &mut self,
        policy: &mut dyn RolloutPolicy,
        task: &Task,
        task_emb: &[f32],
        sampler_seed: u64,
    ) -> Result<Vec<EpisodeRecord>, LifelongError> {
        self.evaluate_observed(policy, task, task_emb, sampler_seed, &eval_seeds(self.protocol.episodes), &mut |_| {})
    }

    /// Like [`Evaluator::evaluate`], from the layouts of `seeds` (the demonstrations' own seeds
    /// tell fitting from generalising), showing `observe` every policy step of every episode
    /// after the simulator took it (diagnostics: trajectories, object heights, frame strips).
    pub fn evaluate_observed(
        &mut self,
        policy: &mut dyn RolloutPolicy,
        task: &Task,
        task_emb: &[f32],
        sampler_seed: u64,
        seeds: &[u64],
        observe: &mut dyn FnMut(StepView),
    ) -> Result<Vec<EpisodeRecord>, LifelongError> {
        let mut sampler = ActionSampler::new(sampler_seed);
        let mut out = Vec::with_capacity(seeds.len());
        for chunk in seeds.chunks(self.envs.len()) {
            let first = out.len();
            out.extend(self.run_chunk(policy, task, task_emb, chunk, &mut sampler, first, observe)?);
        }
        Ok(out)
    }

    // One chunk of lockstep episodes: the evaluation's inputs, its sampler and the observer are
    // all the caller's; a struct for them would only be unpacked again here.
    #[allow(clippy::too_many_arguments)]
    fn run_chunk(
        &mut self,
        policy: &mut dyn RolloutPolicy,
        task: &Task,
        task_emb: &[f32],
        seeds: &[u64],
        sampler: &mut ActionSampler,
        first_episode: usize,
        observe: &mut dyn FnMut(StepView),
    ) -> Result<Vec<EpisodeRecord>, LifelongError> {
        let n = seeds.len();
        let envs = &mut self.envs[..n];
        let sim = |e: crate::sim::env::EnvError| LifelongError::Sim(e.to_string());
        let start = Instant::now();
        let mut obs: Vec<SimObservation> = envs
            .par_iter_mut()
            .zip(seeds.par_iter())
            .map(|(env, &seed)| env.reset(task, seed))
            .collect::<Result<_, _>>()
            .map_err(sim)?;
        for _ in 0..self.protocol.settle_steps {
            obs = envs
                .par_iter_mut()
                .map(|env| env.step(&[0.0; 7]).map(|r| r.obs))
                .collect::<Result<_, _>>()
                .map_err(sim)?;
        }
        self.timing.env_s += start.elapsed().as_secs_f64();
        self.timing.env_steps += (n * (1 + self.protocol.settle_steps)) as u64;
        policy.reset();
        let device = Device::flex();
        let emb: Vec<f32> = (0..n).flat_map(|_| task_emb.iter().copied()).collect();
        let emb = Tensor::<2>::from_data(TensorData::new(emb, [n, task_emb.len()]), &device);
        let mut records: Vec<EpisodeRecord> =
            seeds.iter().map(|&seed| EpisodeRecord { seed, success: false, steps: 0 }).collect();
        let mut done = vec![false; n];
        for _ in 0..self.protocol.max_steps {
            if done.iter().all(|&d| d) {
                break;
            }
            let t0 = Instant::now();
            let actions = policy.act(&to_model_obs(&obs, self.image_size, &device), emb.clone(), sampler);
            let t1 = Instant::now();
            let stepped: Vec<Option<Result<crate::sim::env::StepResult, _>>> = envs
                .par_iter_mut()
                .zip(actions.par_iter())
                .zip(done.par_iter())
                .map(|((env, a), &d)| (!d).then(|| env.step(&a.map(|x| (x as f64).clamp(-1.0, 1.0)))))
                .collect();
            for (i, r) in stepped.into_iter().enumerate() {
                if let Some(r) = r {
                    let r = r.map_err(sim)?;
                    records[i].steps += 1;
                    records[i].success |= r.success;
                    done[i] = r.success || records[i].steps >= self.protocol.max_steps;
                    obs[i] = r.obs;
                    self.timing.env_steps += 1;
                    observe(StepView {
                        episode: first_episode + i,
                        step: records[i].steps,
                        env: &envs[i],
                        obs: &obs[i],
                        action: &actions[i],
                    });
                }
            }
            self.timing.policy_s += (t1 - t0).as_secs_f64();
            self.timing.env_s += t1.elapsed().as_secs_f64();
        }
        Ok(records)
    }
}

/// Simulator observations of B environments as one policy step (B, 1, ...).
pub fn to_model_obs(obs: &[SimObservation], side: usize, device: &Device) -> Observation {
    let b = obs.len();
    let frame = 3 * side * side;
    let (mut agent, mut wrist) = (vec![0f32; b * frame], vec![0f32; b * frame]);
    let (mut joints, mut gripper) = (Vec::with_capacity(b * 7), Vec::with_capacity(b * 2));
    for (i, o) in obs.iter().enumerate() {
        hwc_to_chw(&o.agentview_rgb.rgb, &mut agent[i * frame..(i + 1) * frame], side);
        hwc_to_chw(&o.eye_in_hand_rgb.rgb, &mut wrist[i * frame..(i + 1) * frame], side);
        joints.extend(o.joint_states.iter().map(|&x| x as f32));
        gripper.extend(o.gripper_states.iter().map(|&x| x as f32));
    }
    Observation {
        agentview: Tensor::from_data(TensorData::new(agent, [b, 1, 3, side, side]), device),
        eye_in_hand: Tensor::from_data(TensorData::new(wrist, [b, 1, 3, side, side]), device),
        joint_states: Tensor::from_data(TensorData::new(joints, [b, 1, 7]), device),
        gripper_states: Tensor::from_data(TensorData::new(gripper, [b, 1, 2]), device),
    }
}

/// Success rate and its 95 % Wilson interval for `k` successes in `n` episodes.
pub fn wilson_interval(k: usize, n: usize) -> (f64, f64, f64) {
    if n == 0 {
        return (f64::NAN, 0.0, 1.0);
    }
    let (k, n) = (k as f64, n as f64);
    let z = 1.959963984540054;
    let p = k / n;
    let denom = 1.0 + z * z / n;
    let centre = (p + z * z / (2.0 * n)) / denom;
    let half = z * ((p * (1.0 - p) + z * z / (4.0 * n)) / n).sqrt() / denom;
    (p, (centre - half).max(0.0), (centre + half).min(1.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_matches_known_values() {
        // 10 of 20: 0.5 [0.299, 0.701]; 0 of 20: [0, 0.161]; 20 of 20: [0.839, 1]
        let (p, lo, hi) = wilson_interval(10, 20);
        assert_eq!(p, 0.5);
        assert!((lo - 0.2993).abs() < 1e-3 && (hi - 0.7007).abs() < 1e-3, "{lo} {hi}");
        let (_, lo, hi) = wilson_interval(0, 20);
        assert!(lo == 0.0 && (hi - 0.1611).abs() < 1e-3, "{hi}");
        let (_, lo, hi) = wilson_interval(20, 20);
        assert!((lo - 0.8389).abs() < 1e-3 && hi == 1.0, "{lo}");
    }

    #[test]
    fn evaluation_seeds_are_never_demonstration_seeds() {
        assert!(eval_seeds(1000).iter().all(|&s| s >= DEMO_SEED_LIMIT));
    }
}
