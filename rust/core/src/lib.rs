//! spanbo-core: the flow solver of spanbo.
//!
//! A 3-D incompressible Navier-Stokes solver for a zero-thickness plate, with the
//! immersed-boundary method in discrete stream-function form (see the project's
//! METHOD.md, section 2). Pure Rust: no Python, no file I/O, no printing.

/// Version of the core crate.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");

pub mod body;
pub mod case;
pub mod delta;
pub mod error;
pub mod fdm;
pub mod fluid;
pub mod forces;
pub mod grid;
pub mod ib;
pub mod interrupt;
pub mod operators;
pub mod packed;
pub mod params;
pub mod probe;
pub mod rhs;
pub mod scheme;
pub mod simd;
pub mod simulation;
