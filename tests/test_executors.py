"""Executors and scale-out: sharding partitions a plan by job key, process workers get
their thread budget and no training bars, and the Ray executor (where ray is installed)
gives the same records as the sequential one, with the same fault isolation and resumption."""

from __future__ import annotations

import importlib
import os
import signal
import sys
import time

import pytest
import torch
from egotraj_bench.predictors.classical import ConstantVelocity

import egotraj_bench as eb
from egotraj_bench.jobs import PlanError, parse_shard, plan_jobs
from egotraj_bench.records import read_record
from egotraj_bench.registry import predictor_registry
from tests.fixtures import write_tbd

TBD = "EgoTraj-TBD-v0"
CLASSICAL = ["cv", "kalman", "interp-cv"]
evaluate_module = importlib.import_module("egotraj_bench.evaluate")  # the module, not the function


@pytest.fixture
def tbd_options(tmp_path):
    return {"data_dir": str(write_tbd(tmp_path / "egotraj", num_scenes=12))}


# ------------------------------------------------------------ predictors used by the tests
class Marked(ConstantVelocity):
    """Constant velocity that takes a `marker` file path in its config (the tests' probe)."""

    own_keys = (*ConstantVelocity.own_keys, "marker")


class Raises(Marked):
    def predict(self, obs, k):
        raise RuntimeError("boom in predict")


class Killed(Marked):
    """Kills its own worker; counts its attempts in the file `config["marker"]`."""

    def predict(self, obs, k):
        with open(self.config["marker"], "a") as handle:
            handle.write("x")
        os.kill(os.getpid(), signal.SIGKILL)


class Hangs(Marked):
    """Writes its process id to `config["marker"]`, then hangs."""

    def predict(self, obs, k):
        with open(self.config["marker"], "w") as handle:
            handle.write(str(os.getpid()))
        time.sleep(600)


class Threads(Marked):
    """Writes the threads torch has and OMP_NUM_THREADS, once per predict call."""

    def predict(self, obs, k):
        with open(self.config["marker"], "a") as handle:
            handle.write(f"{torch.get_num_threads()} {os.environ.get('OMP_NUM_THREADS')}\n")
        return super().predict(obs, k)


class Learns(Marked):
    """A 'learned' predictor that writes the `progress` its fit was given."""

    learned = True

    def fit(self, train, val=None, *, seed=0, budget="cpu", progress=True, **options):
        with open(self.config["marker"], "a") as handle:
            handle.write(f"{progress}\n")
        return super().fit(train, val, seed=seed, budget=budget)


TEST_PREDICTORS = {"raises": Raises, "killed": Killed, "hangs": Hangs, "threads": Threads, "learns": Learns}


def register_test_predictors() -> None:
    """Runs in the driver and, as Ray's worker setup hook, in every Ray worker (imported
    here, not at the top, so a worker registers into its own registry, not a pickled copy)."""
    from egotraj_bench.registry import predictor_registry

    for name, cls in TEST_PREDICTORS.items():
        predictor_registry.register(name, cls, replace=True)


@pytest.fixture
def test_predictors():
    register_test_predictors()
    yield
    for name in TEST_PREDICTORS:
        predictor_registry.unregister(name)


# ------------------------------------------------------------------------------ sharding
def keys(jobs):
    return [job.key for job in jobs]


def test_shards_partition_the_plan_whatever_the_order_of_ids(tbd_options):
    full = plan_jobs(TBD, CLASSICAL, seeds=[0, 1, 2, 3], benchmark_options=tbd_options)
    assert len(full) == 12
    for count in (1, 2, 3, 5):
        shards = [keys(plan_jobs(TBD, CLASSICAL, seeds=[0, 1, 2, 3], benchmark_options=tbd_options,
                                 shard=(index, count))) for index in range(count)]
        assert sorted(k for shard in shards for k in shard) == sorted(keys(full))  # union, no overlap
        if count == 3:
            assert sum(bool(shard) for shard in shards) > 1  # really split, not all in one
        reordered = [set(keys(plan_jobs(TBD, CLASSICAL[::-1], seeds=[3, 1, 2, 0], benchmark_options=tbd_options,
                                        shard=f"{index}/{count}"))) for index in range(count)]
        assert reordered == [set(shard) for shard in shards]


