"""Evaluation: every (predictor, benchmark, seed) job into one JSON result record.

`evaluate` plans the jobs (`egotraj_bench.jobs`: identity and key), skips those whose record
exists with the same key, runs the rest through an executor (`egotraj_bench.executors`:
each failure isolated to its job) and writes each record atomically as its job ends
(`egotraj_bench.records`: schema and layout). A killed run keeps every finished job; a rerun
skips them; a job with other settings writes a new record beside the old one.
"""

from __future__ import annotations

import inspect
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Callable, Collection, Iterable, Iterator, Sequence
from dataclasses import replace
from datetime import datetime, timezone
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from egotraj_bench import benchmarks as bench_mod
from egotraj_bench import settings
from egotraj_bench.data.scenes import SceneSet
from egotraj_bench.errors import EgoTrajError
from egotraj_bench.executors import JOB_BARS_ENV, Executor, JobFailure, RayExecutor, get_executor
from egotraj_bench.fileio import atomic_write_text
from egotraj_bench.jobs import Job, PlanError, PredictorBuildError, fixed_epochs, plan_jobs, resolve
from egotraj_bench.metrics import DEFAULT_K, MetricAccumulator, row_kinds
from egotraj_bench.records import (
    FAILED_DIR,
    RECORD_SCHEMA,
    RecordError,
    RecordExistsError,
    identity_key,
    per_agent_bytes,
    per_agent_path,
    read_json,
    read_record,
    records_to_frame,
    write_record,
)
from egotraj_bench.registry import make_predictor

MAX_TRAINING_JOBS = 20  # more trainings than this in one call: hours to days of CPU, so asked for explicitly


class JobFailedWarning(UserWarning):
    """A job failed and the run went on (`on_error="skip"`); `frame.attrs["failures"]` lists all."""


class EvaluationError(EgoTrajError):
    """Some jobs failed; the finished ones are saved. `failures` maps job to message."""

    def __init__(self, failures: dict[str, str], not_run: int = 0):
        self.failures = failures
        self.not_run = not_run
        lines = "\n".join(f"  {job}: {msg}" for job, msg in failures.items())
        rest = f"; {not_run} job(s) not started, rerun to continue" if not_run else ""
        super().__init__(f"{len(failures)} evaluation job(s) failed (finished jobs are saved{rest}; "
                         f"--keep-going runs the others):\n{lines}")


# --------------------------------------------------------------------------- provenance
@lru_cache(maxsize=1)
def git_revision() -> str | None:
    """The git commit of the installed source tree, with `+dirty` when it has local changes."""
    here = Path(__file__).resolve().parent
    try:
        rev = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5).stdout.strip()
        return rev + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return None


def package_version() -> str:
    from egotraj_bench import __version__

    return __version__


def cpu_model(cpuinfo: str = "/proc/cpuinfo") -> str:
    """The CPU's model name: a trained model's last digits depend on the BLAS kernels the CPU
    gets, so a record that does not reproduce on another machine says which machine made it."""
    try:
        with open(cpuinfo, encoding="utf-8", errors="replace") as handle:
            for line in handle:
                key, _, value = line.partition(":")
                if key.strip() == "model name" and value.strip():
                    return value.strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def environment() -> dict[str, str]:
    """Versions, the CPU model and, for a torch predictor, its thread count (not in the job key)."""
    versions = {"python": platform.python_version(), "numpy": np.__version__, "pandas": pd.__version__,
                "cpu": cpu_model()}
    if "torch" in sys.modules:
        torch = sys.modules["torch"]
        versions["torch"] = torch.__version__
        versions["torch_threads"] = str(torch.get_num_threads())
    return versions


# ------------------------------------------------------------------------------- a job
def run_job(job: Job) -> dict[str, Any]:
    """Fit (if learned), predict the split batch by batch, and return the result record; with
    `job.isolate`, the predictor lives in an isolated worker (`egotraj_bench.isolation`)."""
    if not job.identity:
        job = resolve(job)
    revision = git_revision()  # the tree the job starts from, not the one it ends in (a run outlives edits)
    started = time.perf_counter()
    benchmark = bench_mod.get(job.benchmark, **job.benchmark_options)
    test = _load_split(benchmark, job.split, job.identity.get("scene_limit"))
    if test.num_scenes == 0:
        raise EgoTrajError(f"{job.benchmark}/{job.split} has no scenes: nothing to evaluate")
    if job.isolate:  # built, trained and run in a worker that is sent observations only
        from egotraj_bench.isolation import RemotePredictor

        predictor = RemotePredictor(job.predictor, job.predictor_config, job.worker_target)
    else:
        predictor = make_predictor(job.predictor, **job.predictor_config)
    try:
        return _run_predictor(job, predictor, benchmark, test, revision, started)
    finally:
        if job.isolate:
            predictor.close()


def _load_split(benchmark: Any, split: str, limit: int | None) -> SceneSet:
    """One split, cut to its first `limit` scenes for a smoke run (provenance, sha256, kept)."""
    scenes = benchmark.load(split)
    return scenes if limit is None else scenes.subset(slice(0, int(limit)))


