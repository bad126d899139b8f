//! `speci report` on a SYNTHETIC results table (tests/common/mod.rs): every output is written,
//! labelled, deterministic, self-contained, and the HTML loads in headless Chromium without
//! console errors.

mod common;

use speci::metrics::CKk;
use speci::report::paper_report::{write_report, ReportOptions, BENCHMARK};
use speci::report::plots::DEFAULT_FONT;
use speci::report::skill_usage::{to_json_lines, SkillSelection};
use speci::report::table::ResultsTable;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const NOTE: &str = "SYNTHETIC results from the seeded test generator in tests/common/mod.rs; not measurements.";

fn font() -> PathBuf {
    let font = PathBuf::from(DEFAULT_FONT);
    assert!(font.exists(), "{} is missing: run scripts/setup.sh (installs fonts-dejavu-core)", font.display());
    font
}

/// A skill log for one synthetic SPECI PackNet run, after task 4 (Fig. 4's setting).
fn skill_log(dir: &Path, run_id: &str) -> PathBuf {
    let mut rng = common::SplitMix64::new(3);
    let mut lines = Vec::new();
    for eval_task in 0..4 {
        for skill in 0..40 {
            let count = (rng.next_f64() * 50.0) as u64;
            lines.push(SkillSelection {
                run_id: run_id.into(),
                suite: "libero_goal".into(),
                after_task: 3,
                eval_task,
                skill,
                subset: skill / 10,
                count,
            });
        }
    }
    let path = dir.join("skills.jsonl");
    std::fs::write(&path, to_json_lines(&lines)).unwrap();
    path
}

fn render(out: &Path, table_dir: &Path) -> (ResultsTable, ReportOptions) {
    let results = table_dir.join("results.parquet");
    let runs = common::synthetic_results(42, 10);
    let table = if results.exists() {
        ResultsTable::read(&results).unwrap()
    } else {
        ResultsTable::append(&results, &runs).unwrap()
    };
    let packnet_speci = runs
        .iter()
        .find(|r| r.info.suite == "libero_goal" && r.info.algorithm == "packnet" && r.info.policy == "speci")
        .unwrap();
    let opts = ReportOptions {
        results,
        out_dir: out.to_owned(),
        skill_log: Some(skill_log(table_dir, &packnet_speci.info.run_id)),
        font: font(),
        nbt: CKk::CurveMax,
        command: "speci report --results results.parquet (synthetic test)".into(),
        generated_at: None,
        note: Some(NOTE.into()),
    };
    write_report(&table, &opts).unwrap();
    (table, opts)
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn synthetic_report_has_every_part_and_says_what_it_is() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("report");
    let (_, opts) = render(&out, dir.path());
    let md = read(&out.join("report.md"));
    assert!(md.contains(BENCHMARK) && md.contains(NOTE), "header");
    assert!(
        md.contains("SYNTHETIC: tests/common/mod.rs generator seed 42"),
        "runs are labelled synthetic in the provenance"
    );
    // BUDS and LOTUS are not implemented; LIBERO-SPATIAL / LONG have no synthetic runs.
    let buds = md.lines().find(|l| l.contains("| BUDS |")).unwrap();
    assert!(buds.contains("not run (0.52 ± 0.02)"), "{buds}");
    let spatial_speci = md.lines().filter(|l| l.starts_with("| ER | SPECI |")).nth(1).unwrap();
    assert!(spatial_speci.contains("not run (**0.67 ± 0.00**)"), "{spatial_speci}");
    // Our cells carry a reference and the paper's value; every reference is listed.
    let er_speci = md.lines().find(|l| l.starts_with("| ER | SPECI |")).unwrap();
    assert!(er_speci.contains("] (**0.83 ± 0.01**)"), "{er_speci}");
    let n_refs = md.matches("\n- **[").count();
    assert!(n_refs > 20, "{n_refs} references");
    for layout in ["I", "II", "III"] {
        let tex = read(&out.join(format!("table_{layout}_paper_tiny.tex")));
        assert!(tex.contains("\\begin{tabular}") && tex.contains("\\bottomrule") && tex.contains(&opts.command));
        // Tables I, II have rows and suites without synthetic runs; Table III has runs for every row.
        assert_eq!(tex.contains("not run ("), layout != "III", "table {layout}");
    }
    let tex = read(&out.join("table_I_paper_tiny.tex"));
    assert!(tex.contains("\\textbf{"), "best of ours is bold");
    let figures = out.join("figures");
    for stem in [
        "fig3_paper_tiny_er_libero_object",
        "fig3_paper_tiny_packnet_libero_goal",
        "fig5_paper_tiny_packnet",
        "fig4_synthetic-libero_goal-packnet-speci-hier_codebook_mode_approx-s5407_after4",
    ] {
        let png = std::fs::read(figures.join(format!("{stem}.png"))).unwrap_or_else(|e| panic!("{stem}.png: {e}"));
        assert_eq!(&png[1..4], b"PNG", "{stem}");
        assert!(read(&figures.join(format!("{stem}.svg"))).starts_with("<svg"), "{stem}");
        assert!(md.contains(&format!("figures/{stem}.png")), "{stem} in report.md");
    }
    // The HTML is self-contained: figures inline, no scripts, no external references.
    let html = read(&out.join("report.html"));
    assert!(html.contains("<svg") && html.contains(NOTE));
    for forbidden in ["<script", "src=\"http", "href=\"http", "<link", "<img"] {
        assert!(!html.contains(forbidden), "{forbidden}");
    }
}