@pytest.mark.parametrize("bad", ["2/2", "-1/2", "1", "a/b", "0/0", "1/2/3", (3, 2), (0.5, 2)])
def test_a_bad_shard_is_refused(bad, tbd_options):
    with pytest.raises(PlanError, match=r"shard must be I/N with 0 <= I < N \(0-based"):
        plan_jobs(TBD, ["cv"], benchmark_options=tbd_options, shard=bad)


def test_parse_shard():
    assert parse_shard("0/4") == (0, 4) and parse_shard((3, 4)) == (3, 4) and parse_shard(None) is None


def test_shards_write_into_one_folder_and_add_up_to_the_full_run(tbd_options, tmp_path):
    results = tmp_path / "results"
    for index in range(3):
        eb.evaluate(TBD, CLASSICAL, seeds=[0, 1], benchmark_options=tbd_options, results_dir=results,
                    shard=(index, 3), progress=False)
    assert len(list(results.rglob("*.json"))) == 6
    frame = eb.evaluate(TBD, CLASSICAL, seeds=[0, 1], benchmark_options=tbd_options, results_dir=results,
                        executor=FailsIfUsed(), progress=False)
    assert len(frame) == 6  # every job was done by some shard: nothing runs, nothing to merge


class FailsIfUsed(eb.executors.Executor):
    def map(self, fn, jobs):
        assert not list(jobs), "a job ran that a shard had already done"
        yield from ()


# ------------------------------------------------------------------- local resources
def test_process_workers_get_their_threads(tbd_options, tmp_path, test_predictors):
    marker = tmp_path / "threads"
    config = {"threads": {"marker": str(marker)}}
    eb.evaluate(TBD, ["threads", "cv"], seeds=[0, 1], benchmark_options=tbd_options, predictor_config=config,
                results_dir=tmp_path / "r1", executor="process", workers=2, threads_per_worker=1, progress=False)
    assert set(marker.read_text().splitlines()) == {"1 1"}
    marker.unlink()
    eb.evaluate(TBD, ["threads"], benchmark_options=tbd_options, predictor_config=config,
                results_dir=tmp_path / "r2", executor="process", workers=1, threads_per_worker=2, progress=False)
    assert set(marker.read_text().splitlines()) == {"2 2"}


def test_process_workers_default_to_one_thread_per_core():
    executor = eb.executors.ProcessExecutor()
    assert executor.workers == (os.cpu_count() or 1) and executor.threads == 1
    assert eb.executors.ProcessExecutor(workers=1).threads == (os.cpu_count() or 1)


def test_parallel_workers_train_without_their_own_bars(tbd_options, tmp_path, test_predictors):
    marker = tmp_path / "progress"
    config = {"learns": {"marker": str(marker)}}
    eb.evaluate(TBD, ["learns"], seeds=[0, 1], benchmark_options=tbd_options, predictor_config=config,
                results_dir=tmp_path / "r1", executor="process", workers=2, progress=False)
    assert marker.read_text().splitlines() == ["False", "False"]
    marker.unlink()
    eb.evaluate(TBD, ["learns"], benchmark_options=tbd_options, predictor_config=config,
                results_dir=tmp_path / "r2", progress=False)
    assert marker.read_text().splitlines() == ["True"]  # one job at a time keeps its bar


@pytest.mark.parametrize("kwargs, message", [
    ({"executor": "sequential", "workers": 2}, "need --executor process or ray"),
    ({"executor": "process", "workers": 0}, "workers must be a whole number >= 1"),
    ({"executor": "process", "threads_per_worker": -1}, "threads per worker must be a whole number >= 1"),
    ({"executor": "process", "ray_address": "auto"}, "--ray-address needs --executor ray"),
])
def test_bad_resources_are_refused_before_any_work(kwargs, message, tbd_options):
    with pytest.raises(eb.EgoTrajError, match=message):
        eb.evaluate(TBD, ["cv"], benchmark_options=tbd_options, progress=False, **kwargs)


def test_without_ray_the_ray_executor_says_how_to_install_it(monkeypatch, tbd_options):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray now raises ImportError
    with pytest.raises(eb.EgoTrajError, match=r"^ray is not installed; pip install 'egotraj-bench\[ray\]'$"):
        eb.evaluate(TBD, ["cv"], benchmark_options=tbd_options, executor="ray", progress=False)


