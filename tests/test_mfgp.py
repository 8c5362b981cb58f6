import numpy as np
import pytest
from scipy.optimize import approx_fprime

from spanbo.gp import GaussianProcess, GPSettings, Hyper, _kernel, _sqdist
from spanbo.mfgp import Discrepancy, MultiFidelityGP

BOUNDS = np.array([[-2.0, 3.0], [10.0, 20.0]])


def _box(rng, n, bounds=BOUNDS):
    return bounds[:, 0] + rng.uniform(size=(n, len(bounds))) * (bounds[:, 1] - bounds[:, 0])


def _f_high(x):
    return np.sin(x[:, 0]) + 0.1 * x[:, 1] + 0.3 * np.cos(0.5 * x[:, 1])


def _f_low(x):
    return 0.8 * _f_high(x) + 0.2 * x[:, 0] - 1.0


@pytest.mark.parametrize("settings", [GPSettings(), GPSettings(kernel="matern52", ard=True)])
def test_one_level_is_the_single_level_gp(settings):
    rng = np.random.default_rng(3)
    x = _box(rng, 14)
    y = _f_high(x)
    gp = GaussianProcess(BOUNDS, settings).fit(x, y, np.random.default_rng(7))
    mf = MultiFidelityGP(BOUNDS, 1, settings).fit([x], [y], np.random.default_rng(7))
    xs = _box(rng, 9)
    mu, sd = gp.predict(xs)
    mu1, sd1 = mf.predict(xs)
    assert np.max(np.abs(mu - mu1)) <= 1e-10 and np.max(np.abs(sd - sd1)) <= 1e-10
    for x0 in xs[:4]:
        for a, b in zip(gp.predict_with_grad(x0), mf.predict_with_grad(x0), strict=True):
            assert np.max(np.abs(np.asarray(a) - np.asarray(b))) <= 1e-10
    assert mf.rho == []


def test_nested_recursive_model_equals_joint_cokriging():
    """For a nested design with known parameters, the recursive predictor equals the
    Kennedy-O'Hagan co-kriging predictor built from the joint covariance of both levels
    (Le Gratiet and Garnier 2014): mean and variance, the latter less the variance of
    the estimate of (beta, rho), which a model with known parameters does not have."""
    rng = np.random.default_rng(0)
    x1 = _box(rng, 16)
    x2 = x1[::3]  # nested
    y1, y2 = _f_low(x1), _f_high(x2)
    hypers = [Hyper((0.35, 0.5), 1.1, 1e-6), Hyper((0.6, 0.4), 0.3, 1e-6)]
    settings = GPSettings(ard=True)
    mf = MultiFidelityGP(BOUNDS, 2, settings).fit([x1, x2], [y1, y2], rng, hypers=hypers)
    g1, g2 = mf.models
    rho = g2.rho
    # y1 = c1 + s1 g1,  y2 = rho y1 + c2 + s2 g2  with g1, g2 independent GPs
    s1, s2 = g1.y_std, g2.y_std
    c1 = g1.y_mean + s1 * g1.mean_z
    c2 = g2.y_mean * (1 - rho) + s2 * g2.mean_z

    def k(lev, a, b):
        m = mf.models[lev]
        return _kernel("se", _sqdist(m.to_unit(a), m.to_unit(b), m.ell), m.sf2)

    def cov(a, la, b, lb):
        """Covariance of level-la latent values at a with level-lb ones at b."""
        c = s1**2 * k(0, a, b) * rho ** (la + lb)
        if la == lb == 1:
            c = c + s2**2 * k(1, a, b)
        return c

    xs = _box(rng, 6)
    big = np.block([[cov(x1, 0, x1, 0), cov(x1, 0, x2, 1)], [cov(x2, 1, x1, 0), cov(x2, 1, x2, 1)]])
    big += np.diag(np.r_[np.full(len(x1), s1**2 * g1.sn2), np.full(len(x2), s2**2 * g2.sn2)])
    mean = np.r_[np.full(len(x1), c1), rho * c1 + c2 + np.zeros(len(x2))]
    ks = np.vstack([cov(x1, 0, xs, 1), cov(x2, 1, xs, 1)])
    sol = np.linalg.solve(big, np.c_[np.r_[y1, y2] - mean, ks])
    mu_joint = rho * c1 + c2 + ks.T @ sol[:, 0]
    var_joint = np.diag(cov(xs, 1, xs, 1)) - np.einsum("ij,ij->j", ks, sol[:, 1:])
    mu, sd = mf.predict(xs)
    known = sd**2 - g2.trend_var(xs, mf.predict(xs, 0)[0])
    assert np.allclose(mu, mu_joint, rtol=1e-7, atol=1e-7 * np.std(y2))
    assert np.allclose(known, var_joint, rtol=1e-5, atol=1e-9 * s2**2)


