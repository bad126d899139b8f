//! The paper's numbers (Tables I-III of speci.tex, Sec. IV-B and IV-C) and the layout of those tables.
//!
//! `data/paper_tables.csv` holds every cell (table, block, suite, algorithm, row, metric, mean, std,
//! and whether the paper set it in bold); it is compiled into the binary. `tests/paper_tables.rs`
//! checks it against the verbatim LaTeX in `data/paper_tables.tex`.
//!
//! A table row is matched to our runs by algorithm, policy and (for SPECI) the ablation label of
//! [`super::table::ablation_label`]: Table III's "ResNet-T w. M.A." is the `speci` policy with only
//! `mode_approx`, "w. Codebook" only `codebook`, "w. Hier." only `hier` (the paper's Sec. IV-C adds
//! each module to the ResNet-T baseline on its own), "SPECI" all three. BUDS and LOTUS are not
//! implemented here, so their cells always read "not run".

use super::ReportError;
use std::path::PathBuf;

/// Our suite ids, the paper's column names, in the paper's order.
pub const SUITES: [(&str, &str); 4] = [
    ("libero_object", "LIBERO-OBJECT"),
    ("libero_goal", "LIBERO-GOAL"),
    ("libero_spatial", "LIBERO-SPATIAL"),
    ("libero_10", "LIBERO-LONG"),
];

/// Metrics of the tables, with whether higher is better.
pub const METRICS: [(&str, bool); 3] = [("FWT", true), ("NBT", false), ("AUC", true)];

const CSV: &str = include_str!("../../data/paper_tables.csv");
const CSV_NAME: &str = "data/paper_tables.csv";

/// One cell of the paper's tables.
#[derive(Debug, Clone, PartialEq)]
pub struct PaperCell {
    /// `I`, `II` or `III`.
    pub table: String,
    /// 1: the first pair of suites, 2: the second.
    pub block: u32,
    pub suite: String,
    pub algorithm: String,
    /// Row id: a policy id, `buds`, `lotus`, or a Table III ablation (`resnet_t_ma`, ...).
    pub row: String,
    /// `FWT`, `NBT`, `AUC`, or `SR` (the Multitask rows, one value per suite).
    pub metric: String,
    pub mean: f64,
    pub std: f64,
    pub bold: bool,
}

/// Which runs a row of the paper's tables corresponds to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RowSelector {
    pub policy: &'static str,
    /// Required ablation label; empty for policies other than `speci`.
    pub ablation: &'static str,
}

/// The full SPECI model's ablation label.
pub const FULL_SPECI: &str = "hier+codebook+mode_approx";

/// Display label and run selector of a row id.
pub fn row_spec(row: &str) -> Option<(&'static str, RowSelector)> {
    let sel = |policy, ablation| RowSelector { policy, ablation };
    Some(match row {
        "speci" => ("SPECI", sel("speci", FULL_SPECI)),
        "resnet_rnn" => ("ResNet-RNN", sel("resnet_rnn", "")),
        "resnet_t" => ("ResNet-T", sel("resnet_t", "")),
        "vit_t" => ("ViT-T", sel("vit_t", "")),
        "buds" => ("BUDS", sel("buds", "")),
        "lotus" => ("LOTUS", sel("lotus", "")),
        "resnet_t_ma" => ("ResNet-T w. M.A.", sel("speci", "mode_approx")),
        "resnet_t_codebook" => ("ResNet-T w. Codebook", sel("speci", "codebook")),
        "resnet_t_hier" => ("ResNet-T w. Hier.", sel("speci", "hier")),
        _ => return None,
    })
}

/// Display name of an algorithm id, as the paper writes it.
pub fn algorithm_label(algorithm: &str) -> &str {
    match algorithm {
        "sequential" => "Sequential",
        "er" => "ER",
        "packnet" => "PackNet",
        "multitask" => "Multitask",
        other => other,
    }
}

/// The paper's column name of a suite id (the id itself if unknown).
pub fn suite_label(suite: &str) -> &str {
    SUITES.iter().find(|(id, _)| *id == suite).map_or(suite, |(_, label)| label)
}

/// Table captions, as in the paper.
pub fn table_caption(table: &str) -> &'static str {
    match table {
        "I" => "Policy architectures under ER (paper Table I)",
        "II" => "Policy architectures under PackNet (paper Table II)",
        _ => "Ablations of SPECI under PackNet (paper Table III)",
    }
}

