"""One driver per run directory: an advisory lock held for the driver's lifetime.

The lock is ``fcntl.flock`` on ``.lock`` in the run directory. The kernel releases it
when the holder exits or dies (SIGKILL included), so a batch job resubmitted after a
crash takes it at once, and a second driver started while the first runs is refused
with the holder's process id before it reads or writes anything else. The lock file
stays empty: the holder's id is the kernel's (``/proc/locks`` on Linux), so it is right
even when the holder died between taking the lock and anything it would have written.
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path

LOCK_NAME = ".lock"


class Locked(Exception):
    """Another process holds the lock; ``pid`` is its process id (None if unknown)."""

    def __init__(self, path: Path, pid: int | None):
        self.path, self.pid = path, pid
        who = f"process {pid}" if pid is not None else "another process"
        super().__init__(f"{path.parent} is in use by {who} (lock {path.name})")


class RunLock:
    """``acquire()`` takes the lock without waiting (raises :class:`Locked`);
    ``release()`` or the end of the process lets it go."""

    def __init__(self, directory: str | Path):
        self.path = Path(directory) / LOCK_NAME
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def acquire(self) -> None:
        if self._fd is not None:
            return
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            pid = _holder(fd)
            os.close(fd)
            raise Locked(self.path, pid) from None
        except BaseException:
            os.close(fd)
            raise
        self._fd = fd

    def release(self) -> None:
        if self._fd is not None:
            fd, self._fd = self._fd, None
            os.close(fd)  # closing the last descriptor releases the flock


def _holder(fd: int) -> int | None:
    """The process id the kernel lists for the flock on ``fd``'s file, if it lists one."""
    st = os.fstat(fd)
    ident = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
    try:
        with open("/proc/locks") as f:
            for line in f:
                parts = line.split()
                if "->" in parts:  # a waiter, not a holder
                    continue
                if len(parts) >= 6 and parts[1] == "FLOCK" and parts[5] == ident:
                    return int(parts[4])
    except (OSError, ValueError):
        pass
    return None
