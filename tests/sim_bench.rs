//! `speci bench sim` (src/verify/sim_bench.rs): every compiled-in backend is measured with and without
//! cameras on the same task, and the report lists each measurement.
use speci::sim::suites::{LiberoFiles, SuiteId};
use speci::verify::sim_bench::{markdown, survey};

#[test]
fn survey_measures_each_backend_with_and_without_cameras() {
    let task = LiberoFiles::locate().unwrap().load_task(SuiteId::LiberoGoal, 0).unwrap();
    let rows = survey(std::slice::from_ref(&task), 0, 5, 32, 2).unwrap();
    let backends: &[&str] = if cfg!(feature = "mujoco") { &["rapier", "mujoco"] } else { &["rapier"] };
    assert_eq!(rows.len(), 2 * backends.len());
    for b in backends {
        for cameras in [false, true] {
            let r = rows.iter().find(|r| r.backend == *b && r.cameras == cameras).expect("row present");
            assert!(r.steps_per_s.is_finite() && r.steps_per_s > 0.0, "{r:?}");
            assert_eq!(r.steps, 5);
        }
    }
    let md = markdown(&rows, 32, "speci bench sim");
    assert_eq!(md.lines().filter(|l| l.starts_with(&format!("| {} |", task.name))).count(), rows.len());
}