/// Every cell of the paper's Tables I-III, in file order.
pub fn paper_cells() -> Result<Vec<PaperCell>, ReportError> {
    parse_cells(CSV)
}

fn parse_cells(text: &str) -> Result<Vec<PaperCell>, ReportError> {
    let err = |line: usize, message: String| ReportError::Parse { path: PathBuf::from(CSV_NAME), line, message };
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.starts_with('#') && !l.trim().is_empty());
    let header = "table,block,suite,algorithm,row,metric,mean,std,bold";
    match lines.next() {
        Some((_, h)) if h == header => {}
        other => return Err(err(other.map_or(0, |(n, _)| n + 1), format!("expected the header `{header}`"))),
    }
    let mut cells = Vec::new();
    for (n, line) in lines {
        let f: Vec<&str> = line.split(',').collect();
        if f.len() != 9 {
            return Err(err(n + 1, format!("{} fields, expected 9", f.len())));
        }
        let number = |i: usize, name: &str| {
            f[i].parse::<f64>().map_err(|e| err(n + 1, format!("field `{name}` = `{}`: {e}", f[i])))
        };
        if row_spec(f[4]).is_none() {
            return Err(err(n + 1, format!("field `row` = `{}`: not a known row id", f[4])));
        }
        cells.push(PaperCell {
            table: f[0].to_owned(),
            block: f[1].parse().map_err(|e| err(n + 1, format!("field `block` = `{}`: {e}", f[1])))?,
            suite: f[2].to_owned(),
            algorithm: f[3].to_owned(),
            row: f[4].to_owned(),
            metric: f[5].to_owned(),
            mean: number(6, "mean")?,
            std: number(7, "std")?,
            bold: match f[8] {
                "1" => true,
                "0" => false,
                other => return Err(err(n + 1, format!("field `bold` = `{other}`: expected 0 or 1"))),
            },
        });
    }
    Ok(cells)
}

/// The tables' rows and blocks in the paper's order.
#[derive(Debug, Clone, PartialEq)]
pub struct TableLayout {
    pub table: String,
    pub blocks: Vec<BlockLayout>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct BlockLayout {
    pub suites: Vec<String>,
    /// (algorithm, row id) in the paper's order.
    pub rows: Vec<(String, String)>,
}

/// The layout of Tables I, II, III, derived from the order of the cells.
pub fn layouts(cells: &[PaperCell]) -> Vec<TableLayout> {
    let mut out: Vec<TableLayout> = Vec::new();
    for c in cells {
        if out.last().is_none_or(|t| t.table != c.table) {
            out.push(TableLayout { table: c.table.clone(), blocks: Vec::new() });
        }
        let table = out.last_mut().expect("pushed above");
        if table.blocks.len() < c.block as usize {
            table.blocks.push(BlockLayout { suites: Vec::new(), rows: Vec::new() });
        }
        let block = table.blocks.last_mut().expect("pushed above");
        if !block.suites.contains(&c.suite) {
            block.suites.push(c.suite.clone());
        }
        let key = (c.algorithm.clone(), c.row.clone());
        if !block.rows.contains(&key) {
            block.rows.push(key);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_cell_parses_and_tables_have_the_papers_shape() {
        let cells = paper_cells().unwrap();
        assert_eq!(cells.len(), 170);
        let l = layouts(&cells);
        let rows: Vec<Vec<usize>> = l.iter().map(|t| t.blocks.iter().map(|b| b.rows.len()).collect()).collect();
        assert_eq!(rows, vec![vec![8, 6], vec![6, 6], vec![5]]);
        assert!(l.iter().all(|t| t.blocks.iter().all(|b| b.suites.len() == 2)));
    }

    #[test]
    fn malformed_lines_are_reported_with_their_line() {
        let bad = "table,block,suite,algorithm,row,metric,mean,std,bold\nI,1,libero_object,er,speci,FWT,0.8x,0.01,1\n";
        let e = parse_cells(bad).unwrap_err().to_string();
        assert!(e.contains("paper_tables.csv:2") && e.contains("`mean` = `0.8x`"), "{e}");
        let e = parse_cells("oops\n").unwrap_err().to_string();
        assert!(e.contains("expected the header"), "{e}");
    }
}
