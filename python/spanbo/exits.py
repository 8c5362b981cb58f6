"""How a spanbo process ends: bad input (:class:`ConfigError`, exit code 2), Ctrl-C
(130) and SIGTERM (143), which a long run turns into ``SystemExit(143)`` so that its
``finally`` blocks and checkpoints run before it goes."""

from __future__ import annotations

import contextlib
import signal

BAD_INPUT = 2  # one line naming what the user typed, before anything runs
SOLVER_STOPPED = 1
WRITE_FAILED = 1  # a full disk mid-run: what was written before is intact
INTERRUPTED = 130  # Ctrl-C: 128 + SIGINT
TERMINATED = 143  # SIGTERM (a batch system's time limit, ``kill``): 128 + SIGTERM


class ConfigError(ValueError):
    """A bad configuration value; ``str()`` is one line naming the key."""


def exit_on_sigterm(signum, frame):
    """A SIGTERM handler: SystemExit(143) in the main thread, so ``finally`` blocks and
    state-saving handlers run before the process goes. Further SIGTERMs are ignored
    until :func:`sigterm_as_exit` puts the handler before back: a pool worker gets one
    from the batch system and one from its stopping driver, and the second must not
    break off the checkpoint the first is saving (SIGKILL still ends the process)."""
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise SystemExit(TERMINATED)


@contextlib.contextmanager
def sigterm_as_exit():
    """SIGTERM (a batch scheduler's time limit, ``kill``) raises SystemExit in the main
    thread, so a long run saves its state before it goes."""
    try:
        old = signal.signal(signal.SIGTERM, exit_on_sigterm)
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def short(value) -> str:
    """``repr`` of a value for a message, at most 60 characters."""
    r = repr(value)
    return r if len(r) <= 60 else r[:57] + "..."


def require(cond: bool, key: str, msg: str) -> None:
    """A :class:`ConfigError` ``key: msg`` unless ``cond``."""
    if not cond:
        raise ConfigError(f"{key}: {msg}")
