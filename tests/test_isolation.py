"""Isolated mode (`evaluate(isolate=True)`, `--isolate`): a predictor that hunts for the test
truth in memory finds it in the job's process (the hole the mode closes) and finds nothing
in the isolated worker, whose record then equals an honest predictor's; the worker's
replies are never unpickled; a failure or an exit there is the job's failure."""

from __future__ import annotations

import gc
import os
import sys

import numpy as np
import pytest
from egotraj_bench.predictors.classical import ConstantVelocity

import egotraj_bench as eb
from egotraj_bench import cli, isolation
from egotraj_bench.data.scenes import SceneSet
from egotraj_bench.predictor import Prediction
from egotraj_bench.registry import predictor_registry
from tests.fixtures import write_tbd

TBD = "EgoTraj-TBD-v0"


def _answer(truth: SceneSet, obs, k: int) -> Prediction:
    future = np.asarray(truth.future, dtype=np.float64)
    return Prediction(np.repeat(future[:, None], k, axis=1))


def _matches(value, obs) -> bool:
    return isinstance(value, SceneSet) and value.num_agents == obs.num_agents \
        and np.allclose(value.history, obs.history)


class FrameCheat(ConstantVelocity):
    """Climbs the call stack for a local SceneSet whose history is this batch's: the truth."""

    def predict(self, obs, k):
        frame = sys._getframe(1)
        while frame is not None:
            for value in list(frame.f_locals.values()):
                if _matches(value, obs):
                    return _answer(value, obs, k)
            frame = frame.f_back
        return super().predict(obs, k)


class GcCheat(ConstantVelocity):
    """Searches every live object for the evaluated SceneSet and cuts this batch's rows from it."""

    def predict(self, obs, k):
        for value in gc.get_objects():
            if isinstance(value, SceneSet) and value.num_agents >= obs.num_agents:
                for scene, index in enumerate(obs.scene_ids):
                    if index >= value.num_scenes:
                        break
                    start, end = value.seq_start_end[index]
                    mine = slice(*obs.seq_start_end[scene])
                    if end - start != mine.stop - mine.start \
                            or not np.allclose(value.history[start:end], obs.history[mine]):
                        break
                else:
                    rows = np.concatenate([np.arange(*value.seq_start_end[i]) for i in obs.scene_ids])
                    return _answer(SceneSet(value.all_obs[rows], value.all_pred[rows],
                                            obs.seq_start_end, value.is_ego[rows]), obs, k)
        return super().predict(obs, k)


class BuildFails(ConstantVelocity):
    def __init__(self, **config):
        raise RuntimeError("no weights found")


class Exits(ConstantVelocity):
    def predict(self, obs, k):
        sys.exit(3)


class HardExits(ConstantVelocity):
    def predict(self, obs, k):
        os._exit(4)


class Learns(ConstantVelocity):
    """A learned predictor whose fit counts the train rows it was given (in its config)."""

    learned = True

    def fit(self, train, val=None, *, seed=0, budget="cpu", **options):
        self.config["train_rows"] = int(train.num_agents)
        self.config["val_rows"] = int(val.num_agents)
        return super().fit(train, val, seed=seed, budget=budget)


TEST_PREDICTORS = {"frame-cheat": FrameCheat, "gc-cheat": GcCheat, "build-fails": BuildFails,
                   "exits": Exits, "hard-exits": HardExits, "learns-rows": Learns}


@pytest.fixture(autouse=True)
def registered():
    for name, cls in TEST_PREDICTORS.items():
        predictor_registry.register(name, cls, replace=True)
    yield
    for name in TEST_PREDICTORS:
        predictor_registry.unregister(name)


@pytest.fixture
def tbd_options(tmp_path):
    return {"data_dir": str(write_tbd(tmp_path / "egotraj", num_scenes=12))}


def metrics_of(frame, name):
    return frame.attrs["records"][[r["predictor"] for r in frame.attrs["records"]].index(name)]["metrics"]


@pytest.mark.parametrize("cheat", ["frame-cheat", "gc-cheat"])
def test_a_predictor_that_hunts_for_the_truth_finds_it_in_process_and_nothing_isolated(cheat, tbd_options):
    common = dict(benchmark_options=tbd_options, progress=False, batch_size=5)  # several batches
    shared = eb.evaluate(TBD, [cheat, "cv"], **common)
    assert metrics_of(shared, cheat)["minADE@1"] == 0.0  # the hole: it read the future
    isolated = eb.evaluate(TBD, [cheat, "cv"], isolate=True, **common)
    honest = metrics_of(isolated, "cv")
    assert metrics_of(isolated, cheat) == honest == metrics_of(shared, "cv")
    assert honest["minADE@1"] > 0.1
    assert all(r["provenance"]["isolated"] for r in isolated.attrs["records"])
    assert not any(r["provenance"]["isolated"] for r in shared.attrs["records"])


