"""Bad input of every kind is answered with one line on stderr and exit code 2, before
anything runs; an existing run directory is left byte for byte as it was."""

import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from spanbo.cli import main

PY = sys.executable
RUN = (
    "seed = 3\n[design]\ninitial = 5\n[optimizer]\niterations = 1\nraw_samples = 64\n"
    "restarts = 1\n[plots]\nenabled = false\n"
)
CMD = "[objective]\nkind = 'command'\n"
ONE_VAR = "\n[variables]\nx = [0.0, 1.0]\n"
FCMD = CMD + "command = 'echo {x} {fidelity}'" + ONE_VAR + "[fidelity]\n"
FID = FCMD + "levels = ['low', 'high']\nprior_costs = [1, 10]\n"
PLATE_MF = "[objective]\nkind = 'plate'\n[fidelity]\nlevels = ['quick', 'standard']\nbudget = 14\n"
FORR_MF = "[objective]\nkind = 'forrester-mf'\n[fidelity]\nlevels = ['low', 'high']\nbudget = 5\n"

MALFORMED = [
    "[optimizer\n",
    b"seed = 1\n# caf\xe9\n",
    b"\xff\xfe[optimizer]\n",
    "seed = -1\n",
    "seed = 1.5\n",
    "seed = 'one'\n",
    "bogus = 1\n",
    "optimizer = 3\n",
    "[[optimizer]]\niterations = 1\n",
    "[optimizer.sub]\nx = 1\n",
    "[optimizer]\n" + "a" * 100_000 + " = 1\n",
    '[optimizer]\n"new\\nline" = 1\n',
    "[optimizer]\niterations = -1\n",
    "[optimizer]\niterations = 1e9\n",
    "[optimizer]\niterations = 100000000\n",
    "[optimizer]\neta = inf\n",
    "[optimizer]\neta = nan\n",
    "[optimizer]\neta = 0\n",
    "[optimizer]\nnoise = inf\n",
    "[optimizer]\nnoise = 1e300\n",
    "[optimizer]\nnoise = -1\n",
    "[optimizer]\nmemory = 2\n",
    "[optimizer]\nhedge_floor = inf\n",
    "[optimizer]\nhedge_floor = nan\n",
    "[optimizer]\ntarget = nan\n",
    "[optimizer]\nraw_samples = 1000\n",
    "[optimizer]\nraw_samples = 1073741824\n",
    "[optimizer]\nstarts = 0\n",
    "[optimizer]\nkernel = 'rbf'\n",
    "[optimizer]\nard = 1\n",
    "[optimizer]\nduplicate_tol = 0.5\n",
    "[optimizer]\nfantasy = 'hope'\n",
    "[optimizer]\nmethod = 'fast'\n",
    "[optimizer]\nwarp = 'box-cox'\n",
    "[optimizer]\nlength_prior = 'tied'\n",
    "[optimizer]\nlength_prior = 1\n",
    "[optimizer]\npriors = 'yes'\n",
    "[optimizer]\nmethod = 1\n",
    "[optimizer]\nmax_wall_s = -1\n",
    "[design]\ninitial = 1\n",
    "[design]\ninitial = 100000\n",
    "[design]\ncriterion = 'random'\n",
    "[executor]\nworkers = 10000\n",
    "[executor]\nworkers = 0\n",
    "[executor]\nthreads = -1\n",
    "[executor]\nkind = 'slurm'\n",
    "[executor]\naddress = 'tcp://127.0.0.1:1'\n",
    "[executor]\nkind = 'dask'\naddress = 'tcp://127.0.0.1:1'\n",
    "[executor]\nkind = 'dask'\naddress = 'nonsense://somewhere'\n",
    "[executor]\njobqueue = 'sge'\n",
    "[plots]\nresolution = 100000\n",
    "[plots]\nresolution = 2\n",
    "[plots]\ncontrast_grids = [1]\n",
    "[plots]\ncontrast_grids = [100000]\n",
    "[plots]\nsnapshots = [-1]\n",
    "[plots]\nsnapshots = 3\n",
    "[plots]\nenabled = 'yes'\n",
    "[plots]\nflow_picture = true\n",
    "[plots]\nflow_picture = 'yes'\n",
    "[variables]\nx1 = [1.0, -1.0]\nx2 = [-1.0, 1.0]\n",
    "[variables]\nx1 = [0.0, 0.0]\nx2 = [-1.0, 1.0]\n",
    "[variables]\nx1 = [-1e308, 1e308]\nx2 = [-1.0, 1.0]\n",
    "[variables]\nx1 = [-inf, 1.0]\nx2 = [-1.0, 1.0]\n",
    "[variables]\nx1 = [nan, 1.0]\nx2 = [-1.0, 1.0]\n",
    "[variables]\nx1 = ['a', 1.0]\nx2 = [-1.0, 1.0]\n",
    "[variables]\nx1 = [0.0]\nx2 = [-1.0, 1.0]\n",
    "[variables]\nx1 = 3\nx2 = [-1.0, 1.0]\n",
    "[variables]\ny = [0.0, 1.0]\n",
    "variables = []\n",
    CMD + "command = 'echo {id}'\n[variables]\nid = [0.0, 1.0]\n",
    CMD + "command = 'echo {objective}'\n[variables]\nobjective = [0.0, 1.0]\n",
    CMD + "command = 'echo {status}'\n[variables]\nstatus = [0.0, 1.0]\n",
    CMD + "command = 'echo {p_x}'\n[variables]\np_x = [0.0, 1.0]\n",
    CMD + "command = 'echo {x'" + ONE_VAR,
    CMD + "command = 'echo }'" + ONE_VAR,
    CMD + "command = 'echo {y}'" + ONE_VAR,
    CMD + "command = 'echo {x:.3f}'" + ONE_VAR,
    CMD + "command = 'echo {}'" + ONE_VAR,
    CMD + "command = ''" + ONE_VAR,
    CMD + "command = '   '" + ONE_VAR,
    CMD + "command = '/nonexistent/program {x}'" + ONE_VAR,
    CMD + "command = 'no-such-program-anywhere {x}'" + ONE_VAR,
    CMD + "command = 'echo \"unbalanced {x}'" + ONE_VAR,
    CMD + "command = 'echo {x}'\nworkdir = '/nonexistent/dir'" + ONE_VAR,
    CMD + "command = 'echo {x} " + "y" * 200_000 + "'" + ONE_VAR,
    CMD + "command = 'echo {x}'\ntimeout = inf" + ONE_VAR,
    CMD + "command = 'echo {x}'\ntimeout = -1" + ONE_VAR,
    CMD + "command = 'echo {x}'\nsense = 'up'" + ONE_VAR,
    CMD + "command = 'echo {x}'\nshell = 'true'" + ONE_VAR,
    CMD + "command = 'echo {x}'\nkey = 3" + ONE_VAR,
    "[objective]\nkind = 'python'" + ONE_VAR,
    "[objective]\nkind = 'python'\nfunction = 'mymodule:f'" + ONE_VAR,
    "[objective]\nkind = 3\n",
    "[objective]\nkind = 'rosenbrock'\n",
    "[objective]\nkind = 'plate'\naoa = 60.0\n",
    "[objective]\nkind = 'plate'\nre = 10000.0\n",
    "[objective]\nkind = 'plate'\nre = inf\n",
    "[objective]\nkind = 'plate'\nre = 0.0\n",
    "[objective]\nkind = 'plate'\nresolution = 'ultra'\n",
    "[objective]\nkind = 'plate'\nperiods = -1\n",
    "[objective]\nkind = 'plate'\n[variables]\nA = [-1.0, 1.0]\nk = [0.0, 1.0]\n",
    "[objective]\nkind = 'plate'\n[variables]\nA = [0.0, 5.0]\nk = [0.0, 1.0]\n",
    "[objective]\nkind = 'plate'\n[variables]\nA = [0.0, 1.0]\nk = [0.0, 50.0]\n",
    # [fidelity]
    CMD + "command = 'echo {x} {fidelity}'" + ONE_VAR,
    CMD + "command = 'echo {x}'" + ONE_VAR + "[fidelity]\nlevels = ['a', 'b']\nbudget = 5\n"
    "prior_costs = [1, 10]\n",
    CMD + "command = 'echo {fidelity}'\n[variables]\nfidelity = [0.0, 1.0]\n",
    FCMD + "levels = ['low', 'high']\nbudget = 5\n",
    FID,
    FID + "budget = 0\n",
    FID + "budget = inf\n",
    FID + "budget = 1\n",
    FID + "budget = 5\ncost = 'guess'\n",
    FID + "budget = 5\nstop_tolerance = -1\n",
    FID + "budget = 5\nstop_tolerance = nan\n",
    FID + "budget = 5\nstop_min_top_per_dim = -1\n",
    FID + "budget = 5\nstop_min_top_per_dim = inf\n",
    FID + "budget = 5\ninitial = [3, 5]\n",
    FID + "budget = 5\ninitial = [0, 0]\n",
    FID + "budget = 5\ninitial = [5, 1]\n",
    FID + "budget = 5\ninitial = [4]\n",
    FID + "budget = 5\nspeed = 3\n",
    FCMD + "levels = ['low', 'high']\nbudget = 5\nprior_costs = [1]\n",
    FCMD + "levels = ['low', 'high']\nbudget = 5\nprior_costs = [-1, 1]\n",
    FCMD + "levels = ['low']\nbudget = 5\nprior_costs = [1]\n",
    FCMD + "levels = ['low', 'low']\nbudget = 5\nprior_costs = [1, 1]\n",
    FCMD + "levels = 'low'\nbudget = 5\nprior_costs = [1, 1]\n",
    FCMD + "levels = ['x;rm', 'y']\nbudget = 5\nprior_costs = [1, 1]\n",
    PLATE_MF.replace("'standard'", "'ultra'"),
    PLATE_MF.replace("['quick', 'standard']", "['standard', 'quick']"),
    PLATE_MF.replace("kind = 'plate'\n", "kind = 'plate'\nresolution = 'quick'\n"),
    "[design]\ninitial = 5\n" + PLATE_MF,
    PLATE_MF.replace("budget = 14", "budget = 1"),
    FORR_MF.replace("forrester-mf", "cosine"),
    FORR_MF.replace("'high'", "'mid'"),
    FORR_MF + "[optimizer]\nfantasy = 'liar'\n",
    FORR_MF + "[optimizer]\nwarp = 'yeo-johnson'\n",
    FORR_MF + "[optimizer]\niterations = 3\n",
]


