"""Files that survive a crash: written whole or not at all."""

from __future__ import annotations

import os
from pathlib import Path


def fsync_dir(path: Path) -> None:
    """Make a rename or a new file in ``path`` durable."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # pragma: no cover - platforms without directory fds
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def is_temporary(name: str) -> bool:
    """A file `write_atomic` left behind when it was interrupted."""
    return name.startswith(".") and name.endswith(".tmp")


def write_atomic(path: str | Path, write, binary: bool = False) -> None:
    """Writes ``path`` through a temporary file beside it (``write(f)`` fills it), then
    fsync, rename and fsync of the directory: readers see the old content or the new,
    never a part. The temporary name is per process, so processes may share a folder."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb" if binary else "w") as f:
        write(f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    fsync_dir(path.parent)