# ----------------------------------------------------------------------------------- ray
@pytest.fixture(scope="module")
def ray_cluster():
    """A local 2-CPU Ray cluster whose workers know the test predictors."""
    ray = pytest.importorskip("ray", reason="the Ray executor needs ray: pip install 'egotraj-bench[ray]'")
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers cannot import tests/
    ray.init(num_cpus=2, include_dashboard=False,
             runtime_env={"worker_process_setup_hook": register_test_predictors})
    yield ray
    ray.shutdown()


def test_ray_gives_the_same_records_as_sequential(ray_cluster, tbd_options, tmp_path):
    seq = eb.evaluate(TBD, CLASSICAL, seeds=[0, 1], benchmark_options=tbd_options,
                      results_dir=tmp_path / "seq", progress=False)
    par = eb.evaluate(TBD, CLASSICAL, seeds=[0, 1], benchmark_options=tbd_options,
                      results_dir=tmp_path / "ray", executor="ray", progress=False)
    assert len(par) == 6
    assert {r["job_key"]: r["metrics"] for r in par.attrs["records"]} == \
        {r["job_key"]: r["metrics"] for r in seq.attrs["records"]}
    for record in par.attrs["records"]:
        path = tmp_path / "ray" / record["benchmark"] / record["predictor"]
        assert read_record(next(path.glob(f"*seed{record['seed']}-*.json")))["metrics"] == record["metrics"]


def test_ray_failures_are_isolated_and_reruns_skip(ray_cluster, tbd_options, tmp_path, test_predictors):
    results = tmp_path / "results"
    frame = eb.evaluate(TBD, ["cv", "raises", "kalman"], benchmark_options=tbd_options, results_dir=results,
                        executor="ray", on_error="skip", progress=False)
    assert sorted(frame["predictor"]) == ["cv", "kalman"]
    assert frame.attrs["failures"] == {f"raises on {TBD}/test seed 0": "RuntimeError: boom in predict"}
    log = next((results / "failed").rglob("*.log")).read_text()
    assert "kind: error" in log and "Traceback" in log and "in predict" in log  # the remote traceback
    before = {p: p.stat().st_mtime_ns for p in results.rglob("*.json")}
    assert len(before) == 2
    frame = eb.evaluate(TBD, ["cv", "kalman"], benchmark_options=tbd_options, results_dir=results,
                        executor=FailsIfUsed(), progress=False)
    assert len(frame) == 2 and {p: p.stat().st_mtime_ns for p in results.rglob("*.json")} == before


@pytest.mark.parametrize("isolate", [False, True])
def test_a_lost_ray_worker_is_retried_once_then_a_crash(isolate, ray_cluster, tbd_options, tmp_path, test_predictors):
    """Without isolation the predictor kills the Ray worker; isolated (Ray's default), its own worker."""
    marker = tmp_path / "attempts"
    frame = eb.evaluate(TBD, ["killed", "cv"], benchmark_options=tbd_options, results_dir=tmp_path / "r",
                        predictor_config={"killed": {"marker": str(marker)}}, executor="ray",
                        on_error="skip", progress=False, isolate=isolate)
    assert frame["predictor"].tolist() == ["cv"]
    assert marker.read_text() == "xx"  # tried twice
    message = frame.attrs["failures"][f"killed on {TBD}/test seed 0"]
    assert ("killed by signal SIGKILL" if isolate else "lost after 2 attempts") in message
    assert "kind: crash" in next((tmp_path / "r" / "failed").rglob("*.log")).read_text()


