"""The package's import graph is one-way, and imports live at the top of modules.

Every module of ``python/spanbo`` is parsed with ``ast``; every ``import`` and
``from ... import`` in it, at module level or inside a function or class, is an edge
to the package's module it names (``from . import x`` names the module ``x`` when
there is one). The graph must have no cycle.

An import inside a function is allowed only of an optional dependency, one that
``pip install spanbo`` does not install or that most runs never need, loaded where it
is used so that a run without it works and ``import spanbo`` stays light:

- ``dask``, ``distributed``, ``dask_jobqueue``: the Dask executor (``[cluster]``);
- ``skimage``, ``vtk``: the flow picture (``[picture]``) and the tests' VTK reader;
- ``torch``, ``botorch``, ``gpytorch``, ``optuna``, ``skopt``, ``bayes_opt``: the
  benchmark suite's peers (``[bench]``);
- ``matplotlib`` (and its ``mpl_toolkits``): installed, but only figures need it;
  importing it costs more than the rest of a run's imports, and the Python API must
  not load it for a run that draws nothing (tests/test_api.py);
- a module of the package that imports one of these at its top (``dask_quiet``,
  which subclasses Dask's scheduler and worker): it is as optional as they are.

An import of the package itself (``from . import __version__``: Python initialises a
package before any of its modules) is not an edge of the graph. Two function-local
imports of package modules are lazy by design, named here, and still edges of the
graph: the package's own ``__getattr__`` (PEP 562), which loads ``spanbo.api`` on
first use of ``spanbo.maximize`` and the like, so that ``import spanbo`` imports
nothing else; and the command line's ``_commands``, which loads ``spanbo.commands``
(what the commands do) when a command runs, so that ``spanbo --help`` and its
options' checks import neither the optimiser nor the figures (scipy, smt). The
configuration layer imports only light settings modules: importing ``spanbo.config``
or ``spanbo.cli`` loads neither scipy.stats nor scipy.optimize (tested in a fresh
interpreter below). ``spanbo._solver`` is the compiled extension, a leaf."""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import spanbo

PACKAGE = Path(__file__).resolve().parents[1] / "python" / "spanbo"
ROOT = "spanbo"
OPTIONAL = {
    "dask",
    "distributed",
    "dask_jobqueue",
    "skimage",
    "vtk",
    "torch",
    "botorch",
    "gpytorch",
    "optuna",
    "skopt",
    "bayes_opt",
    "matplotlib",
    "mpl_toolkits",
}
# (module, the function, the module it imports): lazy by design, see the docstring
LAZY_EXPORTS = {
    ("spanbo", "__getattr__", "spanbo.api"),
    ("spanbo.cli", "_commands", "spanbo.commands"),
}


def modules(package: Path = PACKAGE) -> dict[str, tuple[Path, bool]]:
    """Dotted name -> (file, is a package's __init__)."""
    out = {}
    for p in sorted(package.rglob("*.py")):
        parts = list(p.relative_to(package.parent).with_suffix("").parts)
        init = parts[-1] == "__init__"
        out[".".join(parts[:-1] if init else parts)] = (p, init)
    return out


def imports(name: str, path: Path, init: bool):
    """(imported name, the enclosing function or None, line) of every import."""
    package = name if init else name.rpartition(".")[0]
    found: list = []

    def visit(node, func):
        for child in ast.iter_child_nodes(node):
            inner = func
            if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda):
                inner = getattr(child, "name", "<lambda>")
            if isinstance(child, ast.Import):
                found.extend((a.name, inner, child.lineno) for a in child.names)
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    base = package.split(".")[: len(package.split(".")) - child.level + 1]
                    mod = ".".join(base + ([child.module] if child.module else []))
                else:
                    mod = child.module
                # ``from mod import x``: the module mod.x where there is one, else mod
                found.extend((f"{mod}.{a.name}", inner, child.lineno) for a in child.names)
            visit(child, inner)

    visit(ast.parse(path.read_text(encoding="utf-8")), None)
    return found


