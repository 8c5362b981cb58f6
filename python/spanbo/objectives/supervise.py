"""Runs one external objective command so that nothing it starts outlives its evaluation.

    python supervise.py PARENT_PID PROGRAM [ARGS...]

The command runs in a process group of its own, under this supervisor, which on Linux
is a child subreaper (``prctl(PR_SET_CHILD_SUBREAPER)``): a process the command starts
and abandons, a ``setsid`` daemon included, is re-parented to the supervisor instead
of to init, so it stays among the supervisor's descendants. The evaluation ends when
the command's main process exits (its output is read then, whatever its children do
with their copies of stdout) or when the supervisor gets SIGTERM (a timeout, the
campaign stopped); either way every descendant still running gets SIGTERM, then
SIGKILL after ``GRACE_S``, and the supervisor exits only when all are gone. On Linux
the kernel sends that SIGTERM when the process that started the supervisor dies, even
by SIGKILL: a Dask worker or a pool worker that is killed takes its evaluation's
processes with it. The exit status is the command's (128 + N for a command ended by
signal N).

No library does this (psutil can kill a tree, not adopt orphans or follow a parent's
death), and the supervisor must start fast and import nothing of spanbo: it is run by
path.
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import time

GRACE_S = 0.5  # between SIGTERM and SIGKILL for what is left when an evaluation ends
_PR_SET_PDEATHSIG = 1
_PR_SET_CHILD_SUBREAPER = 36


def _prctl(option: int, value: int) -> bool:
    if not sys.platform.startswith("linux"):
        return False
    return ctypes.CDLL(None, use_errno=True).prctl(option, value, 0, 0, 0) == 0


def die_with_parent(parent: int) -> bool:
    """On Linux, have the kernel send this process SIGTERM when its parent dies (even
    by SIGKILL). False when the parent ``parent`` has already gone."""
    _prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM))
    return os.getppid() == parent  # else the parent died before prctl took effect


def _descendants(root: int) -> list[int]:
    """Processes below ``root`` that still run (zombies left out), from /proc."""
    children: dict[int, list[int]] = {}
    running: set[int] = set()
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat", "rb") as f:
                rest = f.read().rsplit(b")", 1)[1].split()
        except (OSError, IndexError):
            continue
        pid, ppid = int(d), int(rest[1])
        children.setdefault(ppid, []).append(pid)
        if rest[0] not in (b"Z", b"X"):
            running.add(pid)
    out, todo = [], list(children.get(root, []))
    while todo:
        p = todo.pop()
        out.append(p)
        todo.extend(children.get(p, []))
    return [p for p in out if p in running]


def _reap() -> None:
    """Collect the exit status of every finished child (adopted orphans included)."""
    while True:
        try:
            pid, _ = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return


def _signal(pids, sig) -> None:
    for p in pids:
        try:
            os.kill(p, sig)
        except (ProcessLookupError, PermissionError):
            pass


def stop_all(pgid: int | None, grace: float = GRACE_S) -> None:
    """Stop everything this supervisor started: SIGTERM to the command's group and to
    every descendant, SIGKILL to what is left after ``grace`` seconds; returns once
    none runs."""
    me = os.getpid()
    linux = os.path.isdir("/proc/self")

    def left() -> list[int]:
        _reap()
        return _descendants(me) if linux else []

    def group(sig) -> bool:
        if pgid is None:
            return False
        try:
            os.killpg(pgid, sig)
            return True
        except (ProcessLookupError, PermissionError):
            return False

    group(signal.SIGTERM)
    _signal(left(), signal.SIGTERM)
    deadline = time.monotonic() + grace
    while time.monotonic() < deadline:
        if not left() and not (not linux and group(0)):
            return
        time.sleep(0.01)
    while True:  # SIGKILL until nothing is left (a process may still be forking)
        group(signal.SIGKILL)
        pids = left()
        if not pids:
            return
        _signal(pids, signal.SIGKILL)
        time.sleep(0.01)


def main(argv: list[str]) -> int:
    parent, cmd = int(argv[0]), argv[1:]
    if not die_with_parent(parent):
        return 143
    _prctl(_PR_SET_CHILD_SUBREAPER, 1)
    state: dict = {"child": None, "signal": 0}

    def stop(signum, frame):
        state["signal"] = signum
        if state["child"] is not None:
            stop_all(state["child"].pid)
            os._exit(128 + signum)

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    try:
        child = subprocess.Popen(cmd, start_new_session=True)
    except OSError as e:
        print(f"cannot run {cmd[0]!r}: {e}", file=sys.stderr)
        return 127
    state["child"] = child
    if state["signal"]:  # stopped while the command was starting
        stop_all(child.pid)
        return 128 + state["signal"]
    rc = child.wait()
    # the command is done; anything it left running goes with it
    stop_all(child.pid)
    return rc if rc >= 0 else 128 - rc


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
