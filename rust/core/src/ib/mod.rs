//! The immersed boundary: interpolation `E`, spreading `H` and the implicit force system.
//!
//! # Spaces and layouts
//! * Face vectors (`q`, fluxes = velocity x primal face area) concatenate the three face
//!   components `c = 0, 1, 2`, each in the grid layout of [`Grid::face_shape`]`(c)`
//!   (`i + n0 * (j + n1 * k)`); [`face_offsets`] gives where each component starts.
//! * Lagrangian vectors (velocities `U`, forces `f`) are component-major: entry
//!   `c * N + l` is component `c` at point `l` of the body (`N` points).
//!
//! # Operators
//! With `phi` the 1-D kernel, `h_d` the (uniform) grid spacing along `d` at the point and
//! `A_f` the primal area of face `f` (component `c`, position `x_f`):
//!
//! ```text
//! E[(c,l), f] = prod_d phi((x_f,d - X_l,d) / h_d) / A_f          (velocity at X_l from fluxes)
//! H           = E^T W,   W = diag(w_l),   w_l = dA_l * h            (Lagrangian volume weight)
//! ```
//!
//! so `E` interpolates the velocity `q_f / A_f` with the dimensionless tensor-product
//! kernel, and `(H f)_f = l*_f * sum_l delta_h(x_f - X_l) f_l w_l` with `l*_f` the dual edge
//! length through `f` and `delta_h = prod phi / (A_f l*_f)` (`= prod phi / h^3` in the uniform
//! box): `H f` is the body force integrated along the dual edge, i.e. it lives where the
//! `*2`-weighted (dual-circulation) momentum equation lives, the space `C^T` acts on.
//! The exact adjoint relation, tested to round-off, is
//!
//! ```text
//! <E q, f>_W = sum_l w_l sum_c (E q)_(c,l) f_(c,l) = sum_f q_f (H f)_f = <q, H f>,
//! ```
//!
//! both sides being the discrete power `integral u . f dV`.
//!
//! # The force system
//! The fluid side provides `K = C^T A C` (symmetric positive definite on interior edges,
//! gauge included) through [`StreamOperator`]. A step with the implicit boundary force reads
//!
//! ```text
//! K s* = C^T r                                   provisional stream function
//! Q f  = U_b - E q*,   Q = E C K^-1 C^T H         q* = C s* + q_inf, the provisional flux
//! s    = s* + K^-1 C^T H f                        so that E (C s + q_inf) = U_b
//! ```
//!
//! where `r` is the right-hand side of the `*2`-weighted momentum equation per unit time
//! (so that `K` contains `*2 / dt`), to which `H f` is added. `f` is then the force per unit
//! mass the body exerts on the fluid (an acceleration density); the force of the fluid on the
//! body is `-rho sum_l w_l f_l` ([`crate::forces::body_force`]).
//!
//! `Q = S W` with `S = E C K^-1 C^T E^T` symmetric positive definite (when `E C` has full
//! row rank). [`IbSystem`] stores the Cholesky factor of `S`; a solve is
//! `f = W^-1 S^-1 b`. The product `g = W f = S^-1 b` (what is spread, and what sums to the
//! force) does not depend on the choice of surface weights.
//!
//! # Modules
//! * [`key`]: the cache key of a force system (hashes of the grid, the body, the kernel
//!   and the fluid operator).
//! * [`interp`]: interpolation `E` and spreading `H`.
//! * [`system`]: the force system `S`, its build from the fluid operator (restricted to a
//!   box of cells around the body), its factor and its serialisation.
//! * [`forcing`]: the immersed boundary as the stepper's implicit forcing.
//! * here: the operator the fluid provides ([`StreamOperator`]), the errors, and the face
//!   layout shared by all of them.

use crate::body::Body;
use crate::delta::Kernel;
use crate::error::SolverError;
use crate::fdm::{FdmSolver, FdmWorkspace, KCoef};
use crate::forces::{body_force, ForceRecord};
use crate::grid::{count, lin, Grid};
use crate::operators::{CellBox, Layout, Operators};
use crate::packed::{FactorError, PackedCholesky};
use crate::simulation::{Correction, ForcingSystem};
use faer::Par;
use rayon::prelude::*;
use std::sync::{Arc, Mutex};
use std::time::Instant;

pub mod forcing;
pub mod interp;
pub mod key;
pub mod system;

pub use forcing::{CorrectionSolve, ImmersedBoundary, ImmersedBoundaryParams};
pub use interp::Interpolation;
pub use key::{
    body_fingerprint, grid_fingerprint, operator_fingerprint, Fnv64, IbKey, FACTOR_FORMAT,
};
pub use system::{FdmBoxOperator, IbBuildInfo, IbParams, IbSystem};

/// What the fluid solver provides to build the force system.
///
/// Edge vectors are the stream-function unknowns the operator works on (all interior
/// edges, or those of a box around the body) in its own layout; face vectors are the
/// operator's faces. [`StreamOperator::face_index`] maps a face of the global layout
/// ([`face_offsets`]) to the operator's face index; every face the delta stencils touch
/// must be one of the operator's faces, and `C^T` of a field on those faces, and `C` of
/// the operator's edges on them, must be exact (true for the full grid, and for the
/// edges and faces of a box of cells).
pub trait StreamOperator: Sync {
    /// Number of edge unknowns.
    fn n_edges(&self) -> usize;
    /// Number of faces.
    fn n_faces(&self) -> usize;
    /// The operator's index of the global face `face`, `None` if it has no such face.
    fn face_index(&self, face: usize) -> Option<usize> {
        (face < self.n_faces()).then_some(face)
    }
    /// `q = C s` (overwrites `q`).
    fn curl(&self, s: &[f64], q: &mut [f64]);
    /// `s = C^T q` (overwrites `s`).
    fn curl_t(&self, q: &[f64], s: &mut [f64]);
    /// Largest number of right-hand sides [`StreamOperator::solve_k_batch`] takes.
    fn max_batch(&self) -> usize {
        usize::MAX
    }
    /// `out = K^-1 rhs` for `m` right-hand sides, both column-major `n_edges x m`.
    fn solve_k_batch(&self, rhs: &[f64], out: &mut [f64], m: usize) -> Result<(), IbError>;
    /// A hash of everything `K` depends on (grid, time step, viscosity, scheme), used in
    /// the cache key of the factorised force system.
    fn fingerprint(&self) -> u64;
}

