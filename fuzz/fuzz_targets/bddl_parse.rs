//! Fuzz target: the BDDL parser and the task checks must return, never panic, on any bytes.
#![no_main]

use libfuzzer_sys::fuzz_target;
use speci::sim::bddl::Problem;
use speci::sim::suites::{SuiteId, Task};

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    if let Ok(problem) = Problem::parse(&text, "fuzz.bddl") {
        let _ = Task::from_problem(SuiteId::LiberoGoal, 0, "fuzz", problem, "fuzz.bddl".into());
    }
});
