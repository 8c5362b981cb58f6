"""The acquisition maximiser (optim.py) on its own: a GP of a known function, members
whose maximisers are known, the duplicate rule, and the posterior-mean optimum."""

import numpy as np
import pytest

from spanbo.acquisition import EI, PI, UCB, default_portfolio
from spanbo.gp import GaussianProcess, GPSettings
from spanbo.optim import MaximiserSettings, maximise_all, maximise_mean

BOUNDS = np.array([[-1.0, 1.0], [0.0, 2.0]])
PEAK = np.array([0.3, 1.2])


def _gp(n=25, seed=0):
    """A GP of the smooth bump exp(-|x - PEAK|^2), with the peak itself left out of
    the data."""
    rng = np.random.default_rng(seed)
    x = BOUNDS[:, 0] + rng.uniform(size=(n, 2)) * (BOUNDS[:, 1] - BOUNDS[:, 0])
    x = x[np.linalg.norm(x - PEAK, axis=1) > 0.15]
    y = np.exp(-np.sum((x - PEAK) ** 2, axis=1))
    return GaussianProcess(BOUNDS, GPSettings()).fit(x, y, rng), x, y


def test_each_candidate_is_the_best_of_its_members_values_in_the_box():
    gp, x, y = _gp()
    members = default_portfolio()
    tau = float(y.max())
    settings = MaximiserSettings(raw_samples=256, starts=4)
    cands, values = maximise_all(gp, members, tau, gp.y_std, x, np.random.default_rng(1), settings)
    assert cands.shape == (len(members), 2) and values.shape == (len(members),)
    assert np.all(cands >= BOUNDS[:, 0]) and np.all(cands <= BOUNDS[:, 1])
    grid = np.stack(np.meshgrid(np.linspace(-1, 1, 41), np.linspace(0, 2, 41)), -1).reshape(-1, 2)
    mu_g, sd_g = gp.predict(grid)
    for j, acq in enumerate(members):
        mu, sd = gp.predict(cands[j][None, :])
        # the reported value is the member's value at its candidate
        assert values[j] == pytest.approx(float(acq.value(mu, sd, tau, gp.y_std)[0]), rel=1e-9)
        # and no point of a 41 x 41 grid beats it by more than round-off
        best_on_grid = float(np.max(acq.value(mu_g, sd_g, tau, gp.y_std)))
        assert values[j] >= best_on_grid - 1e-6 * max(1.0, abs(best_on_grid)), acq.name


def test_a_greedy_member_finds_the_posterior_peak():
    gp, x, y = _gp(n=40)
    # UCB with z = 0 is the posterior mean: its maximiser is the surrogate's optimum
    cands, _ = maximise_all(gp, (UCB(0.0),), 0.0, 1.0, np.zeros((0, 2)), np.random.default_rng(2))
    xm, m, sd = maximise_mean(gp, np.random.default_rng(3))
    assert np.allclose(cands[0], xm, atol=1e-3)
    assert np.linalg.norm(xm - PEAK) < 0.05  # the GP's peak is the function's
    m2, sd2 = gp.predict(xm[None, :])
    assert m == pytest.approx(float(m2[0])) and sd == pytest.approx(float(sd2[0]))


def test_candidates_keep_away_from_taken_points():
    gp, x, y = _gp(n=40)
    members = (UCB(0.0), PI(0.0), EI(0.0))
    free, _ = maximise_all(gp, members, float(y.max()), 1.0, x, np.random.default_rng(4))
    tol = 0.05
    taken = np.vstack([x, free])  # the unconstrained candidates are now taken
    s = MaximiserSettings(duplicate_tol=tol)
    again, _ = maximise_all(gp, members, float(y.max()), 1.0, taken, np.random.default_rng(4), s)
    span = BOUNDS[:, 1] - BOUNDS[:, 0]
    for c in again:
        dist = np.min(np.max(np.abs((taken - c) / span), axis=1))
        assert dist > tol, (c, dist)


def test_the_same_generator_gives_the_same_candidates():
    gp, x, y = _gp()
    a = maximise_all(gp, default_portfolio(), float(y.max()), 1.0, x, np.random.default_rng(7))
    b = maximise_all(gp, default_portfolio(), float(y.max()), 1.0, x, np.random.default_rng(7))
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
