"""Files that belong together, written as one unit, and untrusted files read within bounds.

A record's JSON and its per-agent (and predictions) file go through `publish`: every file is
written to a temporary name first, then all are renamed under a lock of their folder, the
last one (the JSON readers look for) last. A write that fails (a full disk) replaces
nothing, and a second run of the same job never mixes its files with the first one's.
`read_bounded` reads a file of a results tree without blocking on a FIFO or filling memory
from /dev/zero.

(Not in `fileio`: that module's source is part of every predictor's code fingerprint, so an
edit there would make every committed record stale.)
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def folder_lock(folder: str | os.PathLike) -> Iterator[None]:
    """An exclusive lock of a folder (flock on the folder itself: no lock file is left behind);
    a no-op where flock does not exist."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    fd = os.open(folder, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # closing releases the lock


def publish(files: Sequence[tuple[str | os.PathLike, bytes]], *, exclusive: bool = False) -> list[Path]:
    """Write files of one folder as a unit: each to a temporary name first, then, under the
    folder's lock, renamed in the given order, the last one last (the file readers look for,
    e.g. a record's JSON). Any failure before the renames (no space left) replaces nothing.
    `exclusive`: raise FileExistsError, renaming nothing, when the last target exists."""
    targets = [Path(target) for target, _ in files]
    if len({target.parent for target in targets}) > 1:
        raise ValueError("publish writes the files of one folder")
    last = targets[-1]
    last.parent.mkdir(parents=True, exist_ok=True)
    temporary: list[str] = []
    try:
        for target, (_, data) in zip(targets, files, strict=True):
            fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".part")
            temporary.append(tmp)
            with os.fdopen(fd, "wb") as handle:
                handle.write(data)
            os.chmod(tmp, 0o644)
        with folder_lock(last.parent):
            if exclusive and last.exists():
                raise FileExistsError(f"{last} exists")
            for tmp, target in zip(temporary, targets, strict=True):
                os.replace(tmp, target)
    finally:
        for tmp in temporary:
            Path(tmp).unlink(missing_ok=True)
    return targets


def read_bounded(path: str | os.PathLike, limit: int) -> bytes:
    """The bytes of a regular file of at most `limit` bytes. A FIFO, a device (/dev/zero
    behind a link), a folder or a larger file is an OSError that says so, without blocking
    or reading it."""
    import stat

    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))  # opening a FIFO must not wait
    with os.fdopen(fd, "rb") as handle:
        info = os.fstat(handle.fileno())
        if not stat.S_ISREG(info.st_mode):
            kind = ("a FIFO" if stat.S_ISFIFO(info.st_mode) else "a device" if stat.S_ISCHR(info.st_mode)
                    or stat.S_ISBLK(info.st_mode) else "a folder" if stat.S_ISDIR(info.st_mode) else "a socket")
            raise OSError(f"{path} is {kind}, not a regular file")
        if info.st_size > limit:
            raise OSError(f"{path} holds {info.st_size} bytes, more than the {limit} a file of its kind may")
        data = handle.read(limit + 1)
    if len(data) > limit:
        raise OSError(f"{path} holds more than the {limit} bytes a file of its kind may")
    return data
