//! The expert at work: [`Expert`] turns its plan into actions one control step at a time
//! (each skill's motions made when it starts, Gaussian noise on the translation, a new plan
//! for the goal atoms still unmet once the plan is done), and [`run_episode`] /
//! [`trace_episode`] run it in an environment of either backend until success, the horizon,
//! or the end of the plan.

use super::context::{Draw, PlanContext};
use super::planner::{plan, plan_atoms};
use super::trace::{skill_label, trace_line};
use super::{ExpertConfig, ExpertError, Skill};
use crate::sim::bddl::Atom;
use crate::sim::env::{Env, EnvError, StepResult};
use crate::sim::interface::Observation;
use crate::sim::predicates::{Pose, WorldState};
use crate::sim::primitives::{rotation_exp, step_motion, Motion, MotionState, Observed, PrimitiveKind, OPEN};
use crate::sim::rng::{hash_name, SplitMix64};
use crate::sim::scene::Scene;
use crate::sim::suites::Task;
use std::collections::VecDeque;

/// The expert's generator starts from `seed * SEED_MULTIPLIER ^ hash(task name) ^
/// EXPERT_STREAM`: the multiplier (2^64 over the golden ratio, SplitMix64's increment) spreads
/// nearby seeds apart, and the stream constant keeps the start away from the layout sampler's
/// `seed ^ hash(task name)` (`scene.rs`), so the expert's draws are not the layout's.
const SEED_MULTIPLIER: u64 = 0x9E37_79B9_7F4A_7C15;
const EXPERT_STREAM: u64 = 0xE4E7;
/// The stream of the DART perturbations ([`super::NoiseConfig::dart_std`]): apart from the
/// expert's, so turning them on leaves the expert's own draws as they were.
const DART_STREAM: u64 = 0xDA27;
/// The action of an idle step (plan done, waiting for success): no motion, gripper open.
const IDLE_ACTION: [f64; 7] = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, OPEN];

/// A scripted expert for one episode: the plan, the skill in progress and its motions.
pub struct Expert {
    task: Task,
    scene: Scene,
    config: ExpertConfig,
    rng: SplitMix64,
    speed: f64,
    skills: VecDeque<Skill>,
    motions: VecDeque<Motion>,
    state: MotionState,
    /// The skill and primitive running now (for failure reports).
    pub current: Option<(Skill, PrimitiveKind)>,
    idle_steps: usize,
    /// Plans made again so far.
    replans: usize,
}

impl Expert {
    /// Plans `task` from the initial `world` state; `seed` fixes every random draw.
    pub fn new(
        task: &Task,
        scene: &Scene,
        world: &WorldState,
        seed: u64,
        config: ExpertConfig,
    ) -> Result<Self, ExpertError> {
        let mut rng = SplitMix64::new(seed.wrapping_mul(SEED_MULTIPLIER) ^ hash_name(&task.name) ^ EXPERT_STREAM);
        let speed = rng.uniform(config.noise.min_speed, 1.0);
        let ctx = PlanContext { task, scene };
        let skills = plan(&ctx, world)?.into();
        Ok(Expert {
            task: task.clone(),
            scene: scene.clone(),
            config,
            rng,
            speed,
            skills,
            motions: VecDeque::new(),
            state: MotionState::default(),
            current: None,
            idle_steps: 0,
            replans: 0,
        })
    }

    /// The remaining skills (all of them before the first step).
    pub fn skills(&self) -> impl Iterator<Item = &Skill> {
        self.skills.iter()
    }

    /// Plans made again so far (for the goal atoms still unmet once a plan was done).
    pub fn replans(&self) -> usize {
        self.replans
    }

    /// The skill and primitive running now (`None` before the first step and once the plan is done).
    pub fn current(&self) -> Option<(&Skill, PrimitiveKind)> {
        self.current.as_ref().map(|(s, k)| (s, *k))
    }

