"""The schedule study's table script (experiments/schedule_study.py) on hand-made records:
the per-job load window, the targets against the long reference and the committed arm, and
val-split records kept out of the test statistics."""

from __future__ import annotations

import pandas as pd
import pytest

from tests import experiment_scripts


@pytest.fixture(scope="module")
def study():
    return experiment_scripts.load("schedule_study")


def record(budget, seed, test, steps, seconds, val_curve=(1.0,), split="test", created="2026-12-24T12:10:00Z"):
    return {"predictor": "vrnn", "benchmark": "EgoSim-ETH-Hotel-v1", "budget": budget, "seed": seed, "split": split,
            "metrics": {"minADE@20": test}, "elapsed_s": 600.0, "created": created,
            "training": {"steps": steps, "seconds": seconds, "epochs_run": len(val_curve), "best_epoch": 1,
                         "val_curve": list(val_curve)}}


def test_a_jobs_load_is_the_mean_of_the_samples_inside_its_window(study):
    samples = pd.DataFrame({"utc": pd.to_datetime(["2026-12-24T11:59:00Z", "2026-12-24T12:01:00Z",
                                                   "2026-12-24T12:09:00Z", "2026-12-24T12:11:00Z"], utc=True),
                            "load1": [9.0, 2.0, 4.0, 9.0]})
    # elapsed 600 s ending 12:10: the window is 12:00-12:10, so the samples at 12:01 and 12:09
    assert study.window_load(samples, record("study-cosine", 0, 1.0, 750, 100)) == pytest.approx(3.0)
    assert study.window_load(samples, record("study-cosine", 0, 1.0, 750, 100, created="2026-12-24T14:00:00Z")) is None


def test_the_pilot_drivers_load_belongs_to_its_own_run_only(study):
    """The pilot's start-end load pair names a job, not a run: a later run of the same job (the
    long reference's TUTR seed 0, rerun under the v2 code) showed the pilot's load 8.2-6.6."""
    samples = pd.DataFrame({"utc": pd.to_datetime(["2026-12-25T04:55:00Z"], utc=True), "load1": [3.0]})
    pilot = {("vrnn", "EgoSim-ETH-Hotel-v1", "study-long", 0): (8.25, 6.6, "2026-12-24T16:50:29Z")}
    theirs = record("study-long", 0, 1.0, 3000, 250, created="2026-12-24T16:50:30Z")
    later = record("study-long", 0, 1.0, 3000, 250, created="2026-12-25T04:57:02Z")
    assert study.job_load(theirs, pilot, samples) == "8.2-6.6"
    assert study.job_load(later, pilot, samples) == "3.0"  # its own window's samples


def test_the_targets_compare_with_the_long_reference_and_the_committed_arm(study):
    base = [record(study.BASELINE, s, t, 1500, 400, (2.0,)) for s, t in ((0, 1.0), (1, 1.2), (2, 1.4))]
    cosine = [record("study-cosine", s, t, 750, 100, (2.2,)) for s, t in ((0, 1.05), (1, 1.1), (2, 1.15))]
    long = [record("study-long", s, 1.0, 3000, 400) for s in (0, 1, 2)]
    val = [record("study-cosine", s, 9.0, 750, 100, split="val") for s in (0, 1, 2)]  # a whole-val-split score
    (row,) = study.targets_table(base + cosine + long + val).to_dict("records")
    assert row["budget"] == "study-cosine" and row["n (base, ref)"] == "3 (3, 3)"
    assert row["test minADE@20"] == "1.100 ± 0.050"  # the val-split records' 9.0 are not test numbers
    assert row["vs ref"] == "+10.0%"
    assert row["std / base std"] == "0.25"  # 0.05 / 0.2
    assert row["val vs base"] == "+10.0%"  # 2.2 against 2.0
    assert row["full-val minADE@20"] == "9.000 ± 0.000"
    assert (row["steps / base"], row["train s / base"]) == ("0.50", "0.25")


def test_a_rescored_record_keeps_the_time_and_window_of_its_training_run(study):
    """A re-keyed job reloads its cached checkpoint and only predicts: its job seconds and
    load window are those of the superseded record of the same training run."""
    trained = record("study-cosine", 0, 1.0, 750, 100, (1.3, 1.2), created="2026-12-24T12:10:00Z")
    rescored = {**trained, "elapsed_s": 30.0, "created": "2026-12-24T19:50:00Z"}
    other_run = {**trained, "training": {**trained["training"], "seconds": 99}}  # another run: not matched
    (kept,) = study.with_training_time([rescored], [other_run, trained])
    assert (kept["elapsed_s"], kept["created"], kept["rescored"]) == (600.0, "2026-12-24T12:10:00Z", True)
    (alone,) = study.with_training_time([rescored], [other_run])
    assert alone["elapsed_s"] == 30.0 and "rescored" not in alone


def test_the_validation_window_is_the_smallest_that_keeps_every_run_near_its_best(study):
    """10 epochs: 0.2 validates 9-10, 0.3 8-10, 0.5 6-10. Kills a window counted from the
    start, an off-by-one start, or a tolerance taken on the wrong side."""
    assert [study.window_start(10, f) for f in (0.2, 0.3, 0.5)] == [9, 8, 6]
    late = [5, 4, 3, 2, 2, 2, 2, 2, 2, 1.0]
    assert study.window_choice([late]) == 0.2
    eighth = [5, 4, 3, 2, 2, 2, 2, 1.0, 1.2, 1.2]  # best at 8: 0.2 misses it by 20%
    assert study.window_choice([late, eighth]) == 0.3
    near = [5, 4, 3, 2, 2, 2, 1.0, 1.009, 1.2, 1.2]  # best at 7, 8 within 1%
    assert study.window_choice([near]) == 0.3
    early = [1.0, 2, 2, 2, 2, 2, 2, 2, 2, 2]
    assert study.window_choice([late, early]) is None


