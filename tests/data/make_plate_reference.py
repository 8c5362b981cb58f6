"""Writes plate_reference.json: the force histories of two short quick-grid plate runs,
the reference that tests/test_solver.py::test_plate_forces_match_the_reference compares
the solver against. Regenerate only when the discretisation itself changes on purpose:

    python tests/data/make_plate_reference.py

The committed file was written by the solver at commit 898608d (before its kernels were
vectorised and the force-system build restructured)."""

import json
import subprocess
from pathlib import Path

from spanbo.solver import PlateSpec, run_plate

CASES = [dict(A=1.0, k=0.49), dict(A=0.7, k=0.87)]
T_END = 0.5


def main() -> None:
    out = {"t_end": T_END, "resolution": "quick", "cases": []}
    try:
        out["commit"] = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True
        ).stdout.strip()
    except OSError:
        pass
    for c in CASES:
        res, _ = run_plate(PlateSpec(**c, resolution="quick", t_skip=0.1, t_end=T_END), None)
        h = res.history
        out["cases"].append({**c, **{k: [float(v) for v in h[k]] for k in ("t", "cd", "cl", "cs")}})
    path = Path(__file__).with_name("plate_reference.json")
    path.write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
