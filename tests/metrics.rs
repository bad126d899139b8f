//! Properties of FWT / NBT / AUC (src/metrics.rs; reference_spec.md §6) and the worked example.

mod common;

use approx::assert_abs_diff_eq;
use proptest::prelude::*;
use speci::metrics::{CKk, LifelongEvals, MetricsError, PAPER_GRID_LEN};
use speci::report::table::{Measured, RunResults, SuccessRate};

/// Success rates on a 20-episode grid, as rollouts produce them.
fn rate() -> impl Strategy<Value = f64> {
    (0u32..=20).prop_map(|s| s as f64 / 20.0)
}

/// A valid run of 1..=6 tasks; curves 1..=11 points long (early stopping shortens them).
fn evals() -> impl Strategy<Value = LifelongEvals> {
    (1usize..=6)
        .prop_flat_map(|k| {
            let curves = prop::collection::vec(prop::collection::vec(rate(), 1..=PAPER_GRID_LEN), k);
            let rows: Vec<_> = (0..k).map(|i| prop::collection::vec(rate(), i + 1)).collect();
            (curves, rows)
        })
        .prop_map(|(curves, rows)| LifelongEvals::new(PAPER_GRID_LEN, curves, rows).expect("generated valid"))
}

fn all_metrics(ev: &LifelongEvals) -> [f64; 6] {
    let p = ev.metrics(CKk::CurveMax);
    let c = ev.metrics(CKk::Reevaluated);
    [p.fwt, p.nbt, p.auc, c.fwt, c.nbt, c.auc]
}

fn rebuild(ev: &LifelongEvals, curves: Vec<Vec<f64>>) -> LifelongEvals {
    let rows = (0..ev.n_tasks()).map(|i| (0..=i).map(|j| ev.after_task(i, j)).collect()).collect();
    LifelongEvals::new(ev.grid_len(), curves, rows).unwrap()
}

proptest! {
    #[test]
    fn metrics_stay_in_their_ranges(ev in evals()) {
        for def in [CKk::CurveMax, CKk::Reevaluated] {
            let m = ev.metrics(def);
            prop_assert!((0.0..=1.0).contains(&m.fwt), "FWT {}", m.fwt);
            prop_assert!((0.0..=1.0).contains(&m.auc), "AUC {}", m.auc);
            prop_assert!((-1.0..=1.0).contains(&m.nbt), "NBT {}", m.nbt);
        }
    }

    #[test]
    fn definitions_differ_only_in_nbt(ev in evals()) {
        let [pf, _, pa, cf, _, ca] = all_metrics(&ev);
        prop_assert_eq!(pf, cf);
        prop_assert_eq!(pa, ca);
    }

    /// A learner whose later evaluations of a task are never below its end-of-task evaluation
    /// has NBT <= 0 under the code's definition (c_kk re-evaluated).
    #[test]
    fn a_learner_that_never_forgets_has_no_positive_code_nbt(
        k in 1usize..=6,
        seed_rates in prop::collection::vec(rate(), 21),
        gains in prop::collection::vec(0u32..=20, 21),
    ) {
        let curves = vec![vec![0.5]; k];
        let mut rows: Vec<Vec<f64>> = Vec::new();
        for i in 0..k {
            let row = (0..=i)
                .map(|j| if i == j { seed_rates[j] } else { (rows[i - 1][j] + gains[(i + j) % 21] as f64 / 400.0).min(1.0) })
                .collect();
            rows.push(row);
        }
        let ev = LifelongEvals::new(PAPER_GRID_LEN, curves, rows).unwrap();
        prop_assert!(ev.metrics(CKk::Reevaluated).nbt <= 1e-12);
    }

    /// FWT_k depends on task k's own curve only, so reordering the tasks keeps FWT.
    #[test]
    fn fwt_ignores_the_order_of_tasks(ev in evals(), rot in 0usize..6) {
        let k = ev.n_tasks();
        let mut curves: Vec<Vec<f64>> = (0..k).map(|t| ev.curve(t).to_vec()).collect();
        curves.rotate_left(rot % k);
        let rotated = rebuild(&ev, curves);
        assert_abs_diff_eq!(rotated.metrics(CKk::CurveMax).fwt, ev.metrics(CKk::CurveMax).fwt, epsilon = 1e-12);
    }

    /// Early stopping: a curve cut after its earliest maximum, or padded with its maximum, is the
    /// same curve to every metric (reference_spec.md §6.2: `get_auc` pads with the max).
    #[test]
    fn early_stopped_curves_are_padded_with_their_maximum(ev in evals()) {
        let k = ev.n_tasks();
        let cut: Vec<Vec<f64>> = (0..k).map(|t| ev.curve(t)[..=ev.curve_max(t).1].to_vec()).collect();
        let padded: Vec<Vec<f64>> = (0..k).map(|t| {
            let mut c = ev.curve(t).to_vec();
            c.resize(PAPER_GRID_LEN, ev.curve_max(t).0);
            c
        }).collect();
        let base = all_metrics(&ev);
        for other in [rebuild(&ev, cut), rebuild(&ev, padded)] {
            for (a, b) in all_metrics(&other).iter().zip(base) {
                assert_abs_diff_eq!(*a, b, epsilon = 1e-12);
            }
        }
    }

    /// Task ids are labels: relabelling them consistently in a run's rows changes no metric,
    /// since the order of learning comes from the stages.
    #[test]
    fn relabelling_task_ids_changes_no_metric(seed in 0u64..1000, k in 1u32..=6, shift in 1u32..50) {
        let mut rng = common::SplitMix64::new(seed);
        let info = common::synthetic_info(seed, "libero_goal", "er", "speci", "", 1);
        let run = common::synthetic_lifelong(&mut rng, info, k, 0.7);
        // A permutation of ids: reverse the order and move them far away from 0..k.
        let relabel = |t: u32| (k - 1 - t) * 7 + shift;
        let relabelled = RunResults {
            info: run.info.clone(),
            rates: run.rates.iter().map(|r| SuccessRate { task: relabel(r.task), ..*r }).collect(),
        };
        let a = run.lifelong_evals().unwrap();
        let b = relabelled.lifelong_evals().unwrap();
        prop_assert_eq!(all_metrics(&a), all_metrics(&b));
        prop_assert_eq!(run.derived_metrics().unwrap(), relabelled.derived_metrics().unwrap());
    }

    /// Any NaN or out-of-range entry is rejected with its location.
    #[test]
    fn invalid_values_are_rejected(ev in evals(), bad in prop_oneof![Just(f64::NAN), Just(-0.05), Just(1.5), Just(f64::INFINITY)], pick in 0usize..100) {
        let k = ev.n_tasks();
        let mut curves: Vec<Vec<f64>> = (0..k).map(|t| ev.curve(t).to_vec()).collect();
        let t = pick % k;
        let n = pick % curves[t].len();
        curves[t][n] = bad;
        let rows = (0..k).map(|i| (0..=i).map(|j| ev.after_task(i, j)).collect()).collect();
        let err = LifelongEvals::new(PAPER_GRID_LEN, curves, rows).unwrap_err();
        let is_out_of_range = matches!(err, MetricsError::OutOfRange { .. });
        prop_assert!(is_out_of_range);
        prop_assert!(err.to_string().starts_with(&format!("curve[{t}][{n}]")), "{}", err);
    }
}

