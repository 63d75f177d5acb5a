"""Which test rows a claim is about: each row of a benchmark's test split by the kind of history
it was given.

- **ego**: an observer's own row (its history is its own odometry: clean, every step valid);
- **complete**: a non-ego row whose history has every step valid (it may still be noisy:
  tracking error, projection);
- **incomplete**: a row whose history has at least one invalid step (an occluded or untracked
  step): the only rows CoFE changes, since it replaces invalid steps and nothing else.

The kinds are a property of the test data, not of a predictor, so they are kept once per test
split beside the records (`<results>/<benchmark>/<split>-<checksum>.rows.npz`, the checksum being
the records' `data` column): the per-agent files (`records.write_per_agent`) keep the rows in
the split's order, and these masks index them. `evaluate.save_record` writes the file with a
record; `write_rows_file` derives it for records made before (the EgoSim benchmarks generate
their data deterministically, so the masks are those the records were scored on: `check`
confirms it against each record's own `nonego/` metric).
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from egotraj_bench.errors import EgoTrajError
from egotraj_bench.fileio import atomic_open
from egotraj_bench.metrics import row_kinds

KINDS = ("ego", "complete", "incomplete")
KIND_TITLES = {"ego": "ego", "complete": "non-ego complete", "incomplete": "incomplete"}
ROWS_SUFFIX = ".rows.npz"
# Row selections a claim can be tested on: the metric prefix (as the records name it) and the kinds.
SELECTIONS = {"all": ("", KINDS), "nonego": ("nonego/", ("complete", "incomplete")),
              "incomplete": ("incomplete/", ("incomplete",))}
SELECTION_TITLES = {"all": "all", "nonego": "non-ego", "incomplete": "incomplete"}
TOLERANCE = 0.006  # m: per-agent files hold whole centimetres, a mean of them is within 0.5 cm


class RowsError(EgoTrajError):
    """Row masks that do not belong to the records they should index."""


def rows_file(bench_folder: str | os.PathLike, split: str, checksum: str) -> Path:
    return Path(bench_folder) / f"{split}-{checksum}{ROWS_SUFFIX}"


def write_rows(kinds: np.ndarray, path: str | os.PathLike) -> Path:
    """Write the kinds (uint8, compressed); an existing file must hold the same kinds (the
    split's data are fixed by the checksum in its name: two answers would be a bug)."""
    target = Path(path)
    kinds = np.asarray(kinds, dtype=np.uint8)
    if target.exists():
        held = read_rows(target)
        if not np.array_equal(held, kinds):
            raise RowsError(f"{target} holds other row kinds than this split gives; delete it and rerun")
        return target
    buffer = io.BytesIO()
    np.savez_compressed(buffer, kind=kinds)
    target.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(target, "wb") as handle:
        handle.write(buffer.getvalue())
    return target


def read_rows(path: str | os.PathLike) -> np.ndarray:
    return _read(str(path), Path(path).stat().st_mtime_ns)


@lru_cache(maxsize=256)
def _read(path: str, _mtime: int) -> np.ndarray:
    with np.load(path) as arrays:
        return arrays["kind"].astype(np.uint8)


def split_kinds(split_data: Any) -> np.ndarray:
    """The kinds of a loaded split (`egotraj_bench.load(benchmark, split)`)."""
    return row_kinds(split_data.is_ego, split_data.valid)


def digest(value: Any) -> str:
    """12 hex digits of the sha256 of `value` as canonical JSON (the leaderboard's `data` and
    setting columns use the same, `leaderboard.aggregate`)."""
    text = json.dumps(value, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def checksum_of(files: dict[str, str]) -> str:
    """The records' `data` column for a split with these file checksums (`aggregate.test_checksum`)."""
    return digest(files)


def write_rows_file(bench_folder: str | os.PathLike, benchmark: str, split: str = "test",
                    options: dict[str, Any] | None = None) -> Path:
    """Load a benchmark's split (EgoSim generates it into the cache) and write its kinds beside
    the benchmark's records."""
    from egotraj_bench import benchmarks

    data = benchmarks.get(benchmark, **(options or {})).load(split)
    files = dict(data.provenance.get("sha256", {}))
    return write_rows(split_kinds(data), rows_file(bench_folder, split, checksum_of(files)))


def kinds_of(record_path: str | os.PathLike | None, split: str, checksum: str) -> np.ndarray | None:
    """The kinds of the rows a record scored, from the file beside its benchmark's records
    (`<results>/<benchmark>/<predictor>/<record>.json`), or None where there is none."""
    if not isinstance(record_path, str) or not checksum:
        return None
    path = rows_file(Path(record_path).parent.parent, split or "test", checksum)
    return read_rows(path) if path.exists() else None


def masks(kinds: np.ndarray) -> dict[str, np.ndarray]:
    """Per selection of SELECTIONS: the boolean mask of its rows."""
    return {name: np.isin(kinds, [KINDS.index(k) for k in chosen]) for name, (_, chosen) in SELECTIONS.items()}


def check(record: dict[str, Any], kinds: np.ndarray, values: dict[str, np.ndarray]) -> None:
    """Refuse masks that do not index a record's rows: their count must be its agents, and
    the mean of its per-agent errors over the non-ego rows its own `nonego/` metric."""
    first = next(iter(values.values()))
    if len(kinds) != len(first):
        raise RowsError(f"{record['path']}: {len(first)} per-agent rows, its row kinds file has {len(kinds)}")
    nonego = masks(kinds)["nonego"]
    for name, per_agent in values.items():
        expected = record.get(f"nonego/{name}")
        if expected is None or not isinstance(expected, float) or math.isnan(expected) or not nonego.any():
            continue
        if abs(per_agent[nonego].mean() - expected) > TOLERANCE:
            raise RowsError(f"{record['path']}: non-ego {name} from the row kinds file is "
                            f"{per_agent[nonego].mean():.4f}, the record says {expected:.4f}: the file belongs to "
                            "other data (delete it and rerun)")


def with_row_metrics(long: pd.DataFrame) -> pd.DataFrame:
    """`long` with `incomplete/min{ADE,FDE}@K` filled in where a record lacks them (records made
    before the metric existed) and its per-agent file and row kinds allow (K = those its file
    keeps); a record that has them keeps its own."""
    out = long.copy()
    for index, record in long.iterrows():
        entry = record["per_agent"]
        if not isinstance(entry, dict) or not entry:
            continue
        kinds = kinds_of(record["path"], record["split"], record["data"])
        if kinds is None:
            continue
        values = read_errors(record["path"], entry.get("sha256", ""))
        check(record.to_dict(), kinds, values)
        chosen = masks(kinds)["incomplete"]
        for name, per_agent in values.items():
            column = f"incomplete/{name}"
            if column not in out.columns:
                out[column] = np.nan
            if pd.isna(out.at[index, column]):
                out.at[index, column] = float(per_agent[chosen].mean()) if chosen.any() else np.nan
    return out


@lru_cache(maxsize=4096)
def read_errors(path: str, sha256: str) -> dict[str, np.ndarray]:
    """A record's per-agent errors, read once per render (the file's sha256 is the cache key)."""
    import json

    from egotraj_bench.records import read_per_agent

    record = json.loads(Path(path).read_text(encoding="utf-8"))
    return read_per_agent(record, path)

