"""Provenance: the versions of spanbo, Python, the libraries and the flow solver, the
host, its CPU model and the time, as run.json records them."""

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


def cpu_model() -> str:
    """The CPU's model name (``lscpu``'s "Model name"), or the platform's processor."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def now() -> str:
    """The time in UTC, to the second, ISO 8601."""
    return datetime.now(UTC).isoformat(timespec="seconds")
