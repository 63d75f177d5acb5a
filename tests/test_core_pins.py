"""Pins of the evaluation core, each against an independent reference: a hand-built record,
a plain loop or a property that must hold. Each test names the bug (mutant) it catches;
`experiments/mutation.py` checks that they do."""

from __future__ import annotations

import json

import numpy as np
import pytest

import egotraj_bench as eb
from egotraj_bench import metrics as M
from egotraj_bench.data.l2 import sha256_of
from egotraj_bench.evaluate import cpu_model, run_job
from egotraj_bench.jobs import Job, identity_key, resolve
from egotraj_bench.records import RecordError, read_record, write_record
from egotraj_bench.registry import predictor_registry
from tests import metric_tester
from tests.fixtures import write_tbd

TBD = "EgoTraj-TBD-v0"


@pytest.fixture
def tbd(tmp_path):
    folder = write_tbd(tmp_path / "egotraj", num_scenes=12)
    return {"data_dir": str(folder)}


class Jitter(eb.Predictor):
    """Classical and stochastic: last position plus noise from `self.rng`, so its numbers
    depend on the seed exactly when `run_job` seeds it."""

    def predict(self, obs, k):
        last = obs.history[:, -1][:, None, None]
        noise = self.rng.normal(size=(obs.num_agents, k, 12, 2))
        return eb.Prediction(np.repeat(np.repeat(last, 12, 2), k, 1) + noise)


class Learner(eb.Predictor):
    """A learned predictor that remembers which files it was fitted on and returns a
    history estimate (the clean-looking first step repeated), so `pred_history_error`
    can be checked against a direct computation."""

    learned = True
    fitted: list[tuple[dict, dict]] = []

    def fit(self, train, val=None, *, seed=0, budget="cpu", **options):
        Learner.fitted.append((dict(train.provenance["sha256"]), dict(val.provenance["sha256"])))
        return self

    def predict(self, obs, k):
        last = obs.history[:, -1][:, None, None]
        history = np.repeat(obs.history[:, :1], 8, axis=1)
        return eb.Prediction(np.repeat(np.repeat(last, 12, 2), k, 1), history=history)


@pytest.fixture
def registered():
    predictor_registry.register("pin-jitter", Jitter, replace=True)
    predictor_registry.register("pin-learner", Learner, replace=True)
    Learner.fitted.clear()
    yield
    predictor_registry.unregister("pin-jitter")
    predictor_registry.unregister("pin-learner")


def numbers(record: dict) -> dict:
    return {k: v for k, v in record["metrics"].items()}


# ------------------------------------------------------------------ seeding
def test_the_predictor_is_seeded_with_the_jobs_seed(tbd, registered):
    """Kills: `predictor.seed(job.seed)` dropped from run_job (a fresh predictor's own rng
    would then give every seed the same numbers)."""
    a = run_job(Job("pin-jitter", TBD, seed=0, benchmark_options=tbd))
    b = run_job(Job("pin-jitter", TBD, seed=0, benchmark_options=tbd))
    c = run_job(Job("pin-jitter", TBD, seed=7, benchmark_options=tbd))
    assert numbers(a) == numbers(b)
    assert numbers(a)["minADE@20"] != numbers(c)["minADE@20"]
    # the reference: the same predictor seeded by hand on the whole split
    scenes = eb.load(TBD, "test", **tbd)
    model = Jitter()
    model.seed(7)
    pred = model.predict(scenes.observation(), 20)
    assert numbers(c)["minADE@20"] == pytest.approx(M.min_ade(pred.trajectories, scenes.future).mean(), rel=1e-12)


# ------------------------------------------------------------- learned predictors
def test_a_learned_record_holds_train_and_val_checksums_and_fits_on_train_then_val(tbd, registered, tmp_path):
    """Kills: train/val checksums left out of the identity or the record, and fit(val, train)."""
    folder = tmp_path / "egotraj"
    expected = {split: {f"egotraj_tbd_{split}.npz": sha256_of(folder / f"egotraj_tbd_{split}.npz")}
                for split in ("test", "train", "val")}
    record = run_job(Job("pin-learner", TBD, benchmark_options=tbd))
    assert record["job"]["data_sha256"] == expected
    assert record["provenance"]["data_sha256"] == {k: v for split in expected.values() for k, v in split.items()}
    assert Learner.fitted == [(expected["train"], expected["val"])]
    # a new train file is a new job, with the test checksum unchanged
    train = dict(np.load(folder / "egotraj_tbd_train.npz"))
    train["all_obs"] = train["all_obs"].copy()
    train["all_obs"][0, 0, 0] += 1.0
    np.savez(folder / "egotraj_tbd_train.npz", **train)
    again = resolve(Job("pin-learner", TBD, benchmark_options=tbd))
    assert again.identity["data_sha256"]["train"] != expected["train"]
    assert again.identity["data_sha256"]["test"] == expected["test"]
    assert again.key != record["job_key"]