def _run_predictor(job: Job, predictor: Any, benchmark: Any, test: Any, revision: str | None,
                   started: float) -> dict[str, Any]:
    from egotraj_bench.predictor import check_prediction

    limit = job.identity.get("scene_limit")

    used = {job.split: dict(test.provenance.get("sha256", {}))}
    if predictor.learned != job.learned:
        raise EgoTrajError(f"predictor {job.predictor!r} says it is {'' if predictor.learned else 'not '}learned, "
                           f"but it was planned as {'' if job.learned else 'not '}learned; rerun to plan again")
    if predictor.learned:
        train, val = _load_split(benchmark, "train", limit), _load_split(benchmark, "val", limit)
        used.update({"train": dict(train.provenance.get("sha256", {})), "val": dict(val.provenance.get("sha256", {}))})
    if used != job.identity["data_sha256"]:
        raise EgoTrajError(f"the data of {job.benchmark} changed since the run was planned "
                           f"(planned {job.identity['data_sha256']}, found {used}); rerun to plan again")
    if predictor.learned:
        quiet = {"progress": False} if os.environ.get(JOB_BARS_ENV) == "0" and _takes_progress(predictor) else {}
        try:
            predictor = predictor.fit(train, val, seed=job.seed, budget=job.budget or "cpu", **quiet) or predictor
        except ValueError as exc:
            if "read-only" not in str(exc):
                raise
            raise EgoTrajError(f"{job.predictor} wrote into its training data, whose arrays are read-only (the "
                               "jobs of a run share them); copy what it changes, e.g. np.array(train.all_obs) "
                               f"({exc})") from exc
    predictor.seed(job.seed)
    accumulator = MetricAccumulator(job.k_list)
    k_max = max(job.k_list)
    kept: list[Any] = []
    for index, obs in test.batches(job.batch_size):
        truth = test.subset(index)
        prediction = check_prediction(predictor.predict(obs, k_max), obs, k_max, job.predictor)
        if job.save_predictions:  # copies: a predictor may hand back the same buffer every batch
            kept.append((np.array(prediction.trajectories, copy=True),
                         None if prediction.scores is None else np.array(prediction.scores, copy=True)))
        accumulator.update(
            prediction.trajectories, prediction.scores, truth.future, truth.seq_start_end,
            is_ego=truth.is_ego, history=truth.history, past=truth.past, valid=truth.valid,
            predicted_history=prediction.history,
        )
    data_sha = {name: sha for split in used.values() for name, sha in split.items()}
    record: dict[str, Any] = {
        "schema": RECORD_SCHEMA,
        "job_key": job.key,
        "job": job.identity,
        "predictor": job.predictor,
        "benchmark": job.benchmark,
        "suite": benchmark.suite,
        "split": job.split,
        "seed": job.seed,
        "budget": job.budget if predictor.learned else None,
        "k_list": list(job.k_list),
        "stratify": job.stratify,
        "num_scenes": test.num_scenes,
        "num_agents": test.num_agents,
        **({} if limit is None else {"scene_limit": int(limit)}),
        "metrics": accumulator.compute(),
        "predictor_config": predictor.get_config(),
        "provenance": {
            "package_version": package_version(),
            "git_revision": revision,
            "benchmark_version": benchmark.version,
            "benchmark_options": job.identity["benchmark_options"],
            "data_sha256": data_sha,
            "code_sha256": job.identity["code_sha256"],
            "ego_source": test.provenance.get("ego_source"),
            "device": str(getattr(predictor, "device", "cpu")),  # NON_SEMANTIC: not in the job key
            "precision": getattr(predictor, "precision", None),  # resolved; in the job key unless fp32
            "environment": environment(),
            "isolated": job.isolate,  # NON_SEMANTIC: where the predictor ran, not what it computes
        },
        "created": datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "elapsed_s": round(time.perf_counter() - started, 3),
    }
    if predictor.learned and getattr(predictor, "training_summary", None):
        record["training"] = predictor.training_summary
    if predictor.learned and getattr(benchmark, "training_benchmark", None):
        record["fit_from"] = fit_source(job, benchmark.training_benchmark)
    if job.stratify and test.strata:
        record["strata"] = accumulator.compute_strata(test.strata)
    record[PER_AGENT_KEY] = per_agent_errors(accumulator)
    record[ROW_KINDS_KEY] = (row_kinds(test.is_ego, test.valid), dict(test.provenance.get("sha256", {})))
    if job.save_predictions:  # taken off the record and written beside it by `save_record`
        scores = None if any(s is None for _, s in kept) else np.concatenate([s for _, s in kept])
        record[PREDICTIONS_KEY] = (np.concatenate([t for t, _ in kept]), scores, used[job.split])
    return record


