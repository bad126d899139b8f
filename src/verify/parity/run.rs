//! Whole sets as `speci parity` runs them, each behind a progress bar: every golden case on a
//! device ([`golden_set`]), and (feature `python`) the live set at one seed ([`live_set`]) or at
//! each of many ([`seed_sweep`]).

use super::golden::{golden_case_names, run_golden};
#[cfg(feature = "python")]
use super::live::{live_suite, run_live, LiveSpec};
#[cfg(feature = "python")]
use super::report::SeedRun;
use super::{ParityError, Record};
use burn::tensor::Device;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::Path;

/// The records of one set, and how many cases made them.
#[derive(Debug, Clone)]
pub struct SetRecords {
    pub records: Vec<Record>,
    pub cases: usize,
}

/// A bar over `len` cases, `label` before it, the running case's name after it.
fn case_bar(len: usize, label: &str) -> ProgressBar {
    let template = format!("{label} {{bar:30}} {{pos}}/{{len}} {{msg}}");
    ProgressBar::new(len as u64).with_style(ProgressStyle::with_template(&template).expect("a valid template"))
}

/// Every golden case of `dir` (its manifest's list) on `device`, against the stored tensors.
pub fn golden_set(dir: &Path, device: &Device) -> Result<SetRecords, ParityError> {
    let names = golden_case_names(dir)?;
    let bar = case_bar(names.len(), "golden parity");
    let mut records = Vec::new();
    for name in &names {
        bar.set_message(name.clone());
        records.extend(run_golden(dir, name, device)?);
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok(SetRecords { records, cases: names.len() })
}

/// The full live set ([`live_suite`]) at `seed`, through the embedded reference.
#[cfg(feature = "python")]
pub fn live_set(seed: u64) -> Result<SetRecords, ParityError> {
    let suite = live_suite(seed, false);
    let bar = case_bar(suite.len(), "parity");
    let records = run_suite(&suite, &bar, "")?;
    bar.finish_and_clear();
    Ok(SetRecords { records, cases: suite.len() })
}

/// The full live set at each of `seeds`, with the control runs of PyTorch's own f32 training
/// (`speci parity --seeds`); also the number of cases per seed.
#[cfg(feature = "python")]
pub fn seed_sweep(seeds: &[u64]) -> Result<(Vec<SeedRun>, usize), ParityError> {
    let cases = live_suite(0, true).len();
    let bar = case_bar(seeds.len() * cases, "parity sweep");
    let mut runs = Vec::new();
    for &seed in seeds {
        let records = run_suite(&live_suite(seed, true), &bar, &format!("seed {seed} "))
            .map_err(|source| ParityError::AtSeed { seed, source: Box::new(source) })?;
        runs.push(SeedRun { seed, records });
    }
    bar.finish_and_clear();
    Ok((runs, cases))
}

/// Every case of `suite`, `bar` advancing per case (its message `label` and the case's name).
#[cfg(feature = "python")]
fn run_suite(suite: &[LiveSpec], bar: &ProgressBar, label: &str) -> Result<Vec<Record>, ParityError> {
    let mut records = Vec::new();
    for spec in suite {
        bar.set_message(format!("{label}{}", spec.name));
        records.extend(run_live(spec)?);
        bar.inc(1);
    }
    Ok(records)
}
