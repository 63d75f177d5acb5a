"""evaluate(): records with provenance, resume, interruption, executors, bad predictors."""

from __future__ import annotations

import json

import numpy as np
import pytest

import egotraj_bench as eb
from egotraj_bench import metrics as M
from egotraj_bench.evaluate import EvaluationError, Job, run_job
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
    frame = eb.evaluate(TBD, ["cv"], benchmark_options=tbd_options, progress=False, batch_size=7)
    scenes = eb.load(TBD, "test", **tbd_options)
    pred = eb.make_predictor("cv").predict(scenes.observation(), 20)
    row = frame.iloc[0]
    assert row["minADE@20"] == pytest.approx(M.min_ade(pred.trajectories, scenes.future, pred.scores, 20).mean())
    assert row["minFDE@1"] == pytest.approx(M.min_fde(pred.trajectories, scenes.future, pred.scores, 1).mean())
    assert row["JADE@5"] == pytest.approx(M.jade(pred.trajectories, scenes.future, scenes.seq_start_end, pred.scores, 5).mean())
    assert row["history_error"] == pytest.approx(M.history_error(scenes.history, scenes.past).mean())
    assert row["num_agents"] == scenes.num_agents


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


def test_bad_predictions_are_stopped_with_name_and_scene(tbd_options, tmp_path, temporary_predictor):
    class NaNs(eb.Predictor):
        def predict(self, obs, k):
            out = np.zeros((obs.num_agents, k, 12, 2))
            out[obs.seq_start_end[-1, 0]] = np.nan
            return eb.Prediction(out)

    class WrongShape(eb.Predictor):
        def predict(self, obs, k):
            return eb.Prediction(np.zeros((obs.num_agents, k, 8, 2)))

    temporary_predictor("nans", NaNs)
    temporary_predictor("wrong-shape", WrongShape)
    with pytest.raises(EvaluationError) as info:
        eb.evaluate(TBD, ["nans", "wrong-shape", "cv"], benchmark_options=tbd_options, batch_size=10,
                    results_dir=tmp_path / "r", progress=False)
    text = str(info.value)
    assert "'nans' returned NaN/inf trajectories" in text and "of scene 9" in text
    assert "'wrong-shape' returned trajectories of shape" in text
    assert len(list((tmp_path / "r").rglob("*.json"))) == 1  # cv finished and was saved


def test_process_executor_gives_the_same_numbers(tbd_options):
    seq = eb.evaluate(TBD, ["cv", "kalman"], benchmark_options=tbd_options, progress=False)
    par = eb.evaluate(TBD, ["cv", "kalman"], benchmark_options=tbd_options, executor="process", progress=False)
    assert par["minADE@20"].tolist() == seq["minADE@20"].tolist()


def test_job_key_changes_with_inputs_that_change_numbers():
    base = Job("cv", TBD)
    assert Job("cv", TBD, batch_size=3).key == base.key
    assert Job("cv", TBD, seed=1).key != base.key
    assert Job("cv", TBD, predictor_config={"window": 3}).key != base.key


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