def test_a_classical_record_holds_only_the_test_checksum(tbd, registered):
    record = run_job(Job("pin-jitter", TBD, benchmark_options=tbd))
    assert list(record["job"]["data_sha256"]) == ["test"] and record["budget"] is None


def test_the_reconstructed_history_is_scored_against_the_clean_past(tbd, registered):
    """Kills: `predicted_history` not passed to the accumulator (pred_history_error missing)."""
    record = run_job(Job("pin-learner", TBD, benchmark_options=tbd, batch_size=5))
    scenes = eb.load(TBD, "test", **tbd)
    estimate = np.repeat(scenes.history[:, :1], 8, axis=1)
    direct = np.mean([np.mean(np.hypot(*(estimate[i] - scenes.past[i]).T)) for i in range(scenes.num_agents)])
    assert record["metrics"]["pred_history_error"] == pytest.approx(direct, rel=1e-6)  # float32 data
    assert record["metrics"]["pred_history_error"] != pytest.approx(record["metrics"]["history_error"])


# ---------------------------------------------------------------- identity
def test_the_job_key_is_the_hash_of_the_identity_and_covers_the_k_list(tbd):
    """Kills: a key that ignores the K list, or one not computed from the identity."""
    job = resolve(Job("cv", TBD, k_list=(1, 20), benchmark_options=tbd))
    other = resolve(Job("cv", TBD, k_list=(1, 5, 20), benchmark_options=tbd))
    assert job.identity["k_list"] == [1, 20] and other.identity["k_list"] == [1, 5, 20]
    assert job.key != other.key
    import hashlib

    text = json.dumps(job.identity, sort_keys=True, separators=(",", ":"))
    assert job.key == hashlib.sha256(text.encode()).hexdigest()[:16] == identity_key(dict(job.identity))
    changed = {**job.identity, "k_list": [1, 5, 20]}
    assert identity_key(changed) != job.key  # a real change, not a copy


def test_a_record_with_another_key_at_the_jobs_path_is_never_reused(tbd, tmp_path):
    """Kills: reusing the record at a job's path whatever its job key."""
    results = tmp_path / "r"
    job = resolve(Job("cv", TBD, benchmark_options=tbd))
    path = job.record_path(results)
    forged = {**run_job(job), "job_key": "0" * 16}
    forged = {k: v for k, v in forged.items() if not k.startswith("_")}
    forged["metrics"] = {**forged["metrics"], "minADE@20": 123.0}
    write_record(forged, path)
    with pytest.raises(RecordError, match="holds job key 0000000000000000"):
        eb.evaluate(TBD, ["cv"], benchmark_options=tbd, results_dir=results, progress=False)
    frame = eb.evaluate(TBD, ["cv"], benchmark_options=tbd, results_dir=results, progress=False, force=True)
    assert frame["minADE@20"].iloc[0] != 123.0 and read_record(path)["job_key"] == job.key
    # the right key is reused as it is, even with odd numbers in it
    again = eb.evaluate(TBD, ["cv"], benchmark_options=tbd, results_dir=results, progress=False)
    assert again["minADE@20"].iloc[0] == frame["minADE@20"].iloc[0]


