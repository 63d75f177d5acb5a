"""evaluate(): records with provenance, resume, interruption, executors, bad predictors,
job identity (no stale reuse, no overwrite) and per-job fault isolation."""

from __future__ import annotations

import json
import os
import re
import signal
import time

import numpy as np
import pytest

import egotraj_bench as eb
from egotraj_bench import metrics as M
from egotraj_bench.evaluate import EvaluationError, run_job
from egotraj_bench.jobs import Job, PlanError, resolve
from egotraj_bench.records import RecordError, read_record
from egotraj_bench.registry import predictor_registry
from tests.fixtures import write_tbd

TBD = "EgoTraj-TBD-v0"


@pytest.fixture
def tbd_options(tmp_path):
    return {"data_dir": str(write_tbd(tmp_path / "egotraj", num_scenes=25))}


@pytest.fixture
def temporary_predictor():
    names = []

    def register(name, cls):
        predictor_registry.register(name, cls, replace=True)
        names.append(name)

    yield register
    for name in names:
        predictor_registry.unregister(name)


def test_metrics_match_a_direct_computation(tbd_options):
    with pytest.warns(UserWarning, match="saves nothing"):
        frame = eb.evaluate(TBD, ["cv"], benchmark_options=tbd_options, progress=False, batch_size=7)
    scenes = eb.load(TBD, "test", **tbd_options)
    pred = eb.make_predictor("cv").predict(scenes.observation(), 20)
    row = frame.iloc[0]
    assert row["minADE@20"] == pytest.approx(M.min_ade(pred.trajectories, scenes.future, pred.scores, 20).mean())
    assert row["minFDE@1"] == pytest.approx(M.min_fde(pred.trajectories, scenes.future, pred.scores, 1).mean())
    assert row["JADE@5"] == pytest.approx(M.jade(pred.trajectories, scenes.future, scenes.seq_start_end, pred.scores, 5).mean())
    assert row["history_error"] == pytest.approx(M.history_error(scenes.history, scenes.past).mean())
    assert row["num_agents"] == scenes.num_agents


def test_the_record_names_the_revision_the_job_started_from(tbd_options, monkeypatch, temporary_predictor):
    """A long job outlives commits made beside it: the record must name the tree it started
    from (read before the work), not whatever the checkout holds when it finishes."""
    import importlib

    evaluate_module = importlib.import_module("egotraj_bench.evaluate")  # the module, not the function
    worked = []
    monkeypatch.setattr(evaluate_module, "git_revision", lambda: "after" if worked else "before")

    class Working(eb.Predictor):
        def predict(self, obs, k):
            worked.append(True)  # the checkout moves on while the job runs
            return eb.make_predictor("cv").predict(obs, k)

    temporary_predictor("working", Working)
    assert run_job(Job("working", TBD, benchmark_options=tbd_options))["provenance"]["git_revision"] == "before"


def test_records_hold_provenance_and_reruns_skip(tbd_options, tmp_path):
    results = tmp_path / "results"
    frame = eb.evaluate(TBD, ["cv", "kalman"], seeds=[0, 1], benchmark_options=tbd_options,
                        results_dir=results, progress=False)
    assert len(frame) == 4
    files = sorted(results.rglob("*.json"))
    assert len(files) == 4
    record = json.loads(files[0].read_text())
    prov = record["provenance"]
    assert prov["package_version"] == eb.__version__
    assert prov["benchmark_version"] == 0
    assert set(prov["data_sha256"]) == {"egotraj_tbd_test.npz"}
    assert record["predictor_config"] and record["seed"] in (0, 1)
    stamps = {f: f.stat().st_mtime_ns for f in files}
    again = eb.evaluate(TBD, ["cv", "kalman"], seeds=[0, 1], benchmark_options=tbd_options,
                        results_dir=results, progress=False)
    assert {f: f.stat().st_mtime_ns for f in files} == stamps  # nothing recomputed
    assert again["minADE@20"].tolist() == frame["minADE@20"].tolist()
    assert again["elapsed_s"].tolist() == frame["elapsed_s"].tolist()  # the first run's wall time, kept
    assert set(frame["elapsed_s"]) == {json.loads(f.read_text())["elapsed_s"] for f in files}


def test_on_record_sees_each_new_record_once_it_is_on_disk_and_never_a_skipped_one(tbd_options, tmp_path):
    results, seen = tmp_path / "results", []

    def on_record(job, record):
        seen.append((job.predictor, job.seed, job.record_path(results).is_file(), record["job_key"] == job.key))

    eb.evaluate(TBD, ["cv"], seeds=[0, 1], benchmark_options=tbd_options, results_dir=results, progress=False,
                on_record=on_record)
    assert sorted(seen) == [("cv", 0, True, True), ("cv", 1, True, True)]
    eb.evaluate(TBD, ["cv", "kalman"], seeds=[0], benchmark_options=tbd_options, results_dir=results,
                progress=False, on_record=on_record)
    assert seen[2:] == [("kalman", 0, True, True)]  # cv seed 0 was skipped: its record existed


def test_an_interrupted_run_keeps_finished_jobs(tbd_options, tmp_path, temporary_predictor):
    class Interrupting(eb.Predictor):
        def predict(self, obs, k):
            raise KeyboardInterrupt

    temporary_predictor("interrupting", Interrupting)
    results = tmp_path / "results"
    with pytest.raises(KeyboardInterrupt):
        eb.evaluate(TBD, ["cv", "interrupting"], benchmark_options=tbd_options, results_dir=results, progress=False)
    assert [p.parent.name for p in results.rglob("*.json")] == ["cv"]
    assert not list(results.rglob("*.tmp"))


