"""Provenance: the versions of spanbo, Python, the libraries and the flow solver, the
host and the time, as run.json records them."""

from __future__ import annotations

import importlib.metadata as md
import platform
import socket
from datetime import UTC, datetime

from . import __version__, _solver

LIBRARIES = ("numpy", "scipy", "smt", "matplotlib", "click")


def versions() -> dict[str, str]:
    out = {"spanbo": __version__, "python": platform.python_version()}
    for pkg in LIBRARIES:
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            pass
    out["spanbo._solver"] = _solver.__version__
    return out


def host() -> str:
    return socket.gethostname()


def now() -> str:
    """The time in UTC, to the second, ISO 8601."""
    return datetime.now(UTC).isoformat(timespec="seconds")