def fit_source(job: Job, training_benchmark: str) -> dict[str, Any]:
    """The training job a job on an extra test set (a severity sweep level) reuses: the same
    predictor, seed and budget on the benchmark whose train/val it was fitted on. Its key is
    the key of that benchmark's own record; the checkpoint is the same one."""
    base = resolve(replace(job, benchmark=training_benchmark, identity={}, pending=""))
    return {"benchmark": training_benchmark, "job_key": base.key,
            "data_sha256": {split: base.identity["data_sha256"][split] for split in ("train", "val")}}


def training_benchmark(job: Job) -> str:
    """The benchmark whose train/val a job fits on: its own, or the one its benchmark names
    (a sweep level's `training_benchmark`, its base), as `_run_predictor` records it."""
    benchmark = bench_mod.get(job.benchmark, **job.benchmark_options)
    return getattr(benchmark, "training_benchmark", None) or job.benchmark


PER_AGENT_KEY = "_per_agent"  # private: `save_record` moves it into a file beside the JSON
PREDICTIONS_KEY = "_predictions"  # private: likewise, with --save-predictions
ROW_KINDS_KEY = "_row_kinds"  # private: the split's row kinds, written once per split beside its records
PRIVATE_KEYS = (PER_AGENT_KEY, PREDICTIONS_KEY, ROW_KINDS_KEY)


def per_agent_errors(accumulator: MetricAccumulator) -> dict[str, np.ndarray]:
    """minADE/minFDE per agent row at K=1 and the largest K (those of the K list), for
    paired comparisons of two predictors on the same agents (`egotraj-bench compare`)."""
    rows = accumulator.row_values()
    ks = sorted({k for k in (1, max(accumulator.k_list)) if k in accumulator.k_list})
    return {f"min{name}@{k}": rows[f"min{name}@{k}"] for k in ks for name in ("ADE", "FDE")}


def save_record(record: dict[str, Any], path: Path, overwrite: bool = False) -> dict[str, Any]:
    """Write a record from `run_job` and return it as written: its per-agent errors go to
    `<stem>.agents.npz` (see `records.per_agent_bytes`), kept predictions to
    `<stem>.predictions.npz`; the JSON names each file and its sha256. All are written as one
    unit, the JSON last (`records.write_record`): a failed write or a record another run
    wrote first leaves every file there as it was."""
    record = dict(record)
    beside: list[tuple[Path, bytes]] = []
    arrays = record.pop(PER_AGENT_KEY, None)
    if arrays:
        data, record["per_agent"] = per_agent_bytes(arrays, path)
        beside.append((per_agent_path(path), data))
    kinds = record.pop(ROW_KINDS_KEY, None)
    if arrays and kinds is not None and "scene_limit" not in record:  # which rows are ego / complete /
        # incomplete (egotraj_bench/rows.py); a smoke run's rows are a part of the split's, never a leaderboard's
        from egotraj_bench import rows

        rows.write_rows(kinds[0], rows.rows_file(path.parent.parent, record["split"], rows.checksum_of(kinds[1])))
    if PREDICTIONS_KEY in record:
        target, data, record["predictions_file"] = _predictions_file(record.pop(PREDICTIONS_KEY), record, path)
        beside.append((target, data))
    write_record(record, path, overwrite=overwrite, beside=beside)
    return record


def _predictions_file(kept: tuple, record: dict[str, Any], path: Path) -> tuple[Path, bytes, dict[str, str]]:
    import hashlib

    from egotraj_bench.predictions import predictions_bytes

    trajectories, scores, checksums = kept
    target = path.with_name(path.stem + ".predictions.npz")
    data = predictions_bytes(trajectories, scores, benchmark=record["benchmark"], split=record["split"],
                             data_sha256=checksums)
    return target, data, {"file": target.name, "sha256": hashlib.sha256(data).hexdigest()}


def _takes_progress(predictor: Any) -> bool:
    """Whether the predictor's fit takes `progress` (the shared trainer's do)."""
    try:
        parameters = inspect.signature(predictor.fit).parameters.values()
    except (TypeError, ValueError):
        return False
    return any(p.name == "progress" or p.kind is p.VAR_KEYWORD for p in parameters)


# ------------------------------------------------------------------------------ evaluate
def check_writable(folder: Path) -> None:
    """Fail before any work when records could not be saved in `folder`."""
    if folder.exists() and not folder.is_dir():
        raise EgoTrajError(f"results folder {folder} is a file; choose a folder with --results-dir")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as exc:
        raise EgoTrajError(f"results folder {folder} is not writable ({exc.strerror or exc}); "
                           "choose another with --results-dir") from exc


def existing_record(job: Job, folder: Path) -> dict[str, Any] | None:
    """The record of exactly this job (same key), or None. A file at the job's path that
    is unreadable or holds another key is an error: it is never silently replaced."""
    path = job.record_path(folder)
    if not path.exists():
        return None
    try:
        record = read_record(path)
    except RecordError as exc:
        raise RecordError(f"{exc}; delete the file or rerun with --force to replace it") from exc
    if record["job_key"] != job.key:
        raise RecordError(f"{path} holds job key {record['job_key']}, not {job.key}; "
                          "delete the file or rerun with --force to replace it")
    names = {field: record["job"].get(field) for field in ("predictor", "benchmark", "split", "seed")}
    if identity_key(record["job"]) != job.key or names != {field: getattr(job, field) for field in names} \
            or record["predictor"] != job.predictor:
        raise RecordError(f"{path}: its identity (job {names}) does not hash to its key {job.key}, or names "
                          f"another job than {job}: it was edited or copied from another record; delete the "
                          "file or rerun with --force to replace it")
    return record


