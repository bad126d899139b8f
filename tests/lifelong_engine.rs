//! The lifelong engine end to end at the `smoke` protocol: every algorithm with every policy in
//! both variants trains and evaluates; an interrupted run resumed from its checkpoint ends with
//! results bit-identical to an uninterrupted one; a resume with another configuration and bad
//! input are refused with clear errors.

use speci::config::{default_configs_dir, Ablation, ResolvedConfig};
use speci::lifelong::algorithms::AlgoKind;
use speci::lifelong::protocol::Protocol;
use speci::lifelong::run::{train, RunSpec, TrainOptions};
use speci::report::table::Measured;
use std::path::Path;

/// The binary's allocator: with the system one, the many short runs of these tests in parallel
/// threads fragment the heap (10 GB resident and most time in page faults, against 5 s and
/// ~0.5 GB for one run of the binary).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// One test at a time: in parallel test threads these runs slowed each other down ~10x (one core
/// busy, 10 GB resident), while one after another the file takes a few minutes.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

fn spec(policy: &str, variant: &str, algo: AlgoKind, tasks: Vec<usize>) -> RunSpec {
    let dir = default_configs_dir();
    let protocol = Protocol::load(&dir, "smoke").unwrap();
    let config = ResolvedConfig::resolve(&dir, policy, &protocol.size, variant, Ablation::default()).unwrap();
    RunSpec { suite: "libero_object".into(), algo, ablation: Ablation::default(), tasks, seed: 7, protocol, config }
}

fn quiet() -> TrainOptions {
    TrainOptions { quiet: true, command: "test".into(), ..Default::default() }
}

/// The rows a finished run left in its results shard, as comparable text.
fn results_of(dir: &Path) -> String {
    let table = speci::report::table::ResultsTable::read(&dir.join("results.parquet")).unwrap();
    let runs = table.runs().unwrap();
    let mut text = format!("{:?}", runs.iter().map(|r| &r.rates).collect::<Vec<_>>());
    text.push_str(&std::fs::read_to_string(dir.join("episodes.jsonl")).unwrap());
    text
}

#[test]
fn every_algorithm_runs_with_speci_in_both_variants() {
    let _serial = serial();
    for variant in ["paper", "official"] {
        for algo in
            [AlgoKind::Sequential, AlgoKind::Er, AlgoKind::Packnet, AlgoKind::Tsp, AlgoKind::Ewc, AlgoKind::Multitask]
        {
            let out = tempfile::tempdir().unwrap();
            let summary = train(spec("speci", variant, algo, vec![0, 1]), out.path(), &quiet()).unwrap().unwrap();
            let r = &summary.results;
            let ends = r.rates.iter().filter(|x| x.measured == Measured::EndOfTask).count();
            let expected_ends = if algo == AlgoKind::Multitask { 2 } else { 3 };
            assert_eq!(ends, expected_ends, "{variant} {algo:?}: end-of-task rows");
            assert!(
                r.rates.iter().any(|x| matches!(x.measured, Measured::Curve { epoch: 0 })),
                "{variant} {algo:?}: zero-shot point"
            );
            let post = r.rates.iter().any(|x| matches!(x.measured, Measured::PostPrune { .. }));
            assert_eq!(post, matches!(algo, AlgoKind::Packnet | AlgoKind::Tsp), "{variant} {algo:?}: post-prune rows");
            let metrics = r.derived_metrics().unwrap();
            assert!(metrics.iter().all(|m| m.value.is_finite()), "{variant} {algo:?}: {metrics:?}");
            assert!(out.path().join("curves.png").is_file());
        }
    }
}

#[test]
fn every_policy_runs_under_every_algorithm() {
    let _serial = serial();
    for policy in ["resnet_t", "resnet_rnn", "vit_t"] {
        for algo in
            [AlgoKind::Sequential, AlgoKind::Er, AlgoKind::Packnet, AlgoKind::Tsp, AlgoKind::Ewc, AlgoKind::Multitask]
        {
            let out = tempfile::tempdir().unwrap();
            let summary = train(spec(policy, "paper", algo, vec![0, 1]), out.path(), &quiet())
                .unwrap_or_else(|e| panic!("{policy} {algo:?}: {e}"))
                .unwrap();
            assert!(summary.results.derived_metrics().is_ok(), "{policy} {algo:?}");
        }
    }
}

/// A run stopped at every few epoch boundaries and resumed ends exactly as one run straight
/// through: same success rows, same episodes.
#[test]
fn interrupted_and_resumed_runs_are_bit_identical() {
    let _serial = serial();
    for algo in [AlgoKind::Er, AlgoKind::Packnet, AlgoKind::Ewc] {
        let straight = tempfile::tempdir().unwrap();
        train(spec("speci", "paper", algo, vec![0, 1]), straight.path(), &quiet()).unwrap().unwrap();
        let pieces = tempfile::tempdir().unwrap();
        let mut opts = TrainOptions { max_boundaries: Some(2), ..quiet() };
        let mut rounds = 0;
        while train(spec("speci", "paper", algo, vec![0, 1]), pieces.path(), &opts).unwrap().is_none() {
            opts.resume = true;
            rounds += 1;
            assert!(rounds < 50, "the run never finishes");
        }
        assert!(rounds >= 2, "{algo:?}: the run was interrupted");
        assert_eq!(results_of(straight.path()), results_of(pieces.path()), "{algo:?}");
    }
}

