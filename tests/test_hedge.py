import numpy as np
import pytest

from spanbo.hedge import Hedge


def test_gains_with_memory():
    h = Hedge(3, eta=4.0, memory=0.7)
    h.update([1.0, 2.0, 3.0])
    assert np.allclose(h.gains, [1, 2, 3])
    h.update([0.5, 0.5, 0.0])
    assert np.allclose(h.gains, [0.5 + 0.7, 0.5 + 1.4, 0.0 + 2.1])
    h.update([0.0, 0.0, 0.0])
    assert np.allclose(h.gains, [0.7 * 1.2, 0.7 * 1.9, 0.7 * 2.1])


def test_normalised_gains_and_probabilities_by_hand():
    h = Hedge(3)
    h.update([1.0, 2.0, 3.0])
    assert np.allclose(h.normalised_gains(), [-1.0, -0.5, 0.0])
    w = np.exp(4 * np.array([-1.0, -0.5, 0.0]))
    assert np.allclose(h.probabilities(), w / w.sum())
    # normalisation makes the probabilities invariant to scale and shift of rewards
    h2 = Hedge(3)
    h2.update([10.0, 30.0, 50.0])
    assert np.allclose(h2.probabilities(), h.probabilities())


def test_equal_gains_give_equal_probabilities():
    h = Hedge(4)
    h.update([0.3] * 4)
    assert np.allclose(h.probabilities(), 0.25)


def test_first_iteration_takes_the_largest_posterior_mean():
    h = Hedge(5)
    rng = np.random.default_rng(0)
    assert h.choose(np.array([0.1, 0.9, 0.3, 0.9 - 1e-9, -1.0]), rng) == 1
    assert np.allclose(h.last_probabilities, [0, 1, 0, 0, 0])


def test_a_dominant_member_wins():
    h = Hedge(9)
    rng = np.random.default_rng(1)
    picks = []
    for n in range(30):
        rewards = np.zeros(9)
        rewards[6] = 1.0  # member 6 always reaches the best posterior mean
        if n:
            picks.append(h.choose(np.zeros(9), rng))
        h.update(rewards + 0.01 * rng.normal(size=9))
    p = h.probabilities()
    assert np.argmax(p) == 6
    # normalised gains: g_6 = 0, others ~ -1, so P_6 = e^0 / (1 + 8 e^-4) ~ 0.872
    assert p[6] == pytest.approx(1 / (1 + 8 * np.exp(-4)), abs=0.03)
    assert picks.count(6) > 20


def test_state_round_trip():
    h = Hedge(3, eta=2.0, memory=0.5)
    h.update([0.1, 0.2, 0.3])
    h2 = Hedge.from_state(h.state())
    assert np.array_equal(h2.gains, h.gains) and h2.updates == 1 and h2.eta == 2.0
    with pytest.raises(ValueError):
        h.update([1.0, 2.0])


def test_without_a_floor_the_state_and_the_draw_are_the_method_s():
    h = Hedge(3, floor=0.0)
    h.update([1.0, 1.001, 1.002], scale=5.0)
    assert h.scale is None and set(h.state()) == {"n_members", "eta", "memory", "gains", "updates"}
    assert np.allclose(h.normalised_gains(), [-1.0, -0.5, 0.0])


def test_a_floor_divides_small_differences_by_the_accumulated_scale_by_hand():
    h = Hedge(3, eta=4.0, memory=0.5, floor=2.0)
    h.update([1.0, 1.5, 2.0], scale=1.0)  # spread 1 < floor S = 2 * 1
    assert h.scale == 1.0
    assert np.allclose(h.normalised_gains(), [-0.5, -0.25, 0.0])
    w = np.exp(4.0 * np.array([-0.5, -0.25, 0.0]))
    assert np.allclose(h.probabilities(), w / w.sum())
    h.update([0.0, 0.0, 0.0], scale=3.0)  # G = 0.5 G, S = 3 + 0.5 * 1 = 3.5
    assert h.scale == 3.5
    assert np.allclose(h.normalised_gains(), np.array([-0.5, -0.25, 0.0]) / 7.0)


def test_a_floor_leaves_large_differences_to_the_method_s_normalisation():
    plain, floored = Hedge(3), Hedge(3, floor=1.0)
    plain.update([0.0, 5.0, 10.0])
    floored.update([0.0, 5.0, 10.0], scale=2.0)  # spread 10 > floor S = 2
    assert np.array_equal(floored.probabilities(), plain.probabilities())


def test_a_floor_flattens_the_draw_of_near_equal_members():
    """Members whose candidates differ in posterior mean by a thousandth of the
    observations' spread: the method's normalisation gives the best of them e^4 times
    the worst's probability, a floor of one standard deviation nearly equal odds."""
    rewards = [1.0, 1.0005, 1.001]
    plain, floored = Hedge(3), Hedge(3, floor=1.0)
    plain.update(rewards)
    floored.update(rewards, scale=1.0)
    assert plain.probabilities()[2] / plain.probabilities()[0] == pytest.approx(np.exp(4.0))
    assert floored.probabilities()[2] / floored.probabilities()[0] == pytest.approx(
        np.exp(4.0 * 0.001)
    )


def test_a_floor_needs_a_scale_and_survives_the_state_round_trip():
    h = Hedge(3, floor=0.5)
    with pytest.raises(ValueError, match="scale"):
        h.update([0.0, 1.0, 2.0])
    with pytest.raises(ValueError, match="scale"):
        h.update([0.0, 1.0, 2.0], scale=float("nan"))
    h.update([0.0, 1.0, 2.0], scale=4.0)
    h2 = Hedge.from_state(h.state())
    assert (h2.floor, h2.scale, h2.updates) == (0.5, 4.0, 1)
    assert np.array_equal(h2.probabilities(), h.probabilities())
    old = {"n_members": 3, "eta": 4.0, "memory": 0.7, "gains": [0.0, 1.0, 2.0], "updates": 1}
    assert (Hedge.from_state(old).floor, Hedge.from_state(old).scale) == (0.0, None)
