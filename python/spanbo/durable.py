"""Files that survive a crash: written whole or not at all."""

from __future__ import annotations

import errno
import os
from pathlib import Path

# what a write fails with when the disk, not the input, is at fault
DISK_ERRORS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS, errno.EIO})


def is_disk_error(e: BaseException) -> bool:
    """``e`` is a write the disk refused (full, over quota, read-only, failing)."""
    return isinstance(e, OSError) and e.errno in DISK_ERRORS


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


def named(e: OSError, path: str | Path) -> OSError:
    """``e`` naming ``path`` (``os.write`` and ``os.fsync`` name no file)."""
    if e.filename is not None:
        return e
    return type(e)(e.errno, e.strerror or str(e), str(path))


def writable_dir(path: str | Path) -> None:
    """Creates the directory ``path`` (and its parents) and writes a file in it: an
    OSError naming the path if it cannot be written (a path under a file, a read-only
    file system, no permission, a full disk)."""
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    probe = path / f".probe.{os.getpid()}.tmp"
    try:
        fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        try:
            os.write(fd, b"\n")
        finally:
            os.close(fd)
    except OSError as e:
        raise named(e, path) from None
    finally:
        probe.unlink(missing_ok=True)


def append_durable(path: str | Path, data: bytes) -> None:
    """Appends ``data`` to ``path`` (created if missing) and fsyncs it."""
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        view = memoryview(data)
        while view:  # a short write (a disk filling up) is followed by the rest or an error
            view = view[os.write(fd, view) :]
        os.fsync(fd)
    except OSError as e:
        raise named(e, path) from None
    finally:
        os.close(fd)


def write_atomic(path: str | Path, write, binary: bool = False) -> None:
    """Writes ``path`` through a temporary file beside it (``write(f)`` fills it), then
    fsync, rename and fsync of the directory: readers see the old content or the new,
    never a part. The temporary name is per process, so processes may share a folder;
    a write that fails (a full disk) removes it and leaves ``path`` as it was."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb" if binary else "w") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as e:
        tmp.unlink(missing_ok=True)
        if isinstance(e, OSError):
            raise named(e, path) from None
        raise
    fsync_dir(path.parent)