def graph() -> tuple[dict[str, set[str]], list[str]]:
    """The package's import graph (module -> modules it imports) and the
    function-local imports that are not of an optional dependency."""
    mods = modules()
    found = {m: imports(m, path, init) for m, (path, init) in mods.items()}
    optional = OPTIONAL | {
        m
        for m, imp in found.items()
        if any(f is None and t.split(".")[0] in OPTIONAL for t, f, _ in imp)
    }
    edges: dict[str, set[str]] = {m: set() for m in mods}
    bad = []
    for m in mods:
        for target, func, line in found[m]:
            t = target
            while t and t not in mods:  # "spanbo.x.f" -> the module spanbo.x
                t = t.rpartition(".")[0]
            if func is not None:
                top = target.split(".")[0]
                where = f"{m}:{line} in {func}(): import {t or target}"
                lazy = top in optional or t in optional or (m, func, t) in LAZY_EXPORTS
                if not lazy and where not in bad:
                    bad.append(where)
            if not t or t == ROOT or t == m or (m, "__getattr__", t) in LAZY_EXPORTS:
                continue
            edges[m].add(t)
    return edges, bad


def find_cycle(edges: dict[str, set[str]]) -> list[str] | None:
    """One cycle of the graph (its modules, the first repeated at the end), or None."""
    state: dict[str, int] = {}  # 1: on the path, 2: done
    path: list[str] = []

    def dfs(v):
        state[v] = 1
        path.append(v)
        for w in sorted(edges[v]):
            if state.get(w) == 1:
                return path[path.index(w) :] + [w]
            if w not in state:
                c = dfs(w)
                if c:
                    return c
        path.pop()
        state[v] = 2
        return None

    for v in sorted(edges):
        if v not in state:
            c = dfs(v)
            if c:
                return c
    return None


def test_the_walk_sees_every_kind_of_import(tmp_path):
    pkg = tmp_path / "spanbo"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("from .b import g\n")
    (pkg / "a.py").write_text("from .sub import b\nimport os\ndef f():\n    from . import c\n")
    (pkg / "sub" / "b.py").write_text("from ..c import h\ndef g():\n    import dask\n")
    (pkg / "c.py").write_text("class K:\n    def m(self):\n        import spanbo.a\n")
    mods = modules(pkg)
    assert set(mods) == {"spanbo", "spanbo.sub", "spanbo.a", "spanbo.sub.b", "spanbo.c"}
    assert imports("spanbo.a", *mods["spanbo.a"]) == [
        ("spanbo.sub.b", None, 1),
        ("os", None, 2),
        ("spanbo.c", "f", 4),
    ]
    assert imports("spanbo.sub.b", *mods["spanbo.sub.b"]) == [
        ("spanbo.c.h", None, 1),
        ("dask", "g", 3),
    ]
    assert imports("spanbo.sub", *mods["spanbo.sub"]) == [("spanbo.sub.b.g", None, 1)]
    assert imports("spanbo.c", *mods["spanbo.c"]) == [("spanbo.a", "m", 3)]


def test_find_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"a"}}) == ["a", "a"]
    assert find_cycle({"a": {"b", "c"}, "b": {"d"}, "c": {"d"}, "d": set()}) is None


def test_the_package_imports_one_way():
    edges, _ = graph()
    assert len(edges) > 40 and edges["spanbo.cli"]  # the walk found the package
    cycle = find_cycle(edges)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_imports_inside_functions_are_of_optional_dependencies_only():
    _, bad = graph()
    assert not bad, f"{len(bad)} function-local imports:\n" + "\n".join(bad)


def _loaded_by(module: str) -> set[str]:
    """The modules a fresh interpreter holds after ``import module``: the spanbo these
    tests import (the source tree with its built extension, or the installed one)."""
    code = f"import json, sys, {module}; print(json.dumps(sorted(sys.modules)))"
    env = {**os.environ, "PYTHONPATH": str(Path(spanbo.__file__).resolve().parents[1])}
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert p.returncode == 0, p.stderr[-2000:]
    return set(json.loads(p.stdout))


HEAVY = ("scipy.stats", "scipy.optimize", "scipy.ndimage", "smt", "matplotlib", "spanbo.gp")


def test_the_configuration_layer_imports_no_optimiser():
    loaded = _loaded_by("spanbo.config")
    assert "spanbo.config" in loaded and "spanbo.objectives.plate" in loaded
    assert not loaded & set(HEAVY), sorted(loaded & set(HEAVY))


def test_the_command_line_loads_what_its_commands_do_only_when_one_runs():
    loaded = _loaded_by("spanbo.cli")
    assert "spanbo.cli" in loaded and "spanbo.commands" not in loaded
    assert not loaded & {*HEAVY, "scipy", "numpy", "spanbo.config"}
    # and the lazy edge is in the graph, so a cycle through it would be found
    edges, _ = graph()
    assert (
        "spanbo.commands" in edges["spanbo.cli"] and "spanbo.campaign" in edges["spanbo.commands"]
    )
