//! Lifelong-learning metrics: FWT, NBT and AUC (paper Sec. IV-A "Metrics", the three equations
//! after "They are defined as"; reference_spec.md §6).
//!
//! Notation (0-based here, 1-based in the paper): K tasks learned in sequence; `c[i][j][e]` is the
//! success on task j after learning tasks < i and e epochs of task i, e on the evaluation grid
//! {0, 5, ..., 50} (11 points). What a lifelong run measures, and what this module takes:
//!
//! * the training curve of every task, `c[k][k][e]`. Early stopping may cut it short; it is then
//!   padded with its maximum (§6.2: `get_auc` pads with the max; the paper's filled curve does the same);
//! * the end-of-task matrix `after_task[i][j] = c[i][j]` for j <= i, evaluated with fresh rollouts
//!   after task i ends (`S_conf_mat`, §5.5). It is taken at the best (earliest-maximum) checkpoint e_i*,
//!   which is the paper's `c_{i,j} = c_{i,j,e_i*}` for non-pruning algorithms; under PackNet it is the
//!   post-prune model, the code's choice (§6.2, difference 2).
//!
//! The two definitions differ only in c_kk, which only NBT uses (§6.2, difference 1):
//! [`CKk::CurveMax`] (paper: max of the training curve) or [`CKk::Reevaluated`] (code: the fresh
//! end-of-task evaluation `after_task[k][k]`). FWT and AUC are identical under both.
//!
//! * FWT_k = mean of the filled curve of task k; FWT = mean_k FWT_k.
//! * NBT = (1/K) sum_k [sum_{q>k} (c_kk - c_qk)] / (K-k-1), the last task contributing 0.
//! * AUC = (1/K) sum_k [FWT_k + sum_{q>k} c_qk] / (K-k).

pub use crate::config::CKk;

/// Points on the paper's evaluation grid e in {0, 5, ..., 50}.
pub const PAPER_GRID_LEN: usize = 11;

/// Why a set of success rates cannot be turned into metrics. Each names the offending entry.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MetricsError {
    #[error("no tasks: the metrics need at least one learned task")]
    NoTasks,
    #[error("evaluation grid of 0 points: expected at least 1")]
    EmptyGrid,
    #[error("{curves} training curves but {rows} end-of-task rows: expected one of each per task")]
    TaskCountMismatch { curves: usize, rows: usize },
    #[error("curve of task {task}: {len} points, expected 1 to {grid_len} (the evaluation grid)")]
    CurveLength { task: usize, len: usize, grid_len: usize },
    #[error("end-of-task row {stage}: {len} values, expected {expected} (tasks 0..={stage}; ragged matrix)")]
    Ragged { stage: usize, len: usize, expected: usize },
    #[error("{location} = {value}: expected a success rate in [0, 1]")]
    OutOfRange { location: String, value: f64 },
}

/// Success rates of one lifelong run, validated: every value in [0, 1], shapes consistent.
#[derive(Debug, Clone, PartialEq)]
pub struct LifelongEvals {
    grid_len: usize,
    curves: Vec<Vec<f64>>,
    after_task: Vec<Vec<f64>>,
}

/// The three metrics of one run under one c_kk definition.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Metrics {
    pub fwt: f64,
    pub nbt: f64,
    pub auc: f64,
}

/// Per-task terms; the metrics are their means over tasks.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskTerms {
    pub fwt: Vec<f64>,
    pub nbt: Vec<f64>,
    pub auc: Vec<f64>,
}

fn check_rate(location: impl FnOnce() -> String, value: f64) -> Result<(), MetricsError> {
    // `contains` is false for NaN, so NaN is rejected here as well.
    if (0.0..=1.0).contains(&value) {
        Ok(())
    } else {
        Err(MetricsError::OutOfRange { location: location(), value })
    }
}

impl LifelongEvals {
    /// `curves[k]`: c[k][k][e] on the grid (1 to `grid_len` points); `after_task[i]`: c[i][j] for
    /// j = 0..=i. Rejects ragged rows, curves longer than the grid, NaN and values outside [0, 1].
    pub fn new(grid_len: usize, curves: Vec<Vec<f64>>, after_task: Vec<Vec<f64>>) -> Result<Self, MetricsError> {
        if grid_len == 0 {
            return Err(MetricsError::EmptyGrid);
        }
        if curves.is_empty() && after_task.is_empty() {
            return Err(MetricsError::NoTasks);
        }
        if curves.len() != after_task.len() {
            return Err(MetricsError::TaskCountMismatch { curves: curves.len(), rows: after_task.len() });
        }
        for (task, curve) in curves.iter().enumerate() {
            if curve.is_empty() || curve.len() > grid_len {
                return Err(MetricsError::CurveLength { task, len: curve.len(), grid_len });
            }
            for (n, &c) in curve.iter().enumerate() {
                check_rate(|| format!("curve[{task}][{n}]"), c)?;
            }
        }
        for (stage, row) in after_task.iter().enumerate() {
            if row.len() != stage + 1 {
                return Err(MetricsError::Ragged { stage, len: row.len(), expected: stage + 1 });
            }
            for (task, &c) in row.iter().enumerate() {
                check_rate(|| format!("after_task[{stage}][{task}]"), c)?;
            }
        }
        Ok(LifelongEvals { grid_len, curves, after_task })
    }