@pytest.mark.parametrize("n_high", [2, 7])
def test_trend_variance_is_the_limit_of_a_diffuse_prior_on_beta_and_rho(n_high):
    """The top level's prediction equals that of a GP whose covariance adds c F F^T,
    a Gaussian prior of variance c on the regression coefficients (beta, rho), as c
    grows (universal kriging): the mean is the GLS one, the variance gains
    h^T (F^T K^-1 F)^-1 h. With two points rho is fixed at 1 and F = [1]."""
    rng = np.random.default_rng(4)
    x1 = _box(rng, 15)
    x2 = x1[:n_high]
    hypers = [Hyper((0.4,), 1.0, 1e-5), Hyper((0.5,), 0.3, 0.05)]  # well conditioned
    mf = MultiFidelityGP(BOUNDS, 2).fit([x1, x2], [_f_low(x1), _f_high(x2)], rng, hypers=hypers)
    g = mf.models[1]
    xs = _box(rng, 8)
    m_star = mf.predict(xs, 0)[0]
    f = g._basis()
    f_star = g._regressors(m_star).T
    t = g._target((g.y_raw - g.y_mean) / g.y_std)
    kmat = _kernel("se", _sqdist(g.u, g.u, g.ell), g.sf2) + g.sn2 * np.eye(len(x2))
    ks = _kernel("se", _sqdist(g.u, g.to_unit(xs), g.ell), g.sf2)
    c = 1e6
    k_aug = kmat + c * f @ f.T
    ks_aug = ks + c * f @ f_star.T
    sol = np.linalg.solve(k_aug, np.c_[t, ks_aug])
    mu_z = ks_aug.T @ sol[:, 0]
    var_z = g.sf2 + g.sn2 + c * np.sum(f_star**2, axis=1)
    var_z = var_z - np.einsum("ij,ij->j", ks_aug, sol[:, 1:])
    # in objective units: y_mean + y_std z, plus the rho m taken out of z when rho = 1
    mu_lim = g.y_mean + g.y_std * mu_z + (m_star - g.y_mean if n_high < 3 else 0.0)
    mu, sd = mf.predict(xs)
    _, sd_low = mf.predict(xs, 0)
    var_lim = g.rho**2 * sd_low**2 + g.y_std**2 * var_z
    assert np.allclose(mu, mu_lim, rtol=1e-6, atol=1e-6 * np.std(_f_high(xs)))
    assert np.allclose(sd**2, var_lim, rtol=1e-4)
    assert np.all(g.trend_var(xs, m_star) > 0)


def test_an_exact_scale_between_levels_is_found():
    """f_high = 2 f_low exactly, many low points, a few high ones: rho = 2 and the top
    level predicts 2 f_low with a small standard deviation."""
    rng = np.random.default_rng(1)
    x1 = _box(rng, 40)
    x2 = x1[:6]
    y1 = _f_low(x1)
    mf = MultiFidelityGP(BOUNDS, 2).fit([x1, x2], [y1, 2.0 * y1[:6]], rng)
    assert mf.rho[0] == pytest.approx(2.0, abs=1e-4)
    xs = _box(rng, 50)
    mu, sd = mf.predict(xs)
    mu_low, sd_low = mf.predict(xs, 0)
    spread = np.ptp(2.0 * _f_low(xs))
    assert np.max(np.abs(mu - 2.0 * _f_low(xs))) < 0.02 * spread
    assert np.max(np.abs(mu - 2.0 * mu_low)) < 1e-3 * spread
    assert np.median(sd) < 0.01 * spread


def _three_levels(settings, seed=0):
    rng = np.random.default_rng(seed)
    x1 = _box(rng, 25)
    x2 = np.vstack([x1[:6], _box(rng, 4)])  # partly nested
    x3 = _box(rng, 5)  # not nested
    ys = [_f_low(x1), 0.5 * (_f_low(x2) + _f_high(x2)), _f_high(x3)]
    return MultiFidelityGP(BOUNDS, 3, settings).fit([x1, x2, x3], ys, rng), rng


