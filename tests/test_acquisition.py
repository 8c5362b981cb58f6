import numpy as np
import pytest
from scipy.stats import norm

from spanbo.acquisition import EI, PI, UCB, default_portfolio
from spanbo.gp import GaussianProcess, GPSettings


def test_ei_hand_computed_values():
    # sigma = 1: EI = d Phi(d) + phi(d)
    ei = EI(0.0)
    assert ei.value(0.5, 1.0, 0.0) == pytest.approx(
        0.5 * 0.6914624612740131 + 0.3520653267642995, abs=1e-12
    )
    assert float(ei.value(0.5, 1.0, 0.0)) == pytest.approx(0.6978, abs=5e-5)
    assert float(ei.value(-0.5, 1.0, 0.0)) == pytest.approx(0.1978, abs=5e-5)
    # the margin shifts the incumbent: EI(mu, tau, z) = EI(mu - z, tau, 0)
    ei1 = EI(0.1)
    assert float(ei1.value(0.6, 1.0, 0.0)) == pytest.approx(float(ei.value(0.5, 1.0, 0.0)))
    # margin in standardised units: z * margin
    assert float(ei1.value(0.7, 1.0, 0.0, margin=2.0)) == pytest.approx(
        float(ei.value(0.5, 1.0, 0.0))
    )


def test_pi_and_ucb_hand_computed_values():
    assert float(PI(0.0).value(0.5, 1.0, 0.0)) == pytest.approx(0.6914624612740131)
    assert float(PI(0.01).value(1.0, 2.0, 0.5)) == pytest.approx(norm.cdf((1.0 - 0.5 - 0.01) / 2.0))
    assert float(UCB(1.5).value(0.2, 0.4, 99.0)) == pytest.approx(0.2 + 1.5 * 0.4)


def test_zero_sigma_limits():
    ei, pi = EI(0.0), PI(0.0)
    assert float(ei.value(0.3, 0.0, 0.0)) == pytest.approx(0.3)
    assert float(ei.value(-0.3, 0.0, 0.0)) == 0.0
    assert float(pi.value(0.3, 0.0, 0.0)) == 1.0
    assert float(pi.value(-0.3, 0.0, 0.0)) == 0.0


def test_portfolio_is_the_studys_nine():
    names = [m.name for m in default_portfolio()]
    assert names == ["PI0", "PI0.01", "PI0.1", "EI0", "EI0.01", "EI0.1", "UCB1", "UCB1.5", "UCB2"]


@pytest.mark.parametrize("kernel", ["se", "matern52"])
def test_acquisition_gradients_match_finite_differences(kernel):
    rng = np.random.default_rng(3)
    bounds = np.array([[-1.0, 1.0], [0.0, 2.0]])
    x = bounds[:, 0] + rng.uniform(size=(12, 2)) * (bounds[:, 1] - bounds[:, 0])
    y = np.sin(3 * x[:, 0]) + np.cos(2 * x[:, 1])
    gp = GaussianProcess(bounds, GPSettings(kernel=kernel)).fit(x, y, rng)
    tau = float(y.max())
    for acq in default_portfolio():
        for _ in range(5):
            x0 = bounds[:, 0] + rng.uniform(size=2) * (bounds[:, 1] - bounds[:, 0])
            mu, sd, dmu, dsd = gp.predict_with_grad(x0)
            _, g = acq.value_and_grad(mu, sd, dmu, dsd, tau, gp.y_std)
            fd = np.empty(2)
            for d in range(2):
                e = np.zeros(2)
                e[d] = 1e-6
                m1, s1 = gp.predict(x0 + e)
                m0, s0 = gp.predict(x0 - e)
                fd[d] = (
                    acq.value(m1[0], s1[0], tau, gp.y_std) - acq.value(m0[0], s0[0], tau, gp.y_std)
                ) / 2e-6
            assert np.allclose(g, fd, rtol=1e-4, atol=1e-7), (acq.name, g, fd)