    pub fn n_tasks(&self) -> usize {
        self.curves.len()
    }

    pub fn grid_len(&self) -> usize {
        self.grid_len
    }

    /// The raw (possibly early-stopped) training curve of task k.
    pub fn curve(&self, k: usize) -> &[f64] {
        &self.curves[k]
    }

    /// c[i][j] for j <= i, the end-of-task evaluation.
    pub fn after_task(&self, i: usize, j: usize) -> f64 {
        self.after_task[i][j]
    }

    /// max_e c[k][k][e] and the earliest epoch index e_k* reaching it.
    pub fn curve_max(&self, k: usize) -> (f64, usize) {
        let curve = &self.curves[k];
        let mut best = (curve[0], 0);
        for (n, &c) in curve.iter().enumerate().skip(1) {
            // Strict improvement keeps the earliest maximum (§6.2, difference 5).
            if c > best.0 {
                best = (c, n);
            }
        }
        best
    }

    /// The paper's filled curve: every point from e_k* on is the maximum, padded to the grid.
    pub fn filled_curve(&self, k: usize) -> Vec<f64> {
        let (max, e_star) = self.curve_max(k);
        let mut filled = self.curves[k][..e_star].to_vec();
        filled.resize(self.grid_len, max);
        filled
    }

    /// c_kk under the chosen definition.
    pub fn c_kk(&self, k: usize, definition: CKk) -> f64 {
        match definition {
            CKk::CurveMax => self.curve_max(k).0,
            CKk::Reevaluated => self.after_task[k][k],
        }
    }

    /// The per-task terms whose means are FWT, NBT and AUC.
    pub fn task_terms(&self, definition: CKk) -> TaskTerms {
        let k_total = self.n_tasks();
        let fwt: Vec<f64> = (0..k_total).map(|k| mean(&self.filled_curve(k))).collect();
        let later = |k: usize| (k + 1..k_total).map(move |q| self.after_task[q][k]);
        let nbt = (0..k_total)
            .map(|k| {
                let c_kk = self.c_kk(k, definition);
                let drops: f64 = later(k).map(|c_qk| c_kk - c_qk).sum();
                // The last task has no later tasks: the paper's 0/0 is read as 0 (§6.1).
                if k + 1 == k_total {
                    0.0
                } else {
                    drops / (k_total - k - 1) as f64
                }
            })
            .collect();
        let auc = (0..k_total).map(|k| (fwt[k] + later(k).sum::<f64>()) / (k_total - k) as f64).collect();
        TaskTerms { fwt, nbt, auc }
    }

    /// FWT, NBT and AUC under the chosen c_kk definition.
    pub fn metrics(&self, definition: CKk) -> Metrics {
        let terms = self.task_terms(definition);
        Metrics { fwt: mean(&terms.fwt), nbt: mean(&terms.nbt), auc: mean(&terms.auc) }
    }
}

/// The Multitask upper bound of AUC: the mean success over all tasks (paper Sec. IV-A-3).
pub fn average_success(rates: &[f64]) -> Result<f64, MetricsError> {
    if rates.is_empty() {
        return Err(MetricsError::NoTasks);
    }
    for (task, &c) in rates.iter().enumerate() {
        check_rate(|| format!("success[{task}]"), c)?;
    }
    Ok(mean(rates))
}

fn mean(values: &[f64]) -> f64 {
    values.iter().sum::<f64>() / values.len() as f64
}

