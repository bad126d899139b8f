//! What `speci parity` writes: the per-case summary, the per-layer table (records grouped by case
//! and module path), the training records against the exact trajectory, and the three Markdown
//! reports (live, golden, seed sweep).

use super::{ControlCheck, ExactCheck, Record, FORWARD_TOL, GRAD_TOL, TRAIN_REL_TOL};
use std::collections::{BTreeSet, HashMap};

/// One row of the per-layer table: the records of one case whose keys share a layer.
#[derive(Debug, Clone)]
pub struct LayerRow {
    pub case: String,
    pub layer: String,
    pub tensors: usize,
    pub max_abs: f64,
    pub max_rel: f64,
    pub tolerance: f64,
    pub pass: bool,
    /// Some record passed through the exact (float64) trajectory, not the direct comparison.
    pub by_exact: bool,
}

impl LayerRow {
    /// `yes`, `yes (f64)` (passed through the exact trajectory) or `NO`.
    pub fn verdict(&self) -> &'static str {
        match (self.pass, self.by_exact) {
            (true, false) => "yes",
            (true, true) => "yes (f64)",
            (false, _) => "NO",
        }
    }
}

/// The per-layer table as `speci parity` prints it: fixed-width columns, one row per layer.
pub fn console_table(rows: &[LayerRow]) -> String {
    let mut out = format!(
        "{:<26} {:<52} {:>4} {:>10} {:>10} {:>9}  pass\n",
        "case", "layer", "n", "max abs", "max rel", "tolerance"
    );
    for r in rows {
        out += &format!(
            "{:<26} {:<52} {:>4} {:>10.2e} {:>10.2e} {:>9.0e}  {}\n",
            r.case,
            r.layer,
            r.tensors,
            r.max_abs,
            r.max_rel,
            r.tolerance,
            r.verdict()
        );
    }
    out
}

/// The layer a record belongs to: its kind (forward, grad, grad input, bn stats, act step,
/// trained param, weights) and module path up to `depth` components, a parameter's own name
/// dropped (`grad temporal_transformer_skill.layers.0`).
pub fn layer_of(name: &str, depth: usize) -> String {
    let (group, path) = if let Some(p) = name.strip_prefix("grad.param.") {
        ("grad", p)
    } else if let Some(p) = name.strip_prefix("grad.input.") {
        ("grad input", p)
    } else if let Some(p) = name.strip_prefix("output.bn_after.") {
        ("bn stats", p)
    } else if let Some(p) = name.strip_prefix("output.act.") {
        ("act step", p)
    } else if let Some(p) = name.strip_prefix("output.hook.") {
        ("forward", p)
    } else if let Some(p) = name.strip_prefix("output.final.") {
        ("trained param", p)
    } else if let Some(p) = name.strip_prefix("output.") {
        ("forward", p)
    } else if let Some(p) = name.strip_prefix("param.") {
        ("weights", p)
    } else {
        ("other", name)
    };
    let parts: Vec<&str> = path.split('.').collect();
    let keep = if ["grad", "bn stats", "trained param", "weights"].contains(&group) {
        parts.len().saturating_sub(1).clamp(1, depth)
    } else {
        parts.len().min(depth)
    };
    format!("{group} {}", parts[..keep.max(1)].join("."))
}

/// Group records by (case, layer), in first-seen order.
pub fn layer_rows(records: &[Record], depth: usize) -> Vec<LayerRow> {
    let mut rows: Vec<LayerRow> = Vec::new();
    let mut index: HashMap<(String, String, u64), usize> = HashMap::new();
    for r in records {
        let layer = layer_of(&r.name, depth);
        let key = (r.case.clone(), layer.clone(), r.tolerance.to_bits());
        match index.get(&key) {
            Some(&i) => {
                let row = &mut rows[i];
                row.tensors += 1;
                row.max_abs = row.max_abs.max(r.max_abs);
                row.max_rel = row.max_rel.max(r.max_rel);
                row.pass &= r.pass;
                row.by_exact |= r.decided_by_exact();
            }
            None => {
                index.insert(key, rows.len());
                rows.push(LayerRow {
                    case: r.case.clone(),
                    layer,
                    tensors: 1,
                    max_abs: r.max_abs,
                    max_rel: r.max_rel,
                    tolerance: r.tolerance,
                    pass: r.pass,
                    by_exact: r.decided_by_exact(),
                });
            }
        }
    }
    rows
}