/// Typed errors of the immersed-boundary module.
#[derive(Clone, Debug, PartialEq)]
pub enum IbError {
    /// The kernel support of a point leaves the uniform part of the grid (or the domain).
    SupportOutsideUniformBox {
        point: usize,
        axis: usize,
        position: f64,
    },
    /// The body's point spacing and the grid spacing differ too much for a well-posed
    /// force system (ratio allowed: 0.5 to 2).
    SpacingMismatch {
        body_spacing: f64,
        grid_spacing: f64,
    },
    /// A vector or matrix has the wrong size.
    DimensionMismatch {
        what: &'static str,
        expected: usize,
        got: usize,
    },
    /// The force system is not numerically positive definite (Cholesky failed at `pivot`).
    NotPositiveDefinite { pivot: usize },
    /// The force system contains non-finite values.
    NonFinite,
    /// A cached factor was made for another grid, body, kernel or operator.
    KeyMismatch { expected: String, got: String },
    /// A cached factor's data is malformed.
    BadFactorData(&'static str),
    /// The stream operator failed (its own error, as text).
    Operator(String),
    /// A stop was requested ([`crate::interrupt`]) before the build finished.
    Interrupted,
}

impl std::fmt::Display for IbError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            IbError::SupportOutsideUniformBox {
                point,
                axis,
                position,
            } => write!(
                f,
                "delta support of Lagrangian point {point} (coordinate {position} on axis {axis}) \
                 leaves the uniform grid box: enlarge the box"
            ),
            IbError::SpacingMismatch {
                body_spacing,
                grid_spacing,
            } => write!(
                f,
                "body point spacing {body_spacing} does not match grid spacing {grid_spacing}"
            ),
            IbError::DimensionMismatch {
                what,
                expected,
                got,
            } => {
                write!(f, "{what}: expected size {expected}, got {got}")
            }
            IbError::NotPositiveDefinite { pivot } => {
                write!(
                    f,
                    "immersed-boundary force system not positive definite (pivot {pivot})"
                )
            }
            IbError::NonFinite => {
                write!(f, "immersed-boundary force system has non-finite entries")
            }
            IbError::KeyMismatch { expected, got } => {
                write!(f, "cached force factor key {got} does not match {expected}")
            }
            IbError::BadFactorData(why) => write!(f, "cached force factor is malformed: {why}"),
            IbError::Operator(why) => write!(f, "stream operator failed: {why}"),
            IbError::Interrupted => write!(f, "force-system build interrupted"),
        }
    }
}

impl std::error::Error for IbError {}

/// Start of each face component in a face vector, and the total: `[0, n_0, n_0 + n_1, n]`.
pub fn face_offsets(grid: &Grid) -> [usize; 4] {
    let n: [usize; 3] = [0, 1, 2].map(|c| count(grid.face_shape(c)));
    [0, n[0], n[0] + n[1], n[0] + n[1] + n[2]]
}

/// The smallest uniform box `(lo, hi)` that holds `body` and the delta support of its
/// points at its spacing `h`: the body's bounding box grown by `(reach + 1) h` (2 h for
/// [`Kernel::Roma3`], 3 h for [`Kernel::Peskin4`]), whatever the cells' alignment.
pub fn required_uniform_box(body: &Body, kernel: Kernel) -> ([f64; 3], [f64; 3]) {
    let (lo, hi) = body.bounds;
    let m = (kernel.reach() as f64 + 1.0) * body.h;
    (lo.map(|v| v - m), hi.map(|v| v + m))
}

/// The global face `f` (layout of [`face_offsets`]) as (component, grid index).
fn decode_face(grid: &Grid, offs: &[usize; 4], f: usize) -> (usize, [usize; 3]) {
    let c = (0..3)
        .find(|&c| f < offs[c + 1])
        .expect("face index out of range");
    let s = grid.face_shape(c);
    let r = f - offs[c];
    (c, [r % s[0], (r / s[0]) % s[1], r / (s[0] * s[1])])
}

/// The smallest box of cells whose faces hold every face the stencils touch.
fn support_box(grid: &Grid, interp: &Interpolation) -> Result<CellBox, IbError> {
    let offs = face_offsets(grid);
    let (mut lo, mut hi) = ([usize::MAX; 3], [0usize; 3]);
    for &f in interp.support_faces() {
        let (c, g) = decode_face(grid, &offs, f);
        for d in 0..3 {
            lo[d] = lo[d].min(g[d]);
            hi[d] = hi[d].max(if d == c { g[d] } else { g[d] + 1 });
        }
    }
    CellBox::new(grid, lo, hi).ok_or(IbError::SupportOutsideUniformBox {
        point: 0,
        axis: (0..3)
            .find(|&d| lo[d] < 1 || hi[d] >= grid.cells()[d])
            .unwrap_or(0),
        position: f64::NAN,
    })
}
