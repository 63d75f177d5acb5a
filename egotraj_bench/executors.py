"""How jobs run: in this process, each in its own worker process, or as Ray tasks.

An executor yields `(job, record)` or `(job, JobFailure)` as each job ends; any exception
inside a job becomes a failure of that job only, with its traceback. The process executor
runs every job in a fresh forked process, so a worker killed from outside (the out-of-memory
killer, a segfault in native code) costs one job, which is retried once; an optional
per-job timeout kills a hanging job. The Ray executor does the same with one Ray task per
job, on a local or remote cluster (ray is imported only when it is used). Executors never
write records: `evaluate` does, in the driver, whatever ran the job. Another engine plugs
in by implementing `Executor.map`.
"""

from __future__ import annotations

import ctypes
import multiprocessing
import os
import signal
import sys
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from multiprocessing.connection import wait
from typing import Any

from egotraj_bench.errors import EgoTrajError
from egotraj_bench.jobs import Job

Outcome = dict[str, Any]

# Thread pools of torch and the BLAS libraries read these when they start.
THREAD_ENV = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")
# "0" in a worker: learned jobs train without their own tqdm bar (read by `evaluate.run_job`),
# so parallel jobs do not interleave bars; the driver keeps its one summary bar.
JOB_BARS_ENV = "EGOTRAJ_BENCH_JOB_BARS"
RAY_MISSING = "ray is not installed; pip install 'egotraj-bench[ray]'"


@dataclass
class JobFailure:
    """Why one job produced no record: `kind` is error, crash (killed: retried), exit (its process
    ended itself: not retried) or timeout."""

    job: Job
    kind: str
    message: str
    traceback: str = ""

    def __str__(self) -> str:
        return self.message


class JobExit(SystemExit):
    """`os._exit` called inside a job in the job's own process (see `exits_as_errors`)."""


@contextmanager
def exits_as_errors() -> Iterator[None]:
    """While a job runs, `os._exit` in this process raises `JobExit` (so `capture` makes it the
    job's failure) instead of ending the whole run with no message; a process the job forked
    still exits as it asks."""
    real, pid = os._exit, os.getpid()

    def guarded(code: int) -> None:
        if os.getpid() != pid:
            real(code)
        raise JobExit(code)

    os._exit = guarded  # type: ignore[assignment]
    try:
        yield
    finally:
        os._exit = real


def capture(fn: Callable[[Job], Outcome], job: Job) -> Outcome | JobFailure:
    """Run one job; an exception, `sys.exit` or `os._exit` becomes a JobFailure (Ctrl-C still
    stops the run)."""
    try:
        with exits_as_errors():
            return fn(job)
    except (Exception, SystemExit) as exc:  # noqa: BLE001 - isolating every failure is the point
        text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        # our own errors are written for users; others get their type, as a traceback would
        message = text if isinstance(exc, EgoTrajError) and text else f"{type(exc).__name__}: {text}".rstrip(": ")
        if isinstance(exc, SystemExit):
            call = "os._exit" if isinstance(exc, JobExit) else "sys.exit"
            message = f"the job called {call}({exc.code!r}); a predictor must raise an exception instead"
        # an isolated worker killed by a signal is a crash (retried, as a dead worker process is)
        kind = getattr(exc, "kind", "error")
        return JobFailure(job, kind, message, traceback.format_exc() + getattr(exc, "details", ""))


PR_SET_PDEATHSIG = 1  # linux/prctl.h


def die_with_parent() -> None:
    """End this worker process when the process that started it dies (even by SIGKILL), so
    no job runs on for nobody: the kernel's parent-death signal on Linux, elsewhere a thread
    that watches the parent."""
    parent = os.getppid()
    armed = False
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            armed = libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) == 0
        except (OSError, AttributeError):
            armed = False
    if os.getppid() != parent:  # it died before the signal was armed
        os._exit(1)
    if not armed:
        threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()