/// A Markdown table of `rows`.
pub fn markdown_table(rows: &[LayerRow]) -> String {
    let mut out = String::from(
        "| case | layer | tensors | max abs | max rel | tolerance | pass |\n|---|---|---:|---:|---:|---:|:---:|\n",
    );
    for r in rows {
        out.push_str(&format!(
            "| {} | {} | {} | {:.2e} | {:.2e} | {:.0e} | {} |\n",
            r.case,
            r.layer,
            r.tensors,
            r.max_abs,
            r.max_rel,
            r.tolerance,
            if r.pass { r.verdict() } else { "**NO**" }
        ));
    }
    out
}

/// The training records against the exact trajectory: one row per series or trained parameter
/// (with the control's columns when the records have one).
pub fn exact_table(records: &[Record]) -> String {
    let with_control = records.iter().any(|r| r.exact.is_some_and(|e| e.control.is_some()));
    let mut out =
        String::from("| case | output | rust vs torch | rust vs f64 | torch vs f64 | bound | pass | decided by |");
    out.push_str(if with_control { " control vs torch | control vs f64 | control pass |\n" } else { "\n" });
    out.push_str("|---|---|---:|---:|---:|---:|:---:|---|");
    out.push_str(if with_control { "---:|---:|:---:|\n" } else { "\n" });
    for r in records {
        let Some(e) = r.exact else { continue };
        let direct = if r.is_series() { r.max_rel } else { r.max_abs };
        let by = if r.decided_by_exact() {
            "f64"
        } else if r.pass {
            "torch"
        } else {
            "-"
        };
        out.push_str(&format!(
            "| {} | {} | {direct:.2e} | {:.2e} | {:.2e} | {:.0e} | {} | {by} |",
            r.case,
            r.name.trim_start_matches("output."),
            e.rust,
            e.reference,
            e.bound,
            if r.pass { "yes" } else { "**NO**" }
        ));
        match (with_control, e.control) {
            (true, Some(c)) => out.push_str(&format!(
                " {:.2e} | {:.2e} | {} |\n",
                c.direct,
                c.exact,
                if c.pass { "yes" } else { "no" }
            )),
            (true, None) => out.push_str(" - | - | - |\n"),
            (false, _) => out.push('\n'),
        }
    }
    out
}

/// The report section on the training cases' exact trajectory (empty when no record has one).
fn exact_section(records: &[Record]) -> String {
    if records.iter().all(|r| r.exact.is_none()) {
        return String::new();
    }
    let arbitrated = records.iter().filter(|r| r.decided_by_exact()).count();
    format!("\n## Training against the exact trajectory\n\nThe reference also runs each training case's 20 steps in \
        float64 from the same start (`exact.*`, reference_py/speci_ref/golden.py `_exact_run`). A training record passes \
        when Rust is within tolerance of PyTorch's f32 run (`decided by` torch) or, failing that, when Rust is within \
        the bound of the float64 run or no further from it than PyTorch's f32 run is (`decided by` f64): 20 Adam steps \
        amplify f32 rounding wherever a gradient element is mostly cancellation (Adam divides by sqrt(v)), and at some \
        seeds PyTorch's own f32 run is 1e-4..1e-3 away from the float64 one. Distances in each record's measure \
        (series: max relative error per step; trained parameters: max abs, bound tolerance x max(1, max |f64|)). \
        {arbitrated} record(s) decided by f64.\n\n{}", exact_table(records))
}

/// Per-case summary row of the report.
struct CaseSummary {
    case: String,
    tensors: usize,
    forward: f64,
    grad: f64,
    /// The closest call: max over records of error / bound (relative error / tolerance for
    /// training series); pass means <= 1.
    margin: f64,
    pass: bool,
}