def test_bad_predictions_fail_their_own_job_and_the_others_are_saved(tbd_options, tmp_path, temporary_predictor):
    class NaNs(eb.Predictor):
        def predict(self, obs, k):
            out = np.zeros((obs.num_agents, k, 12, 2))
            out[obs.seq_start_end[-1, 0]] = np.nan
            return eb.Prediction(out)

    class WrongShape(eb.Predictor):
        def predict(self, obs, k):
            return eb.Prediction(np.zeros((obs.num_agents, k, 8, 2)))

    class Raises(eb.Predictor):
        def predict(self, obs, k):
            raise RuntimeError("boom inside predict")

    temporary_predictor("nans", NaNs)
    temporary_predictor("wrong-shape", WrongShape)
    temporary_predictor("raises", Raises)
    results = tmp_path / "r"
    with pytest.warns(UserWarning, match="failed"):
        frame = eb.evaluate(TBD, ["nans", "wrong-shape", "raises", "cv"], benchmark_options=tbd_options,
                            batch_size=10, results_dir=results, on_error="skip", progress=False)
    failures = frame.attrs["failures"]
    assert len(failures) == 3 and frame["predictor"].tolist() == ["cv"]
    text = "\n".join(failures.values())
    assert "'nans' returned NaN/inf trajectories" in text and "of scene 9" in text
    assert "'wrong-shape' returned trajectories of shape" in text
    assert "RuntimeError: boom inside predict" in text
    assert [p.parent.name for p in results.rglob("*.json")] == ["cv"]
    logs = {p.parent.name: p.read_text() for p in (results / "failed").rglob("*.log")}
    assert set(logs) == {"nans", "wrong-shape", "raises"}
    assert "Traceback" in logs["raises"] and "boom inside predict" in logs["raises"]


def test_without_keep_going_the_run_stops_after_saving_what_finished(tbd_options, tmp_path, temporary_predictor):
    broken = [True]

    class Raises(eb.Predictor):
        def predict(self, obs, k):
            if broken[0]:
                raise ValueError("bad value")
            return eb.make_predictor("cv").predict(obs, k)

    temporary_predictor("raises", Raises)
    results = tmp_path / "r"
    with pytest.raises(EvaluationError, match="bad value") as info:
        eb.evaluate(TBD, ["cv", "raises", "kalman"], benchmark_options=tbd_options, results_dir=results,
                    progress=False)
    assert info.value.not_run == 1 and "1 job(s) not started" in str(info.value)
    assert [p.parent.name for p in results.rglob("*.json")] == ["cv"]
    # the failed job's log goes once it succeeds; a rerun skips cv and runs the rest
    broken[0] = False
    frame = eb.evaluate(TBD, ["cv", "raises", "kalman"], benchmark_options=tbd_options, results_dir=results,
                        progress=False)
    assert len(frame) == 3 and not list((results / "failed").rglob("*.log"))


def test_a_killed_worker_fails_alone_after_one_retry(tbd_options, tmp_path, temporary_predictor):
    marker = tmp_path / "attempts"

    class Killed(eb.Predictor):
        def predict(self, obs, k):
            with open(marker, "a") as handle:
                handle.write("x")
            os.kill(os.getpid(), signal.SIGKILL)

    temporary_predictor("killed", Killed)
    results = tmp_path / "r"
    frame = eb.evaluate(TBD, ["cv", "killed", "kalman"], benchmark_options=tbd_options, results_dir=results,
                        executor="process", on_error="skip", progress=False)
    assert sorted(frame["predictor"]) == ["cv", "kalman"]
    assert marker.read_text() == "xx"  # tried twice
    assert "SIGKILL" in frame.attrs["failures"][f"killed on {TBD}/test seed 0"]
    assert len(list(results.rglob("*.json"))) == 2


def test_a_hanging_job_is_stopped_by_the_timeout(tbd_options, tmp_path, temporary_predictor):
    class Hangs(eb.Predictor):
        def predict(self, obs, k):
            time.sleep(600)

    temporary_predictor("hangs", Hangs)
    started = time.monotonic()
    frame = eb.evaluate(TBD, ["hangs", "cv"], benchmark_options=tbd_options, results_dir=tmp_path / "r",
                        timeout=3, on_error="skip", progress=False)
    assert time.monotonic() - started < 300  # stopped, not slept through its 600 s
    assert frame["predictor"].tolist() == ["cv"]
    assert "timed out after 3 s" in frame.attrs["failures"][f"hangs on {TBD}/test seed 0"]


def test_process_executor_gives_the_same_numbers(tbd_options):
    seq = eb.evaluate(TBD, ["cv", "kalman"], benchmark_options=tbd_options, progress=False)
    par = eb.evaluate(TBD, ["cv", "kalman"], benchmark_options=tbd_options, executor="process", progress=False)
    assert par["minADE@20"].tolist() == seq["minADE@20"].tolist()


def test_unknown_or_missing_inputs_fail_before_any_work(tmp_path):
    with pytest.raises(eb.UnknownIdError):
        eb.evaluate(TBD, ["no-such-model"], progress=False)
    with pytest.raises(eb.DataNotFoundError, match="download"):
        eb.evaluate(TBD, ["cv"], benchmark_options={"data_dir": str(tmp_path)}, progress=False)


def test_run_job_on_clean_eth_ucy(data_root):
    record = run_job(Job("cv", "ETH-UCY-Hotel-v0", k_list=(1, 20)))
    assert record["num_scenes"] == 301 and record["num_agents"] == 1053
    assert record["metrics"]["history_error"] == 0.0
    assert record["metrics"]["minADE@20"] < record["metrics"]["minADE@1"]


# ------------------------------------------------------------------ identity and records
def test_other_data_in_another_folder_is_a_new_job_with_its_own_numbers(tmp_path):
    a = {"data_dir": str(write_tbd(tmp_path / "a", num_scenes=25, seed=0))}
    b = {"data_dir": str(write_tbd(tmp_path / "b", num_scenes=25, seed=5))}
    results = tmp_path / "r"
    first = eb.evaluate(TBD, ["cv"], benchmark_options=a, results_dir=results, progress=False)
    second = eb.evaluate(TBD, ["cv"], benchmark_options=b, results_dir=results, progress=False)
    scenes_b = eb.load(TBD, "test", **b)
    pred = eb.make_predictor("cv").predict(scenes_b.observation(), 20)
    expected = M.min_ade(pred.trajectories, scenes_b.future, pred.scores, 20).mean()
    assert second["minADE@20"].iloc[0] == pytest.approx(expected)
    assert second["minADE@20"].iloc[0] != first["minADE@20"].iloc[0]
    assert len(list(results.rglob("*.json"))) == 2
    # the same files in another folder are the same job: reused, not recomputed
    copy = tmp_path / "a-copy"
    copy.mkdir()
    for f in (tmp_path / "a").iterdir():
        (copy / f.name).write_bytes(f.read_bytes())
    again = eb.evaluate(TBD, ["cv"], benchmark_options={"data_dir": str(copy)}, results_dir=results, progress=False)
    assert again["job_key"].tolist() == first["job_key"].tolist()
    assert len(list(results.rglob("*.json"))) == 2