def other_records(job: Job, folder: Path) -> list[Path]:
    """Records of the same predictor, benchmark, split and seed with another job key."""
    own = job.record_path(folder).name
    pattern = f"{job.split}-seed{job.seed}-*.json"
    return sorted(p for p in (folder / job.benchmark / job.predictor).glob(pattern) if p.name != own)


def estimate(job: Job, folder: Path | None, fitted: bool = False) -> tuple[float | None, str | None]:
    """Seconds a job should take and where that comes from: the median elapsed time of the
    closest group of earlier records of its predictor in the folder. Closest is this
    benchmark, then its suite (its sibling folds), with the same budget ("same budget"),
    then with another ("other budget"); only then other suites ("other suite"), whose data
    can be several times larger or smaller (a clean ETH-UCY fold trains on ~6x the rows of its
    simulated ego-view twin, which outweighs a longer schedule). A learned record whose job found
    its trained checkpoint in the cache (its training seconds exceed its elapsed time: it only
    predicted) counts as its training seconds plus that time, what the job costs when it trains.
    A record of another budget, when the job's budget has a fixed length (a table budget without
    early stopping), has its training seconds scaled by the job's epochs over the epochs it ran.
    A `fitted` job (its model is trained first by another job: `predicting_only`) costs what the
    records spent predicting: their elapsed time less their training seconds.
    (None, None) without any."""
    if folder is None:
        return None, None
    suite = bench_mod.suite_of(job.benchmark)
    planned = planned_epochs(job)
    times: dict[tuple[bool, bool, bool], list[float]] = {}  # (other suite, other budget, sibling): min is closest
    for path in Path(folder).glob(f"*/{job.predictor}/*.json"):
        record = _timing_fields(path)
        if record is None:
            continue
        value = record["elapsed_s"]
        trained = (record["training"] or {}).get("seconds")
        if fitted and isinstance(value, (int, float)) and isinstance(trained, (int, float)):
            value = value if trained > value else value - trained  # its prediction only
        elif isinstance(value, (int, float)) and isinstance(trained, (int, float)) and trained > value:
            value = trained + value  # a cache hit: the training ran in an earlier job
        ran = (record["training"] or {}).get("epochs_run")
        if (not fitted and isinstance(value, (int, float)) and isinstance(trained, (int, float)) and planned
                and isinstance(ran, int) and ran > 0 and record.get("budget") != job.budget):
            value = value - trained + trained * planned / ran  # another length: its training scaled
        if isinstance(value, (int, float)):
            here = path.parent.parent.name == job.benchmark
            near = here or (suite is not None and record.get("suite") == suite)
            times.setdefault((not near, record.get("budget") != job.budget, not here), []).append(float(value))
    if not times:
        return None, None
    far, other_budget, _ = closest = min(times)
    source = "other suite" if far else "other budget" if other_budget else "same budget"
    return float(np.median(times[closest])), source


_TIMINGS: dict[Path, tuple[tuple[int, int, int], dict[str, Any] | None]] = {}


def _timing_fields(path: Path) -> dict[str, Any] | None:
    """What `estimate` reads of a record (elapsed, training, budget, suite), parsed once per
    version of the file: a plan of thousands of jobs (a sweep) re-reads each
    predictor's records for every job; a rewrite (atomic: a new inode) or an edit in place (mtime,
    size) is read again. None for an unreadable file."""
    try:
        stat = path.stat()
    except OSError:
        return None
    stamp = (stat.st_ino, stat.st_mtime_ns, stat.st_size)
    hit = _TIMINGS.get(path)
    if hit is not None and hit[0] == stamp:
        return hit[1]
    try:
        record = read_json(path)
    except RecordError:
        record = None
    fields = {key: record.get(key) for key in ("elapsed_s", "training", "budget", "suite")} \
        if isinstance(record, dict) else None
    if fields is not None:
        training = fields["training"] if isinstance(fields["training"], dict) else {}
        fields["training"] = {key: training.get(key) for key in ("seconds", "epochs_run")}
    _TIMINGS[path] = (stamp, fields)
    return fields


def planned_epochs(job: Job) -> int | None:
    """`jobs.fixed_epochs` of a job's identity."""
    return fixed_epochs(job.identity or {})


def estimate_seconds(job: Job, folder: Path | None, fitted: bool = False) -> float | None:
    """`estimate` without its source."""
    return estimate(job, folder, fitted)[0]


