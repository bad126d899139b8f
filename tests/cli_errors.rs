//! The CLI on a user's mistakes: each gets a non-zero exit, one message that names the cause,
//! no panic, and nothing written where the output would have gone.

use polars::prelude::*;
use std::path::Path;
use std::process::{Command, Output};

fn speci(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_speci")).args(args).output().expect("the speci binary runs")
}

/// Asserts a clean failure whose stderr contains every one of `needles`.
fn fails_with(out: &Output, needles: &[&str]) {
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "expected a failure, stdout: {}", String::from_utf8_lossy(&out.stdout));
    assert!(!stderr.contains("panicked"), "a panic instead of an error: {stderr}");
    for needle in needles {
        assert!(stderr.contains(needle), "stderr lacks {needle:?}: {stderr}");
    }
}

#[test]
fn demo_refuses_zero_episodes_before_any_work() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("ds");
    let out = out_dir.to_str().unwrap();
    fails_with(
        &speci(&["demo", "--suite", "libero_object", "--episodes", "0", "--out", out]),
        &["--episodes", "must be at least 1"],
    );
    fails_with(
        &speci(&["demo", "--suite", "libero_object", "--max-seeds-per-demo", "0", "--out", out]),
        &["--max-seeds-per-demo"],
    );
    assert!(!out_dir.exists(), "no dataset folder is left behind");
}

#[test]
fn report_names_the_missing_columns_of_another_parquet_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("episode_000000.parquet");
    let mut frame = df!("frame_index" => [0i64, 1], "timestamp" => [0.0f32, 0.05]).unwrap();
    ParquetWriter::new(std::fs::File::create(&path).unwrap()).finish(&mut frame).unwrap();
    let report = dir.path().join("report");
    let out = speci(&["report", "--results", path.to_str().unwrap(), "--out", report.to_str().unwrap()]);
    fails_with(&out, &["episode_000000.parquet", "not a results table", "successes"]);
    assert!(!report.exists(), "no report folder is left behind");
}

#[test]
fn report_on_a_directory_names_it() {
    let dir = tempfile::tempdir().unwrap();
    let report = dir.path().join("report");
    let out = speci(&["report", "--results", dir.path().to_str().unwrap(), "--out", report.to_str().unwrap()]);
    fails_with(&out, &[dir.path().to_str().unwrap(), "is a directory", "results.parquet"]);
    assert!(!report.exists());
}

#[test]
fn unknown_names_list_the_choices() {
    let out = speci(&["train", "--suite", "libero_objects", "--out", "/tmp/never-written-by-speci"]);
    fails_with(&out, &["libero_objects", "libero_object"]);
    let out = speci(&["train", "--suite", "libero_object", "--policy", "speci_t", "--out", "/tmp/never-written"]);
    fails_with(&out, &["speci_t", "resnet_t"]);
    assert!(!Path::new("/tmp/never-written-by-speci").exists() && !Path::new("/tmp/never-written").exists());
}

#[test]
fn eval_of_a_missing_run_names_it() {
    let out = speci(&["eval", "/nonexistent/run", "--task", "0"]);
    fails_with(&out, &["/nonexistent/run"]);
}

#[test]
fn train_reads_a_path_as_a_protocol_file_and_names_it_when_it_is_not_one() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let readme = Path::new(env!("CARGO_MANIFEST_DIR")).join("README.md");
    let args = |protocol: &str| {
        speci(&[
            "train",
            "--suite",
            "libero_object",
            "--algo",
            "er",
            "--protocol",
            protocol,
            "--out",
            out.to_str().unwrap(),
        ])
    };
    fails_with(&args(readme.to_str().unwrap()), &["README.md", "TOML parse error"]);
    fails_with(&args("nosuch"), &["unknown protocol `nosuch`", "paper, cpu, smoke"]);
    assert!(!out.exists(), "no run directory is left behind");
}

#[test]
fn eval_says_when_its_argument_is_not_a_run_directory() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("no_run_here");
    fails_with(
        &speci(&["eval", "--task", "0", missing.to_str().unwrap()]),
        &["no_run_here", "not a run directory", "speci train --out"],
    );
}

#[test]
fn compare_names_the_file_and_line_it_cannot_read_and_pairs_what_it_can() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a.jsonl");
    let b = dir.path().join("b.jsonl");
    std::fs::write(
        &a,
        "{\"seed\":1,\"success\":true}\n{\"seed\":2,\"success\":true}\n{\"seed\":3,\"success\":false}\n",
    )
    .unwrap();
    std::fs::write(&b, "{\"seed\":1,\"success\":false}\nnot json\n").unwrap();
    let (pa, pb) = (a.to_str().unwrap(), b.to_str().unwrap());
    fails_with(&speci(&["compare", pa, pb]), &["b.jsonl", "line 2", "not a JSON object"]);
    std::fs::write(&b, "{\"seed\":1,\"success\":false}\n{\"seed\":2,\"success\":\"yes\"}\n").unwrap();
    fails_with(&speci(&["compare", pa, pb]), &["b.jsonl", "line 2", "`success`"]);
    fails_with(&speci(&["compare", pa, pb, "--b-where", "epoch"]), &["--b-where", "field=value"]);
    std::fs::write(
        &b,
        "{\"seed\":1,\"success\":false}\n{\"seed\":2,\"success\":true}\n{\"seed\":9,\"success\":true}\n",
    )
    .unwrap();
    let out = speci(&["compare", pa, pb]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("paired episodes (seeds in both): 2"), "{stdout}");
    assert!(stdout.contains("won only by A: 1, only by B: 0") && stdout.contains("inconclusive"), "{stdout}");
}
