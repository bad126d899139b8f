//! `data/paper_tables.csv` (the paper's numbers, as the report uses them) against the LaTeX of
//! Tables I-III: parsed here independently from `data/paper_tables.tex`, a verbatim copy of the
//! tables, which in turn is checked against `../shared/paper/speci.tex` when that file is present.

use speci::report::paper::{paper_cells, PaperCell};
use std::path::Path;

const TEX: &str = include_str!("../data/paper_tables.tex");

fn suite_id(label: &str) -> &'static str {
    match label {
        "LIBERO-OBJECT" => "libero_object",
        "LIBERO-GOAL" => "libero_goal",
        "LIBERO-SPATIAL" => "libero_spatial",
        "LIBERO-LONG" => "libero_10",
        other => panic!("unknown suite header {other}"),
    }
}

fn algorithm_id(label: &str) -> &'static str {
    match label {
        "Sequential" | "SeqL" => "sequential",
        "ER" => "er",
        "PackNet" => "packnet",
        "Multitask" => "multitask",
        other => panic!("unknown algorithm {other}"),
    }
}

fn row_id(label: &str) -> &'static str {
    let l = label.trim();
    let rows = [
        ("w. M.A.", "resnet_t_ma"),
        ("w. Codebook", "resnet_t_codebook"),
        ("w. Hier.", "resnet_t_hier"),
        ("SPECI", "speci"),
        ("ResNet-RNN", "resnet_rnn"),
        ("ResNet-T", "resnet_t"),
        ("VIT-T", "vit_t"),
        ("BUDS", "buds"),
        ("LOTUS", "lotus"),
    ];
    rows.iter().find(|(needle, _)| l.contains(needle)).map(|(_, id)| *id).unwrap_or_else(|| panic!("unknown row {l}"))
}

/// The decimal numbers of a LaTeX cell, in order.
fn numbers(cell: &str) -> Vec<f64> {
    let mut out = Vec::new();
    let mut current = String::new();
    for ch in cell.chars().chain(std::iter::once(' ')) {
        if ch.is_ascii_digit() || ch == '.' || (ch == '-' && current.is_empty()) {
            current.push(ch);
        } else {
            if current.contains('.') && current.chars().any(|c| c.is_ascii_digit()) {
                out.push(current.parse().unwrap());
            }
            current.clear();
        }
    }
    out
}

/// The text between the first `{` after `command` and its matching `}`.
fn argument<'a>(line: &'a str, command: &str) -> Option<&'a str> {
    let start = line.find(command)? + command.len();
    let rest = &line[start..];
    let open = rest.find('{')?;
    let mut depth = 0;
    for (i, ch) in rest[open..].char_indices() {
        match ch {
            '{' => depth += 1,
            '}' => {
                depth -= 1;
                if depth == 0 {
                    return Some(&rest[open + 1..open + i]);
                }
            }
            _ => {}
        }
    }
    None
}

fn parse_tex() -> Vec<PaperCell> {
    let mut cells = Vec::new();
    for (t, env) in TEX.split("\\begin{table*}").skip(1).enumerate() {
        let table = ["I", "II", "III"][t];
        let (mut block, mut suites, mut algorithm) = (0u32, Vec::new(), "packnet");
        for line in env.lines().map(str::trim) {
            if line.contains("\\multicolumn{3}{c}{\\textbf{LIBERO-") {
                block += 1;
                suites = line
                    .split("\\textbf{")
                    .filter(|s| s.starts_with("LIBERO-"))
                    .map(|s| suite_id(s.split('}').next().unwrap()))
                    .collect();
                continue;
            }
            if line.starts_with("\\multirow") {
                algorithm = algorithm_id(argument(line, "\\textsc").unwrap());
                continue;
            }
            let fields: Vec<&str> = line.trim_end_matches("\\\\").split('&').collect();
            let is_row = line.ends_with("\\\\") && fields.len() >= 3 && numbers(line).len() >= 2;
            if !is_row {
                continue;
            }
            // Tables I/II: "& label & cells"; Table III: "label & & cells".
            let (label, values) = if table == "III" { (fields[0], &fields[2..]) } else { (fields[1], &fields[2..]) };
            let row = row_id(label);
            if values.len() == 2 {
                for (suite, v) in suites.iter().zip(values) {
                    let n = numbers(v);
                    cells.push(cell(table, block, suite, "multitask", row, "SR", n[0], n[1], v.contains("\\textbf")));
                }
                continue;
            }
            assert_eq!(values.len(), 6, "table {table}: {line}");
            for (i, v) in values.iter().enumerate() {
                let n = numbers(v);
                assert_eq!(n.len(), 2, "cell {v}");
                let metric = ["FWT", "NBT", "AUC"][i % 3];
                cells.push(cell(
                    table,
                    block,
                    suites[i / 3],
                    algorithm,
                    row,
                    metric,
                    n[0],
                    n[1],
                    v.contains("\\textbf"),
                ));
            }
        }
    }
    cells
}

#[allow(clippy::too_many_arguments)]
fn cell(
    table: &str,
    block: u32,
    suite: &str,
    algorithm: &str,
    row: &str,
    metric: &str,
    mean: f64,
    std: f64,
    bold: bool,
) -> PaperCell {
    PaperCell {
        table: table.into(),
        block,
        suite: suite.into(),
        algorithm: algorithm.into(),
        row: row.into(),
        metric: metric.into(),
        mean,
        std,
        bold,
    }
}

#[test]
fn data_file_matches_the_latex_tables_cell_by_cell() {
    let from_tex = parse_tex();
    let from_csv = paper_cells().unwrap();
    assert_eq!(from_tex.len(), 170, "cells parsed from the LaTeX");
    for (i, (tex, csv)) in from_tex.iter().zip(&from_csv).enumerate() {
        assert_eq!(tex, csv, "cell {i}");
    }
    assert_eq!(from_tex.len(), from_csv.len());
}

#[test]
fn latex_copy_is_verbatim_from_the_paper() {
    let paper = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/paper/speci.tex");
    let Ok(source) = std::fs::read_to_string(&paper) else {
        println!("SKIPPED: {} is not here; data/paper_tables.tex was still checked against the CSV", paper.display());
        return;
    };
    let tables: Vec<&str> =
        TEX.split("\\begin{table*}").skip(1).map(|t| t.split("\\end{table*}").next().unwrap()).collect();
    assert_eq!(tables.len(), 3);
    for (i, t) in tables.iter().enumerate() {
        assert!(source.contains(t), "table {} of data/paper_tables.tex is not verbatim in {}", i + 1, paper.display());
    }
}
