"""Runs one external objective command so that it cannot outlive its evaluation.

    python supervise.py PARENT_PID PROGRAM [ARGS...]

The command runs in a process group of its own (so a shell's or an MPI launcher's
children are in it too). SIGTERM to this supervisor stops the whole group (SIGTERM,
then SIGKILL after a grace period), and on Linux the kernel sends that SIGTERM when the
process that started the supervisor dies, even by SIGKILL: a Dask worker or a pool
worker that is killed takes its evaluation's processes with it. The exit status is the
command's (128 + N for a command ended by signal N).

No library does this (psutil can kill a tree, not follow a parent's death), and the
supervisor must start fast and import nothing of spanbo: it is run by path.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

GRACE_S = 10.0


def _stop_group(pgid: int) -> None:
    try:
        os.killpg(pgid, signal.SIGTERM)
    except ProcessLookupError:
        return
    deadline = time.monotonic() + GRACE_S
    while time.monotonic() < deadline:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.05)
    try:
        os.killpg(pgid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def die_with_parent(parent: int) -> bool:
    """On Linux, have the kernel send this process SIGTERM when its parent dies (even
    by SIGKILL). False when the parent ``parent`` has already gone."""
    if sys.platform.startswith("linux"):
        import ctypes

        pr_set_pdeathsig = 1
        ctypes.CDLL(None).prctl(pr_set_pdeathsig, int(signal.SIGTERM))
    return os.getppid() == parent  # else the parent died before prctl took effect


def main(argv: list[str]) -> int:
    parent, cmd = int(argv[0]), argv[1:]
    if not die_with_parent(parent):
        return 143
    state: dict = {"child": None, "signal": 0}

    def stop(signum, frame):
        state["signal"] = signum
        if state["child"] is not None:
            _stop_group(state["child"].pid)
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
        _stop_group(child.pid)
        return 128 + state["signal"]
    rc = child.wait()
    # the command is done; anything it left running in its group goes with it
    _stop_group(child.pid)
    return rc if rc >= 0 else 128 - rc


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
