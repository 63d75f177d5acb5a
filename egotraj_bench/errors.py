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


# Optional dependencies and what installs each (pyproject.toml [project.optional-dependencies]);
# matplotlib is a dependency of the package, named here for environments that dropped it.
EXTRAS = {"torch": "'egotraj-bench[torch]'", "ray": "'egotraj-bench[ray]'", "matplotlib": "matplotlib"}


class MissingDependencyError(EgoTrajError, ImportError):
    """Code that needs an optional dependency (torch for the learned predictors) that is not
    installed; the message names the extra that installs it."""


def missing_extra(exc: ImportError, what: str) -> MissingDependencyError | None:
    """The clear error for `what` failing to import an optional dependency, or None when
    `exc` is about something else."""
    module = (getattr(exc, "name", None) or "").split(".")[0]
    if module not in EXTRAS:
        return None
    return MissingDependencyError(
        f"{what} needs {module}, which is not installed here: pip install {EXTRAS[module]}"
        + (" (or first the CPU or CUDA build of torch you want, from pytorch.org)" if module == "torch" else ""))