# ------------------------------------------------------------------ metrics
def test_metrics_pins():
    """Each of these hand-built cases kills one plausible bug of `egotraj_bench.metrics`."""
    truth = np.zeros((2, 12, 2))
    hist = np.zeros((2, 8, 2))
    common = dict(is_ego=np.array([False, True]), history=hist, past=hist, valid=np.ones((2, 8), bool))
    # miss rate from the best of K, not the top-1: agent 0's top candidate misses (3 m), its
    # second hits; agent 1 misses with both.
    cands = np.zeros((2, 2, 12, 2))
    cands[0, 0, -1] = [3, 0]
    cands[1, :, -1] = [5, 0]
    scores = np.array([[1.0, 0.0], [1.0, 0.0]])
    acc = M.MetricAccumulator((1, 2))
    acc.update(cands, scores, truth, np.array([[0, 1], [1, 2]]), **common)
    out = acc.compute()
    assert out["MR@2"] == 0.5
    # nonego/ excludes the ego row: only agent 0 (min FDE@1 = 3)
    assert out["nonego/minFDE@1"] == 3.0 and out["minFDE@1"] == 4.0
    # collisions on the best-ranked path: the two agents meet only on their low-ranked paths
    paths = np.zeros((2, 2, 12, 2))
    paths[0, 0] += [0, 0]
    paths[1, 0] += [5, 0]  # best-ranked: 5 m apart
    paths[0, 1] += [9, 9]
    paths[1, 1] += [9, 9.05]  # low-ranked: 5 cm apart
    acc = M.MetricAccumulator((2,))
    acc.update(paths, np.array([[2.0, 1.0], [2.0, 1.0]]), truth, np.array([[0, 2]]), **common)
    assert acc.compute()["collision_rate"] == 0.0
    acc = M.MetricAccumulator((2,))
    acc.update(paths, np.array([[1.0, 2.0], [1.0, 2.0]]), truth, np.array([[0, 2]]), **common)
    assert acc.compute()["collision_rate"] == 1.0
    # the official JADE sums batches of 512 scenes (a plain loop over random scene errors:
    # any other batch size gives another number)
    assert M.OFFICIAL_BATCH == 512
    joint = np.random.default_rng(0).uniform(size=(1300, 3))
    total = 0.0
    for start in range(0, 1300, 512):
        total += min(sum(joint[s, j] for s in range(start, min(start + 512, 1300))) for j in range(3))
    assert M.official_joint(joint) == pytest.approx(total / 1300, rel=1e-12)
    assert M.official_joint(joint, batch_size=511) != pytest.approx(total / 1300, rel=1e-9)


def test_the_shared_reference_tester_on_ego_rows_and_ties():
    for seed in range(3):
        metric_tester.check_against_reference(metric_tester.random_split(seed, predicted_history=True), (1, 3, 6))
        metric_tester.check_against_reference(metric_tester.random_split(seed, tied_scores=True), (2, 6))


# ---------------------------------------------------------------- the record, field by field
def test_a_record_field_by_field(tbd, registered):
    """Every field of a classical record against its own source (the job, the loaded split,
    the predictor seeded by hand); per-agent errors at K=1 and the largest K only."""
    import platform
    import re
    from datetime import datetime, timezone

    import pandas as pd

    job = resolve(Job("pin-jitter", TBD, seed=3, k_list=(1, 5), benchmark_options=tbd, save_predictions=True))
    record = run_job(job)
    scenes = eb.load(TBD, "test", **tbd)
    model = Jitter()
    model.seed(3)
    pred = model.predict(scenes.observation(), 5)
    sha = {"egotraj_tbd_test.npz": sha256_of(tbd["data_dir"] + "/egotraj_tbd_test.npz")}
    expected = {"schema": 2, "job_key": job.key, "job": job.identity, "predictor": "pin-jitter", "benchmark": TBD,
                "suite": eb.get(TBD).suite, "split": "test", "seed": 3, "budget": None, "k_list": [1, 5],
                "stratify": False, "num_scenes": scenes.num_scenes, "num_agents": scenes.num_agents,
                "predictor_config": Jitter().get_config()}
    assert {key: record[key] for key in expected} == expected
    prov = record["provenance"]
    assert prov == {"package_version": eb.__version__, "git_revision": prov["git_revision"], "benchmark_version": 0,
                    "benchmark_options": job.identity["benchmark_options"], "data_sha256": sha,
                    "code_sha256": job.identity["code_sha256"], "ego_source": scenes.provenance.get("ego_source"),
                    "precision": None,  # a classical predictor runs in no torch precision
                    "isolated": False,  # it ran in the job's process (docs/protocol.md#isolated-mode)
                    "device": "cpu", "environment": {"python": platform.python_version(), "numpy": np.__version__,
                                                     "pandas": pd.__version__, "cpu": cpu_model(),
                                                     **({"torch": prov["environment"]["torch"],
                                                         "torch_threads": prov["environment"]["torch_threads"]}
                                                        if "torch" in prov["environment"] else {})}}
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ", record["created"])
    made = datetime.strptime(record["created"], "%Y-%m-%dT%H:%M:%SZ").replace(tzinfo=timezone.utc)
    assert abs((datetime.now(timezone.utc) - made).total_seconds()) < 600 and 0 <= record["elapsed_s"] < 600
    per_agent = record["_per_agent"]
    assert sorted(per_agent) == ["minADE@1", "minADE@5", "minFDE@1", "minFDE@5"]
    np.testing.assert_allclose(per_agent["minADE@5"], M.min_ade(pred.trajectories, scenes.future, None, 5))
    np.testing.assert_allclose(per_agent["minFDE@1"], M.min_fde(pred.trajectories, scenes.future, None, 1))
    trajectories, scores, checksums = record["_predictions"]
    np.testing.assert_allclose(trajectories, pred.trajectories)
    assert scores is None and checksums == sha
    wide = run_job(Job("cv", TBD, k_list=(5, 20), benchmark_options=tbd))
    assert sorted(wide["_per_agent"]) == ["minADE@20", "minFDE@20"] and "_predictions" not in wide