def _central(f, x0, h):
    out = np.empty(len(x0))
    for d in range(len(x0)):
        e = np.zeros(len(x0))
        e[d] = h[d]
        out[d] = (f(x0 + e) - f(x0 - e)) / (2 * h[d])
    return out


@pytest.mark.parametrize("settings", [GPSettings(), GPSettings(kernel="matern52", ard=True)])
def test_gradients_at_every_level_match_finite_differences(settings):
    """Central differences (a long fitted length scale makes the variance's
    cancellation noisy below steps of 1e-5 of the box)."""
    mf, rng = _three_levels(settings)
    h = 1e-4 * (BOUNDS[:, 1] - BOUNDS[:, 0])
    for level in range(3):
        for x0 in _box(rng, 4):
            mu, sd, dmu, dsd = mf.predict_with_grad(x0, level)
            m, s = mf.predict(x0[None], level)
            assert mu == pytest.approx(m[0], rel=1e-9) and sd == pytest.approx(s[0], rel=1e-6)
            fmu = _central(lambda v, lev=level: mf.predict(v[None], lev)[0][0], x0, h)
            fsd = _central(lambda v, lev=level: mf.predict(v[None], lev)[1][0], x0, h)
            assert np.allclose(dmu, fmu, rtol=1e-4, atol=1e-7)
            assert np.allclose(dsd, fsd, rtol=1e-4, atol=1e-7)


def test_gradients_with_rho_fixed_at_one_match_finite_differences():
    """Two top-level points: rho = 1, the trend variance has the constant alone."""
    rng = np.random.default_rng(2)
    x1 = _box(rng, 12)
    hypers = [Hyper((0.4,), 1.0, 1e-5), Hyper((0.6,), 0.5, 1e-3)]
    ys = [_f_low(x1), _f_high(x1[:2])]
    mf = MultiFidelityGP(BOUNDS, 2).fit([x1, x1[:2]], ys, rng, hypers=hypers)
    assert mf.rho == [1.0]
    h = 1e-4 * (BOUNDS[:, 1] - BOUNDS[:, 0])
    for x0 in _box(rng, 4):
        _, sd, dmu, dsd = mf.predict_with_grad(x0)
        tv, dtv = mf.models[1].trend_var_with_grad(x0, mf.predict(x0[None], 0)[0][0], dmu)
        assert tv > 0.05 * sd**2 and np.max(np.abs(dtv)) > 0.05 * np.max(np.abs(2 * sd * dsd))
        fmu = _central(lambda v: mf.predict(v[None])[0][0], x0, h)
        fsd = _central(lambda v: mf.predict(v[None])[1][0], x0, h)
        assert np.allclose(dmu, fmu, rtol=1e-4, atol=1e-7)
        assert np.allclose(dsd, fsd, rtol=1e-4, atol=1e-7)


@pytest.mark.parametrize("n", [3, 9])
def test_discrepancy_likelihood_gradient_matches_finite_differences(n):
    rng = np.random.default_rng(5)
    x = _box(rng, n)
    g = Discrepancy(BOUNDS, GPSettings(ard=True))
    g.fit(x, _f_high(x), _f_low(x), rng)
    z = (g.y_raw - g.y_mean) / g.y_std
    for _ in range(3):
        theta = np.array([rng.uniform(lo, hi) for lo, hi in g._theta_bounds()])
        theta[-1] = max(theta[-1], np.log(1e-2))
        f, grad = g._neg_lml(theta, g.u, z)
        fd = approx_fprime(theta, lambda t: g._neg_lml(t, g.u, z)[0], 1e-6)
        assert np.allclose(grad, fd, rtol=1e-4, atol=1e-4), (grad, fd)


def test_correlation_with_the_top_level():
    mf, rng = _three_levels(GPSettings())
    xs = _box(rng, 30)
    assert np.allclose(mf.correlation(xs, 2), 1.0)
    for level in (0, 1):
        c = mf.correlation(xs, level)
        assert np.all((c >= 0) & (c <= 1))
        _, sd_l = mf.predict(xs, level)
        _, sd_t = mf.predict(xs)
        scale = np.prod(np.abs(mf.rho[level:]))
        assert np.allclose(c, np.minimum(scale * sd_l / sd_t, 1.0))