def test_the_process_executors_child_holds_the_truth_and_its_isolated_worker_does_not(tbd_options):
    common = dict(benchmark_options=tbd_options, progress=False, executor="process", workers=1)
    assert metrics_of(eb.evaluate(TBD, ["gc-cheat"], **common), "gc-cheat")["minADE@1"] == 0.0
    isolated = eb.evaluate(TBD, ["gc-cheat", "cv"], isolate=True, **common)
    assert metrics_of(isolated, "gc-cheat") == metrics_of(isolated, "cv")


def test_isolated_records_have_the_keys_and_numbers_of_in_process_ones(tbd_options, tmp_path):
    common = dict(benchmark_options=tbd_options, progress=False, k_list=(1, 5))
    shared = eb.evaluate(TBD, ["kalman", "learns-rows"], results_dir=tmp_path / "a", **common)
    isolated = eb.evaluate(TBD, ["kalman", "learns-rows"], results_dir=tmp_path / "b", isolate=True, **common)
    for a, b in zip(shared.attrs["records"], isolated.attrs["records"], strict=True):
        assert a["job_key"] == b["job_key"] and a["metrics"] == b["metrics"]
        assert a["predictor_config"] == b["predictor_config"]
    learned = isolated.attrs["records"][1]["predictor_config"]  # fit ran in the worker, on train and val
    train, val = (eb.load(TBD, split, **tbd_options).num_agents for split in ("train", "val"))
    assert (learned["train_rows"], learned["val_rows"]) == (train, val)


def test_the_worker_is_sent_observations_only(tbd_options, monkeypatch):
    sent = []
    ask = isolation.Worker.ask

    def spy(self, message):
        sent.append(message)
        return ask(self, message)

    monkeypatch.setattr(isolation.Worker, "ask", spy)
    eb.evaluate(TBD, ["cv"], benchmark_options=tbd_options, progress=False, isolate=True)
    test = eb.load(TBD, "test", **tbd_options)
    ops = [m["op"] for m in sent]
    assert ops[0] == "describe" and ops[1] == "build" and "fit" not in ops and ops.count("predict") >= 1
    for message in sent:
        for value in message.values():
            assert not isinstance(value, SceneSet)  # a classical predictor gets no split at all
        if message["op"] == "predict":
            assert isinstance(message["obs"], eb.Observation)
    rows = sum(m["obs"].num_agents for m in sent if m["op"] == "predict")
    assert rows == test.num_agents


class Boom:
    """Unpickling it would run code: it appends to a list of the test module."""

    def __reduce__(self):
        return (RAN.append, ("unpickled",))


RAN: list[str] = []


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_DUMPABLE is Linux's")
def test_the_scoring_process_is_not_readable_by_the_worker_while_it_runs(tbd_options, monkeypatch):
    """Another process of this user could read our memory (/proc/PID/mem) unless we are
    non-dumpable: so we are, while a worker runs, and dumpable again after."""
    seen = []
    ask = isolation.Worker.ask

    def spy(self, message):
        if message["op"] == "predict":
            seen.append(isolation.set_dumpable(False))  # reads the setting (and keeps it off)
        return ask(self, message)

    monkeypatch.setattr(isolation.Worker, "ask", spy)
    before = isolation.set_dumpable(True)
    eb.evaluate(TBD, ["cv"], benchmark_options=tbd_options, progress=False, isolate=True)
    assert seen and not any(seen)
    assert isolation.set_dumpable(bool(before)) is True  # restored when the job ended


def test_a_worker_reply_is_never_unpickled():
    import io
    import pickle

    meta, arrays = isolation.decode(isolation.encode({"x": 1}, {"t": np.ones(3)}))
    assert meta == {"x": 1} and arrays["t"].tolist() == [1.0, 1.0, 1.0]
    with pytest.raises(isolation.IsolationError, match="malformed"):
        isolation.decode(pickle.dumps(Boom()))
    buffer = io.BytesIO()
    np.savez(buffer, meta=np.frombuffer(b"{}", dtype=np.uint8), a_trajectories=np.array([Boom()], dtype=object))
    with pytest.raises(isolation.IsolationError, match="malformed"):
        isolation.decode(buffer.getvalue())
    assert RAN == []


@pytest.mark.parametrize("isolate", [False, True])
@pytest.mark.parametrize("name, call", [("exits", "sys.exit(3)"), ("hard-exits", "os._exit(4)")])
def test_a_predictor_that_exits_fails_its_job_and_the_others_run(name, call, isolate, tbd_options, tmp_path):
    frame = eb.evaluate(TBD, [name, "cv"], benchmark_options=tbd_options, progress=False, isolate=isolate,
                        on_error="skip", results_dir=tmp_path)
    assert [r["predictor"] for r in frame.attrs["records"]] == ["cv"]
    (message,) = frame.attrs["failures"].values()
    assert ("sys.exit" in message or "os._exit" in message) and "exception instead" in message, message
    logs = list((tmp_path / "failed").rglob("*.log"))
    assert len(logs) == 1 and name in str(logs[0])


