//! `speci train | eval`: a policy trained on a suite's tasks in order with a lifelong algorithm
//! and evaluated in the simulator (`speci::lifelong::run::train`), and a run's checkpoint rolled
//! out on one of its tasks (`speci::lifelong::run::evaluate_checkpoint`, `open_loop_check`).

use crate::choices::{AblationChoice, PolicyChoice, VariantChoice};
use crate::invocation::command_line;
use anyhow::{Context, Result};
use speci::config::{default_configs_dir, ResolvedConfig};
use speci::lifelong::algorithms::AlgoKind;
use speci::lifelong::compare::{self, Selection};
use speci::lifelong::eval::wilson_interval;
use speci::lifelong::protocol::Protocol;
use speci::lifelong::run::{self, RunSummary};
use speci::sim::suites::SuiteId;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct TrainArgs {
    #[arg(long, value_enum, ignore_case = true)]
    suite: SuiteId,
    #[arg(long, value_enum, default_value_t = PolicyChoice::Speci)]
    policy: PolicyChoice,
    #[arg(long, value_enum, default_value_t = AlgoKind::Er)]
    algo: AlgoKind,
    /// The model variant (configs/variants/).
    #[arg(long, value_enum, default_value_t = VariantChoice::Paper)]
    variant: VariantChoice,
    /// SPECI with one Table III module removed.
    #[arg(long, value_enum, default_value_t = AblationChoice::Full)]
    ablation: AblationChoice,
    /// The protocol: paper, cpu or smoke (configs/protocols/), or the path of a protocol file.
    #[arg(long, default_value = "cpu")]
    protocol: String,
    /// The run's seed (default: the variant's first seed, 5407).
    #[arg(long)]
    seed: Option<u64>,
    /// Train only these task positions of the suite, in this order (e.g. `3` for single-task
    /// behaviour cloning; default all ten).
    #[arg(long, value_delimiter = ',')]
    tasks: Option<Vec<usize>>,
    /// The run directory (default: <cache>/runs/<run id>, cache = $SPECI_CACHE or ~/.cache/speci-rs).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Continue the run in --out from its last checkpoint (a fresh start if there is none).
    #[arg(long)]
    resume: bool,
    /// Also append the run's results to this results table.
    #[arg(long)]
    results: Option<PathBuf>,
    /// Worker threads (training and the simulators; default: every core).
    #[arg(long)]
    threads: Option<usize>,
    /// Directory holding model/, variants/ and protocols/ (default: the repository's configs/).
    #[arg(long)]
    configs: Option<PathBuf>,
    /// No progress bars.
    #[arg(long)]
    quiet: bool,
}

#[derive(clap::Args)]
pub struct EvalArgs {
    /// A run directory (run.json and checkpoint.safetensors), as `speci train --out` made it.
    run: PathBuf,
    /// The task's position in the run's task order.
    #[arg(long)]
    task: usize,
    #[arg(long, default_value_t = 20)]
    episodes: usize,
    /// Seed of the action sampler.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Instead of rollouts: feed this many of the task's training demonstrations through the
    /// control steps and print the error of the actions against the recorded ones.
    #[arg(long)]
    open_loop: Option<usize>,
    /// Act with the mean of the GMM's most likely mode instead of a sample (a diagnostic: the
    /// reference samples).
    #[arg(long)]
    mode_mean: bool,
    /// Also write every episode (seed, success, steps) to this JSON-lines file, for
    /// `speci compare`.
    #[arg(long)]
    episodes_out: Option<PathBuf>,
}

#[derive(clap::Args)]
pub struct CompareArgs {
    /// Episode records of side A (JSON lines with `seed` and `success`): a run's episodes.jsonl or
    /// `speci eval --episodes-out`.
    a: PathBuf,
    /// Episode records of side B.
    b: PathBuf,
    /// Keep A's records whose fields have these values, e.g. `kind=curve,epoch=100`.
    #[arg(long, default_value = "")]
    a_where: Selection,
    /// Keep B's records whose fields have these values.
    #[arg(long, default_value = "")]
    b_where: Selection,
}

/// `speci train`: resolve the run, then hand it to the lifelong engine.
pub fn train(args: TrainArgs) -> Result<()> {
    init_logging();
    if let Some(n) = args.threads {
        rayon::ThreadPoolBuilder::new().num_threads(n).build_global().context("--threads")?;
    }
    let dir = args.configs.unwrap_or_else(default_configs_dir);
    // Anything path-like (a .toml name or a folder in it) is read as a protocol file, so a wrong
    // file gets the parser's message naming it rather than "unknown protocol".
    let protocol = if args.protocol.ends_with(".toml") || args.protocol.contains('/') {
        Protocol::from_file(std::path::Path::new(&args.protocol))?
    } else {
        Protocol::load(&dir, &args.protocol)?
    };
    let ablation = args.ablation.ablation();
    anyhow::ensure!(
        args.policy == PolicyChoice::Speci || args.ablation == AblationChoice::Full,
        "--ablation applies to --policy speci only"
    );
    let (policy, variant) = (args.policy.id(), args.variant.id());
    let config = ResolvedConfig::resolve(&dir, policy, &protocol.size, variant, ablation)
        .with_context(|| format!("resolving {policy} / {} / {variant} from {}", protocol.size, dir.display()))?;
    let seed = args.seed.unwrap_or(config.lifelong.seeds[0]);
    let tasks = args.tasks.unwrap_or_else(|| (0..10).collect());
    anyhow::ensure!(!tasks.is_empty(), "--tasks: expected at least one task position");
    let spec =
        run::RunSpec { suite: args.suite.name().into(), algo: args.algo, ablation, tasks, seed, protocol, config };
    let out = args.out.unwrap_or_else(|| speci::lifelong::demos::cache_dir().join("runs").join(spec.run_id()));
    let opts = run::TrainOptions {
        resume: args.resume,
        results: args.results,
        max_boundaries: None,
        command: command_line(),
        quiet: args.quiet,
    };
    let summary = run::train(spec, &out, &opts)?.expect("runs to the end");
    print_summary(&summary);
    Ok(())
}

