//! Typed errors of the solver: bad parameters are reported before a run starts,
//! a blow-up (non-finite values, CFL exceeded) stops it.

#![allow(clippy::needless_range_loop, clippy::too_many_arguments)]

use std::fmt;

/// Every failure the core reports.
#[derive(Clone, Debug, PartialEq)]
pub enum SolverError {
    /// A parameter is outside what the solver accepts (`name`, offending value, rule).
    BadParameter {
        name: &'static str,
        value: f64,
        rule: &'static str,
    },
    /// A field became NaN or infinite.
    NonFinite {
        field: &'static str,
        step: u64,
        time: f64,
    },
    /// The CFL number `dt * max(|u_c| / h_c)` exceeded its limit.
    CflExceeded {
        cfl: f64,
        limit: f64,
        step: u64,
        time: f64,
    },
    /// A dense factorisation or eigendecomposition failed.
    Factorisation { what: &'static str },
    /// Array lengths do not match the layout they are used with.
    ShapeMismatch {
        what: &'static str,
        expected: usize,
        got: usize,
    },
}

impl fmt::Display for SolverError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SolverError::BadParameter { name, value, rule } => {
                write!(f, "bad parameter {name} = {value}: {rule}")
            }
            SolverError::NonFinite { field, step, time } => {
                write!(
                    f,
                    "non-finite values in {field} at step {step} (t = {time:.6})"
                )
            }
            SolverError::CflExceeded {
                cfl,
                limit,
                step,
                time,
            } => {
                write!(
                    f,
                    "CFL number {cfl:.4} exceeds {limit:.4} at step {step} (t = {time:.6})"
                )
            }
            SolverError::Factorisation { what } => write!(f, "factorisation failed: {what}"),
            SolverError::ShapeMismatch {
                what,
                expected,
                got,
            } => {
                write!(
                    f,
                    "shape mismatch in {what}: expected length {expected}, got {got}"
                )
            }
        }
    }
}

impl std::error::Error for SolverError {}

/// Checks `cond`, else returns [`SolverError::BadParameter`].
pub fn require(
    cond: bool,
    name: &'static str,
    value: f64,
    rule: &'static str,
) -> Result<(), SolverError> {
    if cond {
        Ok(())
    } else {
        Err(SolverError::BadParameter { name, value, rule })
    }
}

/// Checks that `len == expected`, else returns [`SolverError::ShapeMismatch`].
pub fn check_len(what: &'static str, expected: usize, got: usize) -> Result<(), SolverError> {
    if expected == got {
        Ok(())
    } else {
        Err(SolverError::ShapeMismatch {
            what,
            expected,
            got,
        })
    }
}
