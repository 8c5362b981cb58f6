import numpy as np

from spanbo.doe import optimal_lhs, phi_p, random_lhs

BOUNDS = np.array([[-1.0, 1.0], [0.0, 5.0]])


def test_latin_hypercube_stratification_over_seeds():
    for seed in range(10):
        x = optimal_lhs(BOUNDS, 20, seed)
        assert x.shape == (20, 2)
        for d in range(2):
            strata = np.floor((x[:, d] - BOUNDS[d, 0]) / (BOUNDS[d, 1] - BOUNDS[d, 0]) * 20)
            assert sorted(strata.astype(int)) == list(range(20))


def test_ese_improves_phi_p_over_plain_lhs():
    rng = np.random.default_rng(0)
    opt = [
        phi_p((optimal_lhs(BOUNDS, 20, s) - BOUNDS[:, 0]) / (BOUNDS[:, 1] - BOUNDS[:, 0]))
        for s in range(10)
    ]
    plain = [
        phi_p((random_lhs(BOUNDS, 20, rng) - BOUNDS[:, 0]) / (BOUNDS[:, 1] - BOUNDS[:, 0]))
        for _ in range(10)
    ]
    assert max(opt) < min(plain)


def test_design_is_reproducible_from_the_seed():
    assert np.array_equal(optimal_lhs(BOUNDS, 8, 3), optimal_lhs(BOUNDS, 8, 3))
    assert not np.array_equal(optimal_lhs(BOUNDS, 8, 3), optimal_lhs(BOUNDS, 8, 4))


def test_phi_p_by_hand():
    x = np.array([[0.0, 0.0], [3.0, 4.0], [0.0, 1.0]])
    d = np.array([5.0, 1.0, np.hypot(3, 3)])
    assert np.isclose(phi_p(x, p=2), np.sqrt(np.sum(d**-2.0)))
