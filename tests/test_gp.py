import numpy as np
import pytest
from scipy.optimize import approx_fprime
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, Matern, WhiteKernel

from spanbo.gp import GaussianProcess, GPSettings, Hyper, PairSquares, _sqdist, robust_cholesky


def _data(n=15, d=2, seed=0):
    rng = np.random.default_rng(seed)
    bounds = np.array([[-2.0, 3.0], [10.0, 20.0], [0.0, 1.0]])[:d]
    x = bounds[:, 0] + rng.uniform(size=(n, d)) * (bounds[:, 1] - bounds[:, 0])
    y = np.sin(x[:, 0]) + 0.1 * x[:, -1] + 0.05 * rng.normal(size=n)
    return bounds, x, y, rng


@pytest.mark.parametrize("kernel,ard", [("se", False), ("se", True), ("matern52", True)])
def test_posterior_matches_scikit_learn_with_fixed_hyperparameters(kernel, ard):
    bounds, x, y, rng = _data()
    ell = (0.3, 0.5) if ard else (0.4, 0.4)
    hyper = Hyper(ell, 1.3, 0.05)
    gp = GaussianProcess(bounds, GPSettings(kernel=kernel, ard=ard)).fit(x, y, rng, hyper=hyper)
    u = gp.to_unit(x)
    z = (y - y.mean()) / y.std()
    base = RBF(np.array(ell)) if kernel == "se" else Matern(np.array(ell), nu=2.5)
    k = ConstantKernel(1.3**2) * base + WhiteKernel(0.05**2)
    sk = GaussianProcessRegressor(k, optimizer=None, alpha=1e-300).fit(u, z)
    xs = bounds[:, 0] + rng.uniform(size=(7, 2)) * (bounds[:, 1] - bounds[:, 0])
    mu_sk, cov_sk = sk.predict(gp.to_unit(xs), return_cov=True)
    mu, cov = gp.predict(xs, full_cov=True)
    assert np.allclose(mu, y.mean() + y.std() * mu_sk, rtol=1e-9, atol=1e-9)
    assert np.allclose(cov, y.std() ** 2 * cov_sk, rtol=1e-8, atol=1e-10)
    _, sd = gp.predict(xs)
    assert np.allclose(sd, np.sqrt(np.diag(cov)), rtol=1e-9)