def _arm(study, predictor, budget, hotel, crowd, curve=(2.0, 1.0)):
    out = []
    for bench, values in (("EgoSim-ETH-Hotel-v1", hotel), ("EgoSim-Crowd-v1", crowd)):
        for seed, value in enumerate(values):
            test = record(budget, seed, 9.0, 750, 100, curve)
            val = record(budget, seed, value, 750, 100, curve, split="val")
            for r in (test, val):
                r.update(predictor=predictor, benchmark=bench)
            out += [test, val]
    return out


def test_cpu_v2_is_chosen_by_the_rule_written_before_the_val_scores(study):
    """1x within 3% of 2x on both benchmarks -> 1x; 4% worse on one -> 2x; EMA only where it is
    below the raw weights on both; a family missing a seed's val record waits. Test numbers
    (9.0 here) never enter."""
    found = (_arm(study, "tutr", "study-cosine", (1.02, 1.02, 1.02), (2.0, 2.0, 2.0))
             + _arm(study, "tutr", "study-cosine-2x", (1.0, 1.0, 1.0), (1.98, 1.98, 1.98))
             + _arm(study, "tutr", "study-cosine-ema", (1.01, 1.01, 1.01), (1.99, 1.99, 1.99))
             + _arm(study, "sgnet", "study-cosine", (1.04, 1.04, 1.04), (2.0, 2.0, 2.0), curve=(1.0, 2.0))
             + _arm(study, "sgnet", "study-cosine-2x", (1.0, 1.0, 1.0), (2.0, 2.0, 2.0), curve=(2.0, 1.0))
             + _arm(study, "sgnet", "study-cosine-ema", (1.05, 1.05, 1.05), (1.9, 1.9, 1.9))
             + _arm(study, "vrnn", "study-cosine", (1.0, 1.0, 1.0), (2.0, 2.0, 2.0))
             + _arm(study, "vrnn", "study-cosine-2x", (1.0, 1.0), (2.0, 2.0, 2.0))
             + _arm(study, "moflow", "study-cosine", (1.0, 1.0, 1.0), (2.0, 2.0, 2.0))
             + _arm(study, "moflow", "study-cosine-2x", (1.0, 1.0, 1.0), (2.0, 2.0, 2.0))
             + _arm(study, "moflow", "study-cosine-ema", (0.9, 0.9, 0.9), (1.9, 1.9)))
    rows = {r["predictor"]: r for r in study.choice_table(found).to_dict("records")}
    assert (rows["tutr"]["length"], rows["tutr"]["EMA"], rows["tutr"]["val_last_frac"]) == ("1x", "yes", "0.2")
    assert rows["tutr"]["1x Hotel"] == "1.020" and rows["tutr"]["2x Crowd"] == "1.980"
    assert (rows["sgnet"]["length"], rows["sgnet"]["EMA"]) == ("2x", "no")
    assert rows["sgnet"]["val_last_frac"] == "0.2"  # the 2x arm's curves, not the 1x arm's (best at epoch 1)
    assert "Hotel +4.0%" in rows["sgnet"]["why"]
    assert rows["vrnn"]["length"] == "waiting" and "2x Hotel" in rows["vrnn"]["why"]
    assert (rows["moflow"]["length"], rows["moflow"]["EMA"]) == ("1x", "waiting")  # EMA lacks Crowd seed 2


def test_the_before_after_table_gives_accuracy_spread_long_reference_and_side_by_side_time(study):
    """The issue's closing table: kills a change computed the wrong way round, a std ratio of
    the wrong arms, a long-reference comparison over seeds the reference lacks, and a seed-0
    check that passes on a different number."""
    samples = pd.DataFrame({"utc": pd.to_datetime(["2026-12-24T12:05:00Z"], utc=True), "load1": [2.0]})
    found = ([record(study.BASELINE, s, t, 1500, 400) for s, t in ((0, 1.0), (1, 1.2), (2, 1.4))]
             + [record("study-cosine-2x", s, t, 1500, 300) for s, t in ((0, 0.9), (1, 1.0), (2, 1.1))]
             + [record("study-long", 0, 0.8, 3000, 600)])
    timed = [record("cpu-converged", 0, 1.0, 1500, 400), record("cpu-v2", 0, 0.9, 1500, 180)]
    (row,) = study.before_after_table(found, timed, samples).to_dict("records")
    assert (row["family"], row["Hotel before"], row["Hotel cpu-v2"]) == ("vrnn", "1.200 ± 0.200", "1.000 ± 0.100")
    assert row["Hotel change"] == "-16.7%" and row["Hotel std ratio"] == "0.50"
    assert row["Hotel vs long ref"] == "+12.5% (1)"  # seed 0 only: 0.9 / 0.8
    assert row["Crowd before"] == "-" and row["Crowd vs long ref"] == "-"
    assert row["train s before (load)"] == "400 (2.0)" and row["wall ratio"] == "0.45"
    assert row["v2 seed 0 = 2x seed 0"] == "yes"
    timed[1] = record("cpu-v2", 0, 0.95, 1500, 180)
    (row,) = study.before_after_table(found, timed, samples).to_dict("records")
    assert row["v2 seed 0 = 2x seed 0"] == "no (0.950 vs 0.900)"
