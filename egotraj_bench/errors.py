"""Errors that users see: each says what went wrong and what to do about it.

Every class derives from `EgoTrajError`, so the CLI can print them without a traceback.
"""

from __future__ import annotations

import os


class EgoTrajError(Exception):
    """Base class of the errors the CLI reports as a one-line message (exit code 2)."""


class DataFormatError(EgoTrajError, ValueError):
    """A data file does not follow the L2 format (docs/protocol.md#l2-file-format)."""

    def __init__(self, path: str | os.PathLike, key: str | None, problem: str):
        self.path = str(path)
        self.key = key
        self.problem = problem
        where = f"{self.path}" + (f", key '{key}'" if key else "")
        super().__init__(f"{where}: {problem}")


class UnknownIdError(EgoTrajError, KeyError):
    """An id that no registry knows; the message lists close matches."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class DuplicateIdError(EgoTrajError, ValueError):
    """Two registrations under one id."""


class InvalidIdError(EgoTrajError, ValueError):
    """An id that cannot be registered: ids become folder and file names, so they must be safe ones."""


class DataNotFoundError(EgoTrajError, FileNotFoundError):
    """A benchmark's files are not on disk; the message names the download command."""


class DownloadError(EgoTrajError, RuntimeError):
    """A download failed (offline, refused, or a checksum mismatch); nothing partial is left."""


class CheckpointError(EgoTrajError, ValueError):
    """A saved predictor or training checkpoint cannot be read (missing, truncated, corrupt,
    foreign, or a pickle, which is never loaded); the message names the file."""


class PredictionError(EgoTrajError, ValueError):
    """A predictor returned the wrong shape, NaN or inf; names the predictor and scene."""
