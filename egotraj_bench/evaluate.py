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
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import replace
from datetime import datetime, timezone
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from egotraj_bench import benchmarks as bench_mod
from egotraj_bench.errors import EgoTrajError
from egotraj_bench.executors import JOB_BARS_ENV, Executor, JobFailure, RayExecutor, get_executor
from egotraj_bench.fileio import atomic_write_text
from egotraj_bench.jobs import Job, plan_jobs, resolve
from egotraj_bench.metrics import DEFAULT_K, MetricAccumulator, row_kinds
from egotraj_bench.records import (
    RECORD_SCHEMA,
    RecordError,
    read_record,
    records_to_frame,
    write_per_agent,
    write_record,
)
from egotraj_bench.registry import make_predictor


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


def environment() -> dict[str, str]:
    versions = {"python": platform.python_version(), "numpy": np.__version__, "pandas": pd.__version__}
    if "torch" in sys.modules:
        versions["torch"] = sys.modules["torch"].__version__
    return versions


# ------------------------------------------------------------------------------- a job
def run_job(job: Job) -> dict[str, Any]:
    """Fit (if learned), predict the split batch by batch, and return the result record."""
    from egotraj_bench.predictor import check_prediction

    if not job.identity:
        job = resolve(job)
    revision = git_revision()  # the tree the job starts from, not the one it ends in (a run outlives edits)
    started = time.perf_counter()
    benchmark = bench_mod.get(job.benchmark, **job.benchmark_options)
    test = benchmark.load(job.split)
    if test.num_scenes == 0:
        raise EgoTrajError(f"{job.benchmark}/{job.split} has no scenes: nothing to evaluate")
    predictor = make_predictor(job.predictor, **job.predictor_config)
    used = {job.split: dict(test.provenance.get("sha256", {}))}
    if predictor.learned:
        train, val = benchmark.load("train"), benchmark.load("val")
        used.update({"train": dict(train.provenance.get("sha256", {})), "val": dict(val.provenance.get("sha256", {}))})
    if used != job.identity["data_sha256"]:
        raise EgoTrajError(f"the data of {job.benchmark} changed since the run was planned "
                           f"(planned {job.identity['data_sha256']}, found {used}); rerun to plan again")
    if predictor.learned:
        quiet = {"progress": False} if os.environ.get(JOB_BARS_ENV) == "0" and _takes_progress(predictor) else {}
        predictor = predictor.fit(train, val, seed=job.seed, budget=job.budget or "cpu", **quiet) or predictor
    predictor.seed(job.seed)
    accumulator = MetricAccumulator(job.k_list)
    k_max = max(job.k_list)
    kept: list[Any] = []
    for index, obs in test.batches(job.batch_size):
        truth = test.subset(index)
        prediction = check_prediction(predictor.predict(obs, k_max), obs, k_max, job.predictor)
        if job.save_predictions:
            kept.append(prediction)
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
        },
        "created": datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "elapsed_s": round(time.perf_counter() - started, 3),
    }
    if predictor.learned and getattr(predictor, "training_summary", None):
        record["training"] = predictor.training_summary
    if job.stratify and test.strata:
        record["strata"] = accumulator.compute_strata(test.strata)
    record[PER_AGENT_KEY] = per_agent_errors(accumulator)
    record[ROW_KINDS_KEY] = (row_kinds(test.is_ego, test.valid), dict(test.provenance.get("sha256", {})))
    if job.save_predictions:  # taken off the record and written beside it by `save_record`
        scores = None if any(p.scores is None for p in kept) else np.concatenate([p.scores for p in kept])
        record[PREDICTIONS_KEY] = (np.concatenate([p.trajectories for p in kept]), scores, used[job.split])
    return record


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
    `<stem>.agents.npz` (see `records.write_per_agent`), kept predictions to
    `<stem>.predictions.npz`; the JSON names each file and its sha256."""
    record = dict(record)
    arrays = record.pop(PER_AGENT_KEY, None)
    if arrays:
        record["per_agent"] = write_per_agent(arrays, path)
    kinds = record.pop(ROW_KINDS_KEY, None)
    if arrays and kinds is not None:  # which rows are ego / complete / incomplete (leaderboard/rows.py)
        from egotraj_bench.leaderboard import rows

        rows.write_rows(kinds[0], rows.rows_file(path.parent.parent, record["split"], rows.checksum_of(kinds[1])))
    if PREDICTIONS_KEY in record:
        record["predictions_file"] = _save_predictions(record.pop(PREDICTIONS_KEY), record, path)
    write_record(record, path, overwrite=overwrite)
    return record


def _save_predictions(kept: tuple, record: dict[str, Any], path: Path) -> dict[str, str]:
    from egotraj_bench.data.l2 import sha256_of
    from egotraj_bench.predictions import write_predictions

    trajectories, scores, checksums = kept
    target = path.with_name(path.stem + ".predictions.npz")
    write_predictions(target, trajectories, scores, benchmark=record["benchmark"], split=record["split"],
                      data_sha256=checksums)
    return {"file": target.name, "sha256": sha256_of(target)}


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
    return record


def other_records(job: Job, folder: Path) -> list[Path]:
    """Records of the same predictor, benchmark, split and seed with another job key."""
    own = job.record_path(folder).name
    pattern = f"{job.split}-seed{job.seed}-*.json"
    return sorted(p for p in (folder / job.benchmark / job.predictor).glob(pattern) if p.name != own)


def estimate(job: Job, folder: Path | None) -> tuple[float | None, str | None]:
    """Seconds a job should take and where that comes from: the median elapsed time of the
    closest group of earlier records of its predictor in the folder. Closest is this
    benchmark, then its suite (its sibling folds), with the same budget ("same budget"),
    then with another ("other budget"); only then other suites ("other suite"), whose data
    can be several times larger or smaller (a clean ETH-UCY fold trains on ~6x the rows of its
    simulated ego-view twin, which outweighs a longer schedule). (None, None) without any."""
    if folder is None:
        return None, None
    suite = bench_mod.suite_of(job.benchmark)
    times: dict[tuple[bool, bool, bool], list[float]] = {}  # (other suite, other budget, sibling): min is closest
    for path in Path(folder).glob(f"*/{job.predictor}/*.json"):
        try:
            record = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        value = record.get("elapsed_s") if isinstance(record, dict) else None
        if isinstance(value, (int, float)):
            here = path.parent.parent.name == job.benchmark
            near = here or (suite is not None and record.get("suite") == suite)
            times.setdefault((not near, record.get("budget") != job.budget, not here), []).append(float(value))
    if not times:
        return None, None
    far, other_budget, _ = closest = min(times)
    source = "other suite" if far else "other budget" if other_budget else "same budget"
    return float(np.median(times[closest])), source


def estimate_seconds(job: Job, folder: Path | None) -> float | None:
    """`estimate` without its source."""
    return estimate(job, folder)[0]


def plan_frame(jobs: Sequence[Job], results_dir: str | os.PathLike | None = None, force: bool = False) -> pd.DataFrame:
    """What a run would do: one row per job with its key, status (run/skip) and estimate."""
    folder = Path(results_dir) if results_dir is not None else None
    rows = []
    for job in jobs:
        done = folder is not None and not force and job.record_path(folder).exists()
        rows.append({"predictor": job.predictor, "benchmark": job.benchmark, "split": job.split,
                     "seed": job.seed, "budget": job.budget, "key": job.key,
                     "status": "skip (record exists)" if done else "run",
                     "estimate_s": None if done else estimate_seconds(job, folder)})
    return pd.DataFrame(rows, columns=["predictor", "benchmark", "split", "seed", "budget", "key", "status",
                                       "estimate_s"])


def cost_order(jobs: Sequence[Job], folder: Path | None) -> list[Job]:
    """Classical jobs first, cheapest first (seconds each: their records land at once), then
    learned ones longest first, so a pool of workers ends on short jobs instead of one
    worker waiting alone on the longest (the LPT rule); a job without an estimate counts as
    longest. A stopped run loses little by it: training resumes from its checkpoints."""
    def cost(job: Job) -> tuple[int, float]:
        estimate = estimate_seconds(job, folder)
        seconds = estimate if estimate is not None else float("inf")
        return int(job.learned), -seconds if job.learned else seconds

    return sorted(jobs, key=cost)


def _write_failure(failure: JobFailure, folder: Path) -> Path:
    job = failure.job
    text = (f"job: {job}\nkey: {job.key}\nkind: {failure.kind}\nmessage: {failure.message}\n"
            f"when: {datetime.now(timezone.utc).strftime('%Y-%m-%dT%H:%M:%SZ')}\n"
            f"identity: {json.dumps(job.identity, sort_keys=True)}\n\n{failure.traceback}")
    return atomic_write_text(job.failure_path(folder), text)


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
    jobs = plan_jobs(benchmarks, predictors, seeds, split=split, k_list=k_list, budget=budget,
                     predictor_config=predictor_config, benchmark_options=benchmark_options,
                     stratify=stratify, batch_size=batch_size, shard=shard)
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
    beside = 0
    for job in jobs:
        existing = existing_record(job, folder) if folder is not None and not force else None
        if existing is not None:
            records.append(existing)
            continue
        todo.append(job)
        beside += bool(folder is not None and other_records(job, folder))
    if records:
        _say(f"{len(records)} job(s) skipped: their records exist (same job key; --force reruns them)", progress)
        bare = sum("predictions_file" not in r for r in records)
        if save_predictions and bare:
            _say(f"{bare} skipped job(s) have no predictions file; --force reruns them to write one", progress)
    if beside:
        _say(f"{beside} job(s) have records with other settings or code; new records are written beside "
             "them, none is replaced", progress)
    todo = cost_order(todo, folder)
    failures: dict[str, JobFailure] = {}
    finished = 0
    bar = tqdm(total=len(todo), desc="evaluate", unit="job", disable=not progress or not todo)
    git_revision()  # cached before the workers fork: every record names the tree this run started from
    not_started: list[Job] = []
    outcomes = runner.map(run_job, todo if stop_by is None else _ending_by(todo, stop_by, folder, not_started))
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
                outcome = save_record(outcome, job.record_path(folder), overwrite=force)
                job.failure_path(folder).unlink(missing_ok=True)
            if on_record is not None:
                on_record(job, outcome)
            outcome = {key: value for key, value in outcome.items() if key not in PRIVATE_KEYS}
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


def _ending_by(jobs: Sequence[Job], stop_by: float, folder: Path | None, not_started: list[Job]) -> Iterator[Job]:
    """The jobs, each decided only when a worker asks for it: started if its estimate ends by
    `stop_by` (or it has none and time is left), else put in `not_started`. Deciding late lets
    short jobs fill the last minutes that a long one no longer fits."""
    for job in jobs:
        if not ends_in_time(time.time(), estimate_seconds(job, folder), stop_by):
            not_started.append(job)
            continue
        yield job


def ends_in_time(now: float, seconds: float | None, stop_by: float) -> bool:
    """The time-limit rule, shared with the run file's replay: a job starting `now` with an
    estimate of `seconds` ends by `stop_by`; without an estimate, it may start while time is left."""
    return now < stop_by and (seconds is None or now + seconds <= stop_by)


def _clock(when: float | None) -> str:
    return "" if when is None else datetime.fromtimestamp(when, timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
