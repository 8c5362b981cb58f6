//! A request to stop, set from outside the solver (the Python side sets it when the
//! process gets SIGTERM or Ctrl-C) and checked where the solver can stop cleanly:
//! between the force-system build's batches and stages, and between time steps. One
//! flag per process, as a signal is: a run that sees it returns
//! [`crate::ib::IbError::Interrupted`] from its set-up, or from `advance` after the
//! last whole step, so the state it leaves is a consistent one to save.

use std::sync::atomic::{AtomicBool, Ordering};

static STOP: AtomicBool = AtomicBool::new(false);

/// Asks every run of this process to stop at its next check.
pub fn request() {
    STOP.store(true, Ordering::SeqCst);
}

/// Withdraws the request (before a new call that should run to its end).
pub fn clear() {
    STOP.store(false, Ordering::SeqCst);
}

/// Whether a stop has been requested.
pub fn requested() -> bool {
    STOP.load(Ordering::Relaxed)
}