def test_settings_that_change_numbers_write_new_records_beside_the_old(tbd_options, tmp_path):
    results = tmp_path / "r"
    plain = eb.evaluate(TBD, ["cv"], benchmark_options=tbd_options, results_dir=results, progress=False)
    ks = eb.evaluate(TBD, ["cv"], k_list=[1, 20], benchmark_options=tbd_options, results_dir=results, progress=False)
    strat = eb.evaluate(TBD, ["cv"], stratify=True, benchmark_options=tbd_options, results_dir=results,
                        progress=False)
    config = eb.evaluate(TBD, ["kalman"], predictor_config={"kalman": {"q": 1.0}},
                         benchmark_options=tbd_options, results_dir=results, progress=False)
    eb.evaluate(TBD, ["kalman"], benchmark_options=tbd_options, results_dir=results, progress=False)
    keys = {*plain["job_key"], *ks["job_key"], *strat["job_key"], *config["job_key"]}
    assert len(keys) == 4
    records = [read_record(p) for p in results.rglob("*.json")]
    assert len(records) == 5
    assert sorted(len(r["k_list"]) for r in records if r["predictor"] == "cv") == [2, 4, 4]
    assert sum(r["stratify"] for r in records) == 1
    assert "minADE@3" in plain.columns and "minADE@3" not in ks.dropna(axis=1).columns


def test_editing_a_predictors_code_is_a_new_job(tmp_path, monkeypatch, tbd_options):
    package = tmp_path / "code" / "mymodels"
    package.mkdir(parents=True)
    (package / "__init__.py").write_text("")
    source = (
        "import numpy as np\nimport egotraj_bench as eb\n\n"
        "class Still(eb.Predictor):\n"
        "    def predict(self, obs, k):\n"
        "        last = obs.history[:, -1]\n"
        "        return eb.Prediction(np.repeat(np.repeat(last[:, None, None], 12, 2), k, 1) + OFFSET)\n"
    )
    (package / "still.py").write_text(source + "\nOFFSET = 0.0\n")
    monkeypatch.syspath_prepend(str(tmp_path / "code"))
    predictor_registry.register("still", "mymodels.still:Still", replace=True)
    try:
        job = resolve(Job("still", TBD, benchmark_options=tbd_options))
        (package / "still.py").write_text(source + "\nOFFSET = 0.0  # edited\n")
        edited = resolve(Job("still", TBD, benchmark_options=tbd_options))
        assert edited.key != job.key
        assert edited.identity["code_sha256"] != job.identity["code_sha256"]
        assert resolve(Job("still", TBD, benchmark_options=tbd_options)).key == edited.key
    finally:
        predictor_registry.unregister("still")


def test_job_key_covers_what_changes_numbers_and_only_that(tbd_options):
    base = resolve(Job("cv", TBD, benchmark_options=tbd_options))
    assert resolve(Job("cv", TBD, batch_size=3, benchmark_options=tbd_options)).key == base.key
    for change in ({"seed": 1}, {"predictor_config": {"window": 3}}, {"k_list": (1, 20)}, {"stratify": True},
                   {"split": "val"}):
        assert resolve(Job("cv", TBD, benchmark_options=tbd_options, **change)).key != base.key, change
    assert base.identity["budget"] is None  # classical: the budget changes nothing
    assert resolve(Job("cv", TBD, budget="paper", benchmark_options=tbd_options)).key == base.key
    assert set(base.identity["data_sha256"]) == {"test"}
    with pytest.raises(PlanError, match="no identity"):
        Job("cv", TBD).key  # noqa: B018


def test_a_corrupt_record_at_the_jobs_path_is_never_replaced_silently(tbd_options, tmp_path):
    results = tmp_path / "r"
    eb.evaluate(TBD, ["cv"], benchmark_options=tbd_options, results_dir=results, progress=False)
    path = next(results.rglob("*.json"))
    path.write_text("{ truncated")
    with pytest.raises(RecordError, match="--force"):
        eb.evaluate(TBD, ["cv"], benchmark_options=tbd_options, results_dir=results, progress=False)
    assert path.read_text() == "{ truncated"
    eb.evaluate(TBD, ["cv"], benchmark_options=tbd_options, results_dir=results, force=True, progress=False)
    assert read_record(path)["predictor"] == "cv"


def test_an_unwritable_results_folder_fails_before_any_work(tbd_options, tmp_path, temporary_predictor):
    calls = tmp_path / "calls"

    class Counting(eb.Predictor):
        def predict(self, obs, k):
            calls.write_text("called")
            return eb.make_predictor("cv").predict(obs, k)

    temporary_predictor("counting", Counting)
    not_a_folder = tmp_path / "file"
    not_a_folder.write_text("x")
    with pytest.raises(eb.EgoTrajError, match="is a file"):
        eb.evaluate(TBD, ["counting"], benchmark_options=tbd_options, results_dir=not_a_folder, progress=False)
    if os.geteuid() != 0:  # root writes anywhere
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o500)
        with pytest.raises(eb.EgoTrajError, match="not writable"):
            eb.evaluate(TBD, ["counting"], benchmark_options=tbd_options, results_dir=locked, progress=False)
    assert not calls.exists()


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"seeds": [-1]}, "seeds must be whole numbers >= 0"),
    ({"k_list": [-3]}, "K values must be whole numbers >= 1"),
    ({"seeds": [0.5]}, "seeds must be whole numbers"),
    ({"predictor_config": {"cv": {"f": object()}}}, "JSON"),
    ({"predictor_config": {"kalman": {}}}, "not among the predictors"),
])
def test_bad_run_settings_are_refused_before_any_work(tbd_options, kwargs, message):
    with pytest.raises(PlanError, match=message):
        eb.evaluate(TBD, ["cv"], benchmark_options=tbd_options, progress=False, **kwargs)


def test_options_a_benchmark_does_not_take_are_named():
    with pytest.raises(PlanError, match=r"EgoSim-Crowd-v0 takes no option data_dir \(its options: .*seed"):
        eb.evaluate("EgoSim-Crowd-v0", ["cv"], benchmark_options={"data_dir": "X"}, progress=False)


