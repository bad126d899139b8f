//! `speci bench sim`: control steps per second, one thread, for the first
//! task of every suite, with and without both cameras, for Rapier and (feature `mujoco`) for
//! MuJoCo. Every backend gets the same seeded random-walk action (all axes and the gripper
//! moving, pulled back toward the home pose so the hand stays over the workspace), so the
//! numbers compare like with like. Scene building and the first reset are not timed.

use crate::sim::env::{Env, EnvConfig, RapierEnv};
use crate::sim::interface::{home_ee_pose, FrameRenderer, Observation, ACTION_DIM};
use crate::sim::render::{RenderOptions, Renderer};
use crate::sim::suites::Task;
use crate::util::rng::SplitMix64;
use std::time::Instant;

/// One measurement: backend, cameras on or off, control steps per second of wall time and
/// per second of this thread's CPU time (what a core gives, free of the time a shared machine
/// takes away; `None` where the platform has no thread clock).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SimRate {
    pub task: String,
    pub backend: &'static str,
    pub cameras: bool,
    pub steps: usize,
    pub steps_per_s: f64,
    pub steps_per_cpu_s: Option<f64>,
}

/// This thread's CPU time (s), from Linux's per-thread clock.
#[cfg(target_os = "linux")]
fn thread_cpu_seconds() -> Option<f64> {
    #[repr(C)]
    struct Timespec {
        tv_sec: i64,
        tv_nsec: i64,
    }
    extern "C" {
        fn clock_gettime(clock: i32, tp: *mut Timespec) -> i32;
    }
    const CLOCK_THREAD_CPUTIME_ID: i32 = 3;
    let mut t = Timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: glibc's clock_gettime writes one timespec (64-bit fields on 64-bit Linux) to a
    // valid pointer and touches nothing else.
    let rc = unsafe { clock_gettime(CLOCK_THREAD_CPUTIME_ID, &mut t) };
    (rc == 0 && cfg!(target_pointer_width = "64")).then_some(t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9)
}

#[cfg(not(target_os = "linux"))]
fn thread_cpu_seconds() -> Option<f64> {
    None
}

/// The next random-walk action given the current end-effector position.
fn walk(action: &mut [f64; ACTION_DIM], rng: &mut SplitMix64, ee: [f64; 3], home: [f64; 3]) {
    for a in action.iter_mut() {
        *a = (0.8 * *a + rng.uniform(-0.5, 0.5)).clamp(-1.0, 1.0);
    }
    for i in 0..3 {
        action[i] = (action[i] + 4.0 * (home[i] - ee[i])).clamp(-1.0, 1.0);
    }
}

fn ee_position(obs: &Observation) -> [f64; 3] {
    [obs.ee_states[0], obs.ee_states[1], obs.ee_states[2]]
}

/// `steps` control steps of the episode `env` was just reset to (first observation `obs`),
/// timed.
fn timed_walk<E: Env>(
    env: &mut E,
    mut obs: Observation,
    task: &Task,
    seed: u64,
    steps: usize,
    backend: &'static str,
    cameras: bool,
) -> anyhow::Result<SimRate> {
    let home = home_ee_pose(&env.scene()?.workspace).pos;
    let mut rng = SplitMix64::new(seed);
    let mut action = [0.0; ACTION_DIM];
    let (start, cpu_start) = (Instant::now(), thread_cpu_seconds());
    for _ in 0..steps {
        walk(&mut action, &mut rng, ee_position(&obs), home);
        obs = env.step(&action)?.obs;
    }
    let steps_per_s = steps as f64 / start.elapsed().as_secs_f64();
    let steps_per_cpu_s = cpu_start.zip(thread_cpu_seconds()).map(|(a, b)| steps as f64 / (b - a).max(1e-9));
    Ok(SimRate { task: task.name.clone(), backend, cameras, steps, steps_per_s, steps_per_cpu_s })
}