/// The exact two-sided McNemar test of a paired comparison: `a_only` and `b_only` are the pairs
/// (episodes on the same initial state) that only A, resp. only B, succeeded in. Under "A and B
/// succeed equally often" each discordant pair is A's with probability 1/2, so the p-value is
/// min(1, 2 P(X <= min(a_only, b_only))), X ~ Binomial(a_only + b_only, 1/2). No discordant pair: 1.
pub fn mcnemar_exact(a_only: usize, b_only: usize) -> f64 {
    let n = a_only + b_only;
    let k = a_only.min(b_only);
    let ln2 = std::f64::consts::LN_2;
    let mut log_choose = 0.0f64; // ln C(n, 0)
    let mut tail = 0.0f64;
    for i in 0..=k {
        if i > 0 {
            log_choose += ((n - i + 1) as f64).ln() - (i as f64).ln();
        }
        tail += (log_choose - n as f64 * ln2).exp();
    }
    (2.0 * tail).min(1.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_abs_diff_eq;

    /// reference_spec.md §6.3, the worked example (K = 3).
    fn worked_example() -> LifelongEvals {
        let curves = vec![
            vec![0.0, 0.2, 0.5, 0.6, 0.55, 0.7, 0.65, 0.7, 0.7, 0.6, 0.65],
            vec![0.1, 0.4, 0.8, 0.75, 0.8, 0.7, 0.7, 0.7, 0.7, 0.7, 0.7],
            vec![0.2, 0.3, 0.9, 0.8, 0.85, 0.9, 0.9, 0.9, 0.9, 0.9, 0.9],
        ];
        let after = vec![vec![0.65], vec![0.50, 0.75], vec![0.45, 0.70, 0.90]];
        LifelongEvals::new(PAPER_GRID_LEN, curves, after).unwrap()
    }

    #[test]
    fn worked_example_matches_spec_to_four_decimals() {
        let ev = worked_example();
        let terms = ev.task_terms(CKk::CurveMax);
        assert_abs_diff_eq!(terms.fwt[0], 6.05 / 11.0, epsilon = 1e-12);
        assert_abs_diff_eq!(terms.fwt[1], 7.7 / 11.0, epsilon = 1e-12);
        assert_abs_diff_eq!(terms.fwt[2], 8.6 / 11.0, epsilon = 1e-12);
        let paper = ev.metrics(CKk::CurveMax);
        let code = ev.metrics(CKk::Reevaluated);
        for m in [paper, code] {
            assert_abs_diff_eq!(m.fwt, 0.6773, epsilon = 5e-5);
            assert_abs_diff_eq!(m.auc, 0.6606, epsilon = 5e-5);
        }
        assert_abs_diff_eq!(paper.nbt, 0.1083, epsilon = 5e-5);
        assert_abs_diff_eq!(code.nbt, 0.0750, epsilon = 5e-5);
        // Exact forms of the spec's sums.
        assert_abs_diff_eq!(paper.nbt, 0.45 / 6.0 + 0.1 / 3.0, epsilon = 1e-12);
        assert_abs_diff_eq!(code.nbt, (0.175 + 0.05) / 3.0, epsilon = 1e-12);
    }

    #[test]
    fn mcnemar_matches_the_binomial_tail() {
        // 15 episodes won only by A, none by B: 2 * 0.5^15.
        assert_abs_diff_eq!(mcnemar_exact(15, 0), 2.0 * 0.5f64.powi(15), epsilon = 1e-15);
        // 12 against 1: 2 * (1 + 13) / 2^13.
        assert_abs_diff_eq!(mcnemar_exact(12, 1), 2.0 * 14.0 / 8192.0, epsilon = 1e-15);
        // 4 against 1: 2 * (1 + 5) / 32 = 0.375; symmetric in its arguments.
        assert_abs_diff_eq!(mcnemar_exact(4, 1), 0.375, epsilon = 1e-15);
        assert_eq!(mcnemar_exact(1, 4), mcnemar_exact(4, 1));
        assert_eq!(mcnemar_exact(0, 0), 1.0);
        assert_eq!(mcnemar_exact(3, 3), 1.0);
        // Large counts stay finite and small.
        assert!(mcnemar_exact(900, 700) < 1e-5);
    }

    #[test]
    fn earliest_maximum_is_e_star() {
        let ev = worked_example();
        assert_eq!(ev.curve_max(0), (0.7, 5));
        assert_eq!(ev.curve_max(1), (0.8, 2));
        assert_eq!(ev.filled_curve(1), [vec![0.1, 0.4], vec![0.8; 9]].concat());
    }

    #[test]
    fn invalid_input_is_named() {
        let err = LifelongEvals::new(11, vec![vec![0.5], vec![0.5]], vec![vec![0.5], vec![0.5]]).unwrap_err();
        assert_eq!(err, MetricsError::Ragged { stage: 1, len: 1, expected: 2 });
        let err = LifelongEvals::new(11, vec![vec![0.5, f64::NAN]], vec![vec![0.5]]).unwrap_err();
        assert!(err.to_string().starts_with("curve[0][1] = NaN"), "{err}");
        let err = LifelongEvals::new(11, vec![vec![0.5]], vec![vec![1.5]]).unwrap_err();
        assert!(err.to_string().contains("after_task[0][0] = 1.5"), "{err}");
        let err = LifelongEvals::new(2, vec![vec![0.1, 0.2, 0.3]], vec![vec![0.5]]).unwrap_err();
        assert_eq!(err, MetricsError::CurveLength { task: 0, len: 3, grid_len: 2 });
        assert_eq!(LifelongEvals::new(11, vec![], vec![]).unwrap_err(), MetricsError::NoTasks);
        assert_eq!(
            LifelongEvals::new(11, vec![vec![0.1]], vec![]).unwrap_err(),
            MetricsError::TaskCountMismatch { curves: 1, rows: 0 }
        );
        assert!(average_success(&[0.2, -0.1]).is_err());
    }
}
