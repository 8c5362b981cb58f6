"""Maximise a Python function: the negated Branin function, maximum -0.397887."""

import math

import spanbo


def branin(x1, x2):
    b, c, t = 5.1 / (4 * math.pi**2), 5 / math.pi, 1 / (8 * math.pi)
    return -((x2 - b * x1**2 + c * x1 - 6) ** 2 + 10 * (1 - t) * math.cos(x1) + 10)


res = spanbo.maximize(branin, {"x1": (-5, 10), "x2": (0, 15)}, n_initial=10, n_iter=15, seed=0)
print(f"best evaluated: {res.best_value:.6f} at {res.best_x} ({res.evaluations} evaluations)")
print(f"surrogate optimum: {res.predicted_mean:.6f} +/- {res.predicted_sd:.2g}")
