"""A campaign of your own objective, durable in a run directory, then its report.

    python examples/own_objective_campaign.py [RUN_DIR]

Running it again on the same RUN_DIR resumes the run (here: finds it complete).
"""

import math
import sys

import spanbo
from spanbo.report import report_run


def lift_to_drag(alpha, camber):
    """A made-up aerofoil model that 'fails to converge' beyond 14 degrees."""
    if alpha > 14:
        raise RuntimeError(f"solver did not converge at alpha = {alpha:.2f}")
    cl = 0.11 * alpha + 4 * camber
    cd = 0.01 + 0.0009 * alpha**2 + 2 * (camber - 0.04) ** 2 + 0.001 * math.sin(alpha)
    return cl / cd


if __name__ == "__main__":
    run_dir = sys.argv[1] if len(sys.argv) > 1 else "runs/own-objective"
    camp = spanbo.Campaign(
        lift_to_drag,
        run_dir,
        bounds={"alpha": (0, 16), "camber": (0, 0.1)},
        n_initial=10,
        n_iter=8,
        config={"plots": {"enabled": False}},  # no figures: a few seconds in all
    )
    res = camp.run()
    print(f"best L/D {res.best_value:.3f} at {res.best_x}; {res.failed} evaluations failed")
    text, _summary = report_run(res.run_dir)  # what `spanbo report RUN_DIR` prints
    print(text)