def _watch_parent(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(0.5)
    os._exit(1)


def kill_group(process: Any) -> None:
    """Kill a job's worker and every process it started (its process group: `_child` leads
    one), so a stopped job leaves nothing running."""
    pid = process.pid
    if pid is not None and pid != os.getpgrp():
        try:
            os.killpg(pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
    if process.is_alive():
        process.kill()


def limit_threads(threads: int) -> None:
    """Give this worker process `threads` CPU threads, so parallel jobs do not oversubscribe
    the cores. torch is set directly if it is loaded; if it is imported later, it reads
    OMP_NUM_THREADS (importing it here would cost every classical job a second)."""
    for name in THREAD_ENV:
        os.environ[name] = str(threads)
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(threads)


def prepare_worker(threads: int | None, job_bars: bool) -> None:
    """Set up a worker (forked child or Ray task) before its job runs."""
    if threads is not None:
        limit_threads(threads)
    os.environ[JOB_BARS_ENV] = "1" if job_bars else "0"


def _positive(value: int | None, what: str) -> int | None:
    if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
        raise EgoTrajError(f"{what} must be a whole number >= 1, got {value!r}")
    return value


class Executor:
    """Runs jobs; yields (job, record or JobFailure) as each finishes, in any order."""

    def map(self, fn: Callable[[Job], Outcome], jobs: Iterable[Job]) -> Iterator[tuple[Job, Outcome | JobFailure]]:
        """`jobs` is a list, or (with `evaluate(stop_by=...)`) an iterator to take a job from
        only when it can start: a job taken is started."""
        raise NotImplementedError


class SequentialExecutor(Executor):
    """One job after another in this process (with a timeout, each in a child process)."""

    def __init__(self, timeout: float | None = None):
        self.timeout = timeout

    def map(self, fn, jobs):
        if self.timeout is not None:
            runner = ProcessExecutor(workers=1, timeout=self.timeout)
            runner.threads = None  # one job at a time keeps torch's default, as without a timeout
            yield from runner.map(fn, jobs)
            return
        for job in jobs:
            yield job, capture(fn, job)


def _child(fn: Callable[[Job], Outcome], job: Job, conn: Any, threads: int | None, job_bars: bool) -> None:
    # a forked child inherits the CLI's SIGTERM-as-Ctrl-C handler: a terminated worker just
    # dies (its parent ends the run; the job is rerun next time), it writes no failure
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        os.setpgid(0, 0)  # its own process group: a timeout kills the processes the job started too
    except OSError:
        pass
    die_with_parent()
    prepare_worker(threads, job_bars)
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
    predictors registered in the caller are seen). A dead worker's job is retried once.

    Each worker gets `threads_per_worker` torch/BLAS threads, so that workers x threads
    stays within the cores: by default one worker per core with one thread each, or
    cores // workers threads when `workers` is given. With several workers the learned
    jobs' training bars are off (they would interleave); `evaluate` keeps its summary bar.
    """

    def __init__(self, workers: int | None = None, timeout: float | None = None, retries: int = 1,
                 threads_per_worker: int | None = None):
        cores = os.cpu_count() or 1
        self.workers = _positive(workers, "workers") or cores
        self.threads: int | None = _positive(threads_per_worker, "threads per worker") \
            or max(1, cores // self.workers)
        self.timeout = timeout
        self.retries = retries

    def map(self, fn, jobs):
        method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
        context = multiprocessing.get_context(method)
        fresh = iter(jobs)  # taken one at a time as a worker frees: `evaluate --time-limit` decides then
        retries: deque[tuple[Job, int]] = deque()
        running: list[_Running] = []
        try:
            while True:
                while len(running) < self.workers:
                    if retries:
                        job, attempt = retries.popleft()
                    else:
                        job, attempt = next(fresh, None), 0
                        if job is None:
                            break
                    receive, send = context.Pipe(duplex=False)
                    process = context.Process(target=_child, daemon=True,
                                              args=(fn, job, send, self.threads, self.workers == 1))
                    process.start()
                    try:
                        os.setpgid(process.pid, process.pid)  # as the child does: whichever runs first
                    except OSError:
                        pass
                    send.close()
                    running.append(_Running(process, receive, job, attempt, time.monotonic()))
                if not running:
                    return
                wait([r.conn for r in running] + [r.process.sentinel for r in running],
                     timeout=self._wait_time(running))
                for item in list(running):
                    outcome = self._poll(item)
                    if outcome is None:
                        continue
                    running.remove(item)
                    item.conn.close()
                    kill_group(item.process)  # anything the job left running ends with it
                    if isinstance(outcome, JobFailure) and outcome.kind == "crash" and item.attempt < self.retries:
                        retries.append((item.job, item.attempt + 1))
                        continue
                    yield item.job, outcome
        finally:
            for item in running:  # the caller stopped early: end what is still running
                kill_group(item.process)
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
            kill_group(item.process)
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
        if code is not None and code >= 0:  # it ended itself: no retry would do better
            return JobFailure(item.job, "exit", f"the worker process exited with code {code} before it sent a "
                              "result (did the job call os._exit or end its process? a predictor must raise an "
                              "exception instead)")
        return JobFailure(item.job, "crash", f"the worker process died{cause} (exit code {code}) "
                          f"after {tries} attempt{'s' if tries > 1 else ''}")


def import_ray() -> Any:
    """ray, imported only when the Ray executor is used (it is an optional extra)."""
    try:
        import ray
    except ImportError as exc:
        raise EgoTrajError(RAY_MISSING) from exc
    return ray


STARTED = "started"


def _ray_task(fn: Callable[[Job], Outcome], job: Job, threads: int) -> Iterator[str | Outcome | JobFailure]:
    """One job inside a Ray worker: torch gets the CPUs the task declared, no training bar.
    A generator task: it first says it started (the driver's timeout clock starts then,
    not while the task waits for a worker), then yields the outcome."""
    yield STARTED
    prepare_worker(threads, job_bars=False)
    yield capture(fn, job)


@dataclass
class _RayRunning:
    job: Job
    attempt: int
    started: float | None = None  # when the task began running in its worker


class RayExecutor(Executor):
    """Each job is one Ray task declaring `cpus_per_task` CPUs (and the GPUs `resources`
    gives it); every task is handed to Ray at once, which schedules (and autoscales), and
    the results come back to the driver, which writes the records.

    Connects to `address` (or $RAY_ADDRESS) if given, else uses Ray if this process has
    already initialised it, else starts a local cluster of `local_cpus` CPUs (default: all
    cores) and shuts it down at the end. An exception in a job is its failure ("error",
    with the remote traceback); a worker or node that dies is retried `retries` times, then
    is a "crash"; with `timeout`, a task running longer (counted from when it started in its
    worker) is cancelled with force and is a "timeout".
    """

    def __init__(self, address: str | None = None, timeout: float | None = None, retries: int = 1,
                 cpus_per_task: int | None = None, local_cpus: int | None = None):
        self.ray = import_ray()
        self.address = address or os.environ.get("RAY_ADDRESS") or None
        if self.address and local_cpus is not None:
            raise EgoTrajError("the number of workers sizes a local Ray cluster; a cluster you connect to "
                               "(--ray-address / RAY_ADDRESS) has its own size")
        self.cpus_per_task = _positive(cpus_per_task, "threads per worker") or 1
        self.local_cpus = _positive(local_cpus, "workers")
        self.timeout = timeout
        self.retries = retries

    def resources(self, job: Job) -> dict[str, Any]:
        """The Ray resources one job's task declares: one GPU for a job asked to run on CUDA
        (`--device cuda`), so Ray places it on a node that has one; `auto` asks for none."""
        on_gpu = job.predictor_config.get("device") == "cuda"
        return {"num_cpus": self.cpus_per_task, "num_gpus": 1 if on_gpu else 0}

    def _start(self) -> bool:
        """Connect or start a cluster; True when this call started it (and must shut it down)."""
        ray = self.ray
        if ray.is_initialized():
            return False
        if self.address:
            ray.init(address=self.address)
        else:
            ray.init(num_cpus=self.local_cpus or os.cpu_count() or 1, include_dashboard=False)
        return True

    def _submit(self, task: Any, fn: Callable[[Job], Outcome], job: Job) -> Any:
        return task.options(**self.resources(job), max_retries=0, retry_exceptions=False) \
            .remote(fn, job, self.cpus_per_task)

    def map(self, fn, jobs):
        jobs = list(jobs)
        if not jobs:
            return  # nothing to run: no cluster to start
        ray = self.ray
        started_here = self._start()
        task = ray.remote(_ray_task)
        running = {self._submit(task, fn, job): _RayRunning(job, 0) for job in jobs}  # generator -> job
        try:
            while running:
                ready, _ = ray.wait(list(running), num_returns=1, timeout=self._wait_time(running))
                for gen in ready:
                    item = running[gen]
                    outcome = self._next(gen, item)
                    if isinstance(outcome, str):  # STARTED
                        item.started = time.monotonic()
                        continue
                    del running[gen]
                    if isinstance(outcome, JobFailure) and outcome.kind == "crash" and item.attempt < self.retries:
                        running[self._submit(task, fn, item.job)] = _RayRunning(item.job, item.attempt + 1)
                        continue
                    yield item.job, outcome
                for gen, item in list(running.items()):
                    if self.timeout is not None and item.started is not None \
                            and time.monotonic() - item.started > self.timeout:
                        ray.cancel(gen, force=True)
                        del running[gen]
                        yield item.job, JobFailure(item.job, "timeout", f"timed out after {self.timeout:g} s "
                                                   "(--timeout); the Ray task was cancelled")
        finally:
            for gen in running:  # the caller stopped early: end what is still running
                ray.cancel(gen, force=True)
            if started_here:
                ray.shutdown()

    def _wait_time(self, running: dict[Any, _RayRunning]) -> float | None:
        """Until the first running task is overdue; None (until something happens) if none can be."""
        began = [item.started for item in running.values() if item.started is not None]
        if self.timeout is None or not began:
            return None
        return max(0.0, min(began) + self.timeout - time.monotonic()) + 0.01

    def _next(self, gen: Any, item: _RayRunning) -> str | Outcome | JobFailure:
        """The task's next value (STARTED, then its outcome), or why there is none."""
        errors = self.ray.exceptions
        lost = tuple(getattr(errors, name) for name in (
            "WorkerCrashedError", "NodeDiedError", "LocalRayletDiedError", "OutOfMemoryError",
            "ObjectLostError", "OwnerDiedError", "TaskUnschedulableError") if hasattr(errors, name))
        job = item.job
        tries = f"after {item.attempt + 1} attempt{'s' if item.attempt else ''}"
        try:
            return self.ray.get(next(gen))
        except StopIteration:
            return JobFailure(job, "error", "the Ray task ended without a result")
        except lost as exc:
            return JobFailure(job, "crash", f"the Ray worker running the job was lost {tries} "
                              f"({type(exc).__name__}: {_first_line(exc)})", str(exc))
        except errors.RayTaskError as exc:  # the task raised past `capture`: a system exit or the like
            if isinstance(getattr(exc, "cause", None), (SystemExit, KeyboardInterrupt)):
                return JobFailure(job, "crash", f"the Ray worker exited {tries} "
                                  f"({type(exc.cause).__name__}: {exc.cause})", str(exc))
            return JobFailure(job, "error", f"{type(exc).__name__}: {_first_line(exc)}", str(exc))


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else ""


EXECUTORS: dict[str, Callable[..., Executor]] = {
    "sequential": SequentialExecutor, "process": ProcessExecutor, "ray": RayExecutor,
}


def get_executor(executor: str | Executor, *, timeout: float | None = None, workers: int | None = None,
                 threads_per_worker: int | None = None, ray_address: str | None = None) -> Executor:
    """An executor by name with its resources: `workers` x `threads_per_worker` for the
    process executor (and the size of a local Ray cluster, in CPUs per task), `ray_address`
    for Ray. The sequential executor keeps torch's default threads."""
    if isinstance(executor, Executor):
        if workers is not None or threads_per_worker is not None or ray_address is not None:
            raise EgoTrajError("workers, threads_per_worker and ray_address configure a named executor; "
                               "set them on the Executor you pass instead")
        return executor
    if executor not in EXECUTORS:
        raise ValueError(f"unknown executor {executor!r}; choose one of {', '.join(EXECUTORS)} or pass an Executor")
    if executor == "ray":
        local = None if workers is None else workers * (threads_per_worker or 1)
        return RayExecutor(ray_address, timeout=timeout, cpus_per_task=threads_per_worker, local_cpus=local)
    if ray_address is not None:
        raise EgoTrajError("--ray-address needs --executor ray")
    if executor == "sequential":
        if workers is not None or threads_per_worker is not None:
            raise EgoTrajError("--workers and --threads-per-worker need --executor process or ray "
                               "(the sequential executor runs one job at a time with torch's default threads)")
        return SequentialExecutor(timeout=timeout)
    return ProcessExecutor(workers=workers, timeout=timeout, threads_per_worker=threads_per_worker)
