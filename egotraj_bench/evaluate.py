"""Evaluation: every (predictor, benchmark, seed) job into one JSON result record.

A record holds the metrics and everything needed to trust them: package version, git
revision, benchmark version, data checksums, seed, predictor config and training budget.
Records are written atomically as each job finishes, so a killed run keeps every finished
job, and a rerun skips jobs whose record already exists (same job key). Jobs run through an
`Executor`; `sequential` and a local `process` pool are built in, and another engine (Ray,
Slurm) plugs in by implementing `Executor.map`.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import os
import platform
import subprocess
import sys
import time
import warnings
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from datetime import datetime, timezone
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from egotraj_bench import benchmarks as bench_mod
from egotraj_bench.errors import DataNotFoundError, EgoTrajError
from egotraj_bench.fileio import atomic_open
from egotraj_bench.metrics import DEFAULT_K, MetricAccumulator
from egotraj_bench.registry import list_predictors, make_predictor, predictor_registry

RECORD_SCHEMA = 1


class EvaluationError(EgoTrajError):
    """Some jobs failed; the finished ones are saved. `failures` maps job to message."""

    def __init__(self, failures: dict[str, str]):
        self.failures = failures
        lines = "\n".join(f"  {job}: {msg}" for job, msg in failures.items())
        super().__init__(f"{len(failures)} evaluation job(s) failed (finished jobs are saved):\n{lines}")


@dataclass(frozen=True)
class Job:
    """One unit of work: one predictor on one benchmark split with one seed."""

    predictor: str
    benchmark: str
    seed: int = 0
    split: str = "test"
    k_list: tuple[int, ...] = DEFAULT_K
    budget: str | None = "cpu"
    predictor_config: dict[str, Any] = field(default_factory=dict)
    benchmark_options: dict[str, Any] = field(default_factory=dict)
    stratify: bool = False
    batch_size: int = 256

    @property
    def key(self) -> str:
        """Hash of every input that changes the numbers (not of batch size or options paths)."""
        payload = {
            "predictor": self.predictor, "benchmark": self.benchmark, "seed": self.seed,
            "split": self.split, "k_list": list(self.k_list), "budget": self.budget,
            "config": self.predictor_config, "stratify": self.stratify,
        }
        return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()[:16]

    def record_path(self, results_dir: Path) -> Path:
        safe = self.predictor.replace("/", "_")
        return results_dir / self.benchmark / safe / f"{self.split}-seed{self.seed}.json"

    def __str__(self) -> str:
        return f"{self.predictor} on {self.benchmark}/{self.split} seed {self.seed}"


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

    started = time.perf_counter()
    benchmark = bench_mod.get(job.benchmark, **job.benchmark_options)
    test = benchmark.load(job.split)
    predictor = make_predictor(job.predictor, **job.predictor_config)
    data_sha = dict(test.provenance.get("sha256", {}))
    if predictor.learned:
        train, val = benchmark.load("train"), benchmark.load("val")
        data_sha.update(train.provenance.get("sha256", {}))
        data_sha.update(val.provenance.get("sha256", {}))
        predictor = predictor.fit(train, val, seed=job.seed, budget=job.budget or "cpu") or predictor
    predictor.seed(job.seed)
    accumulator = MetricAccumulator(job.k_list)
    k_max = max(job.k_list)
    for index, obs in test.batches(job.batch_size):
        truth = test.subset(index)
        prediction = check_prediction(predictor.predict(obs, k_max), obs, k_max, job.predictor)
        accumulator.update(
            prediction.trajectories, prediction.scores, truth.future, truth.seq_start_end,
            is_ego=truth.is_ego, history=truth.history, past=truth.past, valid=truth.valid,
            predicted_history=prediction.history,
        )
    record: dict[str, Any] = {
        "schema": RECORD_SCHEMA,
        "job_key": job.key,
        "predictor": job.predictor,
        "benchmark": job.benchmark,
        "suite": benchmark.suite,
        "split": job.split,
        "seed": job.seed,
        "budget": job.budget if predictor.learned else None,
        "k_list": list(job.k_list),
        "num_scenes": test.num_scenes,
        "num_agents": test.num_agents,
        "metrics": accumulator.compute(),
        "predictor_config": predictor.get_config(),
        "provenance": {
            "package_version": package_version(),
            "git_revision": git_revision(),
            "benchmark_version": benchmark.version,
            "data_sha256": data_sha,
            "ego_source": test.provenance.get("ego_source"),
            "environment": environment(),
        },
        "created": datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "elapsed_s": round(time.perf_counter() - started, 3),
    }
    if job.stratify and test.strata:
        record["strata"] = accumulator.compute_strata(test.strata)
    return record


def write_record(record: dict[str, Any], path: Path) -> None:
    """Atomic write: a reader never sees half a record, a crash leaves the old one or none."""
    with atomic_open(path, "w", encoding="utf-8") as handle:
        json.dump(_jsonable(record), handle, indent=2, sort_keys=True, allow_nan=True)
        handle.write("\n")


def read_record(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value


# ---------------------------------------------------------------------------- executors
class Executor:
    """Runs jobs and yields (job, record or exception) as each finishes."""

    def map(self, fn: Callable[[Job], dict], jobs: Sequence[Job]) -> Iterator[tuple[Job, dict | BaseException]]:
        raise NotImplementedError


class SequentialExecutor(Executor):
    def map(self, fn, jobs):
        for job in jobs:
            try:
                yield job, fn(job)
            except EgoTrajError as exc:
                yield job, exc


class ProcessExecutor(Executor):
    """A local process pool (fork on Linux, so predictors registered in the caller are seen)."""

    def __init__(self, workers: int | None = None):
        self.workers = workers or max(1, (os.cpu_count() or 1))

    def map(self, fn, jobs):
        method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
        with ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context(method)) as pool:
            futures = {pool.submit(fn, job): job for job in jobs}
            for future in as_completed(futures):
                try:
                    yield futures[future], future.result()
                except EgoTrajError as exc:
                    yield futures[future], exc


EXECUTORS: dict[str, Callable[[], Executor]] = {"sequential": SequentialExecutor, "process": ProcessExecutor}


def get_executor(executor: str | Executor) -> Executor:
    if isinstance(executor, Executor):
        return executor
    if executor not in EXECUTORS:
        raise ValueError(f"unknown executor {executor!r}; choose one of {', '.join(EXECUTORS)} or pass an Executor")
    return EXECUTORS[executor]()


# ------------------------------------------------------------------------------ evaluate
def plan_jobs(
    benchmarks: str | Sequence[str] = "all",
    predictors: str | Sequence[str] = "all",
    seeds: Iterable[int] = (0,),
    *,
    split: str = "test",
    k_list: Sequence[int] = DEFAULT_K,
    budget: str | None = "cpu",
    predictor_config: dict[str, dict[str, Any]] | None = None,
    benchmark_options: dict[str, Any] | None = None,
    stratify: bool = False,
    batch_size: int = 256,
    skip_unavailable: bool | None = None,
) -> list[Job]:
    """The job list; with benchmarks="all", benchmarks whose data is absent are skipped."""
    if skip_unavailable is None:
        skip_unavailable = benchmarks == "all"
    names = list_predictors() if predictors == "all" else ([predictors] if isinstance(predictors, str) else list(predictors))
    for name in names:
        predictor_registry.spec(name)  # unknown names fail here, before any work
    runnable = []
    for bench in bench_mod.expand(benchmarks):
        missing = data_problem(bench.id, split, benchmark_options or {})
        if missing is not None and not skip_unavailable:
            raise missing  # one clear message before any work, not one per job
        if missing is not None:
            warnings.warn(f"skipping {bench.id}: its data is not here (run `egotraj-bench download {bench.id}`)",
                          stacklevel=2)
            continue
        runnable.append(bench.id)
    config = predictor_config or {}
    return [
        Job(name, bench_id, int(seed), split, tuple(sorted(set(k_list))), budget, dict(config.get(name, {})),
            dict(benchmark_options or {}), stratify, batch_size)
        for bench_id in runnable for name in names for seed in seeds
    ]


def data_problem(benchmark_id: str, split: str = "test", options: dict[str, Any] | None = None
                 ) -> DataNotFoundError | None:
    """None when a benchmark's split loads here (data present, or generated on demand)."""
    try:
        bench_mod.get(benchmark_id, **(options or {})).load(split)
    except DataNotFoundError as exc:
        return exc
    return None


