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
from egotraj_bench.evaluate import run_job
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