    /// Plans again, from `world`, for the goal atoms that do not hold, if replans are left and
    /// some atom is unmet. A plan that cannot be made (an object knocked over has no grasp)
    /// ends the episode like a finished plan.
    fn replan(&mut self, world: &WorldState) -> bool {
        if self.replans >= self.config.max_replans {
            return false;
        }
        let unmet: Vec<Atom> = unmet_goal(&self.task, world).cloned().collect();
        if unmet.is_empty() {
            return false;
        }
        let ctx = PlanContext { task: &self.task, scene: &self.scene };
        let Ok(skills) = plan_atoms(&ctx, world, &unmet) else { return false };
        if skills.is_empty() {
            return false;
        }
        self.replans += 1;
        self.idle_steps = 0;
        self.skills = skills.into();
        true
    }

    /// The next action, or `None` once the plan is done and the settle time has passed.
    pub fn act(&mut self, obs: &Observed) -> Result<Option<[f64; 7]>, ExpertError> {
        loop {
            if let Some(motion) = self.motions.front() {
                if let Some(mut action) = step_motion(motion, &mut self.state, obs) {
                    for a in action.iter_mut().take(3) {
                        *a += self.config.noise.action_std * gaussian(&mut self.rng);
                    }
                    return Ok(Some(action));
                }
                self.motions.pop_front();
                self.state = MotionState::default();
                if let (Some(next), Some((skill, _))) = (self.motions.front(), self.current.take()) {
                    self.current = Some((skill, next.kind()));
                }
                continue;
            }
            let Some(skill) = self.skills.pop_front() else {
                self.idle_steps += 1;
                if self.idle_steps > self.config.settle_steps {
                    if self.replan(obs.world) {
                        continue;
                    }
                    return Ok(None);
                }
                return Ok(Some(IDLE_ACTION));
            };
            let ctx = PlanContext { task: &self.task, scene: &self.scene };
            let mut draw = Draw { rng: &mut self.rng, noise: self.config.noise, speed: self.speed };
            self.motions = skill.motions(&ctx, obs, &mut draw)?.into();
            self.current = self.motions.front().map(|m| (skill.clone(), m.kind()));
        }
    }
}

/// `action` with N(0, `std`) added to its translation and rotation, clamped to the action
/// range (the gripper is left alone); `action` itself when `std` is 0.
fn perturbed(mut action: [f64; 7], std: f64, rng: &mut SplitMix64) -> [f64; 7] {
    if std > 0.0 {
        for a in action.iter_mut().take(6) {
            *a = (*a + std * rng.normal()).clamp(-1.0, 1.0);
        }
    }
    action
}

