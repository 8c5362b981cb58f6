import os
import sys
import time

import numpy as np
import pytest

from spanbo.objectives import Branin, Command, Cosine, Hartmann3, Hartmann6


@pytest.mark.parametrize(
    "cls,xopt",
    [
        (Cosine, [0.0, 0.0]),
        (Branin, [np.pi, 2.275]),
        (Hartmann3, [0.114614, 0.555649, 0.852547]),
        (Hartmann6, [0.20169, 0.150011, 0.476874, 0.275332, 0.311652, 0.6573]),
    ],
)
def test_known_maxima(cls, xopt):
    f = cls()
    v = f(dict(zip(f.names, xopt, strict=True)))
    assert v.status == "ok"
    assert v.value == pytest.approx(cls.optimum, abs=1e-4)
    rng = np.random.default_rng(0)
    b = np.array(cls.default_bounds)
    xs = b[:, 0] + rng.uniform(size=(2000, len(b))) * (b[:, 1] - b[:, 0])
    assert np.all(cls.f(xs) <= cls.optimum + 1e-9)


@pytest.mark.parametrize(
    "cls,xopt",
    [
        (Cosine, [0.01, -0.01]),
        (Branin, [np.pi, 2.275]),
        (Hartmann3, [0.114614, 0.555649, 0.852547]),
        (Hartmann6, [0.20169, 0.150011, 0.476874, 0.275332, 0.311652, 0.6573]),
    ],
)
def test_stated_maxima_are_attained_to_float_precision(cls, xopt):
    # regrets are measured against `optimum`: a local maximiser started at the published
    # point must reach it to round-off, neither short of it nor above it
    from scipy.optimize import minimize

    r = minimize(
        lambda x: -cls.f(x)[0],
        np.array(xopt),
        method="L-BFGS-B",
        bounds=cls.default_bounds,
        options={"ftol": 1e-16, "gtol": 1e-12},
    )
    assert -r.fun == pytest.approx(cls.optimum, abs=1e-12)


def test_cosine_formula():
    assert Cosine.f(np.array([0.2, 0.4]))[0] == pytest.approx(
        0.1 * (np.cos(np.pi) + np.cos(2 * np.pi)) - 0.2
    )


PY = sys.executable


def test_command_reads_a_number_and_json():
    c = Command(
        f"{PY} -c \"print('hello'); print({{A}} * 2 + {{k}})\"", ("A", "k"), [(0, 1), (0, 1)]
    )
    ev = c({"A": 0.25, "k": 0.125})
    assert ev.status == "ok" and ev.value == pytest.approx(0.625)
    c = Command(
        PY + " -c \"import json; print(json.dumps({{'pf': {A}, 'cd': 0.5}}))\"",
        ("A",),
        [(0, 1)],
        key="pf",
        sense="min",
    )
    ev = c({"A": 0.3})
    assert ev.value == pytest.approx(-0.3) and ev.info == {"cd": 0.5}


def test_command_failures_are_recorded_not_raised():
    c = Command(
        PY + " -c \"import sys; sys.stderr.write('solver diverged\\n'); sys.exit(3)\"",
        ("A",),
        [(0, 1)],
    )
    ev = c({"A": 0.5})
    assert ev.status == "failed" and "exit code 3" in ev.error and "solver diverged" in ev.error
    ev = Command(PY + " -c \"print('not a number')\"", ("A",), [(0, 1)])({"A": 0.5})
    assert ev.status == "failed" and "cannot read" in ev.error
    ev = Command(PY + ' -c "import time; time.sleep(5)"', ("A",), [(0, 1)], timeout=0.5)({"A": 0.5})
    assert ev.status == "failed" and "timeout" in ev.error
    ev = Command("/nonexistent/program {A}", ("A",), [(0, 1)])({"A": 0.5})
    assert ev.status == "failed" and "cannot run" in ev.error


@pytest.mark.skipif(os.name != "posix", reason="process groups")
def test_a_timed_out_command_takes_its_children_with_it(tmp_path):
    """A shell command that started a background process: on timeout the whole process
    group stops, not only the shell."""
    pidfile = tmp_path / "pid"
    c = Command(f"sleep 60 & echo $! > {pidfile}; wait", ("A",), [(0, 1)], timeout=1.0, shell=True)
    t0 = time.time()
    ev = c({"A": 0.5})
    assert ev.status == "failed" and "timeout" in ev.error
    assert time.time() - t0 < 20
    pid = int(pidfile.read_text())
    deadline = time.time() + 10
    while time.time() < deadline and _running(pid):
        time.sleep(0.05)
    assert not _running(pid)


def _running(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie has stopped: only its exit status is left
        return open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return True


def _alive_below(marker):
    """Processes still running whose command line holds ``marker``."""
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                cmd = open(f"/proc/{d}/cmdline", "rb").read()
                state = open(f"/proc/{d}/stat").read().rsplit(")", 1)[1].split()[0]
            except OSError:
                continue
            if marker.encode() in cmd and state not in ("Z", "X"):
                out.append(int(d))
    return out


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc, subreaper")
def test_a_setsid_child_holding_stdout_does_not_stretch_a_timeout(tmp_path):
    """The command's main process outlives the timeout while a `setsid` child holds
    its stdout: the evaluation is a timeout within a second of it, and nothing the
    command started survives it."""
    marker = f"98.{os.getpid()}1"
    c = Command(
        f"setsid sleep {marker} & echo 0.5; sleep 30", ("A",), [(0, 1)], timeout=2.0, shell=True
    )
    t0 = time.time()
    ev = c({"A": 0.5})
    took = time.time() - t0
    assert ev.status == "failed" and "timeout after 2 s" in ev.error
    assert took < 3.0, took
    assert _alive_below(marker) == []


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc, subreaper")
def test_a_daemon_is_killed_when_its_evaluation_ends(tmp_path):
    """The command prints its result and exits, leaving daemons (setsid, and a double
    fork that re-parents its child) holding stdout: the result counts at once, and the
    daemons are gone when the evaluation ends."""
    marker = f"97.{os.getpid()}2"
    c = Command(
        f"setsid sleep {marker} & (sh -c 'sleep {marker} &' &); echo 0.5",
        ("A",),
        [(0, 1)],
        timeout=10.0,
        shell=True,
    )
    t0 = time.time()
    ev = c({"A": 0.5})
    assert ev.status == "ok" and ev.value == 0.5
    assert time.time() - t0 < 2.0
    assert _alive_below(marker) == []


def test_a_timeout_costs_no_more_than_a_second():
    c = Command(PY + ' -c "import time; time.sleep(30)"', ("A",), [(0, 1)], timeout=1.0)
    t0 = time.time()
    ev = c({"A": 0.5})
    assert ev.status == "failed" and "timeout" in ev.error
    assert time.time() - t0 < 2.0


def test_a_boolean_objective_is_refused():
    c = Command("echo '{{\"objective\": true}}'", ("A",), [(0, 1)], shell=True)
    ev = c({"A": 0.5})
    assert ev.status == "failed" and "not a number" in ev.error