#[test]
fn a_resume_with_another_configuration_is_refused_naming_the_fields() {
    let _serial = serial();
    let out = tempfile::tempdir().unwrap();
    let opts = TrainOptions { max_boundaries: Some(1), ..quiet() };
    assert!(train(spec("speci", "paper", AlgoKind::Er, vec![0]), out.path(), &opts).unwrap().is_none());
    let mut other = spec("speci", "paper", AlgoKind::Er, vec![0]);
    other.seed = 8;
    other.protocol.train.lr = 2e-4;
    let err = train(other, out.path(), &TrainOptions { resume: true, ..opts.clone() }).unwrap_err().to_string();
    assert!(err.contains("seed") && err.contains("protocol.train.lr"), "{err}");
    let err = train(spec("speci", "paper", AlgoKind::Er, vec![0]), out.path(), &opts).unwrap_err().to_string();
    assert!(err.contains("--resume"), "{err}");
}

#[test]
fn a_task_outside_the_suite_is_refused_before_any_work() {
    let _serial = serial();
    let out = tempfile::tempdir().unwrap();
    let err = train(spec("speci", "paper", AlgoKind::Er, vec![0, 12]), out.path(), &quiet()).unwrap_err().to_string();
    assert!(err.contains("--tasks 12") && err.contains("0-9"), "{err}");
    assert!(!out.path().join("run.json").exists(), "nothing written");
}

#[test]
fn a_size_without_the_text_encoders_width_is_refused_naming_the_field() {
    let _serial = serial();
    let out = tempfile::tempdir().unwrap();
    let mut tiny = spec("speci", "paper", AlgoKind::Sequential, vec![0]);
    tiny.config =
        ResolvedConfig::resolve(&default_configs_dir(), "speci", "tiny", "paper", Ablation::default()).unwrap();
    let err = train(tiny, out.path(), &quiet()).unwrap_err().to_string();
    assert!(err.contains("`tiny`") && err.contains("text_dim = 16") && err.contains("384"), "{err}");
}

/// `speci train` killed with SIGKILL at random moments, several times, then `--resume`d to the
/// end: its results are those of a run that was never interrupted.
#[test]
fn kill_9_and_resume_gives_the_uninterrupted_results() {
    let _serial = serial();
    let bin = env!("CARGO_BIN_EXE_speci");
    let args = |out: &Path| -> Vec<String> {
        [
            "train",
            "--suite",
            "libero_object",
            "--algo",
            "tsp",
            "--protocol",
            "smoke",
            "--tasks",
            "0,1",
            "--seed",
            "11",
            "--quiet",
            "--out",
        ]
        .iter()
        .map(|s| s.to_string())
        .chain([out.display().to_string()])
        .collect()
    };
    // Two uninterrupted runs: the same results (determinism across processes); the second
    // (its dataset already cached) gives the wall time of a whole run.
    let run_whole = || {
        let dir = tempfile::tempdir().unwrap();
        let started = std::time::Instant::now();
        let status = std::process::Command::new(bin)
            .args(args(dir.path()))
            .stderr(std::process::Stdio::null())
            .status()
            .unwrap();
        assert!(status.success());
        (dir, started.elapsed().as_millis() as f64)
    };
    let (straight, _) = run_whole();
    let (again, whole_ms) = run_whole();
    assert_eq!(results_of(straight.path()), results_of(again.path()), "two uninterrupted runs agree");
    // Kill times are fractions of a whole run's wall time, so the test kills at the same points
    // of the run on a fast machine as on a slow one: each kill comes within the first 40 % of a
    // whole run, so a resumed run cannot finish before the next kill.
    let killed = tempfile::tempdir().unwrap();
    let mut rng = speci::util::rng::SplitMix64::new(3);
    let mut kills = 0;
    for round in 0..40 {
        let mut cmd = std::process::Command::new(bin);
        cmd.args(args(killed.path())).stdout(std::process::Stdio::null()).stderr(std::process::Stdio::null());
        if round > 0 {
            cmd.arg("--resume");
        }
        let mut child = cmd.spawn().unwrap();
        let wait_ms = (whole_ms * (0.1 + 0.3 * rng.next_f64())) as u64;
        std::thread::sleep(std::time::Duration::from_millis(wait_ms));
        if child.try_wait().unwrap().is_some_and(|s| s.success()) {
            break;
        }
        if kills < 4 {
            child.kill().unwrap(); // SIGKILL
            child.wait().unwrap();
            kills += 1;
        } else {
            assert!(child.wait().unwrap().success());
            break;
        }
    }
    assert!(kills >= 2, "the run was killed at least twice ({kills})");
    assert_eq!(results_of(straight.path()), results_of(killed.path()));
}