def test_a_learned_record_keeps_its_budget_and_fit_gets_the_jobs_seed_and_budget(tbd, registered, monkeypatch):
    calls = []
    monkeypatch.setattr(Learner, "fit", lambda self, train, val=None, *, seed=0, budget="cpu", **o:
                        calls.append((seed, budget)) or self)
    record = run_job(Job("pin-learner", TBD, seed=5, budget="paper", benchmark_options=tbd))
    assert calls == [(5, "paper")] and record["budget"] == "paper" and record["job"]["budget"] == "paper"


def test_data_changed_after_planning_is_refused(tbd, registered):
    from egotraj_bench.errors import EgoTrajError

    job = resolve(Job("cv", TBD, benchmark_options=tbd))
    path = tbd["data_dir"] + "/egotraj_tbd_test.npz"
    arrays = dict(np.load(path))
    arrays["all_obs"][:, :, :2] += np.float32(0.5)  # positions moved, still a valid file
    np.savez(path, **arrays)
    with pytest.raises(EgoTrajError, match=f"the data of {TBD} changed since the run was planned .*rerun to plan again"):
        run_job(job)


def test_existing_records_messages_estimates_and_plan(tbd, tmp_path, registered):
    from egotraj_bench.errors import EgoTrajError
    from egotraj_bench.evaluate import (
        check_writable,
        cost_order,
        estimate_seconds,
        existing_record,
        plan_frame,
    )

    results = tmp_path / "r"
    job = resolve(Job("cv", TBD, benchmark_options=tbd))
    assert existing_record(job, results) is None and estimate_seconds(job, results) is None
    assert estimate_seconds(job, None) is None
    path = job.record_path(results)
    path.parent.mkdir(parents=True)
    path.write_text("{")
    with pytest.raises(RecordError, match=r"not valid JSON .*; delete the file or rerun with --force to replace it$"):
        existing_record(job, results)
    good = {k: v for k, v in run_job(job).items() if not k.startswith("_")}
    write_record({**good, "job_key": "f" * 16}, path, overwrite=True)
    with pytest.raises(RecordError, match=f"holds job key ffffffffffffffff, not {job.key}; delete the file or "
                                          "rerun with --force to replace it$"):
        existing_record(job, results)
    write_record({**good, "elapsed_s": 4.0}, path, overwrite=True)
    assert existing_record(job, results)["job_key"] == job.key
    for name, elapsed in (("a", 1.0), ("b", 10.0)):
        (path.parent / f"{name}.json").write_text(json.dumps({"elapsed_s": elapsed}))
    (path.parent / "c.json").write_text(json.dumps({"elapsed_s": "slow"}))
    (path.parent / "d.json").write_text("{")
    assert estimate_seconds(job, results) == 4.0  # the median of 1, 4 and 10; bad files ignored
    other = resolve(Job("kalman", TBD, benchmark_options=tbd))
    frame = plan_frame([job, other], results)
    assert list(frame.columns) == ["predictor", "benchmark", "split", "seed", "budget", "key", "status", "estimate_s",
                                  "estimate from"]
    assert frame["status"].tolist() == ["skip (record exists)", "run"]
    assert frame["key"].tolist() == [job.key, other.key] and frame["estimate_s"].isna().all()
    assert plan_frame([job], results, force=True)["status"].tolist() == ["run"]
    assert plan_frame([job], results, force=True)["estimate_s"].tolist() == [4.0]
    learned = resolve(Job("pin-learner", TBD, benchmark_options=tbd))
    order = cost_order([other, job], results)  # kalman has no estimate: after cv's 4 s
    assert [j.predictor for j in order] == ["cv", "kalman"]
    assert [j.predictor for j in cost_order([learned, other, job], results)] == ["cv", "kalman", "pin-learner"]
    for name, elapsed in (("vrnn", 100.0), ("tutr", 10.0)):  # learned: longest first, unknown first of all
        (results / TBD / name).mkdir(parents=True)
        (results / TBD / name / "x.json").write_text(json.dumps({"elapsed_s": elapsed}))
    short, long = resolve(Job("tutr", TBD, benchmark_options=tbd)), resolve(Job("vrnn", TBD, benchmark_options=tbd))
    assert [j.predictor for j in cost_order([short, other, long, learned, job], results)] == \
        ["cv", "kalman", "pin-learner", "vrnn", "tutr"]
    (tmp_path / "file").write_text("")
    with pytest.raises(EgoTrajError, match="results folder .*file is a file; choose a folder with --results-dir$"):
        check_writable(tmp_path / "file")