def test_duplicates_run_once_and_builtin_all_means_all(tbd_options):
    from egotraj_bench.jobs import plan_jobs

    jobs = plan_jobs(TBD, ["cv", "cv", "kalman"], seeds=[0, 0, 1], benchmark_options=tbd_options)
    assert [(j.predictor, j.seed) for j in jobs] == [("cv", 0), ("cv", 1), ("kalman", 0), ("kalman", 1)]
    assert len(plan_jobs(TBD, all, benchmark_options=tbd_options)) == len(eb.list_predictors())


def test_an_empty_split_is_an_error_not_an_empty_record(tmp_path):
    from egotraj_bench.benchmarks import Benchmark, register_benchmark
    from egotraj_bench.egosim.writer import empty_scene_set
    from egotraj_bench.registry import benchmark_registry

    def factory():
        return Benchmark("Empty-v0", "no scenes", "test", loader=lambda split: empty_scene_set())

    register_benchmark("Empty-v0", factory)
    try:
        frame = eb.evaluate("Empty-v0", ["cv"], results_dir=tmp_path / "r", on_error="skip", progress=False)
    finally:
        benchmark_registry.unregister("Empty-v0")
    assert frame.empty and "has no scenes" in next(iter(frame.attrs["failures"].values()))
    assert not list((tmp_path / "r").rglob("*.json"))


def test_a_learned_record_carries_its_training_summary(tbd_options, tmp_path, monkeypatch):
    """The record says how the model trained (epochs, steps, rows, why it stopped), taken
    from the trainer's own log; moflow+cofe trains CoFE alone first, then the base, so its
    summary is the base's with CoFE's under "cofe"."""
    monkeypatch.setenv("EGOTRAJ_BENCH_CACHE", str(tmp_path / "cache"))
    record = run_job(Job("moflow+cofe", TBD, budget="test", benchmark_options=tbd_options))
    summary = record["training"]
    epochs = eb.make_predictor("moflow").budget_settings("test")["epochs"]
    assert summary["epochs_run"] == epochs == len(summary["val_curve"]) and summary["epoch_cap"] == epochs
    assert summary["steps"] > 0 and summary["train_rows"] > 0 and summary["seconds"] > 0
    assert summary["stopped_early"] is False and summary["precision"] == "fp32"
    assert 1 <= summary["best_epoch"] <= epochs
    cofe = summary["cofe"]
    assert cofe["select_metric"] == "history_error" and cofe["epochs_run"] >= 1
    # each names its weights, a folder that exists under the cache's checkpoints/: the base's
    # (trained on CoFE's corrections, its benchmark tagged) and CoFE's own
    root = tmp_path / "cache" / "checkpoints"
    assert summary["checkpoint"].startswith(f"moflow/{TBD}+cofe-") and cofe["checkpoint"].startswith(f"cofe-module/{TBD}/")
    assert (root / summary["checkpoint"] / "best.pt").is_file() and (root / cofe["checkpoint"] / "best.pt").is_file()
    assert "training" not in run_job(Job("cv", TBD, benchmark_options=tbd_options))


def test_estimates_prefer_the_benchmark_and_its_suite_then_the_budget(tmp_path):
    """Hand-placed records: the estimate is the median of the closest group. A sibling fold
    with the same budget beats this fold with another; records of another suite (a clean
    fold trains on ~6x the rows of its simulated twin) come last and are said to."""
    from egotraj_bench.evaluate import estimate

    job = Job("biflow", "ETH-UCY-Zara1-v0", budget="cpu-converged")
    def put(bench, suite, name, budget, elapsed):
        folder = tmp_path / bench / "biflow"
        folder.mkdir(parents=True, exist_ok=True)
        (folder / f"{name}.json").write_text(json.dumps({"budget": budget, "suite": suite, "elapsed_s": elapsed}))

    assert estimate(job, tmp_path) == (None, None) and estimate(job, None) == (None, None)
    put("EgoSim-ETH-Zara1-v1", "EgoSim-ETH-v1", "a", "cpu", 5.0)
    assert estimate(job, tmp_path) == (5.0, "other suite")
    put("EgoSim-ETH-Zara1-v1", "EgoSim-ETH-v1", "b", "cpu-converged", 50.0)
    assert estimate(job, tmp_path) == (50.0, "other suite")  # other suite: the budget first
    put("ETH-UCY-Hotel-v0", "ETH-UCY-v0", "c", "cpu", 600.0)
    assert estimate(job, tmp_path) == (600.0, "other budget")  # the suite before the budget
    put("ETH-UCY-Zara1-v0", "ETH-UCY-v0", "d", "cpu", 400.0)
    assert estimate(job, tmp_path) == (400.0, "other budget")  # this fold before its siblings
    put("ETH-UCY-ETH-v0", "ETH-UCY-v0", "e", "cpu-converged", 650.0)
    put("ETH-UCY-Univ-v0", "ETH-UCY-v0", "f", "cpu-converged", 850.0)
    assert estimate(job, tmp_path) == (750.0, "same budget")  # siblings of the budget before this fold of another
    put("ETH-UCY-Zara1-v0", "ETH-UCY-v0", "g", "cpu-converged", 700.0)
    assert estimate(job, tmp_path) == (700.0, "same budget")
    lone = Job("biflow", "Unregistered-v0", budget="cpu-converged")  # in no suite: only its own records are close
    assert estimate(lone, tmp_path) == (675.0, "other suite")  # median of 50, 650, 700, 850


def test_a_record_that_loaded_its_checkpoint_estimates_what_training_costs(tmp_path):
    """A job that found its trained checkpoint in the cache only predicted (60 s of 900 s of
    training): as an estimate for a job that trains, it counts 960 s, not 60 s."""
    from egotraj_bench.evaluate import estimate

    folder = tmp_path / "EgoSim-Crowd-v1" / "sgnet"
    folder.mkdir(parents=True)
    job = Job("sgnet", "EgoSim-Crowd-v1", budget="study-cosine")
    for name, elapsed, trained in (("a", 60.0, 900.0), ("b", 1000.0, 900.0)):
        (folder / f"{name}.json").write_text(json.dumps({"budget": "study-cosine", "suite": "EgoSim-Crowd-v1",
                                                         "elapsed_s": elapsed, "training": {"seconds": trained}}))
    assert estimate(job, tmp_path) == (980.0, "same budget")  # median of 960 and 1000