fn case_summary(records: &[Record]) -> Vec<CaseSummary> {
    let mut out: Vec<CaseSummary> = Vec::new();
    for r in records {
        if out.last().map(|s| s.case != r.case).unwrap_or(true) {
            out.push(CaseSummary {
                case: r.case.clone(),
                tensors: 0,
                forward: 0.0,
                grad: 0.0,
                margin: 0.0,
                pass: true,
            });
        }
        let s = out.last_mut().expect("pushed above");
        s.tensors += 1;
        if r.name.starts_with("grad.") {
            s.grad = s.grad.max(r.max_abs)
        } else {
            s.forward = s.forward.max(r.max_abs)
        }
        s.margin = s.margin.max(r.margin());
        s.pass &= r.pass;
    }
    out
}

/// The per-case summary table of both reports.
fn case_table(records: &[Record]) -> String {
    let mut out = String::from("| case | tensors | worst forward max abs | worst gradient max abs | worst error / bound | pass |\n|---|---:|---:|---:|---:|:---:|\n");
    for s in case_summary(records) {
        out.push_str(&format!(
            "| {} | {} | {:.2e} | {:.2e} | {:.3} | {} |\n",
            s.case,
            s.tensors,
            s.forward,
            s.grad,
            s.margin,
            if s.pass { "yes" } else { "**NO**" }
        ));
    }
    out
}

/// The records of the live set at one seed (`speci parity --seeds`).
pub struct SeedRun {
    pub seed: u64,
    pub records: Vec<Record>,
}

/// The report of `speci parity --seeds`: per seed what is out of tolerance, and for the training
/// records how often PyTorch's and Rust's f32 runs each end beyond the bound of the float64 run.
pub fn seeds_report(command: &str, torch_version: &str, runs: &[SeedRun]) -> String {
    let failing = runs.iter().filter(|r| r.records.iter().any(|x| !x.pass)).count();
    let training: Vec<(u64, &Record, ExactCheck)> =
        runs.iter().flat_map(|r| r.records.iter().filter_map(move |x| x.exact.map(|e| (r.seed, x, e)))).collect();
    let beyond = |f: fn(&ExactCheck) -> f64| training.iter().filter(|(_, _, e)| f(e) > e.bound).count();
    let (torch_off, rust_off) = (beyond(|e| e.reference), beyond(|e| e.rust));
    let both_off = training.iter().filter(|(_, _, e)| e.reference > e.bound && e.rust > e.bound).count();
    let by_exact = training.iter().filter(|(_, r, _)| r.decided_by_exact()).count();
    let controls: Vec<(u64, ControlCheck)> =
        training.iter().filter_map(|(seed, _, e)| e.control.map(|c| (*seed, c))).collect();
    let control_failed: BTreeSet<u64> = controls.iter().filter(|(_, c)| !c.pass).map(|(s, _)| *s).collect();
    let control_off = controls.iter().filter(|(_, c)| !c.pass).count();
    let rust_failed: BTreeSet<u64> = training.iter().filter(|(_, r, _)| !r.pass).map(|(s, _, _)| *s).collect();
    let rust_failed_records = training.iter().filter(|(_, r, _)| !r.pass).count();
    let mut md = String::from("# Live parity across seeds\n\n");
    md.push_str(&format!(
        "Generated by `{command}` (torch {torch_version}, one torch thread; src/verify/parity/). Each seed runs \
        the full live set of `speci parity --seed S` with the same tolerances.\n\n"
    ));
    md.push_str(&format!("**{} seeds, {failing} with a record out of tolerance.** Training records (loss and grad-norm series, \
        tracked parameters; {} in all): PyTorch's f32 run ends beyond the bound of the float64 run in {torch_off}, Rust's in \
        {rust_off}, both in {both_off}; {by_exact} passed through the float64 run (`yes (f64)`).\n\n", runs.len(), training.len()));
    if !controls.is_empty() {
        md.push_str(&format!("Control: PyTorch's own f32 training with oneDNN off (its native convolutions, another summation order), \
            judged by the rule Rust is judged by, fails {control_off} of {} training records, at {} of the seeds {:?}; Rust \
            fails {rust_failed_records}, at {} seeds {:?}. That is the rate this comparison gives two correct f32 \
            implementations.\n\n", controls.len(), control_failed.len(), control_failed, rust_failed.len(), rust_failed));
    }
    md.push_str(
        "| seed | tensors | out of tolerance | decided by f64 | worst error / bound |\n|---:|---:|---:|---:|---:|\n",
    );
    for r in runs {
        let worst = r.records.iter().map(Record::margin).fold(0.0, f64::max);
        md.push_str(&format!(
            "| {} | {} | {} | {} | {worst:.3} |\n",
            r.seed,
            r.records.len(),
            r.records.iter().filter(|x| !x.pass).count(),
            r.records.iter().filter(|x| x.decided_by_exact()).count()
        ));
    }
    md.push_str("\n## Records out of tolerance\n\n");
    let failed: Vec<&SeedRun> = runs.iter().filter(|r| r.records.iter().any(|x| !x.pass)).collect();
    if failed.is_empty() {
        md.push_str("None.\n");
    }
    for r in failed {
        md.push_str(&format!("Seed {}:\n\n", r.seed));
        let (exact, plain): (Vec<Record>, Vec<Record>) =
            r.records.iter().filter(|x| !x.pass).cloned().partition(|x| x.exact.is_some());
        if !exact.is_empty() {
            md.push_str(&exact_table(&exact));
        }
        if !plain.is_empty() {
            md.push_str(&markdown_table(&layer_rows(&plain, 3)));
        }
        md.push('\n');
    }
    md
}