def fit_of(job: Job, memo: dict[tuple[str, str], str] | None = None) -> tuple[Any, ...]:
    """What a learned job trains: one model per (predictor, config, training benchmark and its
    options, seed, budget). A job on the val split, or on a sweep level (fitted on its base's
    train/val), shares the fit of the base's test job: the checkpoint is the same one. `memo`
    keeps each benchmark's training benchmark across calls."""
    options = json.dumps(job.benchmark_options, sort_keys=True, default=str)
    memo = {} if memo is None else memo
    if (job.benchmark, options) not in memo:
        memo[job.benchmark, options] = training_benchmark(job)
    return (job.predictor, json.dumps(job.predictor_config, sort_keys=True, default=str),
            memo[job.benchmark, options], options, job.seed, job.budget)


def fit_kept(record: dict[str, Any]) -> bool:
    """Whether the model a learned record scored is still in this machine's cache (a finished run
    in the checkpoint folder the record names): only then does a job sharing its fit cost
    prediction only. A record made on another machine, or before the cache was cleared, is not
    a trainer: its fit is trained again."""
    name = (record.get("training") or {}).get("checkpoint")
    return bool(name) and (settings.cache_root() / "checkpoints" / name / "best.pt").is_file()


def kept_fits(jobs: Iterable[Job], folder: Path) -> list[Job]:
    """The learned jobs of `jobs` whose record in `folder` exists and whose fit is kept (`fit_kept`)."""
    out = []
    for job in jobs:
        if not job.learned or job.pending or not job.record_path(folder).exists():
            continue
        try:  # only its training block matters here; whether the record is valid is evaluate's to say
            record = json.loads(job.record_path(folder).read_text())
        except (OSError, ValueError):
            continue
        if isinstance(record, dict) and fit_kept(record):
            out.append(job)
    return out


def predicting_only(jobs: Sequence[Job], trained: Iterable[Job] = ()) -> set[int]:
    """The `id`s of the jobs in `jobs` whose model is trained before them, by one of `trained`
    (jobs whose records exist and whose fits are still in the cache: `kept_fits`) or by an
    earlier job of `jobs`: they cost prediction time only (the trainer's cache, and its folder
    lock when two start together). Ids, not keys: a dry run's jobs on data not generated yet
    have no key."""
    memo: dict[tuple[str, str], str] = {}
    seen = {fit_of(job, memo) for job in trained if job.learned}
    out = set()
    for job in jobs:
        if not job.learned:
            continue
        fit = fit_of(job, memo)
        if fit in seen:
            out.add(id(job))
        seen.add(fit)
    return out


def committed_results() -> Path | None:
    """The leaderboard's committed records (`leaderboard/results` of a source checkout), where
    they are installed: earlier job times to estimate from when a results folder has none."""
    import importlib.util

    try:  # located, not imported: the core does not depend on the leaderboard package
        spec = importlib.util.find_spec("egotraj_bench.leaderboard")
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.origin:
        return None
    folder = Path(spec.origin).resolve().parent / "results"
    return folder if folder.is_dir() else None


def plan_frame(jobs: Sequence[Job], results_dir: str | os.PathLike | None = None, force: bool = False,
               estimate_from: Sequence[str | os.PathLike] = ()) -> pd.DataFrame:
    """What a run would do: one row per job with its key, status (run/skip) and estimate.

    The estimate comes from earlier records in `results_dir`, else in the `estimate_from`
    folders (the committed leaderboard records); `estimate from` names where. A job whose data
    is generated on first use (`Job.pending`, a dry run) has no key yet and runs."""
    folder = Path(results_dir) if results_dir is not None else None
    sources = [f for f in dict.fromkeys([folder, *(Path(f) for f in estimate_from)]) if f is not None]
    rows = []
    done = [not job.pending and folder is not None and not force and job.record_path(folder).exists()
            for job in jobs]
    todo = [job for job, finished in zip(jobs, done, strict=True) if not finished]
    fitted = predicting_only(todo, kept_fits([j for j, d in zip(jobs, done, strict=True) if d], folder)
                             if folder is not None else [])
    for job, finished in zip(jobs, done, strict=True):
        seconds, source = None, None
        for candidate in [] if finished else sources:
            seconds, source = estimate(job, candidate, id(job) in fitted)
            if seconds is not None:
                source = source if candidate == folder else f"{source}, committed records"
                break
        rows.append({"predictor": job.predictor, "benchmark": job.benchmark, "split": job.split,
                     "seed": job.seed, "budget": job.budget, "key": "-" if job.pending else job.key,
                     "status": "skip (record exists)" if finished else f"run ({job.pending})" if job.pending else "run",
                     "estimate_s": seconds, "estimate from": source})
    return pd.DataFrame(rows, columns=["predictor", "benchmark", "split", "seed", "budget", "key", "status",
                                       "estimate_s", "estimate from"])