def test_a_job_that_reuses_another_jobs_model_is_estimated_by_its_prediction_time(tmp_path):
    """The same two records as above, for a job whose model another job trains (a val entry, a
    sweep level): it costs what the records spent predicting, 60 s (a cache hit) and 100 s (1000 s
    less 900 s of training), never the training (the schedule study's val jobs were planned at
    5.1 h of training and took minutes)."""
    from egotraj_bench.evaluate import estimate

    folder = tmp_path / "EgoSim-Crowd-v1" / "sgnet"
    folder.mkdir(parents=True)
    job = Job("sgnet", "EgoSim-Crowd-v1", split="val", budget="study-cosine")
    for name, elapsed, trained in (("a", 60.0, 900.0), ("b", 1000.0, 900.0)):
        (folder / f"{name}.json").write_text(json.dumps({"budget": "study-cosine", "suite": "EgoSim-Crowd-v1",
                                                         "elapsed_s": elapsed, "training": {"seconds": trained}}))
    assert estimate(job, tmp_path, fitted=True) == (80.0, "same budget")  # median of 60 and 100
    assert estimate(job, tmp_path) == (980.0, "same budget")


def test_estimates_parse_each_record_once_and_again_when_it_is_rewritten(tmp_path, monkeypatch):
    """A sweep's plan estimates thousands of jobs from the same records: each file is parsed once
    per version, and a record rewritten (atomically, as records are) is read again."""
    import importlib
    import os

    evaluate_module = importlib.import_module("egotraj_bench.evaluate")  # the module, not the function
    folder = tmp_path / "EgoSim-Crowd-v1" / "tutr"
    folder.mkdir(parents=True)
    path = folder / "a.json"
    path.write_text(json.dumps({"budget": "cpu", "elapsed_s": 5.0}))
    reads = []
    real = evaluate_module.read_json
    monkeypatch.setattr(evaluate_module, "read_json", lambda p: reads.append(p) or real(p))
    job = Job("tutr", "EgoSim-Crowd-v1", budget="cpu")
    assert [evaluate_module.estimate(job, tmp_path)[0] for _ in range(3)] == [5.0, 5.0, 5.0]
    assert reads == [path]
    (folder / "b.tmp").write_text(json.dumps({"budget": "cpu", "elapsed_s": 7.0}))
    os.replace(folder / "b.tmp", path)
    assert evaluate_module.estimate(job, tmp_path)[0] == 7.0 and len(reads) == 2


def test_predicting_only_finds_the_jobs_whose_model_is_trained_first():
    """One fit per (predictor, config, training benchmark, seed, budget): the val job after its
    test job, a second seed-0 job of the same fit, and a job whose fit a finished job trained
    reuse it; another seed, budget, config or predictor trains its own; classical jobs never
    count. Kills a rule that ignores the finished jobs, the seed or the budget."""
    from egotraj_bench.evaluate import predicting_only

    bench = "EgoSim-Crowd-v1"
    jobs = [Job("sgnet", bench, learned=True), Job("sgnet", bench, split="val", learned=True),
            Job("sgnet", bench, seed=1, learned=True), Job("sgnet", bench, budget="cpu-v2", learned=True),
            Job("sgnet", bench, predictor_config={"hidden": 8}, learned=True), Job("vrnn", bench, learned=True),
            Job("cv", bench), Job("cv", bench, split="val"), Job("vrnn", bench, split="val", learned=True)]
    assert predicting_only(jobs) == {id(jobs[1]), id(jobs[8])}
    assert predicting_only(jobs, trained=[Job("sgnet", bench, seed=1, learned=True)]) == {id(jobs[i]) for i in (1, 2, 8)}
    assert predicting_only(jobs[1:2], trained=[jobs[0]]) == {id(jobs[1])}
    sweep = [Job("sgnet", "EgoSim-Crowd-v2", learned=True), Job("sgnet", "EgoSim-Crowd-v2.miss.x0.5-v0", learned=True),
             Job("sgnet", "EgoSim-ETH-Hotel-v2.miss.x0.5-v0", learned=True)]
    assert predicting_only(sweep) == {id(sweep[1])}  # a level is fitted on its base; another base's level is not


def test_a_fixed_length_job_scales_another_budgets_training_by_its_epochs(tmp_path):
    """A cpu-converged record that ran 20 epochs (900 s of training in 1000 s): a 10-epoch
    fixed-length job counts 100 + 450 s; a record of the job's own budget and a job whose
    budget stops early are not scaled. Kills an unscaled estimate (the v2 plan's 2x), one
    that scales the prediction part too, or one that scales early-stopping budgets."""
    from egotraj_bench.evaluate import estimate, planned_epochs

    folder = tmp_path / "EgoSim-Crowd-v1" / "sgnet"
    folder.mkdir(parents=True)
    (folder / "a.json").write_text(json.dumps({"budget": "cpu-converged", "suite": "EgoSim-Crowd-v1",
                                               "elapsed_s": 1000.0,
                                               "training": {"seconds": 900.0, "epochs_run": 20}}))
    fixed = {"budget_settings": {"settings": {"epochs": 10, "patience": None}, "rows_sha256": "x"}}
    job = Job("sgnet", "EgoSim-Crowd-v1", budget="study-cosine", identity=fixed)
    assert planned_epochs(job) == 10
    assert estimate(job, tmp_path) == (550.0, "other budget")
    stopping = Job("sgnet", "EgoSim-Crowd-v1", budget="study-x",
                   identity={"budget_settings": {"settings": {"epochs": 40, "patience": 6}}})
    assert planned_epochs(stopping) is None and estimate(stopping, tmp_path) == (1000.0, "other budget")
    assert planned_epochs(Job("sgnet", "EgoSim-Crowd-v1", budget="cpu")) is None  # a module budget
    (folder / "b.json").write_text(json.dumps({"budget": "study-cosine", "suite": "EgoSim-Crowd-v1",
                                               "elapsed_s": 300.0, "training": {"seconds": 250.0, "epochs_run": 10}}))
    assert estimate(job, tmp_path) == (300.0, "same budget")