/// The Markdown report `speci parity` writes: the command that made it, the tolerances, a
/// summary per case and the per-layer table.
pub fn markdown_report(command: &str, torch_version: &str, records: &[Record], depth: usize) -> String {
    let failed = records.iter().filter(|r| !r.pass).count();
    let mut md = String::new();
    md.push_str("# Live parity: Rust (burn, Flex CPU) vs the PyTorch reference\n\n");
    md.push_str(&format!(
        "Generated by `{command}` (torch {torch_version}, one torch thread; src/verify/parity/, \
        reference_py/speci_ref/live.py). Same command, same numbers.\n\n"
    ));
    md.push_str(&format!("**{} tensors compared, {} out of tolerance.**\n\n", records.len(), failed));
    md.push_str(&format!("Tolerances, the same for every layer (architecture.md, \"Parity contract\"): forward outputs and BatchNorm \
        statistics max |rust - torch| <= {FORWARD_TOL:e} x max(1, max |torch|); gradients and trained parameters {GRAD_TOL:e} at \
        the same scale; training loss and pre-clipping gradient norm <= {TRAIN_REL_TOL:e} relative at every one of the 20 \
        AdamW steps; masks and round-tripped weights exact (0). `max rel` = max abs / max |torch| (per step for training \
        series); it is large only where the reference itself is ~0, e.g. a bias whose gradient vanishes analytically (a \
        per-keypoint bias before a spatial softmax) or the official prompt loss at 1e-15, which is why pass uses the \
        unit-scale bound. `rust_init` cases: Rust draws the weights, the reference loads them strictly (`param.*` rows: the weights \
        come back bit for bit).\n\n"));
    md.push_str("Known ties: torch's `topk` order among equal similarities is replayed in src/model/topk.rs \
        (`select_top_c_3_ties` duplicates a slot). Closest call: the `official` training gradient norm, whose f32 \
        rounding differences grow over the 20 steps (Adam divides by sqrt(v), and the official prompts' gradients \
        are never zeroed, as in the authors' code); the float64 run (below, `torch vs f64` and `rust vs f64`) shows which side \
        is off.\n\n");
    md.push_str(
        "## Per case\n\n`worst error / bound`: the closest call of the case (training series: relative error / \
        tolerance); it passes at <= 1.\n\n",
    );
    md.push_str(&case_table(records));
    md.push_str(&exact_section(records));
    md.push_str(&format!(
        "\n## Per layer\n\nRecords grouped by case and layer (module path up to {depth} components).\n\n"
    ));
    md.push_str(&markdown_table(&layer_rows(records, depth)));
    md
}