def evaluate(
    benchmarks: str | Sequence[str] = "all",
    predictors: str | Sequence[str] = "all",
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
    batch_size: int = 256,
    progress: bool = True,
) -> pd.DataFrame:
    """Evaluate predictors on benchmarks; one row per (predictor, benchmark, seed) record.

    With `results_dir`, each finished job's record is saved there at once and jobs with a
    record of the same job key are skipped (`force=True` reruns them). `on_error="raise"`
    raises `EvaluationError` after the other jobs finish; `"skip"` warns and goes on.
    """
    if on_error not in ("raise", "skip"):
        raise ValueError("on_error must be 'raise' or 'skip'")
    jobs = plan_jobs(benchmarks, predictors, seeds, split=split, k_list=k_list, budget=budget,
                     predictor_config=predictor_config, benchmark_options=benchmark_options,
                     stratify=stratify, batch_size=batch_size)
    folder = Path(results_dir) if results_dir is not None else None
    records: list[dict[str, Any]] = []
    todo: list[Job] = []
    for job in jobs:
        existing = read_record(job.record_path(folder)) if folder is not None and not force else None
        if existing is not None and existing.get("job_key") == job.key:
            records.append(existing)
        else:
            todo.append(job)
    failures: dict[str, str] = {}
    bar = tqdm(total=len(todo), desc="evaluate", unit="job", disable=not progress or not todo)
    try:
        for job, outcome in get_executor(executor).map(run_job, todo):
            bar.update(1)
            if isinstance(outcome, BaseException):
                failures[str(job)] = str(outcome)
                continue
            if folder is not None:
                write_record(outcome, job.record_path(folder))
            records.append(outcome)
            bar.set_postfix_str(f"{job.predictor}/{job.benchmark} minADE@{max(job.k_list)}="
                                f"{outcome['metrics'].get(f'minADE@{max(job.k_list)}', float('nan')):.3f}")
    finally:
        bar.close()
    if failures:
        if on_error == "raise":
            raise EvaluationError(failures)
        for job, msg in failures.items():
            warnings.warn(f"{job} failed: {msg}", stacklevel=2)
    order = {job.key: i for i, job in enumerate(jobs)}
    records.sort(key=lambda r: order.get(r.get("job_key"), len(order)))
    from egotraj_bench.leaderboard import (
        records_to_frame,  # lazy: leaderboard imports this package's fileio
    )

    frame = records_to_frame(records)
    frame.attrs["records"] = list(records)
    return frame