def cost_order(jobs: Sequence[Job], folder: Path | None, reusing: Collection[int] = ()) -> list[Job]:
    """Classical jobs first, cheapest first (seconds each: their records land at once), then
    learned ones longest first, so a pool of workers ends on short jobs instead of one
    worker waiting alone on the longest (the LPT rule); a job without an estimate counts as
    longest. A stopped run loses little by it: training resumes from its checkpoints. Jobs
    whose `id` is in `reusing` (`predicting_only`) are estimated by their prediction time, so
    the job that trains a shared model comes before those that reuse it."""
    def cost(job: Job) -> tuple[int, float]:
        estimate = estimate_seconds(job, folder, id(job) in reusing)
        seconds = estimate if estimate is not None else float("inf")
        return int(job.learned), -seconds if job.learned else seconds

    return sorted(jobs, key=cost)


def _write_failure(failure: JobFailure, folder: Path) -> Path:
    job = failure.job
    text = (f"job: {job}\nkey: {job.key}\nkind: {failure.kind}\nmessage: {failure.message}\n"
            f"when: {datetime.now(timezone.utc).strftime('%Y-%m-%dT%H:%M:%SZ')}\n"
            f"identity: {json.dumps(job.identity, sort_keys=True)}\n\n{failure.traceback}")
    return atomic_write_text(job.failure_path(folder), text)


def log_build_failure(exc: PredictorBuildError, results_dir: str | os.PathLike | None) -> EgoTrajError:
    """A predictor that could not be built: its traceback to `<results_dir>/failed/`, the
    console one line naming that file."""
    if results_dir is None or not exc.details:
        return exc
    name = re.sub(r"[^A-Za-z0-9_.+-]", "_", exc.predictor or "predictor")
    try:
        path = atomic_write_text(Path(results_dir) / FAILED_DIR / f"{name[:100]}.build.txt",
                                 f"{exc}\nwhen: {datetime.now(timezone.utc).strftime('%Y-%m-%dT%H:%M:%SZ')}\n\n"
                                 f"{exc.details}")
    except OSError:
        return exc
    return PredictorBuildError(f"{exc} (traceback in {path})", exc.details)


def _say(message: str, verbose: bool) -> None:
    if verbose:
        tqdm.write(message, file=sys.stderr)


