"""spanbo.linalg gives scipy.linalg's results bit for bit, for both memory layouts of
the factor and for 1-D and 2-D right-hand sides, and fails where scipy fails."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import LinAlgError, cho_solve, cholesky, solve_triangular

from spanbo.gp import _kernel, _sqdist
from spanbo.linalg import cho_solve_lower, cholesky_lower, solve_lower

SIZES = (1, 2, 7, 64, 150)


def _covariance(n: int, rng) -> np.ndarray:
    """A GP covariance as the GP forms it: a Matern 5/2 kernel matrix of n points in
    the unit square with a small noise on its diagonal (ill-conditioned, as they are)."""
    u = rng.random((n, 2))
    return _kernel("matern52", _sqdist(u, u, np.array([0.3, 0.5])), 1.3) + 1e-6 * np.eye(n)


def _rhs(n: int, rng):
    return [rng.standard_normal(n), rng.standard_normal((n, 1)), rng.standard_normal((n, 5))]


@pytest.mark.parametrize("n", SIZES)
@pytest.mark.parametrize("order", ["C", "F"])
def test_the_factor_and_the_solves_equal_scipy_s_bit_for_bit(n, order):
    rng = np.random.default_rng(n)
    a = np.array(_covariance(n, rng), order=order)
    low = cholesky(a, lower=True, check_finite=False)
    mine = cholesky_lower(a)
    assert np.array_equal(mine, low)
    assert np.all(np.triu(mine, 1) == 0.0)
    for f in (np.asfortranarray(low), np.ascontiguousarray(low)):
        for b in _rhs(n, rng):
            want = cho_solve((f, True), b)
            got = cho_solve_lower(f, b)
            assert got.shape == want.shape and np.array_equal(got, want)
            want = solve_triangular(f, b, lower=True, check_finite=False)
            got = solve_lower(f, b)
            assert got.shape == want.shape and np.array_equal(got, want)


def test_the_solves_solve():
    """Not only scipy's numbers: L L^T x = b and L y = b hold to round-off."""
    rng = np.random.default_rng(3)
    a = _covariance(40, rng) + np.eye(40)  # well conditioned, so the residual is small
    low = cholesky_lower(a)
    b = rng.standard_normal(40)
    assert np.allclose(a @ cho_solve_lower(low, b), b, rtol=0, atol=1e-12)
    assert np.allclose(low @ solve_lower(low, b), b, rtol=0, atol=1e-12)


def test_an_indefinite_matrix_and_a_singular_factor_fail_as_in_scipy():
    a = np.array([[1.0, 2.0], [2.0, 1.0]])
    with pytest.raises(LinAlgError):
        cholesky(a, lower=True)
    with pytest.raises(LinAlgError, match="2-th leading minor"):
        cholesky_lower(a)
    low = np.array([[1.0, 0.0], [3.0, 0.0]])
    with pytest.raises(LinAlgError):
        solve_triangular(low, np.ones(2), lower=True)
    with pytest.raises(LinAlgError, match="singular"):
        solve_lower(low, np.ones(2))


def test_no_right_hand_side_gives_an_empty_result():
    low = cholesky_lower(np.eye(3))
    b = np.zeros((3, 0))
    assert cho_solve_lower(low, b).shape == (3, 0)
    assert solve_lower(low, b).shape == (3, 0)