#[test]
fn same_inputs_give_identical_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    render(&a, dir.path());
    render(&b, dir.path());
    let mut names: Vec<PathBuf> = walk(&a);
    names.sort();
    assert!(names.len() > 10);
    for path in names {
        let rel = path.strip_prefix(&a).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), std::fs::read(b.join(rel)).unwrap(), "{}", rel.display());
    }
}

fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            out.extend(walk(&p))
        } else {
            out.push(p)
        }
    }
    out
}

#[test]
fn an_empty_table_renders_not_run_everywhere() {
    let dir = tempfile::tempdir().unwrap();
    let opts = ReportOptions {
        results: dir.path().join("none.parquet"),
        out_dir: dir.path().join("out"),
        skill_log: None,
        font: font(),
        nbt: CKk::Reevaluated,
        command: "speci report".into(),
        generated_at: Some("2026-12-14T00:00Z".into()),
        note: None,
    };
    let files = write_report(&ResultsTable::empty(), &opts).unwrap();
    let md = read(&files.markdown);
    assert!(md.contains("Generated at 2026-12-14T00:00Z") && md.contains("code definition"));
    assert!(!md.contains(" ± – ["), "no number of ours without a run");
    assert_eq!(md.matches("not run (").count(), 170, "one per paper cell");
}

#[test]
fn speci_report_command_writes_the_report() {
    let dir = tempfile::tempdir().unwrap();
    let results = dir.path().join("results.parquet");
    ResultsTable::append(&results, &common::synthetic_results(7, 4)).unwrap();
    let out = dir.path().join("out");
    let run = Command::new(env!("CARGO_BIN_EXE_speci"))
        .arg("report")
        .arg("--results")
        .arg(&results)
        .arg("--out")
        .arg(&out)
        .args(["--nbt", "code", "--note", NOTE])
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let listed = String::from_utf8_lossy(&run.stdout);
    assert!(listed.lines().count() > 10 && listed.contains("report.html"), "{listed}");
    let md = read(&out.join("report.md"));
    let command =
        format!("speci report --results {} --out {} --nbt code --note '{NOTE}'", results.display(), out.display());
    assert!(md.contains(&command), "the header gives the command that made the report");
    assert!(md.contains("code definition"));

    let missing = Command::new(env!("CARGO_BIN_EXE_speci"))
        .args(["report", "--results", "/nonexistent/r.parquet"])
        .output()
        .unwrap();
    assert!(!missing.status.success());
    assert!(String::from_utf8_lossy(&missing.stderr).contains("/nonexistent/r.parquet"));
}

// ---- headless Chromium --------------------------------------------------------------------

const CHROMIUM: &str = "/usr/bin/chromium";