def test_a_hanging_ray_task_is_cancelled_by_the_timeout(ray_cluster, tbd_options, tmp_path, test_predictors):
    # the clock starts when the task starts in its worker, not while a worker is being started
    marker = tmp_path / "pid"
    frame = eb.evaluate(TBD, ["hangs", "cv"], benchmark_options=tbd_options, results_dir=tmp_path / "r",
                        predictor_config={"hangs": {"marker": str(marker)}}, executor="ray", timeout=5,
                        on_error="skip", progress=False, isolate=False)  # a worker start per job would eat the 5 s
    assert frame["predictor"].tolist() == ["cv"]
    assert "timed out after 5 s" in frame.attrs["failures"][f"hangs on {TBD}/test seed 0"]
    pid = int(marker.read_text())
    for _ in range(100):  # the worker that ran it is killed (ray.cancel with force)
        if not os.path.exists(f"/proc/{pid}") or "zombie" in open(f"/proc/{pid}/status").read():
            break
        time.sleep(0.1)
    else:
        pytest.fail(f"the Ray worker {pid} of the hanging job still runs")


def test_ray_tasks_get_the_threads_they_declare(ray_cluster, tbd_options, tmp_path, test_predictors):
    marker = tmp_path / "threads"
    eb.evaluate(TBD, ["threads"], seeds=[0, 1], benchmark_options=tbd_options, results_dir=tmp_path / "r",
                predictor_config={"threads": {"marker": str(marker)}}, executor="ray", threads_per_worker=2,
                progress=False)
    assert set(marker.read_text().splitlines()) == {"2 2"}


def test_ray_tasks_ask_for_a_gpu_only_for_cuda_jobs():
    from egotraj_bench.executors import RayExecutor
    from egotraj_bench.jobs import Job

    executor = RayExecutor.__new__(RayExecutor)  # resources() needs no cluster
    executor.cpus_per_task = 2
    assert executor.resources(Job("biflow", "B-v0", predictor_config={"device": "cuda"})) == {"num_cpus": 2, "num_gpus": 1}
    assert executor.resources(Job("biflow", "B-v0", predictor_config={"device": "auto"}))["num_gpus"] == 0
    assert executor.resources(Job("cv", "B-v0"))["num_gpus"] == 0


def _sigterm_handler_name(job):
    import signal

    handler = signal.getsignal(signal.SIGTERM)
    return getattr(handler, "__name__", str(handler))


def test_a_process_worker_dies_on_sigterm_rather_than_raising_the_clis_ctrl_c():
    """The CLI turns SIGTERM into an exception; a forked worker must not inherit that, or a
    `kill` of the whole run would turn each running job into a recorded failure."""
    import signal

    from egotraj_bench.cli import _terminate

    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        results = list(eb.executors.ProcessExecutor(workers=1).map(_sigterm_handler_name, ["job"]))
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert results == [("job", str(signal.SIG_DFL))]


# ------------------------------------------------------------------ time limit (--time-limit)
def test_process_workers_take_each_job_only_when_one_frees():
    """A job is taken from the iterator only when a worker can start it, so `evaluate(stop_by=)`
    decides with the clock of that moment (a queue filled up front would take all five at once)."""
    taken: list[int] = []

    def jobs():
        for i in range(5):
            taken.append(i)
            yield i

    taken_at_each_outcome = []
    for job, outcome in eb.executors.ProcessExecutor(workers=2).map(lambda j: {"job": j}, jobs()):
        assert outcome == {"job": job}
        taken_at_each_outcome.append(len(taken))
    assert taken_at_each_outcome[0] == 2  # two started; the third is taken only after the first ends
    assert len(taken_at_each_outcome) == 5 and taken == [0, 1, 2, 3, 4]


@pytest.mark.parametrize("executor", ["sequential", "process"])
def test_a_time_limit_starts_only_jobs_whose_estimate_ends_in_time(executor, tbd_options, tmp_path, monkeypatch):
    estimates = {"cv": 10.0, "kalman": 1e6, "interp-cv": None}  # kalman cannot end within the hour; interp-cv unknown
    monkeypatch.setattr(evaluate_module, "estimate_seconds", lambda job, folder, fitted=False: estimates[job.predictor])
    workers = {"workers": 2} if executor == "process" else {}
    frame = eb.evaluate(TBD, CLASSICAL, seeds=[0, 1], benchmark_options=tbd_options, results_dir=tmp_path / "r",
                        executor=executor, progress=False, stop_by=time.time() + 3600, **workers)
    assert sorted(set(frame["predictor"])) == ["cv", "interp-cv"] and len(frame) == 4
    kalman = plan_jobs(TBD, ["kalman"], [0, 1], benchmark_options=tbd_options)
    assert sorted(frame.attrs["not_started"]) == sorted(str(job) for job in kalman)
    assert not list((tmp_path / "r").rglob("kalman/*.json"))
    again = eb.evaluate(TBD, CLASSICAL, seeds=[0, 1], benchmark_options=tbd_options, results_dir=tmp_path / "r",
                        executor=executor, progress=False, **workers)  # no limit: the rest runs
    assert len(again) == 6 and again.attrs["not_started"] == []
    assert len(list((tmp_path / "r").rglob("kalman/*.json"))) == 2


