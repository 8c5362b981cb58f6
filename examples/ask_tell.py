"""The optimiser driven by hand: ask for a point, evaluate it, tell its value."""

import spanbo


def cost(x, y):  # anything that gives a number: a simulation, an experiment, ...
    return (x - 0.5) ** 2 + 2 * (y - 1.0) ** 2


opt = spanbo.Optimizer({"x": (-2, 2), "y": (-1, 3)}, n_initial=8, seed=0, minimize=True)
for _ in range(20):
    point = opt.ask()  # {"x": ..., "y": ...}
    opt.tell(point, cost(**point))
best_x, best_y = opt.best()
print(f"best evaluated: {best_y:.6f} at x = {best_x['x']:.4f}, y = {best_x['y']:.4f}")
x, mean, sd = opt.predicted_optimum()
print(f"surrogate optimum: {mean:.6f} +/- {sd:.2g} at x = {x['x']:.4f}, y = {x['y']:.4f}")
