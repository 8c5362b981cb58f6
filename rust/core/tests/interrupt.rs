//! A stop request ends a plate run's set-up with `Interrupted` and its `advance` after
//! the current step, and a run asked to stop continues normally once it is withdrawn.
//! One test in this binary: the flag is per process.

use spanbo_core::case::{CaseError, PlateCase, PlateRun};
use spanbo_core::ib::IbError;
use spanbo_core::interrupt;
use spanbo_core::params::Resolution;

fn small_case() -> PlateCase {
    let mut c = PlateCase::new(1.0, 0.49, Resolution::Quick);
    c.domain.h = 0.1;
    c.domain.far_lo = [-1.5, -2.0, -2.0];
    c.domain.far_hi = [3.0, 2.0, 2.0];
    c.t_skip = 0.05;
    c.t_end = Some(24.5 * c.dt(&c.grid().unwrap()));
    c
}

#[test]
fn a_stop_request_ends_setup_and_advance_early() {
    interrupt::request();
    match PlateRun::new(small_case(), vec![]) {
        Err(CaseError::Ib(IbError::Interrupted)) => {}
        Err(e) => panic!("expected Interrupted, got {e}"),
        Ok(_) => panic!("the set-up ran to its end despite the stop request"),
    }
    interrupt::clear();
    let mut run = PlateRun::new(small_case(), vec![]).unwrap();
    assert_eq!(run.setup.total_steps, 25);
    interrupt::request();
    run.advance(10).unwrap();
    assert_eq!(run.steps(), 1, "a stopped advance takes one whole step");
    interrupt::clear();
    run.advance(10).unwrap();
    assert_eq!(run.steps(), 11);
}
