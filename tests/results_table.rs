//! The results table (src/report/table.rs): round trip through parquet, replacement of re-run
//! run ids, the seed aggregation, clear errors, and crash safety of the atomic append.

mod common;

use approx::assert_abs_diff_eq;
use polars::prelude::*;
use speci::report::table::{Measured, ResultsTable, RunResults, SuccessRate};
use speci::report::ReportError;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

fn small_runs(generator_seed: u64, n: usize) -> Vec<RunResults> {
    let mut rng = common::SplitMix64::new(generator_seed);
    (0..n)
        .map(|i| {
            let info = common::synthetic_info(generator_seed, "libero_object", "er", "speci", "", 100 + i as u64);
            common::synthetic_lifelong(&mut rng, info, 4, 0.7)
        })
        .collect()
}

#[test]
fn round_trip_keeps_every_row_and_metric() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("results").join("results.parquet");
    let runs = small_runs(1, 3);
    ResultsTable::append(&path, &runs).unwrap();
    let back = ResultsTable::read(&path).unwrap();
    assert_eq!(back.runs().unwrap(), runs);
    let measured: usize = runs.iter().map(|r| r.rates.len()).sum();
    assert_eq!(back.height(), measured + 6 * runs.len());
    for run in &runs {
        let stored = back.metrics_of(&run.info.run_id).unwrap();
        let computed = run.derived_metrics().unwrap();
        assert_eq!(stored.len(), 6);
        for ((m, d, v), c) in stored.iter().zip(&computed) {
            assert_eq!((m.as_str(), d.as_str()), (c.metric, c.definition));
            assert_eq!(*v, c.value);
        }
    }
}

#[test]
fn re_appending_a_run_replaces_its_rows() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("r.parquet");
    let first = small_runs(2, 2);
    ResultsTable::append(&path, &first).unwrap();
    let height = ResultsTable::read(&path).unwrap().height();
    // Same run ids, different measurements: the new rows win, nothing is duplicated.
    let mut again = first.clone();
    for r in &mut again[0].rates {
        r.successes = r.successes.saturating_sub(1);
    }
    let table = ResultsTable::append(&path, &again[..1]).unwrap();
    assert_eq!(table.height(), height);
    let runs = ResultsTable::read(&path).unwrap().runs().unwrap();
    assert_eq!(runs.len(), 2);
    assert!(runs.contains(&again[0]) && runs.contains(&first[1]));
    // A new run id is added.
    let mut other = small_runs(3, 1);
    other[0].info.run_id = "another".into();
    assert_eq!(ResultsTable::append(&path, &other).unwrap().runs().unwrap().len(), 3);
}

#[test]
fn aggregation_over_seeds_is_mean_std_and_n() {
    let runs = small_runs(4, 3);
    let table = ResultsTable::from_runs(&runs).unwrap();
    let agg = table.aggregate().unwrap();
    // One group per metric and definition: same suite/algorithm/policy for all three seeds.
    assert_eq!(agg.len(), 6);
    for a in &agg {
        let values: Vec<f64> = runs
            .iter()
            .map(|r| {
                r.derived_metrics()
                    .unwrap()
                    .into_iter()
                    .find(|m| m.metric == a.metric && m.definition == a.definition)
                    .unwrap()
                    .value
            })
            .collect();
        let mean = values.iter().sum::<f64>() / 3.0;
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / 2.0;
        assert_eq!(a.n, 3);
        assert_abs_diff_eq!(a.mean, mean, epsilon = 1e-12);
        assert_abs_diff_eq!(a.std.unwrap(), var.sqrt(), epsilon = 1e-12);
    }
    // A single seed has no standard deviation.
    let one = ResultsTable::from_runs(&runs[..1]).unwrap().aggregate().unwrap();
    assert!(one.iter().all(|a| a.n == 1 && a.std.is_none()));
}

