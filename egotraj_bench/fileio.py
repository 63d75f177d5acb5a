"""Atomic file writes: a reader sees the old file or the whole new one, never half of it.

Every writer of the project (L2 files, result records, the leaderboard, downloads,
checkpoints) goes through `atomic_open`, so an interrupted run leaves no partial file.
Files that belong together (a record's JSON and its per-agent file) go through `publish`:
all are written first, then renamed under a lock of their folder, the last one last, so a
failed write (a full disk) replaces nothing and two runs never mix their files.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any


@contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "wb", **kwargs: Any) -> Iterator[IO]:
    """Write into a temporary file beside `path`; it replaces `path` only if the block
    finishes without an exception (raise inside the block to discard, e.g. on a bad checksum)."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".part")
    try:
        with os.fdopen(fd, mode, **kwargs) as handle:
            yield handle
        os.chmod(tmp, 0o644)
        os.replace(tmp, target)
    finally:
        Path(tmp).unlink(missing_ok=True)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    with atomic_open(path, "wb") as handle:
        handle.write(data)
    return Path(path)


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    with atomic_open(path, "w", encoding="utf-8") as handle:
        handle.write(text)
    return Path(path)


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
