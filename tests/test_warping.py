import numpy as np
import pytest
from scipy.optimize import approx_fprime
from scipy.stats import skew, yeojohnson

from spanbo.gp import GaussianProcess, GPSettings
from spanbo.warping import LAMBDA_BOUNDS, OutputWarp, yj, yj_inverse


@pytest.mark.parametrize("lam", [-1.5, 0.0, 0.5, 1.0, 2.0, 3.7])
def test_the_inverse_transform_undoes_the_transform(lam):
    x = np.linspace(-6.0, 6.0, 241)
    assert np.allclose(yj_inverse(yj(x, lam), lam), x, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("lam", LAMBDA_BOUNDS)
def test_within_the_fitted_powers_every_warped_value_has_a_finite_inverse(lam):
    # a GP's mean may fall beyond every warped observation: psi maps R onto R for
    # lambda in [0, 2], so its inverse is finite (and increasing) everywhere
    w = np.linspace(-60.0, 60.0, 121)
    x = yj_inverse(w, lam)
    assert np.all(np.isfinite(x)) and np.all(np.diff(x) > 0)


def test_lambda_one_is_the_identity_and_zero_and_two_are_the_logarithms():
    x = np.array([-3.0, -0.5, 0.0, 0.25, 4.0])
    assert np.allclose(yj(x, 1.0), x)
    assert np.allclose(yj(x[x >= 0], 0.0), np.log1p(x[x >= 0]))
    assert np.allclose(yj(x[x < 0], 2.0), -np.log1p(-x[x < 0]))


@pytest.mark.parametrize("seed", range(5))
def test_a_fitted_warp_round_trips_and_unskews_a_long_lower_tail(seed):
    rng = np.random.default_rng(seed)
    y = -np.exp(1.5 * rng.normal(size=40))  # a maximisation's long lower tail
    w = OutputWarp.fit(y)
    z = w.forward(y)
    assert np.allclose(w.inverse(z), y, rtol=1e-10, atol=1e-10)
    assert z.mean() == pytest.approx(0.0, abs=1e-12) and z.std() == pytest.approx(1.0)
    assert 1.0 < w.lam <= LAMBDA_BOUNDS[1]
    assert abs(skew(z)) < abs(skew(y))
    # lambda of maximum likelihood: scipy's own estimate, where it lies in the bounds
    _, lam = yeojohnson((y - y.mean()) / y.std())
    if LAMBDA_BOUNDS[0] < lam < LAMBDA_BOUNDS[1]:
        assert w.lam == pytest.approx(lam, abs=1e-4)


def test_the_warp_is_increasing_and_its_slope_matches_finite_differences():
    rng = np.random.default_rng(7)
    w = OutputWarp.fit(-np.exp(rng.normal(size=30)))
    z = np.linspace(-3.0, 2.0, 51)
    assert np.all(np.diff(w.inverse(z)) > 0)
    fd = [approx_fprime(np.array([v]), lambda t: w.inverse(t)[0], 1e-7)[0] for v in z]
    assert np.allclose(w.inverse_slope(z), fd, rtol=1e-5)


def test_a_constant_sample_warps_to_zeros_and_back():
    w = OutputWarp.fit(np.full(5, 2.5))
    assert w.lam == 1.0
    assert np.allclose(w.forward(np.full(5, 2.5)), 0.0)
    assert np.allclose(w.inverse(np.zeros(3)), 2.5)


def test_a_warped_gp_interpolates_in_the_objective_units_and_maps_the_incumbent():
    rng = np.random.default_rng(3)
    bounds = np.array([[0.0, 1.0], [0.0, 1.0]])
    x = rng.uniform(size=(25, 2))
    y = -np.exp(4.0 * ((x[:, 0] - 0.3) ** 2 + (x[:, 1] - 0.6) ** 2)) + 1e-3 * rng.normal(size=25)
    gp = GaussianProcess(bounds, GPSettings(kernel="matern52", ard=True, warp="yeo-johnson"))
    gp.fit(x, y, rng)
    mu, _ = gp.predict_objective(x)
    assert np.allclose(mu, y, atol=0.05 * y.std())
    # working units: the observations' own mapped values, in order
    work = gp.to_work(y)
    assert np.allclose(gp.from_work(work), y, rtol=1e-10)
    assert np.array_equal(np.argsort(work), np.argsort(y))
    mw, _ = gp.predict(x)
    assert np.allclose(mw, work, atol=0.05 * y.std())
