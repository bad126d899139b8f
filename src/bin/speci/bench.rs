//! `speci bench model | sim`: the speed benchmarks of the model (Rust against the PyTorch
//! reference in the same process, `speci::verify::model_bench`) and of the simulators
//! (`speci::verify::sim_bench`); each writes a Markdown report.

use crate::choices::{Kernels, SizeChoice, VariantChoice};
use crate::invocation::command_line;
use anyhow::{Context, Result};
use clap::Subcommand;
use speci::config::default_configs_dir;
use speci::sim::suites::{LiberoFiles, SuiteId};
use speci::verify::model_bench::{self, BenchCase, BenchOptions};
use speci::verify::sim_bench;
use std::path::PathBuf;

#[derive(Subcommand)]
pub enum BenchCommand {
    /// Forward, train step and batch-1 inference of SPECI, Rust vs PyTorch; writes reports/bench.md.
    Model(BenchModelArgs),
    /// Simulator control steps/s (first task of every suite; Rapier and MuJoCo; with and
    /// without both cameras); writes reports/bench_sim.md.
    Sim(BenchSimArgs),
}

#[derive(clap::Args)]
pub struct BenchModelArgs {
    /// Model sizes to measure, in order; one report section each.
    #[arg(long, value_enum, value_delimiter = ',', default_values_t = [SizeChoice::Tiny, SizeChoice::Quick])]
    size: Vec<SizeChoice>,
    #[arg(long, value_enum, default_value_t = VariantChoice::Paper)]
    variant: VariantChoice,
    /// Training batch of the forward and train-step cases (default: per size, see BenchConfig::for_size).
    #[arg(long)]
    batch: Option<usize>,
    /// Timed repetitions per case and side (default: per size).
    #[arg(long)]
    reps: Option<usize>,
    /// Untimed warm-up runs per case and side.
    #[arg(long, default_value_t = 1)]
    warmup: usize,
    /// Timed inference steps per repetition (default: per size).
    #[arg(long)]
    infer_steps: Option<usize>,
    /// Cases to measure.
    #[arg(long, value_enum, value_delimiter = ',', default_values_t = BenchCase::ALL)]
    cases: Vec<BenchCase>,
    /// The Rust side's device: flex (CPU), or cuda / cuda:N in a build with `--features cuda`.
    #[arg(long, default_value = "flex")]
    device: String,
    /// The layers' implementation on flex: `ours` (speci-kernels) or `burn` (burn's own ops
    /// only: what our kernels gain, against the same PyTorch run).
    #[arg(long, value_enum, default_value_t = Kernels::Ours)]
    kernels: Kernels,
    /// Threads on each side (rayon pool for burn, torch.set_num_threads for PyTorch).
    #[arg(long, default_value_t = 2)]
    threads: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Measure only the Rust side (no embedded Python).
    #[arg(long)]
    no_torch: bool,
    /// The report (written atomically; default reports/bench.md, with --kernels burn
    /// reports/bench_burn_ops.md).
    #[arg(long)]
    out: Option<PathBuf>,
    /// A note printed under the report's header (e.g. what else ran on the machine).
    #[arg(long)]
    note: Vec<String>,
}

#[derive(clap::Args)]
pub struct BenchSimArgs {
    /// Timed control steps per measurement.
    #[arg(long, default_value_t = 300)]
    steps: usize,
    /// Camera height and width (pixels).
    #[arg(long, default_value_t = 128)]
    size: usize,
    /// Layout and action seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Measurements of each configuration (taken in turn); the report keeps the best.
    #[arg(long, default_value_t = 3)]
    repeats: usize,
    /// The report (written atomically).
    #[arg(long, default_value = "reports/bench_sim.md")]
    out: PathBuf,
}

/// `speci bench model`: measure each size, print each section as it finishes, write the report.
pub fn bench_model(args: BenchModelArgs) -> Result<()> {
    let command = command_line();
    let options = BenchOptions {
        variant: args.variant.id().to_owned(),
        batch: args.batch,
        reps: args.reps,
        warmup: args.warmup,
        infer_steps: args.infer_steps,
        threads: args.threads,
        seed: args.seed,
        cases: args.cases,
        device: args.device,
        burn_ops_only: args.kernels.burn_ops_only(),
        torch: !args.no_torch,
    };
    let sizes: Vec<&str> = args.size.iter().map(|s| s.id()).collect();
    // burn's Flex backend (and its gemm) run on rayon. The whole measurement runs on one of the
    // pool's threads, so a parallel loop starts there instead of being handed over from the main
    // thread and waited for (at batch 1 the hand-overs were ~10% of a step on one thread).
    let pool =
        rayon::ThreadPoolBuilder::new().num_threads(args.threads).build().context("building the rayon thread pool")?;
    let results = pool.install(|| {
        model_bench::run_sizes(&sizes, &options, &default_configs_dir(), |result| print!("{}", result.section()))
    })?;
    let out = args.out.unwrap_or_else(|| PathBuf::from(format!("reports/bench{}.md", args.kernels.report_suffix())));
    speci::util::fs::write_atomic(&out, model_bench::render_report(&results, &command, &args.note))
        .with_context(|| format!("writing {}", out.display()))?;
    println!("{}", out.display());
    Ok(())
}

/// `speci bench sim`: the simulator speed survey on one thread.
pub fn bench_sim(args: BenchSimArgs) -> Result<()> {
    rayon::ThreadPoolBuilder::new().num_threads(1).build_global().ok();
    let files = LiberoFiles::locate()?;
    let tasks = files.load_tasks(&SuiteId::ALL, Some(0))?;
    let rows = sim_bench::survey(&tasks, args.seed, args.steps, args.size, args.repeats)?;
    let md = sim_bench::markdown(&rows, args.size, &command_line());
    print!("{md}");
    speci::util::fs::write_atomic(&args.out, &md).with_context(|| format!("writing {}", args.out.display()))?;
    println!("{}", args.out.display());
    Ok(())
}
