"""How jobs run: in this process, or each in its own worker process.

An executor yields `(job, record)` or `(job, JobFailure)` as each job ends; any exception
inside a job becomes a failure of that job only, with its traceback. The process executor
runs every job in a fresh forked process, so a worker killed from outside (the out-of-memory
killer, a segfault in native code) costs one job, which is retried once; an optional
per-job timeout kills a hanging job. Another engine plugs in by implementing `Executor.map`.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import time
import traceback
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from multiprocessing.connection import wait
from typing import Any

from egotraj_bench.errors import EgoTrajError
from egotraj_bench.jobs import Job

Outcome = dict[str, Any]


@dataclass
class JobFailure:
    """Why one job produced no record: `kind` is error, crash or timeout."""

    job: Job
    kind: str
    message: str
    traceback: str = ""

    def __str__(self) -> str:
        return self.message


def capture(fn: Callable[[Job], Outcome], job: Job) -> Outcome | JobFailure:
    """Run one job; an exception becomes a JobFailure (Ctrl-C still stops the run)."""
    try:
        return fn(job)
    except Exception as exc:  # noqa: BLE001 - isolating every failure is the point
        text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        # our own errors are written for users; others get their type, as a traceback would
        message = text if isinstance(exc, EgoTrajError) and text else f"{type(exc).__name__}: {text}".rstrip(": ")
        return JobFailure(job, "error", message, traceback.format_exc())


class Executor:
    """Runs jobs; yields (job, record or JobFailure) as each finishes, in any order."""

    def map(self, fn: Callable[[Job], Outcome], jobs: Sequence[Job]) -> Iterator[tuple[Job, Outcome | JobFailure]]:
        raise NotImplementedError


class SequentialExecutor(Executor):
    """One job after another in this process (with a timeout, each in a child process)."""

    def __init__(self, timeout: float | None = None):
        self.timeout = timeout

    def map(self, fn, jobs):
        if self.timeout is not None:
            yield from ProcessExecutor(workers=1, timeout=self.timeout).map(fn, jobs)
            return
        for job in jobs:
            yield job, capture(fn, job)


def _child(fn: Callable[[Job], Outcome], job: Job, conn: Any) -> None:
    outcome = capture(fn, job)
    try:
        conn.send(outcome)
    except Exception as exc:  # noqa: BLE001 - an unpicklable result is this job's failure
        conn.send(JobFailure(job, "error", f"the job's result could not be sent back: {exc}",
                             traceback.format_exc()))
    conn.close()


@dataclass
class _Running:
    process: Any
    conn: Any
    job: Job
    attempt: int
    started: float


class ProcessExecutor(Executor):
    """Each job in its own forked process, `workers` at a time (fork on Linux, so
    predictors registered in the caller are seen). A dead worker's job is retried once."""

    def __init__(self, workers: int | None = None, timeout: float | None = None, retries: int = 1):
        self.workers = max(1, workers or os.cpu_count() or 1)
        self.timeout = timeout
        self.retries = retries

    def map(self, fn, jobs):
        method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
        context = multiprocessing.get_context(method)
        pending = deque((job, 0) for job in jobs)
        running: list[_Running] = []
        try:
            while pending or running:
                while pending and len(running) < self.workers:
                    job, attempt = pending.popleft()
                    receive, send = context.Pipe(duplex=False)
                    process = context.Process(target=_child, args=(fn, job, send), daemon=True)
                    process.start()
                    send.close()
                    running.append(_Running(process, receive, job, attempt, time.monotonic()))
                wait([r.conn for r in running] + [r.process.sentinel for r in running],
                     timeout=self._wait_time(running))
                for item in list(running):
                    outcome = self._poll(item)
                    if outcome is None:
                        continue
                    running.remove(item)
                    item.conn.close()
                    if isinstance(outcome, JobFailure) and outcome.kind == "crash" and item.attempt < self.retries:
                        pending.appendleft((item.job, item.attempt + 1))
                        continue
                    yield item.job, outcome
        finally:
            for item in running:  # the caller stopped early: end what is still running
                item.process.kill()
                item.process.join()
                item.conn.close()

    def _wait_time(self, running: list[_Running]) -> float | None:
        if self.timeout is None:
            return None
        now = time.monotonic()
        return max(0.0, min(r.started + self.timeout - now for r in running)) + 0.01

    def _poll(self, item: _Running) -> Outcome | JobFailure | None:
        """The job's outcome if it ended (result, crash or timeout), else None."""
        if item.conn.poll():
            try:
                outcome = item.conn.recv()
            except (EOFError, OSError):
                outcome = None
            item.process.join()
            if outcome is not None:
                return outcome
            return self._crash(item)
        if not item.process.is_alive():
            item.process.join()
            return self._crash(item)
        if self.timeout is not None and time.monotonic() - item.started > self.timeout:
            item.process.kill()
            item.process.join()
            return JobFailure(item.job, "timeout", f"timed out after {self.timeout:g} s (--timeout); "
                              "the job was stopped")
        return None

    def _crash(self, item: _Running) -> JobFailure:
        code = item.process.exitcode
        cause = ""
        if code is not None and code < 0:
            name = signal.Signals(-code).name if -code in signal.Signals._value2member_map_ else str(-code)
            cause = f" by signal {name}" + (" (killed, e.g. by the out-of-memory killer)" if -code == 9 else "")
        tries = item.attempt + 1
        return JobFailure(item.job, "crash", f"the worker process died{cause} (exit code {code}) "
                          f"after {tries} attempt{'s' if tries > 1 else ''}")


EXECUTORS: dict[str, Callable[..., Executor]] = {"sequential": SequentialExecutor, "process": ProcessExecutor}


def get_executor(executor: str | Executor, *, timeout: float | None = None) -> Executor:
    if isinstance(executor, Executor):
        return executor
    if executor not in EXECUTORS:
        raise ValueError(f"unknown executor {executor!r}; choose one of {', '.join(EXECUTORS)} or pass an Executor")
    return EXECUTORS[executor](timeout=timeout)