def test_a_time_limit_already_past_starts_nothing(tbd_options, tmp_path):
    frame = eb.evaluate(TBD, ["cv"], benchmark_options=tbd_options, results_dir=tmp_path / "r",
                        progress=False, stop_by=time.time() - 1)
    assert frame.empty and len(frame.attrs["not_started"]) == 1
    assert not list((tmp_path / "r").rglob("*.json"))


def test_a_time_limit_with_ray_is_refused_before_any_work(monkeypatch, tbd_options, tmp_path):
    monkeypatch.setattr(eb.executors, "import_ray", lambda: object())  # a Ray executor without ray installed
    with pytest.raises(eb.EgoTrajError, match="time limit needs the sequential or process executor"):
        eb.evaluate(TBD, ["cv"], benchmark_options=tbd_options, executor="ray", results_dir=tmp_path / "r",
                    progress=False, stop_by=time.time() + 60)
    assert not (tmp_path / "r").exists()


# ---------------------------------------------------------- processes a job leaves behind
def _running(pid: int) -> bool:
    """Whether a process runs (a zombie waiting for its reaper does not)."""
    try:
        with open(f"/proc/{pid}/stat") as handle:
            return handle.read().rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    except OSError:
        return False


def _gone_within(pid: int, seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if not _running(pid):
            return True
        time.sleep(0.1)
    return False


def _starts_a_grandchild_and_hangs(marker) -> None:
    import subprocess

    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"])
    marker.write_text(str(child.pid))
    time.sleep(600)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_timeout_ends_the_processes_the_job_started_too(tmp_path):
    marker = tmp_path / "grandchild.pid"
    ((_, outcome),) = list(eb.executors.ProcessExecutor(workers=1, timeout=8).map(  # 8 s: time to start under load
        lambda job: _starts_a_grandchild_and_hangs(marker), ["job"]))
    assert outcome.kind == "timeout"
    grandchild = int(marker.read_text())
    try:
        assert _gone_within(grandchild, 5), "the job's own child outlived its timeout"
    finally:
        if _running(grandchild):
            os.kill(grandchild, signal.SIGKILL)


DRIVER = """
import sys, time
sys.path.insert(0, {root!r})
import egotraj_bench as eb
from tests.test_executors import register_test_predictors
register_test_predictors()
eb.evaluate("EgoTraj-TBD-v0", ["hangs"], benchmark_options={{"data_dir": {data!r}}}, progress=False,
            predictor_config={{"hangs": {{"marker": {marker!r}}}}}, **{how})
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("how", [{"executor": "process", "workers": 1}, {"isolate": True}],
                         ids=["process-worker", "isolated-worker"])
def test_a_worker_ends_when_its_parent_is_killed(how, tbd_options, tmp_path):
    import subprocess
    from pathlib import Path

    marker = tmp_path / "worker.pid"
    root = str(Path(__file__).resolve().parents[1])
    script = DRIVER.format(root=root, data=tbd_options["data_dir"], marker=str(marker), how=how)
    driver = subprocess.Popen([sys.executable, "-c", script])
    try:
        deadline = time.monotonic() + 120
        while not (marker.exists() and marker.read_text()) and time.monotonic() < deadline:
            assert driver.poll() is None, "the driver ended before the job started"
            time.sleep(0.2)
        worker = int(marker.read_text())
        assert worker != driver.pid and _running(worker)
        driver.kill()  # SIGKILL: no cleanup runs in the parent
        driver.wait()
        try:
            assert _gone_within(worker, 5), "the worker ran on for nobody after its parent was killed"
        finally:
            if _running(worker):
                os.kill(worker, signal.SIGKILL)
    finally:
        if driver.poll() is None:
            driver.kill()
