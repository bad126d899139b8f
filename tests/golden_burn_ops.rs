//! Every golden case with burn's own ops in every layer (`speci::model::device::set_burn_ops_only`):
//! the code path the CUDA backend runs (our kernels apply on Flex only), checked on the CPU with
//! the tolerances of the other golden tests. Its own test binary, because the switch is
//! process-wide.

use burn::tensor::Device;
use speci::verify::parity::golden::{default_golden_dir, golden_case_names, run_golden};

/// Turns burn's-ops-only on for its lifetime, and off again even when an assertion fails.
struct BurnOpsOnly;

impl BurnOpsOnly {
    fn on() -> Self {
        speci::model::device::set_burn_ops_only(true);
        BurnOpsOnly
    }
}

impl Drop for BurnOpsOnly {
    fn drop(&mut self) {
        speci::model::device::set_burn_ops_only(false);
    }
}

#[test]
fn every_golden_case_passes_on_burns_own_ops() {
    let dir = default_golden_dir();
    // The switch changes what runs: our kernels and burn's sum in other orders.
    let errors = |name: &str| -> Vec<u64> {
        run_golden(&dir, name, &Device::flex()).unwrap().iter().map(|r| r.max_abs.to_bits()).collect()
    };
    let ours = errors("speci_paper_task1");
    let _burn_ops = BurnOpsOnly::on();
    assert_ne!(errors("speci_paper_task1"), ours, "burn's own ops gave our kernels' bits");
    let names = golden_case_names(&dir).unwrap();
    assert!(names.len() >= 30, "{} golden cases", names.len());
    let mut failures = Vec::new();
    let mut tensors = 0;
    for name in &names {
        let records = run_golden(&dir, name, &Device::flex()).unwrap_or_else(|e| panic!("{name}: {e}"));
        tensors += records.len();
        failures.extend(
            records
                .iter()
                .filter(|r| !r.pass)
                .map(|r| format!("{name}/{}: {:.3e} > {:.3e}", r.name, r.max_abs, r.bound)),
        );
    }
    println!("{} cases, {tensors} tensors on burn's own ops", names.len());
    assert!(failures.is_empty(), "{failures:#?}");
}