/// A standard normal draw (Box-Muller). Not `SplitMix64::normal`: that one maps the uniforms
/// differently, and the experts' noise must stay the draws their success tables were measured with.
fn gaussian(rng: &mut SplitMix64) -> f64 {
    let u = rng.next_f64().max(1e-300);
    let v = rng.next_f64();
    (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
}

/// The end-effector pose of LIBERO's `ee_states` (position, axis-angle).
pub fn ee_pose_of(ee_states: &[f64; 6]) -> Pose {
    Pose {
        pos: [ee_states[0], ee_states[1], ee_states[2]],
        rot: rotation_exp([ee_states[3], ee_states[4], ee_states[5]]),
    }
}

/// Errors from running an expert in an environment.
#[derive(Debug, thiserror::Error)]
pub enum RolloutError {
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error(transparent)]
    Expert(#[from] ExpertError),
    /// The MuJoCo backend asked of a build without the `mujoco` feature.
    #[error("this build has no MuJoCo (build with --features mujoco, as scripts/cargo.sh does)")]
    NoMujoco,
}

/// One expert episode.
#[derive(Debug, Clone, PartialEq)]
pub struct Demo {
    pub actions: Vec<[f64; 7]>,
    pub success: bool,
    /// Control steps taken.
    pub steps: usize,
    /// Where an unsuccessful episode ended: the skill and primitive running (or "plan done").
    pub failure: Option<String>,
    /// Plans made again for unmet goal atoms (0: the first plan did it).
    pub replans: usize,
}

/// Runs the expert for `task` and `seed` in `env` (either backend) until success, the env's
/// horizon, or the end of the plan; `on_step` sees each observation, the expert's action and the
/// step's result (the dataset writer records from it). The action executed is the expert's,
/// perturbed when `config.noise.dart_std` > 0; [`Demo::actions`] holds the expert's.
pub fn run_episode<E: Env + ?Sized>(
    env: &mut E,
    task: &Task,
    seed: u64,
    config: ExpertConfig,
    on_step: impl FnMut(&Observation, &[f64; 7], &StepResult),
) -> Result<Demo, RolloutError> {
    rollout(env, task, seed, config, on_step, None)
}

/// Runs one expert episode like [`run_episode`], printing a [`trace_line`] to `out` whenever
/// the running primitive changes and at the end (`speci experts --trace`). Write errors on the
/// trace are ignored: it is a view for people and never changes the episode.
pub fn trace_episode<E: Env + ?Sized>(
    env: &mut E,
    task: &Task,
    seed: u64,
    config: ExpertConfig,
    out: &mut impl std::io::Write,
) -> Result<Demo, RolloutError> {
    rollout(env, task, seed, config, |_, _, _| {}, Some(out))
}

/// The episode loop of [`run_episode`] and [`trace_episode`]; with `trace`, a [`trace_line`]
/// goes there whenever the running primitive changes, and at the end.
fn rollout<E: Env + ?Sized>(
    env: &mut E,
    task: &Task,
    seed: u64,
    config: ExpertConfig,
    mut on_step: impl FnMut(&Observation, &[f64; 7], &StepResult),
    mut trace: Option<&mut dyn std::io::Write>,
) -> Result<Demo, RolloutError> {
    let mut obs = env.reset(task, seed)?;
    let scene = env.scene()?.clone();
    let mut expert = Expert::new(task, &scene, &env.world_state()?, seed, config)?;
    let mut dart = SplitMix64::new(seed.wrapping_mul(SEED_MULTIPLIER) ^ hash_name(&task.name) ^ DART_STREAM);
    let mut actions = Vec::new();
    let mut last_running = String::new();
    loop {
        let world = env.world_state()?;
        let ee = ee_pose_of(&obs.ee_states);
        let fingers = [obs.gripper_states[0].abs(), obs.gripper_states[1].abs()];
        let action = expert.act(&Observed { ee, fingers, world: &world })?;
        if let Some(out) = trace.as_mut() {
            let running =
                expert.current().map_or_else(|| "plan done".to_owned(), |(s, k)| format!("{} {k:?}", skill_label(s)));
            if running != last_running || action.is_none() {
                let _ = writeln!(out, "{}", trace_line(task, &world, actions.len(), &running, &ee));
                last_running = running;
            }
        }
        let Some(action) = action else {
            return Ok(Demo {
                steps: actions.len(),
                actions,
                success: false,
                failure: Some(format!("plan done, goal not reached: {}", unmet_atoms(task, &world))),
                replans: expert.replans(),
            });
        };
        let result = env.step(&perturbed(action, config.noise.dart_std, &mut dart))?;
        on_step(&obs, &action, &result);
        actions.push(action);
        if result.done {
            if let Some(out) = trace.as_mut() {
                let end = trace_line(
                    task,
                    &env.world_state()?,
                    actions.len(),
                    "episode ended",
                    &ee_pose_of(&result.obs.ee_states),
                );
                let _ = writeln!(out, "{end}\n  -> {}", if result.success { "success" } else { "failure" });
            }
            let failure = (!result.success).then(|| {
                let running =
                    expert.current().map_or_else(|| "plan done".to_owned(), |(s, k)| format!("{s:?} at {k:?}"));
                format!("timed out: {running}")
            });
            return Ok(Demo {
                steps: actions.len(),
                actions,
                success: result.success,
                failure,
                replans: expert.replans(),
            });
        }
        obs = result.obs;
    }
}

/// The goal atoms of `task` that do not hold in `world`.
fn unmet_goal<'t>(task: &'t Task, world: &'t WorldState) -> impl Iterator<Item = &'t Atom> {
    task.goal.iter().filter(|a| !world.holds(a).unwrap_or(false))
}

/// The goal atoms that do not hold in `world`, for failure reports (`(In bowl drawer_region)`).
fn unmet_atoms(task: &Task, world: &WorldState) -> String {
    let unmet: Vec<String> = unmet_goal(task, world).map(Atom::to_string).collect();
    if unmet.is_empty() {
        "every atom holds at the last step".to_owned()
    } else {
        unmet.join(" ")
    }
}