def cli(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def files(d: Path) -> dict:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    base = tmp_path_factory.mktemp("existing")
    (base / "c.toml").write_text(RUN)
    r = cli("optimize", base / "c.toml", "--out", base / "run", "--quiet")
    assert r.exit_code == 0, r.output
    return base / "run"


def one_line_exit_2(r) -> str:
    assert r.exit_code == 2, (r.exit_code, r.stderr[-300:], r.exception)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr[:500]
    assert "Traceback" not in r.stderr and len(lines[0]) < 800
    return lines[0]


@pytest.mark.parametrize("text", MALFORMED, ids=range(len(MALFORMED)))
def test_a_malformed_config_is_refused_in_one_line_and_the_run_is_untouched(
    run_dir, tmp_path, text
):
    cfg = tmp_path / "bad.toml"
    if isinstance(text, bytes):
        cfg.write_bytes(text)
    else:
        cfg.write_text(text, encoding="utf-8")
    before = files(run_dir)
    line = one_line_exit_2(cli("optimize", cfg, "--out", run_dir, "--quiet"))
    assert "another configuration" not in line  # refused for what it is
    assert files(run_dir) == before
    one_line_exit_2(cli("optimize", cfg, "--out", tmp_path / "new", "--quiet"))
    assert not (tmp_path / "new").exists()


def test_at_least_fifty_kinds():
    assert len(MALFORMED) >= 50 and len(set(MALFORMED)) == len(MALFORMED)


def test_a_dask_config_without_the_cluster_extra_says_what_to_install(
    run_dir, tmp_path, monkeypatch
):
    for mod in ("dask", "dask.distributed", "distributed"):
        monkeypatch.setitem(sys.modules, mod, None)  # import fails as when not installed
    cfg = tmp_path / "dask.toml"
    cfg.write_text(RUN + "[executor]\nkind = 'dask'\nworkers = 2\n")
    before = files(run_dir)
    line = one_line_exit_2(cli("optimize", cfg, "--out", run_dir, "--quiet"))
    assert line.startswith("error: executor.kind:") and "pip install 'spanbo[cluster]'" in line
    assert files(run_dir) == before


def test_an_initial_design_that_wholly_fails_is_one_line_with_the_first_reason(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text(
        CMD + f"command = '''{PY} -S -c \"import sys; sys.exit('no licence for {{x}}')\"'''\n"
        "[variables]\nx = [0.0, 1.0]\n[design]\ninitial = 3\n[plots]\nenabled = false\n"
    )
    line = one_line_exit_2(cli("optimize", cfg, "--out", tmp_path / "run", "--quiet"))
    assert "all 3 evaluations of the initial design failed" in line
    assert "exit code 1" in line and "no licence for" in line
    assert len((tmp_path / "run" / "history.csv").read_text().splitlines()) == 4


@pytest.mark.parametrize(
    "command",
    [
        ["optimize", "c.toml", "--quiet"],
        ["test-function", "cosine", "--quiet"],
        ["evaluate", "--A", "1", "--k", "0.49", "--snapshot", "--quiet"],
        ["validate", "plate-re100"],
    ],
    ids=lambda c: c[0],
)
def test_an_unwritable_out_is_one_line_naming_it_before_anything_runs(tmp_path, command):
    # root writes through permission bits; a path under a regular file fails for anyone
    (tmp_path / "c.toml").write_text(RUN)
    (tmp_path / "file").write_text("kept")
    out = tmp_path / "file" / "r"
    args = [tmp_path / a if a == "c.toml" else a for a in command]
    line = one_line_exit_2(cli(*args, "--out", out))
    assert line == f"error: --out: cannot write to {out} (Not a directory)", line
    assert (tmp_path / "file").read_text() == "kept"


def test_evaluate_snapshot_without_out_is_refused_at_once():
    t0 = time.time()
    line = one_line_exit_2(cli("evaluate", "--A", "1", "--k", "0.49", "--snapshot"))
    assert time.time() - t0 < 1.0
    assert line.startswith("error: --snapshot:") and "--out" in line


@pytest.mark.parametrize(
    "args, flag",
    [
        (["--A", "5", "--k", "0.5"], "--A"),
        (["--A", "-1", "--k", "0.5"], "--A"),
        (["--A", "1", "--k", "5"], "--k"),
        (["--A", "1", "--k", "0.5", "--aoa", "60"], "--aoa"),
        (["--A", "1", "--k", "0.5", "--re", "1e4"], "--re"),
        (["--A", "1", "--k", "0.5", "--t-end", "0.5"], "--t-end"),
    ],
)
def test_evaluate_names_the_flag_the_user_typed(args, flag):
    t0 = time.time()
    line = one_line_exit_2(cli("evaluate", *args))
    assert line.startswith(f"error: {flag}:"), line
    assert "design_" not in line and time.time() - t0 < 2.0


PLATE = "[objective]\nkind = 'plate'\n"


@pytest.mark.parametrize(
    "text, key",
    [
        ("[optimizer\n", "malformed TOML"),
        ("[optimizer]\nitertions = 3\n", "optimizer.itertions"),
        ("[optimizer]\niterations = 'x'\n", "optimizer.iterations"),
        ("[optimizer]\niterations = -2\n", "optimizer.iterations"),
        ("[optimizer]\nmax_evaluations = -1\n", "optimizer.max_evaluations"),
        ("[variables]\nx1 = [1.0, -1.0]\nx2 = [-1.0, 1.0]\n", "variables.x1"),
        ("[variables]\nx1 = [0.0, 0.0]\nx2 = [-1.0, 1.0]\n", "variables.x1"),
        ("[objective]\nkind = 'nope'\n", "objective.kind"),
        # a plate case beyond the solver's limits, named by its key with the solver's rule
        (PLATE + "aoa = 60.0\n", "objective.aoa"),
        (PLATE + "re = 10000.0\n", "objective.re"),
        (PLATE + "\n[variables]\nA = [0.0, 5.0]\nk = [0.0, 1.0]\n", "variables.A"),
        (PLATE + "\n[variables]\nA = [-1.0, 1.0]\nk = [0.0, 1.0]\n", "variables.A"),
        (PLATE + "\n[variables]\nA = [0.0, 1.0]\nk = [0.0, 50.0]\n", "variables.k"),
        (PLATE + "periods = -1\n", "objective.periods"),
    ],
)
def test_the_line_names_the_key_and_a_directory_is_kept(tmp_path, text, key):
    from spanbo.defaults import rule

    cfg = tmp_path / "c.toml"
    cfg.write_text(text)
    out = tmp_path / "run"
    out.mkdir()
    (out / "keep.txt").write_text("precious")
    t0 = time.time()
    line = one_line_exit_2(cli("optimize", cfg, "--out", out, "--quiet"))
    plate = text.startswith(PLATE)
    assert line.startswith(f"error: {key}: ") if plate else key in line, line
    if plate:
        assert rule(key.split(".")[1]) in line  # the solver's own limit, via the binding
        assert time.time() - t0 < 2.0  # refused before any simulation is set up
    assert files(out) == {"keep.txt": b"precious"}
    one_line_exit_2(cli("optimize", cfg, "--out", tmp_path / "new", "--quiet"))
    assert not (tmp_path / "new").exists()