/// The renderer and settings for `cameras` (image size) or none.
fn setup(cameras: Option<usize>) -> anyhow::Result<(EnvConfig, Option<Box<dyn FrameRenderer>>)> {
    let renderer = match cameras {
        Some(_) => Some(Box::new(Renderer::new(RenderOptions::default())?) as Box<dyn FrameRenderer>),
        None => None,
    };
    Ok((EnvConfig { image_size: cameras.unwrap_or(0), max_steps: usize::MAX, ..EnvConfig::default() }, renderer))
}

/// Rapier: `steps` control steps of `task` (layout `seed`), cameras at `image_size` or none.
pub fn rapier_rate(task: &Task, seed: u64, steps: usize, cameras: Option<usize>) -> anyhow::Result<SimRate> {
    let (config, renderer) = setup(cameras)?;
    let mut env = RapierEnv::new(config, renderer);
    let obs = env.reset(task, seed)?;
    timed_walk(&mut env, obs, task, seed, steps, "rapier", cameras.is_some())
}

/// MuJoCo through mujoco-rs, as the same [`Env`] (`mujoco_backend::MujocoEnv`): the same
/// actions, observations built the same way (cameras drawn by our renderer from MuJoCo's poses).
#[cfg(feature = "mujoco")]
pub fn mujoco_rate(task: &Task, seed: u64, steps: usize, cameras: Option<usize>) -> anyhow::Result<SimRate> {
    use crate::sim::mujoco_backend::MujocoEnv;
    let (config, renderer) = setup(cameras)?;
    let mut env = MujocoEnv::for_task(task, seed)?.with_renderer(config, renderer);
    let obs = env.reset(task, seed)?;
    timed_walk(&mut env, obs, task, seed, steps, "mujoco", cameras.is_some())
}

/// Every backend compiled in, with and without cameras, for each task; each measured
/// `repeats` times in turn (all configurations once, then again), keeping each one's best
/// rate: on a shared machine the slower runs measure the neighbours, not the simulator.
pub fn survey(
    tasks: &[Task],
    seed: u64,
    steps: usize,
    image_size: usize,
    repeats: usize,
) -> anyhow::Result<Vec<SimRate>> {
    let mut best: Vec<SimRate> = Vec::new();
    for round in 0..repeats.max(1) {
        let mut i = 0;
        for task in tasks {
            for cameras in [None, Some(image_size)] {
                let rapier = rapier_rate(task, seed, steps, cameras)?;
                #[cfg(feature = "mujoco")]
                let measured = vec![rapier, mujoco_rate(task, seed, steps, cameras)?];
                #[cfg(not(feature = "mujoco"))]
                let measured = vec![rapier];
                for m in measured {
                    if round == 0 {
                        best.push(m);
                    } else if m.steps_per_s > best[i].steps_per_s {
                        best[i] = m;
                    }
                    i += 1;
                }
            }
        }
    }
    Ok(best)
}

/// The survey as a Markdown table, with the command that produced it.
pub fn markdown(rows: &[SimRate], image_size: usize, command: &str) -> String {
    let mut out = format!(
        "# Simulator speed\n\nMade by `{command}` (src/verify/sim_bench.rs). One thread, the best of the repeats; \
         control steps (20 Hz, 25 physics steps of 2 ms) per second of wall time and per second of \
         the thread's CPU time (per core: on a shared machine the wall clock also counts time the \
         host took away); cameras = both {image_size}x{image_size} views drawn by \
         src/sim/render.rs. Target: >= 1,000 per core with cameras.\n\n\
         | task | backend | cameras | steps | control steps/s (wall) | per CPU-s |\n|---|---|---|---:|---:|---:|\n"
    );
    for r in rows {
        let cpu = r.steps_per_cpu_s.map_or_else(|| "n/a".to_owned(), |c| format!("{c:.0}"));
        out += &format!(
            "| {} | {} | {} | {} | {:.0} | {cpu} |\n",
            r.task,
            r.backend,
            if r.cameras { "both" } else { "none" },
            r.steps,
            r.steps_per_s
        );
    }
    out
}