/// Loads `page` in headless Chromium; returns (DOM, console lines), or why it could not run.
fn load_in_chromium(page: &Path, extra: &[String]) -> Result<(String, Vec<String>), String> {
    if !Path::new(CHROMIUM).exists() {
        return Err(format!("{CHROMIUM} not found (scripts/setup.sh installs Debian's chromium)"));
    }
    let profile = tempfile::tempdir().map_err(|e| e.to_string())?;
    let mut cmd = Command::new(CHROMIUM);
    cmd.args([
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--enable-logging=stderr",
        "--v=0",
    ])
    .arg(format!("--user-data-dir={}", profile.path().display()))
    .args(extra)
    .arg(format!("file://{}", page.display()))
    .stdout(Stdio::piped())
    .stderr(Stdio::piped());
    let child = cmd.spawn().map_err(|e| format!("cannot start {CHROMIUM}: {e}"))?;
    let pid = child.id();
    let deadline = Instant::now() + Duration::from_secs(90);
    let waiter = std::thread::spawn(move || child.wait_with_output());
    while !waiter.is_finished() {
        if Instant::now() > deadline {
            // Only the browser this test started.
            Command::new("kill").args(["-9", &pid.to_string()]).status().ok();
            return Err("chromium did not finish within 90 s".into());
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let output = waiter.join().map_err(|_| "waiter panicked".to_owned())?.map_err(|e| e.to_string())?;
    let stderr = String::from_utf8_lossy(&output.stderr);
    let console =
        stderr.lines().filter(|l| l.contains(":CONSOLE") || l.contains("Uncaught")).map(str::to_owned).collect();
    Ok((String::from_utf8_lossy(&output.stdout).into_owned(), console))
}

#[test]
fn html_report_loads_in_headless_chromium_without_console_errors() {
    let dir = tempfile::tempdir().unwrap();
    // Control: a page with a script error must be caught, else the check below proves nothing.
    let broken = dir.path().join("broken.html");
    std::fs::write(&broken, "<!DOCTYPE html><html><body><p>x</p><script>console.error('speci-control'); nosuchfunction();</script></body></html>").unwrap();
    let (_, control) = match load_in_chromium(&broken, &["--dump-dom".into()]) {
        Ok(r) => r,
        Err(why) => {
            println!("SKIPPED: headless Chromium check: {why}");
            return;
        }
    };
    assert!(
        control.iter().any(|l| l.contains("speci-control")) && control.iter().any(|l| l.contains("Uncaught")),
        "console capture does not work: {control:?}"
    );

    let out = dir.path().join("report");
    render(&out, dir.path());
    let page = out.join("report.html");
    let (dom, console) = load_in_chromium(&page, &["--dump-dom".into()]).unwrap();
    assert!(console.is_empty(), "console messages: {console:#?}");
    assert!(dom.contains("<h1>speci-rs") && dom.contains("<svg"), "DOM after load: {} bytes", dom.len());
    let shot = dir.path().join("shot.png");
    let (_, console) = load_in_chromium(
        &page,
        &[format!("--screenshot={}", shot.display()), "--window-size=1400,2400".into(), "--hide-scrollbars".into()],
    )
    .unwrap();
    assert!(console.is_empty(), "console messages: {console:#?}");
    assert_eq!(&std::fs::read(&shot).unwrap()[1..4], b"PNG");
}

/// Writes the synthetic report to target/synthetic-report/ and its screenshot to
/// reports/synthetic_report_screenshot.png, for eyeballing:
/// `cargo test --test report -- --ignored write_synthetic_report`.
#[test]
#[ignore = "writes into the repository; run by hand"]
fn write_synthetic_report() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let out = root.join("target/synthetic-report");
    std::fs::create_dir_all(&out).unwrap();
    render(&out, &out);
    let shot = root.join("reports/synthetic_report_screenshot.png");
    let page = out.join("report.html");
    match load_in_chromium(
        &page,
        &[format!("--screenshot={}", shot.display()), "--window-size=1400,2600".into(), "--hide-scrollbars".into()],
    ) {
        Ok((_, console)) => assert!(console.is_empty(), "{console:#?}"),
        Err(why) => println!("no screenshot: {why}"),
    }
    println!("wrote {} and {}", out.display(), shot.display());
}
