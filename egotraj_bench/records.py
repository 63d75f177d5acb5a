"""Result records: the one JSON document per evaluation job, declared once.

A record is what a number in a table rests on, so it carries the job's full identity (every
input that can change a metric, hashed into `job_key`), the metrics, and the provenance
(package version, git revision, data checksums, environment). `evaluate` writes records,
the leaderboard reads them; both go through this module.

Layout under a results folder (one file per job, never shared by two jobs):

    <results_dir>/<benchmark>/<predictor>/<split>-seed<seed>-<key10>.json
    <results_dir>/failed/<benchmark>/<predictor>/<split>-seed<seed>-<key10>.log

The key in the file name means a job with other settings (config, budget, K list, stratify,
data, code) writes a new file beside the old one instead of replacing it.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TypedDict

import pandas as pd

from egotraj_bench.errors import EgoTrajError
from egotraj_bench.publish import publish, read_bounded

RECORD_SCHEMA = 2
FAILED_DIR = "failed"
SUPERSEDED_DIR = "superseded"  # records of older code that a rerun replaced (leaderboard/runfile.py)
NOT_RECORDS = (FAILED_DIR, SUPERSEDED_DIR)  # folders under a results folder that hold no current record
KEY_IN_PATH = 10  # hex digits of the job key in the file name


class RecordError(EgoTrajError, ValueError):
    """A record file that cannot be read or does not follow the schema."""


class RecordExistsError(RecordError):
    """A record would replace one already there (another run wrote it first); nothing was written."""


MAX_RECORD_BYTES = 16 << 20  # a record is a few kB; a larger "record" is not one, and is not read


class Provenance(TypedDict, total=False):
    package_version: str
    git_revision: str | None
    benchmark_version: int
    benchmark_options: dict[str, Any]
    data_sha256: dict[str, str]        # file name -> sha256, every split the job read
    code_sha256: str | None            # fingerprint of the predictor's source files
    ego_source: str | None
    device: str                        # where a learned predictor ran (not in the job key)
    precision: str | None              # fp32 / bf16 of a torch predictor (in the job key unless fp32)
    environment: dict[str, str]        # python, numpy, pandas, torch versions; cpu model, torch threads
    isolated: bool                     # the predictor ran in an isolated worker (not in the job key)


class Record(TypedDict, total=False):
    """One job's result. Required keys: schema, job_key, job, predictor, benchmark, split,
    seed, metrics. `job` is the identity payload whose sha256 is `job_key`."""

    schema: int
    job_key: str
    job: dict[str, Any]
    predictor: str
    benchmark: str
    suite: str | None
    split: str
    seed: int
    budget: str | None
    k_list: list[int]
    stratify: bool
    num_scenes: int
    num_agents: int
    metrics: dict[str, float | None]   # None where a metric is undefined (NaN in frames)
    strata: dict[str, Any]
    predictor_config: dict[str, Any]
    training: dict[str, Any]
    provenance: Provenance
    migrated_from: dict[str, Any]
    per_agent: dict[str, Any]          # {"file", "sha256", "unit", "keys"}: see write_per_agent
    predictions_file: dict[str, str]   # {"file", "sha256"}: written with --save-predictions
    created: str
    elapsed_s: float


REQUIRED: dict[str, type] = {
    "schema": int, "job_key": str, "job": dict, "predictor": str, "benchmark": str, "split": str,
    "seed": int, "metrics": dict,
}
OPTIONAL_OBJECTS = ("strata", "provenance", "predictor_config", "training", "migrated_from", "per_agent",
                    "predictions_file")
# Columns of the results frame, in order, before the metric columns.
META_COLUMNS = (
    "predictor", "benchmark", "suite", "split", "seed", "budget", "num_scenes", "num_agents",
    "elapsed_s", "job_key",
)
EXTRA_COLUMNS = ("strata", "provenance", "predictor_config")


# ------------------------------------------------------------------------------ paths
def record_path(results_dir: str | os.PathLike, benchmark: str, predictor: str, split: str, seed: int,
                key: str) -> Path:
    return Path(results_dir) / benchmark / predictor / f"{split}-seed{seed}-{key[:KEY_IN_PATH]}.json"


def failure_path(results_dir: str | os.PathLike, benchmark: str, predictor: str, split: str, seed: int,
                 key: str) -> Path:
    return (Path(results_dir) / FAILED_DIR / benchmark / predictor
            / f"{split}-seed{seed}-{key[:KEY_IN_PATH]}.log")


# ------------------------------------------------------------------------- validation
def record_problem(record: Any) -> str | None:
    """What is wrong with one record (None if nothing), so errors can name the cause."""
    if not isinstance(record, dict):
        return f"expected a JSON object, got {type(record).__name__}"
    schema = record.get("schema")
    if schema != RECORD_SCHEMA:
        return (f"schema {schema!r} is not supported (this version reads schema {RECORD_SCHEMA}; "
                "older records are upgraded by `egotraj-bench migrate-records`)")
    for key, kind in REQUIRED.items():
        if key not in record:
            return f"missing key '{key}'"
        value = record[key]
        if not isinstance(value, kind) or isinstance(value, bool):
            return f"key '{key}' should be {kind.__name__}, got {type(value).__name__} {value!r}"
    for key in ("predictor", "benchmark", "split", "job_key"):
        if not record[key]:
            return f"key '{key}' is empty"
    suite = record.get("suite")
    if suite is not None and not isinstance(suite, str):
        return f"key 'suite' should be a string or null, got {type(suite).__name__}"
    for key in OPTIONAL_OBJECTS:
        value = record.get(key)
        if value is not None and not isinstance(value, dict):
            return f"key '{key}' should be an object or null, got {type(value).__name__}"
    for name, value in record["metrics"].items():
        if value is not None and (not isinstance(value, (int, float)) or isinstance(value, bool)):
            return f"metric '{name}' should be a number or null, got {type(value).__name__}"
    for name, stratum in (record.get("strata") or {}).items():
        if not isinstance(stratum, dict):
            return f"stratum '{name}' should be an object, got {type(stratum).__name__}"
    return None


def identity_key(identity: dict[str, Any]) -> str:
    """sha256 of the canonical JSON of an identity, 16 hex digits (a job's key)."""
    import hashlib

    text = json.dumps(identity, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


# --------------------------------------------------------------------------------- io
def jsonable(value: Any) -> Any:
    """Plain JSON values: numpy scalars/arrays to Python, non-finite floats to None."""
    import numpy as np

    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def record_bytes(record: dict[str, Any], path: str | os.PathLike) -> bytes:
    """A record as the text `write_record` stores, validated first."""
    problem = record_problem(record)
    if problem is not None:
        raise RecordError(f"refusing to write an invalid record to {path}: {problem}")
    return (json.dumps(jsonable(record), indent=2, sort_keys=True, allow_nan=False) + "\n").encode()


def write_record(record: dict[str, Any], path: str | os.PathLike, *, overwrite: bool = False,
                 beside: Sequence[tuple[Path, bytes]] = ()) -> Path:
    """Atomic write (a reader never sees half a record). An existing file is replaced only
    with `overwrite=True`, so a result is never lost by accident. `beside`: files that belong
    to the record (its per-agent file), written with it as one unit (`fileio.publish`): all
    or none, the JSON last, and none of them when another run's record is already there."""
    path = Path(path)
    text = record_bytes(record, path)
    try:
        publish([*beside, (path, text)], exclusive=not overwrite)
    except FileExistsError as exc:
        raise RecordExistsError(f"{path} exists; pass overwrite=True (or --force) to replace it") from exc
    except OSError as exc:
        kept = "the record there is kept as it was" if path.exists() else "nothing was written"
        raise RecordError(f"{path}: cannot write the record ({exc.strerror or exc}); {kept}") from exc
    return path


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a JSON number (a record holds null where a metric is undefined)")


def read_json(path: str | os.PathLike, limit: int = MAX_RECORD_BYTES) -> Any:
    """A JSON file of at most `limit` bytes, strictly: NaN/Infinity, a FIFO or device, an
    oversized or absurdly nested file are each one RecordError naming the file."""
    path = Path(path)
    try:
        text = read_bounded(path, limit).decode("utf-8")
        return json.loads(text, parse_constant=_no_constant)
    except OSError as exc:
        raise RecordError(f"{path}: cannot read the record ({exc.strerror or exc})") from exc
    except UnicodeDecodeError as exc:
        raise RecordError(f"{path}: not UTF-8 text ({exc.reason}); delete it or restore it from git") from exc
    except RecursionError as exc:
        raise RecordError(f"{path}: not a record (JSON nested too deeply to read); delete it") from exc
    except ValueError as exc:  # JSONDecodeError, and NaN/Infinity
        raise RecordError(f"{path}: not valid JSON ({exc}); delete it or restore it from git") from exc


def read_record(path: str | os.PathLike) -> Record:
    """One record, validated; any problem is a RecordError naming the file. A record with a
    per-agent file must agree with it (`per_agent_problem`): an edited metric is refused."""
    path = Path(path)
    record = read_json(path)
    problem = record_problem(record)
    if problem is not None:
        raise RecordError(f"{path}: {problem}")
    problem = per_agent_problem(record, path)  # names its own file
    if problem is not None:
        raise RecordError(problem if problem.startswith(str(path.parent)) else f"{path}: {problem}")
    return record


def load_records(results_dir: str | os.PathLike) -> list[Record]:
    """Every record under `results_dir` (recursively, in path order; `failed/` logs are not
    records). A malformed file raises, rather than being skipped: a missing run must never
    look like a finished one."""
    root = require_results_folder(results_dir)
    return [read_record(path) for path in record_files(root)]


def require_results_folder(results_dir: str | os.PathLike) -> Path:
    """The folder as a Path, or a RecordError that says what is there instead and what to give."""
    root = Path(results_dir)
    if root.is_dir():
        return root
    what = "is a file, not a folder" if root.exists() else "does not exist"
    raise RecordError(f"results folder {root} {what}; give the folder of result records that `evaluate` "
                      "wrote (--results-dir)")


def record_files(results_dir: str | os.PathLike) -> list[Path]:
    """The record files under a folder, in path order: every JSON file outside `failed/`
    (tracebacks) and `superseded/` (records of older code)."""
    root = Path(results_dir)
    return [path for path in sorted(root.rglob("*.json")) if path.relative_to(root).parts[0] not in NOT_RECORDS]


def records_to_frame(records: Sequence[dict]) -> pd.DataFrame:
    """One row per record: the meta columns, one column per metric (None -> NaN), then
    `strata`, `provenance` and `predictor_config` as objects."""
    rows = []
    metric_keys: dict[str, None] = {}
    for index, record in enumerate(records):
        problem = record_problem(record)
        if problem is not None:
            raise RecordError(f"record {index} ({record.get('predictor')}/{record.get('benchmark')}): {problem}"
                              if isinstance(record, dict) else f"record {index}: {problem}")
        row = {column: record.get(column) for column in META_COLUMNS}
        for key, value in record["metrics"].items():
            if key in row or key in EXTRA_COLUMNS:
                continue
            row[key] = float("nan") if value is None else value
            metric_keys[key] = None
        for key in EXTRA_COLUMNS:
            row[key] = record.get(key) or {}
        rows.append(row)
    return pd.DataFrame(rows, columns=[*META_COLUMNS, *metric_keys, *EXTRA_COLUMNS])


def load_frame(results_dir: str | os.PathLike) -> pd.DataFrame:
    """`load_records` then `records_to_frame`."""
    return records_to_frame(load_records(results_dir))


# --------------------------------------------------------------------------- per agent
PER_AGENT_SUFFIX = ".agents.npz"
PER_AGENT_UNIT = "cm"
PER_AGENT_MAX = 65535  # uint16 holds errors up to 655.35 m; a key with a larger one is stored wider
MAX_PER_AGENT_BYTES = 256 << 20
ROUNDING_M = 0.005  # half a centimetre: how far a stored error may be from the metres it came from


def per_agent_path(record_file: str | os.PathLike) -> Path:
    """`<stem>.agents.npz` beside a record's JSON file."""
    path = Path(record_file)
    return path.with_name(path.stem + PER_AGENT_SUFFIX)


def per_agent_bytes(arrays: dict[str, Any], record_file: str | os.PathLike) -> tuple[bytes, dict[str, Any]]:
    """Per-agent errors (metres, one value per agent row of the split) as the bytes of the
    file beside a record, and the record's `per_agent` entry naming it.

    Stored as whole centimetres (rounded) in a compressed npz: uint16, 2 bytes per value,
    keeps the committed results small, and 0.5 cm of rounding is far below any difference a
    table reports (2 decimals of a metre). A key holding an error above 655.35 m is stored as
    uint32 (or float64 centimetres beyond 42,949 km), so no error is clipped; readers divide
    whatever integer or float type they find by 100. The sha256 of the file goes into the
    record, so `read_per_agent` can refuse a file that does not belong to it.
    """
    import hashlib
    import io

    import numpy as np

    stored = {}
    for key, values in arrays.items():
        values = np.asarray(values, dtype=np.float64)
        if values.ndim != 1 or not np.isfinite(values).all():
            raise RecordError(f"per-agent '{key}' must be a 1-d array of finite metres, got shape {values.shape}")
        centimetres = np.maximum(np.rint(values * 100.0), 0)
        largest = centimetres.max(initial=0)
        dtype = np.uint16 if largest <= PER_AGENT_MAX else np.uint32 if largest <= np.iinfo(np.uint32).max \
            else np.float64
        stored[key] = centimetres.astype(dtype)
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **stored)
    data = buffer.getvalue()
    target = per_agent_path(record_file)
    return data, {"file": target.name, "sha256": hashlib.sha256(data).hexdigest(), "unit": PER_AGENT_UNIT,
                  "keys": sorted(stored)}


def write_per_agent(arrays: dict[str, Any], record_file: str | os.PathLike) -> dict[str, Any]:
    """Save per-agent errors beside a record (`per_agent_bytes`); returns the record's
    `per_agent` entry. `write_record(..., beside=...)` writes both as one unit instead."""
    data, entry = per_agent_bytes(arrays, record_file)
    publish([(per_agent_path(record_file), data)])
    return entry


def read_per_agent(record: dict[str, Any], record_file: str | os.PathLike) -> dict[str, Any]:
    """A record's per-agent errors in metres ({key: float array}), checked against the sha256
    the record holds; a missing, altered or foreign file is a RecordError."""
    import hashlib
    import io

    import numpy as np

    entry = record.get("per_agent")
    if not isinstance(entry, dict) or not entry.get("file"):
        raise RecordError(f"{record_file}: the record has no per-agent file (rerun the job to make one)")
    path = Path(record_file).with_name(Path(str(entry["file"])).name)
    try:
        data = read_bounded(path, MAX_PER_AGENT_BYTES)
    except OSError as exc:
        raise RecordError(f"{path}: cannot read the per-agent file ({exc.strerror or exc})") from exc
    if hashlib.sha256(data).hexdigest() != entry.get("sha256"):
        raise RecordError(f"{path}: sha256 differs from the one in {Path(record_file).name}; the file was "
                          "changed or belongs to another run (rerun the job)")
    if entry.get("unit") != PER_AGENT_UNIT:
        raise RecordError(f"{path}: unknown unit {entry.get('unit')!r} (expected {PER_AGENT_UNIT!r})")
    import zipfile

    from egotraj_bench.data.l2 import check_unpacked_sizes
    from egotraj_bench.errors import DataFormatError

    try:
        with zipfile.ZipFile(io.BytesIO(data)) as archive:
            check_unpacked_sizes(archive, path)
        with np.load(io.BytesIO(data), allow_pickle=False) as arrays:
            values = {key: arrays[key] for key in arrays.files}
    except (DataFormatError, zipfile.BadZipFile, OSError, ValueError) as exc:
        raise RecordError(f"{path}: not a readable per-agent file ({exc})") from exc
    for key, array in values.items():
        if array.ndim != 1 or array.dtype.kind not in "uif":
            raise RecordError(f"{path}: per-agent '{key}' should be a 1-d array of numbers, found {array.dtype} "
                              f"{list(array.shape)}")
    return {key: array.astype(np.float64) / 100.0 for key, array in values.items()}


def per_agent_problem(record: dict[str, Any], record_file: str | os.PathLike) -> str | None:
    """Where a record's metrics disagree with its per-agent file (None if they agree or it
    has none): each stored key's mean must be its metric to the half centimetre of rounding,
    so a metric edited in the JSON (while `compare` reads the file) is caught."""
    import numpy as np

    if not isinstance(record.get("per_agent"), dict) or not record["per_agent"].get("file"):
        return None
    try:
        values = read_per_agent(record, record_file)
    except RecordError as exc:
        return str(exc)
    for key, array in sorted(values.items()):
        metric = record["metrics"].get(key)
        if metric is None or not len(array):
            continue
        mean = float(np.mean(array))
        tolerance = ROUNDING_M + 1e-9 * max(1.0, abs(mean))
        clipped = bool((array == PER_AGENT_MAX / 100.0).any())  # files before wider types: a lower bound
        if (mean - metric > tolerance) if clipped else abs(mean - metric) > tolerance:
            return (f"metric '{key}' is {metric!r} but its per-agent file averages {mean:.4f}: the record was "
                    "edited or mixed with another run's file; restore it from git or rerun the job")
    return None


# ---------------------------------------------------------------------------- migration
def upgrade_v1(record: dict[str, Any]) -> Record:
    """A schema-1 record in schema 2. Schema 1 kept no code fingerprint and no benchmark
    options, so the identity says `null` there: its key can never equal a fresh job's key,
    and a rerun writes a new record beside it instead of trusting it."""
    provenance = dict(record.get("provenance") or {})
    identity = {
        "predictor": record["predictor"], "config": record.get("predictor_config") or {},
        "budget": record.get("budget"), "code_sha256": None,
        "benchmark": record["benchmark"], "benchmark_version": provenance.get("benchmark_version"),
        "benchmark_options": None, "data_sha256": provenance.get("data_sha256") or {},
        "split": record.get("split", "test"), "seed": record["seed"], "k_list": record.get("k_list"),
        "stratify": bool(record.get("strata")), "package_version": provenance.get("package_version"),
    }
    provenance.setdefault("code_sha256", None)
    upgraded = {key: value for key, value in record.items() if key != "schema"}
    upgraded.update({
        "schema": RECORD_SCHEMA, "job": identity, "job_key": identity_key(identity),
        "stratify": identity["stratify"], "provenance": provenance,
        "migrated_from": {"schema": record.get("schema", 1), "job_key": record.get("job_key")},
    })
    return upgraded


def migrate_folder(results_dir: str | os.PathLike) -> list[Path]:
    """Upgrade every older record under a folder into the current layout, in place.

    Records of one job found twice (the same identity) are kept once when their metrics
    agree; disagreeing copies are an error, so no number is dropped silently.
    """
    root = Path(results_dir)
    written: list[Path] = []
    for path in record_files(root):
        try:
            record = read_json(path)
        except RecordError as exc:
            raise RecordError(f"{path}: cannot read it ({str(exc).removeprefix(f'{path}: ')})") from exc
        if not isinstance(record, dict) or record.get("schema", 1) == RECORD_SCHEMA:
            continue
        if record.get("schema", 1) != 1:
            raise RecordError(f"{path}: unknown schema {record.get('schema')!r}")
        upgraded = upgrade_v1(record)
        upgraded["migrated_from"]["path"] = path.relative_to(root).as_posix()
        target = record_path(root, upgraded["benchmark"], upgraded["predictor"], upgraded["split"],
                             upgraded["seed"], upgraded["job_key"])
        if target.exists():
            kept = read_record(target)
            if kept["metrics"] != jsonable(upgraded["metrics"]):
                raise RecordError(f"{path} and {target} are one job with different metrics; "
                                  "keep the right one by hand")
            path.unlink()
            continue
        write_record(upgraded, target)
        if path.resolve() != target.resolve():
            path.unlink()
        written.append(target)
    for folder in sorted((p for p in root.rglob("*") if p.is_dir()), key=lambda p: -len(p.parts)):
        if not any(folder.iterdir()):
            folder.rmdir()
    return written
