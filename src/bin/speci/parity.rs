//! `speci parity`: the Rust modules against the PyTorch reference, live through the embedded
//! interpreter (feature `python`) or against the stored tensors of golden/ (`--golden`, any
//! device); prints the per-layer table and writes the Markdown report
//! (`speci::verify::parity::{run, report}`).

use crate::choices::Kernels;
use crate::invocation::command_line;
use anyhow::{Context, Result};
use speci::verify::parity::{golden, report, run, Record};
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct ParityArgs {
    /// The Markdown report (written atomically; default reports/parity.md, with --golden
    /// reports/parity_golden_<device>.md).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Compare with the stored tensors of golden/ instead of the live reference (no Python
    /// needed): the check of another device (`--device cuda`).
    #[arg(long)]
    golden: bool,
    /// The device of the Rust side with --golden: flex, or cuda / cuda:N in a `--features cuda` build.
    #[arg(long, default_value = "flex")]
    device: String,
    /// The layers' implementation on flex: `ours` (speci-kernels) or `burn` (burn's own ops only,
    /// the code path of the CUDA backend, checked on the CPU; reports get a `_burn_ops` suffix).
    #[arg(long, value_enum, default_value_t = Kernels::Ours)]
    kernels: Kernels,
    /// Seed of every case's weights and inputs.
    #[arg(long, default_value_t = 20261214)]
    seed: u64,
    /// Run the full live set at each of these seeds instead (`1-20,312315`) and write a sweep
    /// report (default reports/parity_seeds.md): per seed the records out of tolerance, and how
    /// often each f32 run left the float64 one in the training cases.
    #[arg(long, value_parser = parse_seed_list, conflicts_with_all = ["seed", "golden"])]
    seeds: Option<SeedList>,
    /// Layers are module paths cut to this many components.
    #[arg(long, default_value_t = 3)]
    depth: usize,
}

/// The seeds of `speci parity --seeds` (one argument, so clap keeps it whole).
#[derive(Clone)]
pub struct SeedList(Vec<u64>);

fn parse_seed_list(text: &str) -> Result<SeedList, String> {
    speci::verify::parity::live::parse_seeds(text).map(SeedList)
}

/// `speci parity`: the full live set at one seed or many, or with `--golden` every golden case.
#[cfg(feature = "python")]
pub fn parity(args: ParityArgs) -> Result<()> {
    if args.golden {
        return parity_golden(&args);
    }
    anyhow::ensure!(args.device == "flex", "the live comparison runs on flex; another device needs --golden");
    speci::model::device::set_burn_ops_only(args.kernels.burn_ops_only());
    if let Some(SeedList(seeds)) = &args.seeds {
        return parity_seeds(seeds, &args);
    }
    let set = run::live_set(args.seed).context("live parity")?;
    let torch = speci::verify::python::torch_version()?;
    let report = report::markdown_report(&command_line(), &torch, &set.records, args.depth);
    let out =
        args.out.clone().unwrap_or_else(|| PathBuf::from(format!("reports/parity{}.md", args.kernels.report_suffix())));
    finish_parity(&set.records, set.cases, args.depth, &report, &out)
}

#[cfg(not(feature = "python"))]
pub fn parity(args: ParityArgs) -> Result<()> {
    anyhow::ensure!(
        args.golden,
        "the live `speci parity` needs the embedded reference: build with `--features python` \
         (bash scripts/cargo.sh run -- parity), or compare with golden/ (--golden)"
    );
    parity_golden(&args)
}

/// `speci parity --golden`: every golden case on `--device`, against the stored tensors.
fn parity_golden(args: &ParityArgs) -> Result<()> {
    let device = speci::model::device::parse(&args.device).map_err(anyhow::Error::msg)?;
    speci::model::device::set_burn_ops_only(args.kernels.burn_ops_only());
    let set = run::golden_set(&golden::default_golden_dir(), &device)
        .with_context(|| format!("golden parity on {}", args.device))?;
    let suffix = args.kernels.report_suffix();
    let out = args.out.clone().unwrap_or_else(|| {
        PathBuf::from(format!("reports/parity_golden_{}{suffix}.md", args.device.replace(':', "_")))
    });
    let device = if args.kernels.burn_ops_only() {
        format!("{} with burn's own ops only", args.device)
    } else {
        args.device.clone()
    };
    let report = report::golden_report(&command_line(), &device, &set.records, args.depth);
    finish_parity(&set.records, set.cases, args.depth, &report, &out)
}

/// `speci parity --seeds`: the live set at every seed, the sweep report.
#[cfg(feature = "python")]
fn parity_seeds(seeds: &[u64], args: &ParityArgs) -> Result<()> {
    let (runs, cases) = run::seed_sweep(seeds).context("live parity sweep")?;
    let torch = speci::verify::python::torch_version()?;
    let report = report::seeds_report(&command_line(), &torch, &runs);
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("reports/parity_seeds{}.md", args.kernels.report_suffix())));
    speci::util::fs::write_atomic(&out, &report).with_context(|| format!("writing {}", out.display()))?;
    let failing: Vec<u64> = runs.iter().filter(|r| r.records.iter().any(|x| !x.pass)).map(|r| r.seed).collect();
    println!(
        "{} seeds x {cases} cases, {} seeds with a record out of tolerance {failing:?}; report: {}",
        runs.len(),
        failing.len(),
        out.display()
    );
    anyhow::ensure!(failing.is_empty(), "seeds {failing:?} have records out of tolerance (see {})", out.display());
    Ok(())
}

/// Print the per-layer table of `records`, write `report` to `out`, fail when any is out of tolerance.
fn finish_parity(records: &[Record], cases: usize, depth: usize, report: &str, out: &Path) -> Result<()> {
    print!("{}", report::console_table(&report::layer_rows(records, depth)));
    speci::util::fs::write_atomic(out, report).with_context(|| format!("writing {}", out.display()))?;
    let failed = records.iter().filter(|r| !r.pass).count();
    println!("{} tensors in {cases} cases, {failed} out of tolerance; report: {}", records.len(), out.display());
    anyhow::ensure!(failed == 0, "{failed} tensors out of tolerance (see {})", out.display());
    Ok(())
}