#[test]
fn bad_runs_and_files_get_clear_errors() {
    let mut runs = small_runs(5, 1);
    runs[0].rates[0].successes = 25;
    let err = ResultsTable::from_runs(&runs).unwrap_err().to_string();
    assert!(err.contains(&runs[0].info.run_id) && err.contains("25 successes of 20 episodes"), "{err}");

    let mut runs = small_runs(5, 1);
    runs[0].rates.retain(|r| !(r.stage == 2 && r.task == 0 && r.measured == Measured::EndOfTask));
    let err = ResultsTable::from_runs(&runs).unwrap_err().to_string();
    assert!(err.contains("stage 2: no end-of-task evaluation of task 0"), "{err}");

    let mut runs = small_runs(5, 1);
    runs[0].rates.push(SuccessRate {
        stage: 0,
        task: 0,
        measured: Measured::Curve { epoch: 7 },
        episodes: 20,
        successes: 1,
    });
    assert!(ResultsTable::from_runs(&runs).unwrap_err().to_string().contains("epoch 7: off the grid"));

    let twice = [small_runs(5, 1), small_runs(5, 1)].concat();
    assert!(ResultsTable::from_runs(&twice).unwrap_err().to_string().contains("appears twice"));

    // A parquet file whose `seed` column has the wrong type.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("wrong.parquet");
    let mut df = ResultsTable::from_runs(&small_runs(6, 1)).unwrap().frame().clone();
    let seeds = df.column("seed").unwrap().cast(&DataType::Int64).unwrap();
    df.with_column(seeds).unwrap();
    ParquetWriter::new(std::fs::File::create(&path).unwrap()).finish(&mut df).unwrap();
    match ResultsTable::read(&path) {
        Err(ReportError::Schema { column, expected, .. }) => {
            assert_eq!((column.as_str(), expected.as_str()), ("seed", "u64"))
        }
        other => panic!("expected a schema error, got {other:?}"),
    }
    // A parquet file of another schema (a dataset's episodes, say): the missing columns are
    // named from the footer, before any data is read.
    let mut other = df!("frame_index" => [0i64, 1, 2], "timestamp" => [0.0f32, 0.05, 0.1]).unwrap();
    ParquetWriter::new(std::fs::File::create(&path).unwrap()).finish(&mut other).unwrap();
    match ResultsTable::read(&path) {
        Err(ReportError::NotResults { missing, .. }) => {
            assert!(missing.iter().any(|c| c == "seed") && missing.iter().any(|c| c == "successes"), "{missing:?}")
        }
        other => panic!("expected a not-a-results-table error, got {other:?}"),
    }
    // A file that is not parquet at all.
    std::fs::write(&path, b"not parquet").unwrap();
    assert!(ResultsTable::read(&path).unwrap_err().to_string().contains("wrong.parquet"));
}

#[test]
fn concurrent_appenders_lose_no_run() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("c.parquet");
    let handles: Vec<_> = (0..4)
        .map(|t| {
            let path = path.clone();
            std::thread::spawn(move || {
                let mut runs = small_runs(10 + t, 2);
                for (i, r) in runs.iter_mut().enumerate() {
                    r.info.run_id = format!("thread{t}-run{i}");
                }
                for r in runs.chunks(1) {
                    ResultsTable::append(&path, r).unwrap();
                }
            })
        })
        .collect();
    for h in handles {
        h.join().unwrap();
    }
    assert_eq!(ResultsTable::read(&path).unwrap().runs().unwrap().len(), 8);
}

const CHILD_ENV: &str = "SPECI_CRASH_CHILD_TABLE";

/// Not a test on its own: the writer that `a_killed_writer_never_corrupts_the_table` runs in a
/// child process and kills mid-append. Without the environment variable it returns at once.
#[test]
fn crash_child_writer() {
    let Ok(path) = std::env::var(CHILD_ENV) else { return };
    let path = Path::new(&path);
    for i in 0u64.. {
        let mut runs = small_runs(1000 + i, 20);
        for r in &mut runs {
            r.info.run_id = format!("child-{i}-{}", r.info.seed);
        }
        ResultsTable::append(path, &runs).unwrap();
    }
}

#[test]
fn a_killed_writer_never_corrupts_the_table() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("crash.parquet");
    let base = small_runs(7, 2);
    ResultsTable::append(&path, &base).unwrap();
    let exe = std::env::current_exe().unwrap();
    let mut rng = common::SplitMix64::new(99);
    let mut killed_mid_write = 0;
    for _ in 0..6 {
        let mut child = Command::new(&exe)
            .args(["crash_child_writer", "--exact", "--nocapture", "--test-threads=1"])
            .env(CHILD_ENV, &path)
            .stdout(std::process::Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_millis(300 + (rng.next_f64() * 900.0) as u64));
        child.kill().unwrap(); // SIGKILL: no destructor, no cleanup, like a crash.
        child.wait().unwrap();
        let leftovers = std::fs::read_dir(dir.path())
            .unwrap()
            .filter(|e| e.as_ref().unwrap().file_name().to_string_lossy().contains(".tmp-"))
            .count();
        killed_mid_write += leftovers.min(1);
        // Whatever the moment of the kill, the table reads and holds whole runs only.
        let table = ResultsTable::read(&path).unwrap();
        let runs = table.runs().unwrap();
        assert!(runs.iter().all(|r| r.lifelong_evals().is_ok()));
        assert!(base.iter().all(|b| runs.contains(b)));
        let child_runs = runs.len() - base.len();
        assert_eq!(child_runs % 20, 0, "a partial append of {child_runs} runs");
    }
    // The next append cleans up what a killed writer left.
    ResultsTable::append(&path, &small_runs(8, 1)).unwrap();
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".tmp-"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
    println!("crash test: {killed_mid_write} of 6 kills left a temporary file behind (killed mid-write)");
}
