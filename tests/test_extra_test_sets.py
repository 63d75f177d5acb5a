"""Train once, test many: a sweep level's jobs fit on the base's train/val and say so."""

from __future__ import annotations

import pytest

import egotraj_bench as eb
from egotraj_bench.checker import synthetic_scenes
from egotraj_bench.egosim.sweeps import SweepBenchmark
from egotraj_bench.jobs import PlanError
from egotraj_bench.records import read_record
from egotraj_bench.registry import benchmark_registry, predictor_registry

BASE, LEVEL = "Mini-v0", "Mini-v0.occlusion.x2-v0"


@pytest.fixture
def mini_sweep():
    splits = {split: synthetic_scenes(6, seed=i) for i, split in enumerate(("train", "val", "test"))}
    harder = synthetic_scenes(6, seed=7)
    for split, scenes in splits.items():
        scenes.provenance["sha256"] = {f"{split}.npz": f"{split}-sha"}
    harder.provenance["sha256"] = {"test.npz": "level-sha"}

    def base():
        return eb.Benchmark(id=BASE, description="a base", source="test", loader=lambda split: splits[split])

    def level():
        return SweepBenchmark(id=LEVEL, description="its level", source="test", loader=lambda split: harder,
                              base=eb.get(BASE))

    eb.register_benchmark(BASE, base)
    eb.register_benchmark(LEVEL, level)
    yield
    benchmark_registry.unregister(BASE)
    benchmark_registry.unregister(LEVEL)


@pytest.fixture
def learner():
    seen = []

    class Learner(eb.Predictor):
        learned = True
        budgets = {"cpu": {}}  # noqa: RUF012

        def fit(self, train, val=None, *, seed=0, budget="cpu", **options):
            # what a torch predictor's checkpoint key is made of: the training split's benchmark and sha256
            seen.append((train.provenance["benchmark"], dict(train.provenance["sha256"]), val.provenance["benchmark"]))

        def predict(self, obs, k):
            return eb.make_predictor("cv").predict(obs, k)

    predictor_registry.register("sweep-learner", Learner, replace=True)
    yield seen
    predictor_registry.unregister("sweep-learner")


def test_a_level_fits_on_the_bases_splits_and_names_the_base_training_job(mini_sweep, learner, tmp_path):
    results = tmp_path / "r"
    eb.evaluate([BASE, LEVEL], ["sweep-learner"], results_dir=results, progress=False)
    records = {r["benchmark"]: r for r in map(read_record, results.rglob("*.json"))}
    assert learner == [(BASE, {"train.npz": "train-sha"}, BASE)] * 2  # the same checkpoint key both times
    level, base = records[LEVEL], records[BASE]
    assert level["fit_from"]["benchmark"] == BASE
    assert level["fit_from"]["job_key"] == base["job_key"]
    assert level["job"]["data_sha256"]["train"] == base["job"]["data_sha256"]["train"] == {"train.npz": "train-sha"}
    assert level["job"]["data_sha256"]["test"] == {"test.npz": "level-sha"}
    assert "fit_from" not in base


def test_the_training_limit_counts_fits_not_extra_test_sets(mini_sweep, learner, tmp_path):
    frame = eb.evaluate([BASE, LEVEL], ["sweep-learner"], results_dir=tmp_path / "r", progress=False,
                        max_training_jobs=1)  # two learned jobs, one fit
    assert len(frame) == 2 and len(learner) == 2
    with pytest.raises(PlanError, match=r"2 training job\(s\) of 4 to run \(2 more score extra test sets"):
        eb.evaluate([BASE, LEVEL], ["sweep-learner"], seeds=[0, 1], results_dir=tmp_path / "s", progress=False,
                    max_training_jobs=1)