def evaluate(
    benchmarks: Any = "all",
    predictors: Any = "all",
    seeds: Iterable[int] = (0,),
    *,
    k_list: Sequence[int] = DEFAULT_K,
    results_dir: str | os.PathLike | None = None,
    split: str = "test",
    budget: str | None = "cpu",
    predictor_config: dict[str, dict[str, Any]] | None = None,
    benchmark_options: dict[str, Any] | None = None,
    stratify: bool = False,
    executor: str | Executor = "sequential",
    force: bool = False,
    on_error: str = "raise",
    timeout: float | None = None,
    save_predictions: bool = False,
    batch_size: int = 256,
    progress: bool = True,
    shard: tuple[int, int] | str | None = None,
    workers: int | None = None,
    threads_per_worker: int | None = None,
    ray_address: str | None = None,
    on_record: Callable[[Job, dict[str, Any]], None] | None = None,
    stop_by: float | None = None,
    dry_run: bool = False,
    max_training_jobs: int | None = MAX_TRAINING_JOBS,
    isolate: bool | None = None,
    scene_limit: int | None = None,
) -> pd.DataFrame:
    """Evaluate predictors on benchmarks; one row per (predictor, benchmark, seed) record.

    `benchmarks` / `predictors`: ids, a suite id, or "all" (also the builtin `all`). With
    `results_dir`, each finished job's record is saved there at once and jobs whose record
    has the same job key are skipped (`force=True` reruns and replaces them); without it
    nothing is saved. A failing job fails alone, its traceback saved under
    `<results_dir>/failed/`: `on_error="raise"` stops after the first failure (finished
    jobs stay saved) and raises `EvaluationError`; `"skip"` runs every other job and
    warns at the end. `timeout` (seconds) stops a job that runs longer. `save_predictions`
    writes each job's predictions beside its record (`egotraj_bench.predictions`).

    `executor`: "sequential", "process" (`workers` processes with `threads_per_worker`
    threads each) or "ray" (`ray_address`, else $RAY_ADDRESS, else a local cluster of
    `workers` x `threads_per_worker` CPUs; one task of `threads_per_worker` CPUs per job),
    or an `Executor`. `shard=(i, n)` runs only the i-th (0-based) of n disjoint slices of
    the plan, chosen by job key, so n machines sharing `results_dir` split one run.
    `on_record(job, record)` is called in this process right after each new record is saved
    (the run file moves the stale record it replaces aside there and then).

    `stop_by` (a `time.time()` value, e.g. the end of a batch allocation): a job starts only if
    its estimate (`estimate`, from earlier records) says it ends by then, so no job is cut off
    half-trained; a job without an estimate starts while time is left. The jobs not started are
    said and listed in `frame.attrs["not_started"]`; a rerun runs them. Sequential and process
    executors only (Ray is handed every job at once).

    `dry_run=True` runs nothing and returns the plan (`plan_frame`: one row per job, run or skip,
    its estimate), generating no simulated data. A plan that trains models (learned predictors,
    minutes to hours each) needs a `results_dir` (else every hour of training would be lost),
    and one that trains more than `max_training_jobs` (default 20) is refused with its size and
    estimate until you pass a larger number or None (CLI: `--yes`): `evaluate(all)` is hundreds
    of jobs, days of CPU.

    `isolate=True` builds, trains and runs each predictor in a worker process that is sent
    observations only, never the test future or clean past, and scores here
    (`egotraj_bench.isolation`; docs/protocol.md#isolated-mode). Default (None): on for the
    Ray executor, off for the others. It is not part of the job key: an honest predictor
    gives the same numbers either way; the record says where it ran (`provenance.isolated`).

    `scene_limit=N` is a smoke run: every split is cut to its first N scenes (train and val
    too, for learned predictors). The limit is part of the job key (such a record is never
    taken for, nor skips, a full run) and named in the record; the leaderboard refuses it.
    """
    if on_error not in ("raise", "skip"):
        raise ValueError("on_error must be 'raise' or 'skip'")
    if timeout is not None and not timeout > 0:
        raise EgoTrajError(f"timeout must be a positive number of seconds, got {timeout!r}")
    runner = get_executor(executor, timeout=timeout, workers=workers, threads_per_worker=threads_per_worker,
                          ray_address=ray_address)  # a missing ray fails here, before planning
    if stop_by is not None and isinstance(runner, RayExecutor):
        raise EgoTrajError("a time limit needs the sequential or process executor: Ray is handed every job "
                           "at once; drop --time-limit or use --executor process")
    if isolate is None:
        isolate = isinstance(runner, RayExecutor)
    if results_dir is not None and str(results_dir) == "":
        raise EgoTrajError("the results folder is an empty path; name a folder (e.g. results), or '.' for "
                           "the current one")
    try:
        jobs = plan_jobs(benchmarks, predictors, seeds, split=split, k_list=k_list, budget=budget,
                         predictor_config=predictor_config, benchmark_options=benchmark_options,
                         stratify=stratify, batch_size=batch_size, shard=shard, generate=not dry_run,
                         progress=progress, isolate=bool(isolate), scene_limit=scene_limit)
    except PredictorBuildError as exc:
        raise log_build_failure(exc, results_dir) from None
    if dry_run:
        committed = committed_results()
        return plan_frame(jobs, results_dir, force, estimate_from=[committed] if committed else [])
    if save_predictions:
        if results_dir is None:
            raise EgoTrajError("save_predictions needs a results_dir to write the files to")
        jobs = [replace(job, save_predictions=True) for job in jobs]
    folder = Path(results_dir) if results_dir is not None else None
    if folder is None:
        warnings.warn("evaluate() without results_dir saves nothing; pass results_dir to keep the records "
                      "and skip finished jobs on rerun", stacklevel=2)
    else:
        check_writable(folder)
    records: list[dict[str, Any]] = []
    todo: list[Job] = []
    have: list[Job] = []
    beside = 0
    for job in jobs:
        existing = existing_record(job, folder) if folder is not None and not force else None
        if existing is not None:
            records.append({**existing, "_path": str(job.record_path(folder))})  # its per-agent file beside it
            have.append(job)
            continue
        todo.append(job)
        beside += bool(folder is not None and other_records(job, folder))
    if records:
        _say(f"{len(records)} job(s) skipped: their records exist (same job key; --force reruns them)", progress)
        bare = sum("predictions_file" not in r for r in records)
        if save_predictions and bare:
            _say(f"{bare} skipped job(s) have no predictions file; --force reruns them to write one", progress)
        shared = sum(not (r.get("provenance") or {}).get("isolated") for r in records)
        if isolate and shared:
            _say(f"{shared} skipped job(s) have records made without isolation; --force reruns them isolated",
                 progress)
    if beside:
        _say(f"{beside} job(s) have records with other settings or code; new records are written beside "
             "them, none is replaced", progress)
    check_training(todo, folder, max_training_jobs)
    reusing = predicting_only(todo, [job for job, record in zip(have, records, strict=True) if fit_kept(record)])
    todo = cost_order(todo, folder, reusing)
    failures: dict[str, JobFailure] = {}
    finished = saved = 0
    bar = tqdm(total=len(todo), desc="evaluate", unit="job", disable=not progress or not todo)
    git_revision()  # cached before the workers fork: every record names the tree this run started from
    not_started: list[Job] = []
    outcomes = runner.map(run_job, todo if stop_by is None else _ending_by(todo, stop_by, folder, not_started, reusing))
    try:
        for job, outcome in outcomes:
            bar.update(1)
            finished += 1
            if isinstance(outcome, JobFailure):
                failures[str(job)] = outcome
                where = f" (traceback in {_write_failure(outcome, folder)})" if folder is not None else ""
                _say(f"failed: {job}: {outcome.message}{where}", progress)
                if on_error == "raise":
                    break
                continue
            if folder is not None:
                try:
                    outcome = save_record(outcome, job.record_path(folder), overwrite=force)
                    saved += 1
                except RecordExistsError:  # another run of this job finished first: keep its record
                    kept = existing_record(job, folder)
                    if kept is None:  # pragma: no cover - removed again in between
                        raise
                    outcome = kept
                    _say(f"{job}: another run saved this job's record meanwhile; kept it", progress)
                except OSError as exc:  # a full disk, a folder made read-only meanwhile: say which, keep the rest
                    raise EgoTrajError(f"could not save the record of {job} in {folder} ({exc.strerror or exc}); "
                                       f"the {saved} record(s) this run saved before it are kept: fix that and "
                                       "rerun to continue") from exc
                job.failure_path(folder).unlink(missing_ok=True)
            if on_record is not None:
                on_record(job, outcome)
            outcome = {key: value for key, value in outcome.items() if key not in PRIVATE_KEYS}
            if folder is not None:  # as `leaderboard.read_folder` gives it: the leaderboard finds the per-agent file
                outcome["_path"] = str(job.record_path(folder))
            records.append(outcome)
            k = max(job.k_list)
            value = outcome["metrics"].get(f"minADE@{k}")
            bar.set_postfix_str(f"{job.predictor}/{job.benchmark} minADE@{k}="
                                f"{value if value is None else round(value, 3)}")
    finally:
        outcomes.close()
        bar.close()
    if not_started:
        _say(f"{len(not_started)} job(s) not started: their estimates end after the time limit "
             f"({_clock(stop_by)}); a rerun runs them", progress)
    if failures:
        messages = {name: failure.message for name, failure in failures.items()}
        if on_error == "raise":
            raise EvaluationError(messages, not_run=len(todo) - finished)
        for name, message in messages.items():
            warnings.warn(f"{name} failed: {message}", JobFailedWarning, stacklevel=2)
    order = {job.key: i for i, job in enumerate(jobs)}
    records.sort(key=lambda r: order.get(r.get("job_key"), len(order)))
    frame = records_to_frame(records)
    frame.attrs["records"] = list(records)
    frame.attrs["failures"] = {name: failure.message for name, failure in failures.items()}
    frame.attrs["not_started"] = [str(job) for job in not_started]
    return frame


