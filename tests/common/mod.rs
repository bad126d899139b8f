//! Test-only helpers: a seeded generator of SYNTHETIC lifelong results. Nothing here is a
//! measurement; every run it makes says so in its command, commit and config-hash fields.
#![allow(dead_code)]

use speci::report::paper::FULL_SPECI;
use speci::report::table::{Measured, RunInfo, RunResults, SuccessRate};

/// The project's seeded generator, for reproducible test data.
pub use speci::util::rng::SplitMix64;

pub const SYNTHETIC_COMMIT: &str = "synthetic";

/// Run metadata for a synthetic run.
pub fn synthetic_info(
    generator_seed: u64,
    suite: &str,
    algorithm: &str,
    policy: &str,
    ablation: &str,
    seed: u64,
) -> RunInfo {
    let run_id = format!(
        "synthetic-{suite}-{algorithm}-{policy}-{}-s{seed}",
        if ablation.is_empty() { "base" } else { ablation }
    );
    RunInfo {
        run_id,
        suite: suite.into(),
        policy: policy.into(),
        algorithm: algorithm.into(),
        ablation: ablation.into(),
        variant: "paper".into(),
        preset: "tiny".into(),
        seed,
        epochs: 50,
        eval_every: 5,
        git_commit: SYNTHETIC_COMMIT.into(),
        config_hash: format!("synthetic-{generator_seed}"),
        command: format!("SYNTHETIC: tests/common/mod.rs generator seed {generator_seed} (not a measurement)"),
    }
}

fn successes(rate: f64, episodes: u32) -> u32 {
    (rate.clamp(0.0, 1.0) * episodes as f64).round() as u32
}

/// One synthetic lifelong run of `k` tasks: rising training curves (early-stopped at 95% like the
/// code's rule, 3 evaluations after first reaching it), forgetting that depends on the algorithm.
pub fn synthetic_lifelong(rng: &mut SplitMix64, info: RunInfo, k: u32, skill: f64) -> RunResults {
    let episodes = 20;
    let forget = match info.algorithm.as_str() {
        "sequential" => 0.35,
        "er" => 0.08,
        _ => 0.01,
    };
    let mut rates = Vec::new();
    let mut diag = Vec::new();
    for stage in 0..k {
        let task = stage;
        let top = (skill + 0.2 * (rng.next_f64() - 0.5)).clamp(0.05, 1.0);
        let speed = 5.0 + 20.0 * rng.next_f64();
        let mut reached = None;
        for n in 0..=10u32 {
            let epoch = 5 * n;
            let c = top * (1.0 - (-(epoch as f64) / speed).exp()) + 0.05 * rng.next_f64();
            let s = successes(c, episodes);
            rates.push(SuccessRate { stage, task, measured: Measured::Curve { epoch }, episodes, successes: s });
            if reached.is_none() && s as f64 / episodes as f64 >= 0.95 {
                reached = Some(n);
            }
            if reached.is_some_and(|r| n >= r + 2) {
                break;
            }
        }
        diag.push((top - 0.05 * rng.next_f64()).clamp(0.0, 1.0));
        for j in 0..=stage {
            let age = (stage - j) as f64;
            let c = diag[j as usize] * (1.0 - forget * age).max(0.0) + 0.05 * (rng.next_f64() - 0.5);
            rates.push(SuccessRate {
                stage,
                task: j,
                measured: Measured::EndOfTask,
                episodes,
                successes: successes(c, episodes),
            });
        }
    }
    RunResults { info, rates }
}

/// One synthetic Multitask run: one stage, every task evaluated once.
pub fn synthetic_multitask(rng: &mut SplitMix64, info: RunInfo, k: u32, skill: f64) -> RunResults {
    let rates = (0..k)
        .map(|task| SuccessRate {
            stage: 0,
            task,
            measured: Measured::EndOfTask,
            episodes: 20,
            successes: successes(skill + 0.1 + 0.1 * (rng.next_f64() - 0.5), 20),
        })
        .collect();
    RunResults { info, rates }
}

/// A synthetic results set shaped like the paper's experiments, on two suites, 3 seeds each:
/// Sequential / ER / PackNet / Multitask for every policy, and the Table III ablations.
pub fn synthetic_results(generator_seed: u64, k: u32) -> Vec<RunResults> {
    let mut rng = SplitMix64::new(generator_seed);
    let policies = [("speci", FULL_SPECI, 0.8), ("resnet_t", "", 0.65), ("resnet_rnn", "", 0.35), ("vit_t", "", 0.6)];
    let mut runs = Vec::new();
    for suite in ["libero_object", "libero_goal"] {
        for seed in [5407, 10000, 3407] {
            for (policy, ablation, skill) in policies {
                for algorithm in ["sequential", "er", "packnet"] {
                    let info = synthetic_info(generator_seed, suite, algorithm, policy, ablation, seed);
                    runs.push(synthetic_lifelong(&mut rng, info, k, skill));
                }
                let info = synthetic_info(generator_seed, suite, "multitask", policy, ablation, seed);
                runs.push(synthetic_multitask(&mut rng, info, k, skill));
            }
            for (ablation, skill) in [("mode_approx", 0.7), ("codebook", 0.72), ("hier", 0.75)] {
                let info = synthetic_info(generator_seed, suite, "packnet", "speci", ablation, seed);
                runs.push(synthetic_lifelong(&mut rng, info, k, skill));
            }
        }
    }
    runs
}