def test_evaluation_error_message_and_failure_log(tbd, tmp_path, registered):
    import sys

    from egotraj_bench.evaluate import EvaluationError, environment

    error = EvaluationError({"a on B/test seed 0": "boom"}, not_run=2)
    assert str(error) == ("1 evaluation job(s) failed (finished jobs are saved; 2 job(s) not started, rerun to "
                          "continue; --keep-going runs the others):\n  a on B/test seed 0: boom")
    assert error.failures == {"a on B/test seed 0": "boom"} and error.not_run == 2
    assert str(EvaluationError({"x": "y"})).startswith("1 evaluation job(s) failed (finished jobs are saved; --keep")
    if "torch" in sys.modules:
        assert environment()["torch"] == sys.modules["torch"].__version__

    class Raises(eb.Predictor):
        def predict(self, obs, k):
            raise RuntimeError("boom in predict")

    predictor_registry.register("pin-raises", Raises, replace=True)
    try:
        with pytest.warns(UserWarning, match="boom in predict"):
            eb.evaluate(TBD, ["pin-raises"], benchmark_options=tbd, results_dir=tmp_path / "r", progress=False,
                        on_error="skip")
        job = resolve(Job("pin-raises", TBD, benchmark_options=tbd))
        lines = job.failure_path(tmp_path / "r").read_text().splitlines()
    finally:
        predictor_registry.unregister("pin-raises")
    assert lines[0] == f"job: pin-raises on {TBD}/test seed 0" and lines[1] == f"key: {job.key}"
    assert lines[2] == "kind: error" and lines[3] == "message: RuntimeError: boom in predict"
    assert lines[4].startswith("when: 20") and lines[4].endswith("Z")
    assert json.loads(lines[5].removeprefix("identity: ")) == job.identity and lines[6] == ""
    assert lines[7].startswith("Traceback") and "RuntimeError: boom in predict" in lines[-1]


def test_plan_rows_name_the_job(tbd, tmp_path, registered):
    from egotraj_bench.evaluate import plan_frame

    job = resolve(Job("pin-learner", TBD, seed=2, budget="paper", benchmark_options=tbd))
    row = plan_frame([job], tmp_path).iloc[0].to_dict()
    assert row == {"predictor": "pin-learner", "benchmark": TBD, "split": "test", "seed": 2, "budget": "paper",
                   "key": job.key, "status": "run", "estimate_s": None, "estimate from": None}
    assert plan_frame([], tmp_path).empty


def test_the_cpu_model_comes_from_cpuinfo_and_falls_back_without_it(tmp_path):
    """A record names the CPU that made it (trained weights differ across BLAS kernels)."""
    import platform

    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nvendor_id\t: AuthenticAMD\nmodel name\t: AMD EPYC 9B14\n\nprocessor\t: 1\n"
                    "model name\t: AMD EPYC 9B14\n")
    assert cpu_model(str(info)) == "AMD EPYC 9B14"
    assert cpu_model(str(tmp_path / "missing")) == (platform.processor() or platform.machine() or "unknown")

