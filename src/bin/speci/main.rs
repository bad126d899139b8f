//! The `speci` command line: one subcommand per job (README.md lists them), one file per group
//! of them. A handler parses its arguments and hands them to the library function that does
//! the job; what a job computes lives in the library.
//!
//! * `config.rs`: `speci config`;
//! * `report.rs`: `speci report`;
//! * `bench.rs`: `speci bench model | sim`;
//! * `sim.rs`: `speci tasks | render | experts`;
//! * `data.rs`: `speci demo | dataset | embed`;
//! * `parity.rs`: `speci parity`;
//! * `train.rs`: `speci train | eval`;
//! * `choices.rs`: the values of the options that name things (policies, sizes, variants, ...);
//! * `invocation.rs`: this invocation as a shell command, for the reports' headers.

mod bench;
mod choices;
mod config;
mod data;
mod invocation;
mod parity;
mod report;
mod sim;
mod train;

use anyhow::Result;
use clap::{Parser, Subcommand};

/// mimalloc, so that the tensors' large buffers are reused instead of mapped, faulted in and
/// zeroed anew each time (see [`keep_freed_memory`]).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// mimalloc v3's `mi_option_purge_delay` (its `mi_option_e`, 16th entry) and default (ms).
const MI_OPTION_PURGE_DELAY: std::ffi::c_int = 15;
const MI_DEFAULT_PURGE_DELAY: std::ffi::c_long = 1000;

/// Never hand freed memory back to the OS (purge delay -1): a training step frees and
/// re-allocates the same large buffers, and each purge made the next step fault them in again
/// (quick-size train step 1,145 -> 1,100 ms, page faults 33,000 -> 1,800 over a bench run). The
/// process keeps its peak memory, as PyTorch's caching allocators do. Skipped when the option
/// is not at mimalloc's default (set through `MIMALLOC_PURGE_DELAY`, or another mimalloc).
fn keep_freed_memory() {
    // SAFETY: plain calls into mimalloc's option table, made before any other thread starts.
    unsafe {
        if libmimalloc_sys::mi_option_get(MI_OPTION_PURGE_DELAY) == MI_DEFAULT_PURGE_DELAY {
            libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, -1);
        }
    }
}

#[derive(Parser)]
#[command(name = "speci", version, about = "SPECI continual imitation learning, in Rust")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print the fully resolved model configuration (what a run records) as JSON.
    Config(config::ConfigArgs),
    /// Render the paper's Tables I-III and Figures 3-5 from a results table: Markdown, HTML, LaTeX, PNG/SVG.
    Report(report::ReportArgs),
    /// Speed benchmarks (Rust against the PyTorch reference in the same process).
    #[command(subcommand)]
    Bench(bench::BenchCommand),
    /// List the benchmark's suites and tasks: instruction, bddl language, goal (LIBERO's BDDL files).
    Tasks(sim::TasksArgs),
    /// Open a LeRobot v3.0 dataset (ours or a hub LIBERO conversion), check it and list its episodes.
    Dataset(data::DatasetArgs),
    /// Embed texts with the frozen text encoder (all-MiniLM-L6-v2): token ids, first dims, norm;
    /// or rebuild the instruction-embedding cache (`--write-cache`).
    Embed(data::EmbedArgs),
    /// Live parity with the PyTorch reference through pyo3 (feature `python`): every module, the
    /// whole tiny SPECI (both variants, 0-2 expansions), the baselines, 20 AdamW steps; prints the
    /// per-layer table and writes it to a Markdown report.
    Parity(parity::ParityArgs),
    /// Draw a task's initial layout from both cameras (agentview.png, eye_in_hand.png), or with
    /// --contact-sheet every task's agentview frame in one labelled grid.
    Render(sim::RenderArgs),
    /// Record scripted-expert demonstrations of a suite as a LeRobot v3.0 dataset.
    Demo(data::DemoArgs),
    /// Run the scripted experts on every task over seeds and report their success table.
    Experts(sim::ExpertsArgs),
    /// Train a policy on a suite's tasks in order with a lifelong algorithm, evaluating it in the
    /// simulator; resumable (`--resume`), results into the run directory (and `--results`).
    Train(train::TrainArgs),
    /// Roll out a run's latest checkpoint on one of its tasks; prints the success rate with its
    /// 95% Wilson interval.
    Eval(train::EvalArgs),
    /// Compare two sets of evaluation episodes on their common seeds: each success rate with its
    /// 95% Wilson interval and the exact McNemar test (a run's episodes.jsonl, `eval --episodes-out`).
    Compare(train::CompareArgs),
}

fn main() -> Result<()> {
    keep_freed_memory();
    match Cli::parse().command {
        Command::Config(args) => config::config(args),
        Command::Report(args) => report::report(args),
        Command::Bench(bench::BenchCommand::Model(args)) => bench::bench_model(args),
        Command::Bench(bench::BenchCommand::Sim(args)) => bench::bench_sim(args),
        Command::Tasks(args) => sim::tasks(args),
        Command::Dataset(args) => data::dataset(args),
        Command::Embed(args) => data::embed(args),
        Command::Parity(args) => parity::parity(args),
        Command::Render(args) => sim::render(args),
        Command::Demo(args) => data::demo(args),
        Command::Experts(args) => sim::experts(args),
        Command::Train(args) => train::train(args),
        Command::Eval(args) => train::eval(args),
        Command::Compare(args) => train::compare(args),
    }
}