def check_training(todo: Sequence[Job], folder: Path | None, max_training_jobs: int | None) -> None:
    """Refuse, before any work, to train models whose records would not be saved, or more
    models than `max_training_jobs` without being asked (the message gives the plan's size)."""
    learned = [job for job in todo if job.learned]
    if not learned:
        return
    committed = committed_results()
    frame = plan_frame(learned, folder, estimate_from=[committed] if committed else [])
    known = frame["estimate_s"].dropna()
    # a sweep level fits on its base's train/val: one fit per (predictor, config, base, seed, budget)
    memo: dict[tuple[str, str], str] = {}
    fits = {fit_of(job, memo) for job in learned}
    extra = len(learned) - len(fits)
    size = (f"{len(fits)} training job(s) of {len(todo)} to run"
            + (f" ({extra} more score extra test sets from those fits)" if extra else "") + ": ") + (
        f"about {known.sum() / 3600:.1f} h of job time by earlier records"
        + (f", {len(learned) - len(known)} without an estimate" if len(known) < len(learned) else "")
        if len(known) else "none with an earlier record to estimate from")
    if folder is None:
        raise PlanError(f"this plan trains models ({size}) but results_dir is not set, so nothing would be saved; "
                        "pass results_dir='results' (reruns then skip finished jobs), or dry_run=True to see the plan")
    if max_training_jobs is not None and len(fits) > max_training_jobs:
        raise PlanError(f"this plan is large ({size}), more than max_training_jobs={max_training_jobs}; pass "
                        "max_training_jobs=None to run it (CLI: --yes), or see it first with dry_run=True "
                        "(CLI: --dry-run); a rerun skips finished jobs")


def _ending_by(jobs: Sequence[Job], stop_by: float, folder: Path | None, not_started: list[Job],
               reusing: Collection[int] = ()) -> Iterator[Job]:
    """The jobs, each decided only when a worker asks for it: started if its estimate ends by
    `stop_by` (or it has none and time is left), else put in `not_started`. Deciding late lets
    short jobs fill the last minutes that a long one no longer fits. Jobs whose `id` is in
    `reusing` predict from a model another job trains (`predicting_only`)."""
    for job in jobs:
        if not ends_in_time(now(), estimate_seconds(job, folder, id(job) in reusing), stop_by):
            not_started.append(job)
            continue
        yield job


def now() -> float:
    """The clock of time limits (`stop_by`, `--time-limit`): `time.time()`; tests replace it."""
    return time.time()


def ends_in_time(now: float, seconds: float | None, stop_by: float) -> bool:
    """The time-limit rule, shared with the run file's replay: a job starting `now` with an
    estimate of `seconds` ends by `stop_by`; without an estimate, it may start while time is left."""
    return now < stop_by and (seconds is None or now + seconds <= stop_by)


def _clock(when: float | None) -> str:
    return "" if when is None else datetime.fromtimestamp(when, timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
