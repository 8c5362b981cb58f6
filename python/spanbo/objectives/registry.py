"""The objectives a configuration can name: ``[objective] kind = NAME`` and the
kind's own table ``[objective.NAME]``.

Each kind is registered once, by the module that defines it, as a :class:`Kind`:
its settings (a frozen dataclass whose fields are the table's keys, with their
defaults and a ``validate(key)`` that raises :class:`~spanbo.exits.ConfigError`
naming the key), its constructor, and, where the kind fixes them, its design
variables. config.py reads the table into the settings and asks the kind for the
rest, so a new kind is one :func:`register` call beside its class.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from .base import Objective

Variables = tuple[tuple[str, float, float], ...]


@dataclass(frozen=True)
class Build:
    """What a kind's constructor gets besides its settings: the design variables and
    their bounds, the run directory (None: nothing is written) and one level of
    ``[fidelity] levels`` (None: a single-fidelity campaign)."""

    names: tuple[str, ...]
    bounds: list[list[float]]
    run_dir: Any = None  # a pathlib.Path
    level: str | None = None


@dataclass(frozen=True)
class NoSettings:
    """The table of a kind that has no keys of its own (the analytic problems)."""

    def validate(self, key: str) -> None:
        """Nothing to check."""


def _no_check(settings, variables: Variables, levels: tuple[str, ...], key: str, local: bool):
    """Nothing beyond the settings' own validate."""


@dataclass(frozen=True)
class Kind:
    """One objective kind.

    - ``settings``: the class of its ``[objective.NAME]`` table;
    - ``build(settings, Build) -> Objective``;
    - ``variables(settings)``: the kind's own design variables (name, low, high), the
      default of ``[variables]``; None: the configuration must give them;
    - ``fixed_variables``: the configuration may change their bounds, not their names;
    - ``check(settings, variables, levels, key, local)``: checks that need the design
      variables or the machine (``local``: a local executor), raising ConfigError
      naming the key; ``key`` is where the settings were read (``objective.NAME``, or
      ``objective`` for the flat form).
    """

    name: str
    settings: type
    build: Callable[[Any, Build], Objective]
    variables: Callable[[Any], Variables] | None = None
    fixed_variables: bool = False
    check: Callable[..., None] = _no_check


KINDS: dict[str, Kind] = {}


def register(kind: Kind) -> Kind:
    """Add ``kind`` to the registry (a name registered twice is a programming error)."""
    if kind.name in KINDS:
        raise ValueError(f"objective kind {kind.name!r} is registered twice")
    KINDS[kind.name] = kind
    return kind


def unregister(name: str) -> None:
    """Remove a kind (for tests that register one of their own)."""
    KINDS.pop(name, None)