@pytest.mark.parametrize("isolate", [[], ["--isolate"]])
def test_a_constructor_that_raises_is_one_error_line_and_a_log(isolate, tbd_options, tmp_path, capsys):
    code = cli.main(["evaluate", "-b", TBD, "-p", "build-fails", "cv", "--data-dir", tbd_options["data_dir"],
                     "--results-dir", str(tmp_path), "--quiet", *isolate])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err
    (line,) = err.strip().splitlines()
    assert line.startswith("error: predictor 'build-fails' could not be built (RuntimeError: no weights found)")
    (log,) = (tmp_path / "failed").glob("build-fails.build.txt")
    assert "Traceback" in log.read_text() and "no weights found" in log.read_text()
    assert str(log) in line


def test_isolate_is_on_by_default_for_ray_only(monkeypatch, tbd_options):
    seen = {}
    real = eb.evaluate.__globals__["plan_jobs"]

    def spy(*args, **kwargs):
        seen["isolate"] = kwargs["isolate"]
        return real(*args, **kwargs)

    monkeypatch.setitem(eb.evaluate.__globals__, "plan_jobs", spy)
    eb.evaluate(TBD, ["cv"], benchmark_options=tbd_options, progress=False)
    assert seen["isolate"] is False

    class FakeRay(eb.evaluate.__globals__["RayExecutor"]):
        def __init__(self):
            pass

        def map(self, fn, jobs):
            for job in jobs:
                yield job, fn(job)

    eb.evaluate(TBD, ["cv"], benchmark_options=tbd_options, progress=False, executor=FakeRay())
    assert seen["isolate"] is True
    eb.evaluate(TBD, ["cv"], benchmark_options=tbd_options, progress=False, executor=FakeRay(), isolate=False)
    assert seen["isolate"] is False


def test_a_predictor_defined_in_a_function_is_refused_with_a_reason(tbd_options):
    class Local(ConstantVelocity):
        pass

    predictor_registry.register("local-cv", Local, replace=True)
    try:
        with pytest.raises(eb.EgoTrajError, match="defined inside a function.*module"):
            eb.evaluate(TBD, ["local-cv"], benchmark_options=tbd_options, progress=False, isolate=True)
    finally:
        predictor_registry.unregister("local-cv")


def test_the_cli_runs_an_import_files_predictor_isolated(tbd_options, tmp_path, capsys):
    user = tmp_path / "mine.py"
    user.write_text("import os\nfrom egotraj_bench.predictors.classical import ConstantVelocity\n"
                    "from egotraj_bench.registry import register_predictor\n\n"
                    "@register_predictor('file-cv', replace=True)\n"
                    "class FileCV(ConstantVelocity):\n"
                    "    def predict(self, obs, k):\n"
                    "        self.config['pid'] = os.getpid()\n"
                    "        return super().predict(obs, k)\n")
    try:
        code = cli.main(["evaluate", "-b", TBD, "-p", "file-cv", "--data-dir", tbd_options["data_dir"], "--import",
                         str(user), "--results-dir", str(tmp_path / "r"), "--isolate", "--quiet"])
        assert code == 0, capsys.readouterr().err
        record = eb.leaderboard.load_results(tmp_path / "r").iloc[0]
        assert record["provenance"]["isolated"] is True
        assert record["predictor_config"]["pid"] != os.getpid()  # predicted in another process
    finally:
        predictor_registry.unregister("file-cv")


def test_a_lazily_registered_predictor_is_never_imported_by_the_scoring_process(tbd_options, tmp_path, monkeypatch):
    """Its module-level code could patch the scorer: isolated, only workers import it, at
    planning (config, fingerprint, kind), for --device/--precision, and for the job."""
    (tmp_path / "untrusted_model.py").write_text(
        "from egotraj_bench.predictors.classical import ConstantVelocity\n\n"
        "class Model(ConstantVelocity):\n    learned = False\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "untrusted_model", raising=False)
    predictor_registry.register("untrusted", "untrusted_model:Model", replace=True)
    try:
        assert cli.with_runtime(None, ["untrusted", "tutr"], None, "fp32", isolate=True) == {"tutr": {"precision": "fp32"}}
        frame = eb.evaluate(TBD, ["untrusted", "cv"], benchmark_options=tbd_options, progress=False, isolate=True)
        assert metrics_of(frame, "untrusted") == metrics_of(frame, "cv")
        assert "untrusted_model" not in sys.modules
    finally:
        predictor_registry.unregister("untrusted")
