//! A plate run restarted from a checkpoint continues as the uninterrupted run does.

use spanbo_core::case::{CaseError, PlateCase, PlateRun};
use spanbo_core::params::Resolution;

/// A small, short oscillating case: the quick domain at h = 0.1 with a far field of
/// a few chords, 24 steps.
fn small_case() -> PlateCase {
    let mut c = PlateCase::new(1.0, 0.49, Resolution::Quick);
    c.domain.h = 0.1;
    c.domain.far_lo = [-1.5, -2.0, -2.0];
    c.domain.far_hi = [3.0, 2.0, 2.0];
    c.t_skip = 0.05;
    c.t_end = Some(24.5 * c.dt(&c.grid().unwrap()));
    c
}

fn max_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).fold(0.0, |m, (x, y)| m.max((x - y).abs()))
}

#[test]
fn restart_from_a_checkpoint_matches_the_uninterrupted_run() {
    let case = small_case();
    let mut whole = PlateRun::new(case.clone(), vec![]).unwrap();
    assert_eq!(whole.setup.total_steps, 25);
    let factors: Vec<_> = whole
        .factors()
        .iter()
        .map(|(k, d)| (k.clone(), d.to_vec()))
        .collect();
    whole.advance(11).unwrap();
    let cp = whole.checkpoint();
    assert_eq!(cp.fluid.step, 11);
    assert_eq!(cp.t.len(), 11);
    whole.advance(100).unwrap();
    assert_eq!(whole.remaining(), 0);

    let mut resumed = PlateRun::new(case, factors).unwrap();
    assert!(resumed.setup.from_cache);
    resumed.restore(&cp).unwrap();
    assert_eq!(resumed.steps(), 11);
    assert_eq!(resumed.remaining(), 14);
    resumed.advance(100).unwrap();

    let (ta, ca) = whole.history();
    let (tb, cb) = resumed.history();
    assert_eq!(ta, tb);
    let scale = ca[0].iter().fold(0.0f64, |m, v| m.max(v.abs()));
    for (a, b) in ca.iter().zip(&cb) {
        let d = max_diff(a, b);
        assert!(d <= 1e-12 * scale, "force histories differ by {d:e}");
    }
    let s = max_diff(whole.sim.stream_function(), resumed.sim.stream_function());
    let smax = whole
        .sim
        .stream_function()
        .iter()
        .fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(s <= 1e-12 * smax, "stream functions differ by {s:e}");
    let a = whole.summary().unwrap();
    let b = resumed.summary().unwrap();
    assert!((a.cd - b.cd).abs() <= 1e-12 * a.cd.abs());
}

#[test]
fn a_checkpoint_of_another_run_is_refused() {
    let case = small_case();
    let mut run = PlateRun::new(case.clone(), vec![]).unwrap();
    let factors: Vec<_> = run
        .factors()
        .iter()
        .map(|(k, d)| (k.clone(), d.to_vec()))
        .collect();
    run.advance(3).unwrap();
    let cp = run.checkpoint();

    // One force sample missing.
    let mut torn = cp.clone();
    torn.t.pop();
    let mut fresh = PlateRun::new(case.clone(), factors).unwrap();
    assert!(matches!(
        fresh.restore(&torn),
        Err(CaseError::Checkpoint(_))
    ));

    // A different time step (same grid).
    let mut other_dt = cp.clone();
    other_dt.fluid.time *= 1.5;
    assert!(matches!(
        fresh.restore(&other_dt),
        Err(CaseError::Checkpoint(m)) if m.contains("time step")
    ));

    // A different grid.
    let mut coarse = case;
    coarse.domain.far_hi = [3.5, 2.0, 2.0];
    let mut other = PlateRun::new(coarse, vec![]).unwrap();
    assert!(matches!(
        other.restore(&cp),
        Err(CaseError::Checkpoint(m)) if m.contains("grid")
    ));
    assert_eq!(other.steps(), 0);
}