/// reference_spec.md §6.3 through the results-table path: rows in, the spec's numbers out.
#[test]
fn worked_example_through_run_rows() {
    let curves = [
        [0.0, 0.2, 0.5, 0.6, 0.55, 0.7, 0.65, 0.7, 0.7, 0.6, 0.65],
        [0.1, 0.4, 0.8, 0.75, 0.8, 0.7, 0.7, 0.7, 0.7, 0.7, 0.7],
        [0.2, 0.3, 0.9, 0.8, 0.85, 0.9, 0.9, 0.9, 0.9, 0.9, 0.9],
    ];
    let ends = [vec![0.65], vec![0.50, 0.75], vec![0.45, 0.70, 0.90]];
    let to_successes = |c: f64| (c * 20.0).round() as u32;
    let mut rates = Vec::new();
    for (stage, curve) in curves.iter().enumerate() {
        for (n, &c) in curve.iter().enumerate() {
            let measured = Measured::Curve { epoch: 5 * n as u32 };
            rates.push(SuccessRate {
                stage: stage as u32,
                task: stage as u32,
                measured,
                episodes: 20,
                successes: to_successes(c),
            });
        }
        for (task, &c) in ends[stage].iter().enumerate() {
            let measured = Measured::EndOfTask;
            rates.push(SuccessRate {
                stage: stage as u32,
                task: task as u32,
                measured,
                episodes: 20,
                successes: to_successes(c),
            });
        }
    }
    let run = RunResults { info: common::synthetic_info(0, "libero_goal", "er", "speci", "", 1), rates };
    let got: Vec<(&str, &str, f64)> =
        run.derived_metrics().unwrap().iter().map(|m| (m.metric, m.definition, m.value)).collect();
    let want = [
        ("FWT", "paper", 0.6773),
        ("NBT", "paper", 0.1083),
        ("AUC", "paper", 0.6606),
        ("FWT", "code", 0.6773),
        ("NBT", "code", 0.0750),
        ("AUC", "code", 0.6606),
    ];
    assert_eq!(got.len(), want.len());
    for ((m, d, v), (wm, wd, wv)) in got.iter().zip(want) {
        assert_eq!((*m, *d), (wm, wd));
        assert_abs_diff_eq!(*v, wv, epsilon = 5e-5);
    }
}
