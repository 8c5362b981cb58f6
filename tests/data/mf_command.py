"""A multi-fidelity command objective for tests/test_mf_campaign.py, in plain Python
(no imports beyond the standard library, so it starts in milliseconds):

    python mf_command.py PROBLEM LEVEL X1 [X2] [--low-shift S] [--lowest-shift S]
                         [--low-is-high] [--sleep LOW HIGH] [--log FILE]

prints {"objective": f} with f the value of PROBLEM (forrester-mf: levels low, high;
branin-mf: levels z0, z0.5, z1) at LEVEL, the formulas of spanbo.objectives.analytic.
--low-shift adds S to every level but the top one; --lowest-shift adds S to the
cheapest level only; --low-is-high makes every level
the top one; --sleep waits LOW seconds at the cheapest level and HIGH at the others;
--log appends "start T" and "end T" lines around the evaluation."""

import json
import math
import sys
import time


def forrester(level, x):
    f = (6 * x - 2) ** 2 * math.sin(12 * x - 4)
    return -(0.5 * f + 10 * (x - 0.5) - 5) if level == "low" else -f


def branin(level, x1, x2):
    z = {"z0": 0.0, "z0.5": 0.5, "z1": 1.0}[level]
    b = 5.1 / (4 * math.pi**2) - 0.01 * (1 - z)
    c = 5 / math.pi - 0.1 * (1 - z)
    t = 1 / (8 * math.pi) + 0.005 * (1 - z)
    return -((x2 - b * x1**2 + c * x1 - 6.0) ** 2 + 10.0 * (1 - t) * math.cos(x1) + 10.0)


PROBLEMS = {
    "forrester-mf": (forrester, ("low", "high")),
    "branin-mf": (branin, ("z0", "z0.5", "z1")),
}


def main(argv):
    args, opts = [], {}
    i = 0
    while i < len(argv):
        a = argv[i]
        if a == "--low-shift":
            opts["shift"], i = float(argv[i + 1]), i + 2
        elif a == "--lowest-shift":
            opts["lowest"], i = float(argv[i + 1]), i + 2
        elif a == "--low-is-high":
            opts["same"], i = True, i + 1
        elif a == "--sleep":
            opts["sleep"], i = (float(argv[i + 1]), float(argv[i + 2])), i + 3
        elif a == "--log":
            opts["log"], i = argv[i + 1], i + 2
        else:
            args.append(a)
            i += 1
    problem, level, xs = args[0], args[1], [float(v) for v in args[2:]]
    f, levels = PROBLEMS[problem]
    if level not in levels:
        sys.exit(f"no level {level!r}")
    if opts.get("log"):
        with open(opts["log"], "a") as fh:
            fh.write(f"start {time.time()!r}\n")
    if "sleep" in opts:
        time.sleep(opts["sleep"][0] if level == levels[0] else opts["sleep"][1])
    value = f(levels[-1] if opts.get("same") else level, *xs)
    if level != levels[-1]:
        value += opts.get("shift", 0.0)
    if level == levels[0]:
        value += opts.get("lowest", 0.0)
    if opts.get("log"):
        with open(opts["log"], "a") as fh:
            fh.write(f"end {time.time()!r}\n")
    print(json.dumps({"objective": value, "level": level}))


if __name__ == "__main__":
    main(sys.argv[1:])
