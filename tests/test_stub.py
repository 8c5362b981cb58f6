"""The type stub of the solver's binding names what the module holds, no more, no less."""

import ast
from pathlib import Path

import spanbo
from spanbo import _solver

STUB = Path(spanbo.__file__).with_name("_solver.pyi")


def _names(body) -> dict[str, ast.AST]:
    out = {}
    for node in body:
        if isinstance(node, ast.FunctionDef | ast.ClassDef):
            out[node.name] = node
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            out[node.target.id] = node
    return out


def _public(names) -> set[str]:
    return {n for n in names if not n.startswith("_") or n in ("__version__", "__init__")}


def test_the_stub_names_every_public_attribute_of_the_module_and_nothing_else():
    stub = _names(ast.parse(STUB.read_text()).body)
    assert _public(stub) == _public(dir(_solver)) | {"__version__"}
    assert set(_solver.__all__) <= set(stub)


def test_the_stub_names_every_public_member_of_each_class():
    stub = _names(ast.parse(STUB.read_text()).body)
    for name, node in stub.items():
        if not isinstance(node, ast.ClassDef):
            continue
        cls = getattr(_solver, name)
        members = _public(_names(node.body)) - {"__init__"}
        assert members == _public(vars(cls)) - {"__init__"}, name


def test_the_package_says_it_is_typed():
    assert STUB.with_name("py.typed").exists()