# ------------------------------------------------------------------ what the console and records say
def test_the_console_says_what_ran_what_was_skipped_and_what_failed(tbd_options, tmp_path, temporary_predictor,
                                                                     capsys):
    class Broken(eb.Predictor):
        def predict(self, obs, k):
            raise RuntimeError("boom")

    temporary_predictor("broken", Broken)
    results = tmp_path / "r"
    eb.evaluate(TBD, ["cv", "broken"], benchmark_options=tbd_options, results_dir=results, on_error="skip")
    err = capsys.readouterr().err
    record = read_record(next(results.rglob("*.json")))
    assert "evaluate: 100%" in err and "2/2" in err and "job/s" in err  # the progress bar, in jobs
    assert f"cv/{TBD} minADE@20={round(record['metrics']['minADE@20'], 3)}" in err
    failed = next(results.rglob("*.log"))
    assert f"failed: broken on {TBD}/test seed 0: RuntimeError: boom (traceback in {failed})" in err
    eb.evaluate(TBD, ["cv"], benchmark_options=tbd_options, results_dir=results, save_predictions=True)
    err = capsys.readouterr().err
    assert "1 job(s) skipped: their records exist (same job key; --force reruns them)" in err
    assert "1 skipped job(s) have no predictions file; --force reruns them to write one" in err
    eb.evaluate(TBD, ["cv"], k_list=[1, 20], benchmark_options=tbd_options, results_dir=results)
    assert ("1 job(s) have records with other settings or code; new records are written beside them, "
            "none is replaced") in capsys.readouterr().err
    eb.evaluate(TBD, ["cv"], benchmark_options=tbd_options, results_dir=results, progress=False)
    assert capsys.readouterr().err == ""  # progress=False: silent


def test_an_evaluation_error_lists_one_failure_per_line():
    error = EvaluationError({"a on X": "boom", "b on Y": "bang"}, not_run=2)
    assert str(error).splitlines()[1:] == ["  a on X: boom", "  b on Y: bang"]
    assert "2 job(s) not started, rerun to continue" in str(error)


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"on_error": "ignore"}, "on_error must be 'raise' or 'skip'"),
    ({"timeout": 0}, "timeout must be a positive number of seconds, got 0"),
    ({"save_predictions": True}, "save_predictions needs a results_dir to write the files to"),
])
def test_bad_evaluate_arguments_say_what_is_wrong(tbd_options, kwargs, message):
    with pytest.raises((ValueError, eb.EgoTrajError), match=f"^{message}$"):
        eb.evaluate(TBD, ["cv"], benchmark_options=tbd_options, progress=False, **kwargs)


def test_a_short_timeout_is_allowed_and_the_executor_gets_its_resources(tbd_options, monkeypatch):
    import importlib

    evaluate_module = importlib.import_module("egotraj_bench.evaluate")
    seen = {}
    real = evaluate_module.get_executor

    def spy(executor, **kwargs):
        seen.update(kwargs)
        return real("sequential", timeout=kwargs["timeout"])

    monkeypatch.setattr(evaluate_module, "get_executor", spy)
    with pytest.warns(UserWarning):
        eb.evaluate(TBD, ["cv"], benchmark_options=tbd_options, progress=False, timeout=30.5, workers=3,
                    threads_per_worker=2, ray_address="ray://x:1")
    assert seen == {"timeout": 30.5, "workers": 3, "threads_per_worker": 2, "ray_address": "ray://x:1"}


def test_without_results_dir_the_warning_says_how_to_keep_the_records(tbd_options):
    with pytest.warns(UserWarning, match=r"^evaluate\(\) without results_dir saves nothing; pass results_dir to "
                                         r"keep the records and skip finished jobs on rerun$"):
        eb.evaluate(TBD, ["cv"], benchmark_options=tbd_options, progress=False)


def test_split_budget_and_shard_reach_the_jobs(tbd_options, tmp_path, temporary_predictor):
    budgets = []

    class Learner(eb.Predictor):
        learned = True
        budgets = {"cpu": {}, "test": {}}  # noqa: RUF012

        def fit(self, train, val=None, *, seed=0, budget="cpu", **options):
            budgets.append(budget)  # returns None: evaluate keeps the predictor itself

        def predict(self, obs, k):
            return eb.make_predictor("cv").predict(obs, k)

    temporary_predictor("learner", Learner)
    results = tmp_path / "r"
    frame = eb.evaluate(TBD, ["learner", "cv"], split="val", budget="test", benchmark_options=tbd_options,
                        results_dir=results, progress=False)
    assert set(frame["split"]) == {"val"} and budgets == ["test"]
    by_name = {r["predictor"]: r for r in map(read_record, results.rglob("*.json"))}
    assert by_name["learner"]["budget"] == "test" and by_name["cv"]["budget"] is None  # classical: no budget
    eb.evaluate(TBD, ["learner"], budget=None, benchmark_options=tbd_options, results_dir=tmp_path / "b",
                progress=False)
    assert budgets[-1] == "cpu"  # a learned job without a budget trains with the default one
    shards = [eb.evaluate(TBD, ["cv", "kalman", "interp-cv"], seeds=[0, 1], shard=(i, 2), progress=False,
                          benchmark_options=tbd_options, results_dir=tmp_path / "s") for i in (0, 1)]
    assert sum(len(s) for s in shards) == 6 and all(len(s) for s in shards)  # each job in one shard


def test_the_record_says_how_and_how_long_it_ran(tbd_options, tmp_path):
    results = tmp_path / "r"
    eb.evaluate(TBD, ["cv", "vrnn"], budget="test", benchmark_options=tbd_options, results_dir=results,
                progress=False)
    by_name = {r["predictor"]: r for r in map(read_record, results.rglob("*.json"))}
    assert by_name["vrnn"]["provenance"]["precision"] == "fp32" and by_name["cv"]["provenance"]["precision"] is None
    for record in by_name.values():
        elapsed = record["elapsed_s"]
        assert isinstance(elapsed, float) and elapsed > 0 and elapsed == round(elapsed, 3)
        assert record["created"].endswith("Z")