@pytest.mark.parametrize("kernel,ard", [("se", False), ("matern52", True)])
def test_posterior_gradients_match_finite_differences(kernel, ard):
    bounds, x, y, rng = _data(n=12, d=3)
    gp = GaussianProcess(bounds, GPSettings(kernel=kernel, ard=ard)).fit(x, y, rng)
    for _ in range(5):
        x0 = bounds[:, 0] + rng.uniform(size=3) * (bounds[:, 1] - bounds[:, 0])
        mu, sd, dmu, dsd = gp.predict_with_grad(x0)
        m, s = gp.predict(x0[None])
        assert mu == pytest.approx(m[0]) and sd == pytest.approx(s[0])
        eps = 1e-6 * (bounds[:, 1] - bounds[:, 0])
        fmu = approx_fprime(x0, lambda v: gp.predict(v[None])[0][0], eps)
        fsd = approx_fprime(x0, lambda v: gp.predict(v[None])[1][0], eps)
        assert np.allclose(dmu, fmu, rtol=1e-4, atol=1e-6)
        assert np.allclose(dsd, fsd, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize(
    "settings", [GPSettings(), GPSettings(kernel="matern52", ard=True), GPSettings(prior_mean="ml")]
)
def test_likelihood_gradient_matches_finite_differences(settings):
    bounds, x, y, rng = _data(n=14, d=2)
    gp = GaussianProcess(bounds, settings)
    u = gp.to_unit(x)
    z = (y - y.mean()) / y.std()
    for _ in range(3):
        b = gp._theta_bounds()
        theta = np.array([rng.uniform(lo, hi) for lo, hi in b])
        theta[-1] = max(theta[-1], np.log(1e-2))  # away from a singular covariance
        f, g = gp._neg_lml(theta, u, z)
        fd = approx_fprime(theta, lambda t: gp._neg_lml(t, u, z)[0], 1e-6)
        assert np.allclose(g, fd, rtol=1e-4, atol=1e-4), (g, fd)


def test_fit_improves_the_likelihood_and_interpolates():
    bounds, x, y, rng = _data(n=25, d=2)
    gp = GaussianProcess(bounds).fit(x, y, rng)
    u, z = gp.to_unit(x), (y - y.mean()) / y.std()
    start = np.array([np.log(0.3), 0.0, np.log(1e-2)])
    assert gp.nll < gp._neg_lml(start, u, z)[0]
    mu, _ = gp.predict(x)
    assert np.max(np.abs(mu - y)) < 0.15  # observations carry noise 0.05


def test_jitter_rescues_a_singular_matrix():
    a = np.ones((4, 4))
    low, jitter = robust_cholesky(a)
    assert jitter > 0
    assert np.allclose(low @ low.T, a + jitter * np.eye(4))


def test_duplicate_points_fit_without_error():
    bounds = np.array([[0.0, 1.0]])
    x = np.array([[0.2], [0.2], [0.5], [0.9]])
    y = np.array([1.0, 1.0, 0.3, -0.2])
    gp = GaussianProcess(bounds, GPSettings(noise=1e-8)).fit(x, y, np.random.default_rng(0))
    assert np.all(np.isfinite(gp.predict(np.array([[0.3]]))[0]))


@pytest.mark.parametrize(
    "settings",
    [
        GPSettings(priors=True),
        GPSettings(kernel="matern52", ard=True, priors=True),
        GPSettings(kernel="matern52", ard=True, priors=True, noise=0.01),
        GPSettings(kernel="matern52", ard=True, priors=True, noise_prior="log-uniform"),
        GPSettings(kernel="matern52", ard=True, priors=True, length_prior="shared"),
        GPSettings(kernel="se", ard=True, priors=True, length_prior="shared", noise=0.01),
        GPSettings(kernel="matern52", priors=True, length_prior="shared"),
        GPSettings(kernel="matern52", ard=True, priors=True, length_prior="evidence"),
    ],
)
def test_the_map_objective_and_its_gradient_match_finite_differences(settings):
    bounds, x, y, rng = _data(n=14, d=3)
    gp = GaussianProcess(bounds, settings)
    u = gp.to_unit(x)
    z = (y - y.mean()) / y.std()
    ml = GaussianProcess(bounds, GPSettings(**{**settings.__dict__, "priors": False}))
    for _ in range(3):
        b = gp._theta_bounds()
        theta = np.array([rng.uniform(lo, hi) for lo, hi in b])
        if settings.noise is None:
            theta[-1] = max(theta[-1], np.log(1e-2))
        f, g = gp._neg_lml(theta, u, z)
        fd = approx_fprime(theta, lambda t: gp._neg_lml(t, u, z)[0], 1e-6)
        assert np.allclose(g, fd, rtol=1e-4, atol=1e-4), (g, fd)
        # the penalty is the negative log density of the priors, by hand
        nl = 3 if settings.ard else 1
        e = theta[:nl] - (np.sqrt(2.0) + 0.5 * np.log(3))
        if settings.ard and settings.length_prior in ("shared", "evidence"):
            # jointly normal about the common level: covariance 1 I + 3 11^T
            pen = 0.5 * e @ np.linalg.solve(np.eye(3) + 3.0 * np.ones((3, 3)), e)
        else:
            pen = 0.5 * np.sum(e**2) / 3.0
        if settings.noise is None and settings.noise_prior == "low":
            pen += 0.5 * (2.0 * theta[-1] + 10.0) ** 2
        assert f - ml._neg_lml(theta, u, z)[0] == pytest.approx(pen, rel=1e-12)


def test_a_log_uniform_noise_prior_finds_the_noise_of_noisy_data():
    # a smooth function of two variables plus Gaussian noise of 0.3 standard deviations
    # of the values: over ten seeds the noise fitted with the flat noise prior is the
    # noise to within a factor 1.5 in most of them, while the low prior keeps it far
    # below (the 40 points interpolated) in most
    ratios = {"low": [], "log-uniform": []}
    for seed in range(8):
        rng = np.random.default_rng(seed)
        x = rng.uniform(size=(40, 2))
        f = np.sin(4 * x[:, 0]) + np.cos(3 * x[:, 1])
        y = f + 0.3 * f.std() * rng.normal(size=40)
        for prior, r in ratios.items():
            s = GPSettings(kernel="matern52", ard=True, priors=True, noise_prior=prior, restarts=1)
            gp = GaussianProcess(np.array([[0.0, 1.0]] * 2), s).fit(x, y, rng)
            r.append(gp.hyper.noise * y.std() / (0.3 * f.std()))
    flat = np.array(ratios["log-uniform"])
    assert np.sum((flat > 1 / 1.5) & (flat < 1.5)) >= 7, flat
    assert np.median(ratios["low"]) < 0.5 < np.median(flat), ratios


def test_an_unknown_noise_prior_is_refused():
    with pytest.raises(ValueError, match="unknown noise prior 'flat'"):
        GaussianProcess(np.array([[0.0, 1.0]]), GPSettings(noise_prior="flat"))
    with pytest.raises(ValueError, match="unknown length prior 'tied'"):
        GaussianProcess(np.array([[0.0, 1.0]]), GPSettings(length_prior="tied"))


def test_the_shared_length_prior_is_the_level_integrated_out():
    # -log p(t) of t = log l ~ N(level 1, I) with level ~ N(loc, 3), integrated over the
    # level numerically, against the closed form, up to the same constant at two points
    from scipy.integrate import quad
    from scipy.stats import norm

    gp = GaussianProcess(
        np.array([[0.0, 1.0]] * 4), GPSettings(ard=True, priors=True, length_prior="shared")
    )
    loc = np.sqrt(2.0) + 0.5 * np.log(4)

    def by_quadrature(t):
        f = lambda v: np.prod(norm.pdf(t, v, 1.0)) * norm.pdf(v, loc, np.sqrt(3.0))  # noqa: E731
        return -np.log(quad(f, loc - 30, loc + 30, epsabs=0, epsrel=1e-12, limit=200)[0])

    a = np.array([0.1, -1.2, 2.0, 0.4])
    b = np.array([1.5, 1.4, -0.3, 3.1])
    theta = lambda t: np.concatenate([t, [0.0, np.log(1e-2)]])  # noqa: E731
    # the noise prior is the same at both points and cancels in the difference
    closed = gp.neg_log_prior(theta(b))[0] - gp.neg_log_prior(theta(a))[0]
    assert closed == pytest.approx(by_quadrature(b) - by_quadrature(a), rel=1e-9)


@pytest.mark.parametrize(
    "length_prior, ard, cov",
    [
        ("independent", True, 3.0 * np.eye(3)),
        ("shared", True, np.eye(3) + 3.0 * np.ones((3, 3))),
        ("evidence", True, np.eye(3) + 3.0 * np.ones((3, 3))),
        ("evidence", False, np.array([[3.0]])),
    ],
)
def test_the_length_prior_with_its_normaliser_is_the_normal_density(length_prior, ard, cov):
    from scipy.stats import multivariate_normal

    s = GPSettings(ard=ard, priors=True, length_prior=length_prior, noise=0.01)
    gp = GaussianProcess(np.array([[0.0, 1.0]] * 3), s)
    nl = len(cov)
    loc = np.sqrt(2.0) + 0.5 * np.log(3)
    for t in (np.array([0.3, -1.0, 2.2]), np.array([1.9, 1.7, 0.1])):
        theta = np.concatenate([t[:nl], [0.0]])
        pen = gp.neg_log_prior(theta)[0] + gp._log_prior_norm(nl)
        want = -multivariate_normal(np.full(nl, loc), cov).logpdf(t[:nl])
        assert pen == pytest.approx(want, rel=1e-12)


@pytest.mark.parametrize("n", [20, 40])
def test_laplace_evidence_matches_quadrature_over_the_hyperparameters(n):
    """log p(y) = log of the integral of p(y | theta) p(theta) over theta = (log l,
    log sf) (noise fixed), by the trapezoidal rule on a 61 x 61 grid about the mode,
    against Laplace's approximation."""
    x = np.random.default_rng(n).uniform(size=(n, 1))
    y = np.sin(5 * x[:, 0]) + 0.3 * x[:, 0]
    s = GPSettings(kernel="matern52", priors=True, noise=1e-3)
    gp = GaussianProcess(np.array([[0.0, 1.0]]), s).fit(x, y, np.random.default_rng(0))
    t = gp.theta
    g1 = np.linspace(t[0] - 2.5, t[0] + 2.5, 61)
    g2 = np.linspace(t[1] - 2.5, t[1] + 2.5, 61)
    u = np.array([[gp._neg_lml(np.array([a, b]), gp.u, gp.z)[0] for b in g2] for a in g1])
    u += gp._log_prior_norm(1)
    m = u.min()
    quad = np.log(np.trapezoid(np.trapezoid(np.exp(-(u - m)), g2, axis=1), g1)) - m
    assert gp.log_evidence() == pytest.approx(quad, abs=0.05)


def test_the_evidence_keeps_ard_where_inputs_differ_and_one_scale_where_they_do_not():
    rng = np.random.default_rng(0)
    s = GPSettings(
        kernel="matern52", ard=True, priors=True, warp="yeo-johnson", length_prior="evidence"
    )
    cases = [
        (3, lambda x: np.sin(6 * x[:, 0]), "ard"),  # x2, x3 play no part
        (4, lambda x: np.cos(3 * np.linalg.norm(x - 0.3, axis=1)), "one scale"),  # radial
    ]
    for d, f, want in cases:
        x = rng.uniform(size=(30, d))
        gp = GaussianProcess(np.array([[0.0, 1.0]] * d), s).fit(x, f(x), np.random.default_rng(1))
        assert gp.kernel_choice == want, gp.evidences
        other = "one scale" if want == "ard" else "ard"
        assert gp.evidences[want] > gp.evidences[other] + 2.0  # not a close call
        if want == "one scale":
            assert len(set(gp.hyper.length)) == 1 and len(gp.hyper.length) == d
        ref = GaussianProcess(
            gp.bounds, GPSettings(**{**s.__dict__, "ard": want == "ard", "length_prior": "shared"})
        )
        ref.fit(x, f(x), np.random.default_rng(1))
        assert np.allclose(gp.hyper.length, ref.hyper.length * np.ones(d))  # that model's fit


def test_pair_squares_give_the_scaled_distances_and_follow_the_inputs():
    rng = np.random.default_rng(3)
    pairs = PairSquares()
    for n, d in [(9, 4), (5, 2)]:  # a second set of inputs replaces the first
        u = rng.random((n, d))
        ell = rng.uniform(0.1, 2.0, d)
        assert np.allclose(pairs.r2(u, ell), _sqdist(u, u, ell), rtol=1e-13, atol=1e-15)
        w = rng.standard_normal((n, n))
        want = [np.sum(w * -(((u[:, None, k] - u[None, :, k]) / ell[k]) ** 2)) for k in range(d)]
        assert np.allclose(pairs.length_grads(u, ell, w), want, rtol=1e-12, atol=1e-14)