/// The end-of-task success rates, the derived metrics, the time spent and the results file.
fn print_summary(summary: &RunSummary) {
    println!("run {} in {}", summary.run_id, summary.dir.display());
    for r in &summary.results.rates {
        if r.measured == speci::report::table::Measured::EndOfTask {
            let (p, lo, hi) = wilson_interval(r.successes as usize, r.episodes as usize);
            println!(
                "  after stage {} task {}: {}/{} = {p:.2} [{lo:.2}, {hi:.2}]",
                r.stage, r.task, r.successes, r.episodes
            );
        }
    }
    if let Ok(metrics) = summary.results.derived_metrics() {
        for m in metrics {
            println!("  {} ({}): {:.3}", m.metric, m.definition, m.value);
        }
    }
    let t = &summary.log.timing;
    println!(
        "  time: data {:.0} s, training {:.0} s ({} windows), evaluation {:.0} s policy + {:.0} s simulator \
         ({} env steps)",
        t.data_s, t.train_s, t.train_windows, t.eval_policy_s, t.eval_env_s, t.env_steps
    );
    println!("  {}", summary.dir.join("results.parquet").display());
}

/// `speci eval`: one task of a run's checkpoint, with the 95% Wilson interval; or with
/// `--open-loop` the action errors on its training demonstrations.
pub fn eval(args: EvalArgs) -> Result<()> {
    init_logging();
    if let Some(n) = args.open_loop {
        let rows = run::open_loop_check(&args.run, args.task, n, args.seed)?;
        println!("demo  mean |a - a_demo| per dimension (dx dy dz droll dpitch dyaw gripper)   gripper sign agrees");
        for (i, (err, agree)) in rows.iter().enumerate() {
            println!("{i:>4}  {}   {agree:.3}", err.iter().map(|e| format!("{e:.3}")).collect::<Vec<_>>().join(" "));
        }
        return Ok(());
    }
    let s = run::evaluate_checkpoint(&args.run, args.task, args.episodes, args.seed, args.mode_mean)?;
    if let Some(path) = &args.episodes_out {
        let mut lines = String::new();
        for e in &s.episodes {
            lines += &serde_json::to_string(e)?;
            lines.push('\n');
        }
        speci::util::fs::write_atomic(path, lines).with_context(|| format!("--episodes-out {}", path.display()))?;
    }
    let k = s.episodes.iter().filter(|e| e.success).count();
    let (p, lo, hi) = wilson_interval(k, s.episodes.len());
    println!(
        "{} task {} ({}): {k}/{} = {p:.3}, 95% Wilson interval [{lo:.3}, {hi:.3}]",
        s.run_id,
        args.task,
        s.task.instruction,
        s.episodes.len()
    );
    Ok(())
}

/// tracing to stderr at the level `SPECI_LOG` names (error, warn, info, debug, trace; default info).
fn init_logging() {
    let level =
        std::env::var("SPECI_LOG").ok().and_then(|l| l.parse::<tracing::Level>().ok()).unwrap_or(tracing::Level::INFO);
    let _ = tracing_subscriber::fmt().with_max_level(level).with_writer(std::io::stderr).try_init();
}

/// `speci compare`: the paired test of two sets of episodes on their common seeds.
pub fn compare(args: CompareArgs) -> Result<()> {
    let a = compare::read_side(&args.a, &args.a_where)?;
    let b = compare::read_side(&args.b, &args.b_where)?;
    let c = compare::compare(&a, &b)?;
    let [(pa, la, ha), (pb, lb, hb)] = c.intervals();
    println!("paired episodes (seeds in both): {}", c.paired);
    println!("A {}: {}/{} = {pa:.3}, 95% Wilson [{la:.3}, {ha:.3}]", args.a.display(), c.a_successes, c.paired);
    println!("B {}: {}/{} = {pb:.3}, 95% Wilson [{lb:.3}, {hb:.3}]", args.b.display(), c.b_successes, c.paired);
    println!(
        "won only by A: {}, only by B: {}; exact McNemar p = {:.3e}{}",
        c.a_only,
        c.b_only,
        c.p_value,
        if c.p_value < 0.05 { " (the difference is significant at 5 %)" } else { " (inconclusive at 5 %)" }
    );
    Ok(())
}