/// The report of `speci parity --golden`: Rust on `device` against the stored reference tensors.
pub fn golden_report(command: &str, device: &str, records: &[Record], depth: usize) -> String {
    let failed = records.iter().filter(|r| !r.pass).count();
    let mut md = format!("# Golden parity: Rust (burn, device `{device}`) vs the reference's stored tensors\n\n");
    md.push_str(&format!(
        "Generated by `{command}` (src/verify/parity/; the tensors in golden/ were written by \
        reference_py/speci_ref/golden.py). Same tolerances as `cargo test` and the live report: forward max abs <= \
        {FORWARD_TOL:e} x max(1, max |torch|), gradients and trained parameters {GRAD_TOL:e}, training series \
        {TRAIN_REL_TOL:e} relative per step.\n\n**{} tensors compared, {failed} out of tolerance.**\n\n",
        records.len()
    ));
    md.push_str("## Per case\n\n");
    md.push_str(&case_table(records));
    md.push_str(&exact_section(records));
    md.push_str(&format!("\n## Per layer\n\nModule paths up to {depth} components.\n\n"));
    md.push_str(&markdown_table(&layer_rows(records, depth)));
    md
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::state::{HostTensor, StateDict};
    use crate::verify::parity::case::{judged, Case};

    /// Trained parameters are judged at the gradient bound, scaled by max(1, max |exact|).
    #[test]
    fn a_trained_parameter_is_arbitrated_at_its_scale() {
        let mut tensors = StateDict::default();
        tensors.tensors.insert("output.final.w".into(), HostTensor::f32(vec![2], vec![0.5, 3.0 + 9e-4]));
        tensors.tensors.insert("exact.final.w".into(), HostTensor::f32(vec![2], vec![0.5, 3.0]));
        let mut case = Case::new("train_test", tensors, None, serde_json::json!({}));
        case.check_training_tensor("final.w", &HostTensor::f32(vec![2], vec![0.5, 3.0 + 2e-4]), GRAD_TOL).unwrap();
        let r = &case.records[0];
        let e = r.exact.unwrap();
        assert!((e.bound - 3.0 * GRAD_TOL).abs() < 1e-9, "{e:?}");
        assert!(
            r.max_abs > r.bound && r.pass && r.decided_by_exact(),
            "7e-4 from PyTorch at bound 3e-4 fails directly, 2e-4 from f64 passes: {r:?}"
        );
        let rows = layer_rows(&case.records, 3);
        assert_eq!(rows[0].verdict(), "yes (f64)");
        assert!(exact_table(&case.records).contains("| f64 |"));
    }

    /// The sweep report counts seeds with failures and which f32 run left the float64 one.
    #[test]
    fn the_seed_report_counts_failures_and_departures() {
        let judged_at = |reference: [f32; 3], rust: [f64; 3]| judged(reference, [2.0, 1.5, 1.0], rust);
        let good = judged_at([2.0, 1.5, 1.0], [2.0, 1.5, 1.0]);
        let torch_off = judged_at([2.0, 1.5, 1.0 + 1e-3], [2.0, 1.5, 1.0]);
        let rust_off = judged_at([2.0, 1.5, 1.0], [2.0, 1.5, 1.0 + 1e-3]);
        let runs = [SeedRun { seed: 1, records: vec![good, torch_off] }, SeedRun { seed: 2, records: vec![rust_off] }];
        let md = seeds_report("speci parity --seeds 1-2", "2.x", &runs);
        assert!(md.contains("**2 seeds, 1 with a record out of tolerance.**"), "{md}");
        assert!(md.contains("3 in all): PyTorch's f32 run ends beyond the bound of the float64 run in 1, Rust's in 1, both in 0; 1 passed"), "{md}");
        assert!(md.contains("Seed 2:") && !md.contains("Seed 1:"), "{md}");
    }
}
