"""Optional dependencies and the one clear error when one is missing.

A module of its own, not in `errors.py`: every predictor's code fingerprint hashes the core
modules it imports, so an edit there would make every committed record stale.
"""

from __future__ import annotations

from egotraj_bench.errors import EgoTrajError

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