def test_scores_rank_the_candidates_the_metrics_keep(tbd_options, tmp_path, temporary_predictor):
    """Two candidates, the far one scored higher: minADE@1 must score the far one (the
    predictor's ranking), in small batches too and in the saved predictions."""
    class Ranked(eb.Predictor):
        def predict(self, obs, k):
            still = np.repeat(obs.history[:, -1][:, None, None], 12, 2)
            near = eb.make_predictor("cv").predict(obs, 1).trajectories
            far = still + 100.0
            scores = np.tile([0.1, 0.9], (len(obs.history), 1))
            return eb.Prediction(np.concatenate([near, far], 1), scores)

    temporary_predictor("ranked", Ranked)
    frame = eb.evaluate(TBD, ["ranked"], k_list=[1, 2], benchmark_options=tbd_options, results_dir=tmp_path / "r",
                        progress=False, batch_size=3, save_predictions=True)
    assert frame["minADE@1"].iloc[0] > 50 and frame["minADE@2"].iloc[0] < 50
    record = read_record(next((tmp_path / "r").rglob("*.json")))
    from egotraj_bench.data.l2 import sha256_of
    from egotraj_bench.predictions import read_predictions

    path = next((tmp_path / "r").rglob(record["predictions_file"]["file"]))
    assert np.allclose(read_predictions(path).scores[:, 1], 0.9)
    assert record["predictions_file"]["sha256"] == sha256_of(path)


def test_a_nested_results_folder_is_made_and_a_path_under_a_file_is_refused(tbd_options, tmp_path):
    nested = tmp_path / "a" / "b" / "c"
    eb.evaluate(TBD, ["cv"], benchmark_options=tbd_options, results_dir=nested, progress=False)
    assert list(nested.rglob("*.json"))
    (tmp_path / "file").write_text("x")
    with pytest.raises(eb.EgoTrajError, match=r"^results folder .*file/sub is not writable \(Not a directory\); "
                                              r"choose another with --results-dir$"):
        eb.evaluate(TBD, ["cv"], benchmark_options=tbd_options, results_dir=tmp_path / "file" / "sub", progress=False)


# ------------------------------------------------------------- a plan before hours of work
def _counting_learner(fits):
    class Learner(eb.Predictor):
        learned = True
        budgets = {"cpu": {}}  # noqa: RUF012

        def fit(self, train, val=None, *, seed=0, budget="cpu", **options):
            fits.append(seed)

        def predict(self, obs, k):
            return eb.make_predictor("cv").predict(obs, k)

    return Learner


def test_a_dry_run_returns_the_plan_and_runs_nothing(tbd_options, tmp_path):
    results = tmp_path / "r"
    eb.evaluate(TBD, ["cv"], benchmark_options=tbd_options, results_dir=results, progress=False)
    plan = eb.evaluate(TBD, ["cv", "kalman"], seeds=[0, 1], benchmark_options=tbd_options, results_dir=results,
                       progress=False, dry_run=True)
    assert list(plan["predictor"]) == ["cv", "cv", "kalman", "kalman"]
    assert list(plan["status"]) == ["skip (record exists)", "run", "run", "run"]
    assert len(list(results.rglob("*.json"))) == 1  # nothing ran
    cv_seed1 = plan.iloc[1]
    assert cv_seed1["estimate from"] == "same budget" and cv_seed1["estimate_s"] > 0  # the cv record's time


def test_training_without_a_results_dir_or_too_much_of_it_is_refused_before_any_work(
        tbd_options, tmp_path, temporary_predictor):
    fits = []
    temporary_predictor("learner", _counting_learner(fits))
    with pytest.raises(PlanError, match="nothing would be saved"):
        eb.evaluate(TBD, ["learner", "cv"], benchmark_options=tbd_options, progress=False)
    with pytest.raises(PlanError, match=r"3 training job\(s\) of 3 to run.*max_training_jobs=2"):
        eb.evaluate(TBD, ["learner"], seeds=[0, 1, 2], benchmark_options=tbd_options, progress=False,
                    results_dir=tmp_path / "r", max_training_jobs=2)
    assert fits == [] and not list(tmp_path.rglob("*.json"))
    frame = eb.evaluate(TBD, ["learner"], seeds=[0, 1, 2], benchmark_options=tbd_options, progress=False,
                        results_dir=tmp_path / "r", max_training_jobs=None)  # asked for: runs
    assert len(frame) == 3 and sorted(fits) == [0, 1, 2]
    # the classical plans of the README stay as they were: no results_dir needed
    assert len(eb.evaluate(TBD, ["cv"], benchmark_options=tbd_options, progress=False)) == 1


def test_a_dry_run_generates_no_simulated_data(tmp_path, monkeypatch):
    monkeypatch.setenv("EGOTRAJ_BENCH_CACHE", str(tmp_path / "fresh-cache"))
    started = time.perf_counter()
    plan = eb.evaluate("EgoSim-Crowd-v0", ["cv", "kalman"], results_dir=tmp_path / "r", progress=False,
                       dry_run=True)
    assert time.perf_counter() - started < 15  # generating EgoSim-Crowd-v0 takes ~20 s; planning alone, ~1
    assert list(plan["status"]) == ["run (data is generated on first use)"] * 2 and set(plan["key"]) == {"-"}
    assert not (tmp_path / "fresh-cache" / "egosim").exists()


def test_benchmarks_without_data_are_summed_up_in_one_warning(tmp_path, monkeypatch):
    monkeypatch.setenv("EGOTRAJ_BENCH_DATA", str(tmp_path / "no-data"))
    with pytest.warns(UserWarning) as caught:
        eb.evaluate("all", ["cv"], results_dir=tmp_path / "r", progress=False, dry_run=True)
    skipped = [str(w.message) for w in caught if "data is not here" in str(w.message)]
    assert len(skipped) == 1 and re.search(r"skipping \d+ benchmark\(s\)", skipped[0])


# ------------------------------------------------------------------- integrity (issue 38)
def test_saved_predictions_are_what_was_scored_when_the_predictor_reuses_its_buffer(tbd_options, tmp_path,
                                                                                    temporary_predictor):
    """Issue 38.1: kept batches are copies, so a predictor that hands back one buffer every
    batch still saves every batch's own values, and `score` of the file gives the record."""
    from egotraj_bench.predictions import score

    class OneBuffer(eb.Predictor):
        buffer = np.zeros((1000, 20, 12, 2))

        def predict(self, obs, k):
            rows = self.buffer[: obs.num_agents, :k]
            rows[:] = eb.make_predictor("cv").predict(obs, k).trajectories
            return eb.Prediction(rows)

    temporary_predictor("one-buffer", OneBuffer)
    results = tmp_path / "r"
    record = eb.evaluate(TBD, ["one-buffer"], benchmark_options=tbd_options, results_dir=results, progress=False,
                         batch_size=4, save_predictions=True).attrs["records"][0]
    scenes = eb.load(TBD, "test", **tbd_options)
    assert scenes.num_scenes > 4  # several batches
    expected = eb.make_predictor("cv").predict(scenes.observation(), 20).trajectories
    from egotraj_bench.predictions import read_predictions

    path = next(results.rglob("*.predictions.npz"))
    assert np.allclose(read_predictions(path).trajectories, expected, atol=1e-5)
    scored = score(TBD, path, "one-buffer-file", results_dir=tmp_path / "s",
                   benchmark_options=tbd_options).attrs["records"][0]
    for key, value in record["metrics"].items():
        assert scored["metrics"][key] == pytest.approx(value, abs=1e-5, nan_ok=True), key


