"""One case specification, owned by the solver: the binding's `case_spec()` is where
the Python side's plate defaults and limits come from."""

import ast
from dataclasses import fields
from pathlib import Path

import pytest

from spanbo import _solver, cli, defaults
from spanbo.config import ObjectiveConfig, default_variables, from_dict
from spanbo.objectives import PlateSettings
from spanbo.objectives.plate import Plate
from spanbo.solver import PlateSpec, check_spec

SPEC = _solver.case_spec()


def test_the_spec_holds_every_case_parameter_with_its_limits():
    for name in (
        "A",
        "k",
        "aoa",
        "re",
        "design_a_max",
        "design_k_max",
        "h",
        "t_skip",
        "periods",
        "window",
        "t_end",
    ):
        lim = SPEC[name]
        assert set(lim) == {"default", "min", "max", "min_open", "integer", "unit", "doc", "rule"}
        assert lim["min"] <= lim["max"] and lim["doc"]
        if lim["default"] is not None:
            assert lim["min"] <= lim["default"] <= lim["max"]
    assert SPEC["aoa"]["default"] == 25.0 and SPEC["re"]["default"] == 300.0  # the study's
    assert SPEC["aoa"]["rule"] == "must be in [0, 45] degrees"
    assert SPEC["re"]["rule"] == "must be in (0, 5000]"
    assert SPEC["resolution"]["choices"] == {"quick": 0.08, "standard": 0.04, "fine": 0.02}


def test_platespec_defaults_are_the_solvers():
    names = {f.name for f in fields(PlateSpec)} - {"A", "k"}
    spec = PlateSpec(A=0.0, k=0.0)
    for n in names - {"resolution"}:
        assert getattr(spec, n) == SPEC[n]["default"], n
    assert spec.resolution == SPEC["resolution"]["default"]
    assert set(spec.case()) == {f.name for f in fields(PlateSpec)}


def test_config_cli_and_objective_defaults_are_the_solvers():
    o = PlateSettings()
    assert (o.aoa, o.re, o.periods) == tuple(SPEC[n]["default"] for n in ("aoa", "re", "periods"))
    assert o.resolution == SPEC["resolution"]["default"]
    box = (
        (SPEC["A"]["min"], SPEC["design_a_max"]["default"]),
        (SPEC["k"]["min"], SPEC["design_k_max"]["default"]),
    )
    assert Plate.default_bounds == box
    assert default_variables(ObjectiveConfig(kind="plate")) == (("A", *box[0]), ("k", *box[1]))
    opts = {p.name: p.default for p in cli.evaluate.params}
    assert (opts["aoa"], opts["re"], opts["t_skip"]) == (
        SPEC["aoa"]["default"],
        SPEC["re"]["default"],
        SPEC["t_skip"]["default"],
    )
    # the plate objective passes only what it was given; the rest is the solver's
    assert Plate().spec({"A": 0.5, "k": 0.5}) == PlateSpec(A=0.5, k=0.5)


@pytest.mark.parametrize(
    "name, inside, outside",
    [("aoa", 45.0, 45.5), ("re", 5000.0, 0.0), ("t_skip", 0.0, -1.0), ("window", 1.0, 0.0)],
)
def test_python_and_the_solver_agree_on_each_limit(name, inside, outside):
    assert defaults.within(name, inside) and not defaults.within(name, outside)
    check_spec(PlateSpec(A=0.5, k=0.5, **{name: inside}))
    with pytest.raises(ValueError, match=f"{name} = "):
        check_spec(PlateSpec(A=0.5, k=0.5, **{name: outside}))


def test_a_config_at_the_limits_loads():
    cfg = from_dict(
        {
            "objective": {"kind": "plate", "aoa": 45.0, "re": 5000.0},
            "variables": {"A": [0.0, 4.0], "k": [0.0, 4.0]},
        }
    )
    assert cfg.objective.settings.aoa == 45.0


CASE_NAMES = {
    "aoa",
    "re",
    "t_skip",
    "periods",
    "window",
    "resolution",
    "design_a_max",
    "design_k_max",
    "h",
    "t_end",
}


def _constant(node) -> bool:
    return isinstance(node, ast.Constant) and node.value is not None


def test_no_python_module_writes_a_plate_default_down():
    """No assignment, parameter default or option default of a plate case parameter in
    the modules that handle the case is a literal: they are read from the solver."""
    pkg = Path(defaults.__file__).parent
    found = []
    for path in [
        pkg / "config.py",
        pkg / "defaults.py",
        pkg / "solver.py",
        pkg / "cli.py",
        pkg / "commands.py",
        pkg / "objectives" / "plate.py",
    ]:
        tree = ast.parse(path.read_text())
        plots = [
            n for n in ast.walk(tree) if isinstance(n, ast.ClassDef) and n.name == "PlotsConfig"
        ]
        skip = {id(n) for c in plots for n in ast.walk(c)}  # plots.resolution is a figure's
        for node in ast.walk(tree):
            if id(node) in skip:
                continue
            if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
                if node.target.id in CASE_NAMES and _constant(node.value):
                    found.append((path.name, node.lineno))
            if isinstance(node, ast.FunctionDef):
                args = node.args.args[len(node.args.args) - len(node.args.defaults) :]
                for arg, d in zip(args, node.args.defaults, strict=True):
                    if arg.arg in CASE_NAMES and _constant(d):
                        found.append((path.name, node.lineno))
            if isinstance(node, ast.Call) and any(
                isinstance(a, ast.Constant) and a.value in ("--aoa", "--re", "--t-skip")
                for a in node.args
            ):
                for kw in node.keywords:
                    if kw.arg == "default" and _constant(kw.value):
                        found.append((path.name, node.lineno))
    assert found == []
    assert "aoa" not in defaults.DEFAULT_TOML and "re =" not in defaults.DEFAULT_TOML
