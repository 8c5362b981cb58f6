"""The GP's factorisations and solves at the cost of their LAPACK calls alone.

scipy.linalg's ``cholesky``, ``cho_solve`` and ``solve_triangular`` validate and
convert their arguments and dispatch over batch dimensions before they call LAPACK's
potrf, potrs and trtrs. At the sizes of a Bayesian optimisation (up to a few hundred
observations, one right-hand side per prediction point) that wrapper costs more than
the call itself, and the acquisition maximisers and likelihood fits make it hundreds
of thousands of times per run. These functions make the same LAPACK calls with the
same arguments as scipy (the same routine, the same triangle, the same transposition
for each memory layout), so their results are scipy's bit for bit
(tests/test_linalg.py); what they drop is only the checking: their arguments are
float64 arrays the GP made itself (2-D factors, 1-D or 2-D right-hand sides), finite
wherever scipy's finite check would have passed.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import LinAlgError
from scipy.linalg.lapack import dpotrf, dpotrs, dtrtrs


def cholesky_lower(a: np.ndarray) -> np.ndarray:
    """The lower Cholesky factor L of a symmetric positive definite ``a`` (its upper
    triangle zeroed), as ``scipy.linalg.cholesky(a, lower=True)``; LinAlgError when a
    leading minor is not positive definite."""
    c, info = dpotrf(a, lower=1, clean=1)
    if info > 0:
        raise LinAlgError(f"{info}-th leading minor of the array is not positive definite")
    if info < 0:
        raise ValueError(f"illegal value in argument {-info} of potrf")
    return c


def cho_solve_lower(low: np.ndarray, b: np.ndarray) -> np.ndarray:
    """K^-1 b from the lower Cholesky factor ``low`` of K, as
    ``scipy.linalg.cho_solve((low, True), b)``."""
    if b.size == 0:
        return np.empty_like(b, dtype=float)
    x, info = dpotrs(low, b, lower=1)
    if info != 0:
        raise ValueError(f"illegal value in argument {-info} of potrs")
    return x


def solve_lower(low: np.ndarray, b: np.ndarray) -> np.ndarray:
    """L^-1 b for a lower triangular ``low``, as ``scipy.linalg.solve_triangular(low,
    b, lower=True)``: trtrs on L itself when it is Fortran-ordered, otherwise on its
    transpose (which is then Fortran-ordered) with the transposed solve, as scipy does."""
    if b.size == 0:
        return np.empty_like(b, dtype=float)
    if low.flags.f_contiguous:
        x, info = dtrtrs(low, b, lower=1, trans=0)
    else:
        x, info = dtrtrs(low.T, b, lower=0, trans=1)
    if info > 0:
        raise LinAlgError(f"singular matrix: resolution failed at diagonal {info - 1}")
    if info < 0:
        raise ValueError(f"illegal value in argument {-info} of trtrs")
    return x