def test_a_predictor_that_writes_into_its_training_split_fails_alone_and_changes_no_other_record(
        tmp_path, temporary_predictor):
    """Issue 38.3: loaders memoise splits, so the jobs of a run share arrays; they are
    read-only, so a predictor that edits its training split in place gets a clear error and
    the next predictor's record equals its record alone."""
    from egotraj_bench.benchmarks import Benchmark
    from egotraj_bench.checker import synthetic_scenes
    from egotraj_bench.evaluate import JobFailedWarning
    from egotraj_bench.registry import benchmark_registry

    memo = {split: synthetic_scenes(8, seed=i) for i, split in enumerate(("train", "val", "test"))}

    def factory():
        return Benchmark(id="Shared-v0", description="memoised splits", source="test",
                         loader=lambda split: memo[split])

    class Mutator(eb.Predictor):
        learned = True

        def fit(self, train, val=None, *, seed=0, budget="cpu", **options):
            train.all_pred[:, :, :2] += 100.0  # in place
            return self

        def predict(self, obs, k):
            return eb.make_predictor("cv").predict(obs, k)

    class TrainMean(eb.Predictor):
        learned = True

        def fit(self, train, val=None, *, seed=0, budget="cpu", **options):
            self.offset = float(train.all_pred[:, :, :2].mean())
            return self

        def predict(self, obs, k):
            return eb.Prediction(eb.make_predictor("cv").predict(obs, k).trajectories + self.offset)

    eb.register_benchmark("Shared-v0", factory)
    temporary_predictor("mutator", Mutator)
    temporary_predictor("train-mean", TrainMean)
    try:
        alone = eb.evaluate("Shared-v0", ["train-mean"], progress=False, results_dir=tmp_path / "a")
        with pytest.warns(JobFailedWarning):
            both = eb.evaluate("Shared-v0", ["mutator", "train-mean"], progress=False, results_dir=tmp_path / "b",
                               on_error="skip")
        assert list(both["predictor"]) == ["train-mean"]
        assert both["minADE@20"].iloc[0] == alone["minADE@20"].iloc[0]
        message = both.attrs["failures"]["mutator on Shared-v0/test seed 0"]
        assert "mutator wrote into its training data, whose arrays are read-only" in message
        assert np.abs(memo["train"].all_pred[:, :, :2]).max() < 100  # the shared split is as loaded
    finally:
        benchmark_registry.unregister("Shared-v0")


def _files(folder):
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_a_full_disk_during_a_forced_rerun_leaves_the_old_record_and_its_per_agent_file(tbd_options, tmp_path,
                                                                                        monkeypatch):
    """Issue 38.4: the per-agent file and the JSON are one unit; a write that fails (ENOSPC)
    replaces neither, so the old record still reads and still matches its per-agent file."""
    import errno

    from egotraj_bench.records import read_per_agent

    results = tmp_path / "r"
    eb.evaluate(TBD, ["cv"], benchmark_options=tbd_options, results_dir=results, progress=False)
    before = _files(results)
    real_fdopen = os.fdopen

    class Full:
        def __init__(self, handle):
            self.handle = handle

        def write(self, data):
            if data[:1] in ("{", b"{"):  # the JSON, written after the per-agent file
                raise OSError(errno.ENOSPC, "No space left on device")
            return self.handle.write(data)

        def __getattr__(self, name):
            return getattr(self.handle, name)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return self.handle.__exit__(*exc)

    monkeypatch.setattr(os, "fdopen", lambda *a, **k: Full(real_fdopen(*a, **k)))
    with pytest.raises(RecordError, match="No space left on device.*the record there is kept as it was"):
        eb.evaluate(TBD, ["cv"], benchmark_options=tbd_options, results_dir=results, progress=False, force=True)
    monkeypatch.setattr(os, "fdopen", real_fdopen)
    assert _files(results) == before  # nothing replaced, no temporary file left
    path = next(results.rglob("*.json"))
    assert read_per_agent(read_record(path), path)


def test_a_record_another_run_saved_first_is_kept_with_its_own_per_agent_file(tbd_options, tmp_path, monkeypatch):
    """Issue 38.4: two runs of one job; the one that finishes second must not replace the
    winner's per-agent file before it finds the winner's JSON: it keeps the winner's record."""
    import importlib

    evaluate_module = importlib.import_module("egotraj_bench.evaluate")
    from egotraj_bench.evaluate import PER_AGENT_KEY, save_record
    from egotraj_bench.records import read_per_agent

    results = tmp_path / "r"
    real = evaluate_module.run_job

    def racing(job):
        record = real(job)
        winner = {**record, "metrics": dict(record["metrics"]),
                  PER_AGENT_KEY: {k: v + 0.5 for k, v in record[PER_AGENT_KEY].items()}}
        for key in winner[PER_AGENT_KEY]:
            winner["metrics"][key] += 0.5
        save_record(winner, job.record_path(results))  # the other run, between plan and write
        return record

    monkeypatch.setattr(evaluate_module, "run_job", racing)
    frame = eb.evaluate(TBD, ["cv"], benchmark_options=tbd_options, results_dir=results, progress=False)
    path = next(results.rglob("*.json"))
    kept = read_record(path)
    values = read_per_agent(kept, path)  # the winner's JSON and the winner's file
    assert frame["minADE@20"].iloc[0] == kept["metrics"]["minADE@20"]
    assert values["minADE@20"].mean() == pytest.approx(kept["metrics"]["minADE@20"], abs=0.005)
    assert len(list(results.rglob("*.agents.npz"))) == 1 and not list(results.rglob("*.part"))
