"""The shared trainer: schedule, EMA, resumable checkpoints, the cache and `train()`."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from egotraj_bench.predictors import training
from egotraj_bench.predictors.moflow import MoFlow

from egotraj_bench import benchmarks, settings
from egotraj_bench.registry import benchmark_registry, make_predictor, predictor_registry
from tests.predictors.test_flow import TINY, synthetic

RUN = {"epochs": 3, "max_steps_per_epoch": 2, "batch_size": 8, "val_max_scenes": 4}


@pytest.fixture(scope="module")
def data():
    return synthetic(24, 0, max_agents=4), synthetic(6, 1, max_agents=4)


def weights(predictor) -> dict[str, np.ndarray]:
    return {k: v.detach().numpy().copy() for k, v in predictor.model.state_dict().items()}


def test_warmup_cosine_matches_the_official_schedule():
    schedule = training.WarmupCosine(1e-4, total_steps=1000, warmup_frac=0.05, start_factor=0.01, min_lr=1e-6)
    assert schedule.warmup == 50
    assert schedule(0) == pytest.approx(1e-6)  # max(0.01, 0 / warmup) * lr
    assert schedule(25) == pytest.approx(0.5e-4)
    assert schedule(50) == pytest.approx(1e-4)
    assert schedule(525) == pytest.approx(1e-6 + (1e-4 - 1e-6) * 0.5)
    assert schedule(1000) == pytest.approx(1e-6)
    values = [schedule(s) for s in range(50, 1001)]
    assert all(a >= b for a, b in zip(values, values[1:], strict=False))


def test_ema_tracks_the_weights():
    model = torch.nn.Linear(2, 1)
    ema = training.EMA(model, decay=0.9)
    start = model.weight.detach().clone()
    with torch.no_grad():
        model.weight.add_(1.0)
    ema.update(model)
    assert torch.allclose(ema.state_dict()["weight"], start + 0.1)


def test_unknown_training_setting_is_refused():
    with pytest.raises(ValueError, match="unknown training settings"):
        training.TrainConfig.from_budget({"epochs": 1, "model": {}}, {"epoch": 2})


def test_killed_run_resumes_from_its_last_epoch_and_matches_an_uninterrupted_one(data, tmp_path):
    train, val = data
    full = MoFlow(**TINY).fit(train, val, seed=1, checkpoint_dir=tmp_path / "full", progress=False, **RUN)

    def kill_after_two(epoch, row):
        if epoch == 2:
            raise KeyboardInterrupt

    killed = MoFlow(**TINY)
    with pytest.raises(KeyboardInterrupt):
        killed.fit(train, val, seed=1, checkpoint_dir=tmp_path / "run", progress=False, on_epoch_end=kill_after_two, **RUN)
    last = torch.load(tmp_path / "run" / training.LAST, weights_only=True)
    assert last["epoch"] == 2
    assert not json.loads((tmp_path / "run" / training.META).read_text())["complete"]
    seen = []
    resumed = MoFlow(**TINY).fit(train, val, seed=1, checkpoint_dir=tmp_path / "run", progress=False,
                                 on_epoch_end=lambda epoch, row: seen.append(epoch), **RUN)
    assert seen == [3]  # only the missing epoch ran
    assert [row["epoch"] for row in resumed.training_log] == [1, 2, 3]
    for key, value in weights(full).items():
        assert np.allclose(value, weights(resumed)[key], atol=1e-6), key
    assert [r["loss"] for r in resumed.training_log] == pytest.approx([r["loss"] for r in full.training_log], rel=1e-5)
    assert (tmp_path / "run" / "log.csv").read_text().startswith("epoch,")
    assert len(json.loads((tmp_path / "run" / "log.json").read_text())) == 3


def test_same_folder_with_other_settings_is_refused(data, tmp_path):
    train, _ = data
    MoFlow(**TINY).fit(train, None, checkpoint_dir=tmp_path, progress=False, **{**RUN, "epochs": 1})
    with pytest.raises(ValueError, match="different settings"):
        MoFlow(**TINY).fit(train, None, checkpoint_dir=tmp_path, progress=False, **{**RUN, "epochs": 2})


def test_finished_runs_are_cached_by_benchmark_config_budget_and_seed(data):
    _, val = data
    train = synthetic(24, 0, max_agents=4)
    train.provenance["benchmark"] = "Synthetic-Flow-v0"  # type: ignore[index]
    first = MoFlow(**TINY).fit(train, val, seed=4, progress=False, **RUN)
    folder = first.checkpoint_dir
    assert folder is not None and settings.cache_root() / "checkpoints" in folder.parents
    assert "Synthetic-Flow-v0" in str(folder) and "seed4" in str(folder)
    calls = []
    again = MoFlow(**TINY).fit(train, val, seed=4, progress=False, on_epoch_end=lambda *a: calls.append(a), **RUN)
    assert calls == [] and again.checkpoint_dir == folder
    obs = val.observation()
    first.seed(0)
    again.seed(0)
    assert np.array_equal(first.predict(obs, 20).trajectories, again.predict(obs, 20).trajectories)
    other = MoFlow(**TINY).fit(train, val, seed=5, progress=False, **RUN)
    assert other.checkpoint_dir != folder
    # the record names its checkpoint by its path under the cache's checkpoints/ (RUNS.md shows it)
    named = folder.relative_to(settings.cache_root() / "checkpoints").as_posix()
    assert first.training_summary["checkpoint"] == again.training_summary["checkpoint"] == named
    assert other.training_summary["checkpoint"] != named
    # inference-only settings (the sampler) reuse the same checkpoint, and keep their value
    sampler = MoFlow(**TINY, solver="lin_poly", sampling_steps=20)
    sampler.fit(train, val, seed=4, progress=False, on_epoch_end=lambda *a: calls.append(a), **RUN)
    assert calls == [] and sampler.checkpoint_dir == folder
    assert sampler.resolved["solver"] == "lin_poly" and sampler.grid() == pytest.approx(
        [i / 1000 for i in range(10)] + [0.01 + 0.99 * (i / 10) ** 5 for i in range(11)])


def test_train_entry_point_with_a_registered_benchmark_and_name(data, tmp_path):
    train, val = data

    def factory() -> benchmarks.Benchmark:
        return benchmarks.Benchmark(id="Synthetic-Train-v0", description="synthetic", source="test",
                                    loader=lambda split: train if split == "train" else val)

    benchmarks.register_benchmark("Synthetic-Train-v0", factory, replace=True)
    predictor_registry.register("moflow-tiny-test", MoFlow, replace=True, kwargs=dict(TINY))
    try:
        predictor, log = training.train("moflow-tiny-test", "Synthetic-Train-v0", budget="cpu", seed=0,
                                        out_dir=tmp_path / "ckpt", progress=False)
    finally:
        benchmark_registry.unregister("Synthetic-Train-v0")
        predictor_registry.unregister("moflow-tiny-test")
    assert isinstance(predictor, MoFlow) and predictor.budget == "cpu"
    cpu = MoFlow.budgets["cpu"]
    assert len(log) == cpu["epochs"] and all(math.isfinite(row["loss"]) for row in log)
    assert all(row["steps"] <= cpu["max_steps_per_epoch"] for row in log)
    assert (tmp_path / "ckpt" / training.BEST).is_file()
    with pytest.raises(ValueError, match="learns nothing"):
        training.train("cv", "Synthetic-Train-v0")


def test_a_second_process_on_the_same_checkpoint_waits_and_loads_instead_of_training_again(data, tmp_path):
    """Two workers needing one fit (a sweep level and its base) must not train it twice into one
    folder: the second waits on the folder's lock, then loads the finished run."""
    import threading
    import time

    train, val = data
    folder = tmp_path / "shared"
    epochs_trained: list[int] = []
    second: dict[str, MoFlow] = {}

    def fit_second() -> None:
        second["model"] = MoFlow(**TINY).fit(train, val, seed=2, checkpoint_dir=folder, progress=False,
                                             on_epoch_end=lambda epoch, row: epochs_trained.append(epoch), **RUN)

    with training.training_lock(folder):  # the first worker, still training
        waiting = threading.Thread(target=fit_second)
        waiting.start()
        time.sleep(0.5)
        assert waiting.is_alive() and not (folder / training.META).exists()  # it waits, touching nothing
        first = MoFlow(**TINY).fit(train, val, seed=2, checkpoint_dir=tmp_path / "first", progress=False, **RUN)
        for name in (training.BEST, training.LAST, training.META, "log.json", "log.csv"):
            (folder / name).write_bytes((tmp_path / "first" / name).read_bytes())  # its finished run lands
        meta = json.loads((folder / training.META).read_text())
        assert meta["complete"]
    waiting.join(timeout=60)
    assert not waiting.is_alive()
    assert epochs_trained == []  # loaded, not trained
    for key, value in weights(first).items():
        assert np.array_equal(value, weights(second["model"])[key]), key


def test_a_kill_between_last_and_best_is_repaired_on_resume(data, tmp_path):
    train, val = data
    folder = tmp_path / "run"

    def kill_after_one(epoch, row):
        if epoch == 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        MoFlow(**TINY).fit(train, val, seed=2, checkpoint_dir=folder, progress=False, on_epoch_end=kill_after_one, **RUN)
    (folder / training.BEST).unlink()  # as if killed right after writing last.pt
    resumed = MoFlow(**TINY).fit(train, val, seed=2, checkpoint_dir=folder, progress=False, **RUN)
    best_epoch = json.loads((folder / training.META).read_text())["best_epoch"]
    assert torch.load(folder / training.BEST, weights_only=True)["epoch"] == best_epoch
    assert [row["epoch"] for row in resumed.training_log] == [1, 2, 3]


MODEL_FILE = ("from egotraj_bench.predictors.moflow import MoFlow\n\n\n"
              "class EditedFlow(MoFlow):\n    name = 'edited-flow'\n")


def test_edited_model_code_never_loads_the_checkpoint_the_old_code_trained(data, tmp_path, monkeypatch):
    """The checkpoint cache used to be keyed by settings, data and seed only: a user who fixed
    a bug in their model's file got a new record key (the job key has the code fingerprint)
    whose weights were loaded from the old code's checkpoint. Now the code is in the key."""
    import importlib
    import sys

    _, val = data
    train = synthetic(24, 0, max_agents=4)
    train.provenance["benchmark"] = "Synthetic-Edit-v0"  # type: ignore[index]
    (tmp_path / "edited_flow.py").write_text(MODEL_FILE)
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        module = importlib.import_module("edited_flow")
        first = module.EditedFlow(**TINY).fit(train, val, seed=0, progress=False, **RUN)
        epochs: list = []
        same = module.EditedFlow(**TINY).fit(train, val, seed=0, progress=False,
                                             on_epoch_end=lambda *a: epochs.append(a), **RUN)
        assert epochs == [] and same.checkpoint_dir == first.checkpoint_dir  # unchanged code: cached
        (tmp_path / "edited_flow.py").write_text(MODEL_FILE + "    # fixed: a comment is an edit too\n")
        module = importlib.reload(module)
        edited = module.EditedFlow(**TINY).fit(train, val, seed=0, progress=False,
                                               on_epoch_end=lambda *a: epochs.append(a), **RUN)
    finally:
        sys.modules.pop("edited_flow", None)
    assert len(epochs) == RUN["epochs"]  # trained afresh
    assert edited.checkpoint_dir != first.checkpoint_dir
    assert json.loads((edited.checkpoint_dir / training.META).read_text())["payload"]["code"] != \
        json.loads((first.checkpoint_dir / training.META).read_text())["payload"]["code"]


def test_code_that_cannot_be_fingerprinted_trains_without_the_cache(data, monkeypatch):
    """Its checkpoints could not be told from those of other code, so none is cached or reused."""
    from egotraj_bench.jobs import PlanError

    def unnamed(predictor):
        raise PlanError("class Ghost is defined in module 'nowhere', which has no file and no source")

    monkeypatch.setattr("egotraj_bench.jobs.code_fingerprint", unnamed)
    _, val = data
    train = synthetic(24, 0, max_agents=4)
    train.provenance["benchmark"] = "Synthetic-Unnamed-v0"  # type: ignore[index]
    model = MoFlow(**TINY).fit(train, val, seed=0, progress=False, **RUN)
    assert model.checkpoint_dir is None and "checkpoint" not in model.training_summary
    assert not (settings.cache_root() / "checkpoints" / "moflow" / "Synthetic-Unnamed-v0").exists()


def test_cache_key_changes_with_the_training_data():
    """A benchmark whose files changed (same id) must not reuse a checkpoint of the old data."""
    from egotraj_bench.predictors import training
    from egotraj_bench.predictors.moflow import MoFlow

    model = MoFlow()
    config = training.TrainConfig.from_budget(model.budget_settings("test"))
    old = training.key_payload(model, "test", config, "B-v0", 0, data={"train.npz": "aaa"})
    new = training.key_payload(model, "test", config, "B-v0", 0, data={"train.npz": "bbb"})
    assert training.cache_key(old) != training.cache_key(new)
    # recomputed from scratch (not a copy of the same dict), the key is the same
    again = training.key_payload(MoFlow(), "test", training.TrainConfig.from_budget(model.budget_settings("test")),
                                 "B-v0", 0, data={"train.npz": "aaa"})
    assert again is not old and training.cache_key(again) == training.cache_key(old)
    other_seed = training.key_payload(model, "test", config, "B-v0", 1, data={"train.npz": "aaa"})
    assert training.cache_key(other_seed) != training.cache_key(old)


# ------------------------------------------------------------ safe, checked checkpoints
def test_checkpoints_load_with_weights_only_and_keep_numpy_values_exact(tmp_path):
    import random

    state = {"modes": np.arange(6, dtype=np.uint16).reshape(2, 3), "scale": np.float32(2.5), "t": torch.ones(2),
             "python": random.getstate(), "numpy": np.random.default_rng(3).bit_generator.state,
             "nested": [{"grid": np.zeros((0, 4), np.float64)}, (1, "two", None)]}
    path = tmp_path / "c.pt"
    training.atomic_torch_save(state, path)
    raw = torch.load(path, weights_only=True)  # plain tensors and values only
    assert isinstance(raw["modes"]["__ndarray__"], torch.Tensor)
    back = training.load_checkpoint(path)
    assert back["modes"].dtype == np.uint16 and np.array_equal(back["modes"], state["modes"])
    assert type(back["scale"]) is np.float32 and back["scale"] == np.float32(2.5)
    assert back["python"] == state["python"] and back["numpy"] == state["numpy"]
    assert back["nested"][0]["grid"].shape == (0, 4) and back["nested"][1] == (1, "two", None)
    with pytest.raises(TypeError, match=r"cannot checkpoint checkpoint\['bad'\]: set"):
        training.atomic_torch_save({"bad": {1}}, tmp_path / "bad.pt")


def _plant_torch(path, marker):
    from tests.predictors.test_base import Plant

    torch.save({"epoch": 1, "state": Plant(marker)}, path)


def _plant_pickle(path, marker):
    import pickle

    from tests.predictors.test_base import Plant

    path.write_bytes(pickle.dumps(Plant(marker)))


@pytest.mark.parametrize("damage, words", [
    (lambda p, m: p.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 2]), "not a readable training checkpoint"),
    (lambda p, m: p.write_bytes(b""), "not a readable training checkpoint"),
    (lambda p, m: p.write_text("hello"), "not a readable training checkpoint"),
    (lambda p, m: torch.save([1, 2], p), "not a training checkpoint (holds a list, not a dict)"),
    (_plant_torch, "not a readable training checkpoint"),
    (_plant_pickle, "not a readable training checkpoint"),
], ids=["truncated", "empty", "text", "foreign", "torch-pickle", "plain-pickle"])
def test_damaged_or_foreign_checkpoints_raise_one_checkpoint_error(tmp_path, damage, words):
    from egotraj_bench.errors import CheckpointError

    path = tmp_path / "best.pt"
    training.atomic_torch_save({"epoch": 3, "state": {"w": torch.ones(3)}}, path)
    marker = tmp_path / "marker"
    damage(path, marker)
    with pytest.raises(CheckpointError) as info:
        training.load_checkpoint(path)
    assert type(info.value) is CheckpointError
    assert str(info.value).startswith(f"{path}: {words}"), str(info.value)
    assert not marker.exists()


def _corrupt_warnings(record, name):
    return [w for w in record if issubclass(w.category, UserWarning) and name in str(w.message)]


def test_a_corrupt_cached_best_checkpoint_is_retrained_never_used(data, tmp_path):
    train, val = data
    folder = tmp_path / "run"
    first = MoFlow(**TINY).fit(train, val, seed=3, checkpoint_dir=folder, progress=False, **RUN)
    best = folder / training.BEST
    best.write_bytes(best.read_bytes()[:100])  # truncated
    seen = []
    with pytest.warns(UserWarning) as record:
        again = MoFlow(**TINY).fit(train, val, seed=3, checkpoint_dir=folder, progress=False,
                                   on_epoch_end=lambda epoch, row: seen.append(epoch), **RUN)
    named = _corrupt_warnings(record, str(best))
    assert len(named) == 1 and "corrupt cached checkpoint" in str(named[0].message)
    assert seen == [1, 2, 3]  # trained again from the start
    for key, value in weights(first).items():
        assert np.allclose(value, weights(again)[key], atol=1e-6), key
    assert training.load_checkpoint(best)["epoch"] >= 1  # rewritten, readable


def test_a_corrupt_last_checkpoint_resumes_from_nothing(data, tmp_path):
    train, val = data
    full = MoFlow(**TINY).fit(train, val, seed=1, checkpoint_dir=tmp_path / "full", progress=False, **RUN)

    def kill_after_two(epoch, row):
        if epoch == 2:
            raise KeyboardInterrupt

    folder = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        MoFlow(**TINY).fit(train, val, seed=1, checkpoint_dir=folder, progress=False, on_epoch_end=kill_after_two,
                           **RUN)
    last = folder / training.LAST
    last.write_bytes(b"PK\x03\x04 garbage")
    seen = []
    with pytest.warns(UserWarning) as record:
        resumed = MoFlow(**TINY).fit(train, val, seed=1, checkpoint_dir=folder, progress=False,
                                     on_epoch_end=lambda epoch, row: seen.append(epoch), **RUN)
    assert len(_corrupt_warnings(record, str(last))) == 1
    assert seen == [1, 2, 3]
    for key, value in weights(full).items():
        assert np.allclose(value, weights(resumed)[key], atol=1e-6), key


def test_the_best_epoch_is_chosen_on_val_alone(data, monkeypatch):
    """Kills: checkpoints selected on the training split (or on the last epoch): `validate`
    sees only the val split, and the weights left are those of the epoch with the lowest
    scripted val metric (epoch 2 of 3), not the last."""
    train, val = data
    model = MoFlow(**TINY)
    seen, snapshots = [], []
    scripted = iter([3.0, 1.0, 2.0])

    def validate(scenes, seed=0, batch_size=64):
        seen.append(scenes.num_agents)
        snapshots.append(weights(model))
        return {"minADE@20": next(scripted)}

    monkeypatch.setattr(model, "validate", validate)
    model.fit(train, val, seed=0, progress=False, use_cache=False, epochs=3, max_steps_per_epoch=2, batch_size=8,
              val_max_scenes=None)
    assert seen == [val.num_agents] * 3 and val.num_agents != train.num_agents
    assert [row["best"] for row in model.training_log] == [True, True, False]
    final = weights(model)
    assert all(np.array_equal(final[k], snapshots[1][k]) for k in final)
    assert not all(np.array_equal(final[k], snapshots[2][k]) for k in final)


# ------------------------------------------------------------------ early stopping
def _log(metrics):
    return [{"epoch": i + 1, "val_minADE@20": m, "steps": 2, "train_rows": 10, "train_time_s": 1.0,
             "val_time_s": 0.5, "best": m == min(metrics[:i + 1]) and m not in metrics[:i]}
            for i, m in enumerate(metrics)]


def test_plateau_replay_counts_epochs_without_a_relative_improvement():
    """Hand-replayed: 0.899 is no 0.5% gain on 0.9, so it counts as bad; after two bad
    epochs the LR halves (counter restarts), after three the run stops."""
    config = training.TrainConfig(epochs=30, patience=3, plateau_patience=2, min_improvement=0.005)
    state = training.Plateau.replay(_log([1.0, 0.9, 0.899, 0.95, 0.91]), config)
    assert (state.reference, state.bad_epochs, state.lr_scale) == (0.9, 3, 0.5)
    assert state.should_stop(config)
    state = training.Plateau.replay(_log([1.0, 0.9, 0.899, 0.95, 0.80]), config)
    assert (state.reference, state.bad_epochs, state.lr_scale) == (0.8, 0, 0.5)  # the LR stays reduced
    assert not state.should_stop(config)
    assert not training.Plateau.replay(_log([1.0] * 10), training.TrainConfig(epochs=30)).should_stop(
        training.TrainConfig(epochs=30))  # no patience: never stops early


def test_summary_of_a_log():
    config = training.TrainConfig(epochs=30, patience=3, plateau_patience=2, min_improvement=0.005)
    summary = training.summarize(_log([1.0, 0.9, 0.899, 0.95, 0.91]), config, precision="bf16")
    assert summary == {"epochs_run": 5, "epoch_cap": 30, "best_epoch": 3, "steps": 10, "train_rows": 50,
                       "seconds": 7.5, "precision": "bf16", "stopped_early": True,
                       "select_metric": "minADE@20", "val_curve": [1.0, 0.9, 0.899, 0.95, 0.91]}
    capped = training.summarize(_log([1.0, 0.9, 0.8]), training.TrainConfig(epochs=3, patience=3))
    assert not capped["stopped_early"] and capped["best_epoch"] == 3


def test_training_stops_by_patience_halves_the_lr_and_resumes_to_the_same_end(data, monkeypatch, tmp_path):
    """Scripted val metrics: improvement at epochs 1-2, then none. With patience 3 and
    plateau 2 the run stops after epoch 5 of a cap of 9; the LR of epoch 5 is half that of
    a run without a plateau; a run killed after epoch 4 resumes to the same log."""
    train, val = data
    settings = {"epochs": 9, "max_steps_per_epoch": 2, "batch_size": 8, "val_max_scenes": None, "lr": 1e-3,
                "min_lr": 1e-3, "warmup_frac": 0.0, "warmup_start_factor": 1.0, "patience": 3,
                "plateau_patience": 2, "min_improvement": 0.01}

    def scripted(model, stop_at=None):
        values = iter([3.0, 2.0, 2.5, 1.995, 2.2, 2.1, 2.0, 1.9, 1.8])

        def validate(scenes, seed=0, batch_size=64):
            return {"minADE@20": next(values)}

        monkeypatch.setattr(model, "validate", validate)
        return model

    full = scripted(MoFlow(**TINY)).fit(train, val, seed=0, progress=False, checkpoint_dir=tmp_path / "a",
                                        **settings)
    log = full.training_log
    assert [row["epoch"] for row in log] == [1, 2, 3, 4, 5]
    assert [row["lr"] for row in log] == pytest.approx([1e-3, 1e-3, 1e-3, 1e-3, 5e-4])
    assert full.training_summary["stopped_early"] and full.training_summary["best_epoch"] == 4

    def kill(epoch, row):
        if epoch == 4:
            raise KeyboardInterrupt

    model = scripted(MoFlow(**TINY))
    with pytest.raises(KeyboardInterrupt):
        model.fit(train, val, seed=0, progress=False, checkpoint_dir=tmp_path / "b", on_epoch_end=kill, **settings)
    model = MoFlow(**TINY)
    monkeypatch.setattr(model, "validate", lambda scenes, seed=0, batch_size=64: {"minADE@20": 2.2})
    resumed = model.fit(train, val, seed=0, progress=False, checkpoint_dir=tmp_path / "b", **settings)
    assert [row["epoch"] for row in resumed.training_log] == [1, 2, 3, 4, 5]
    assert resumed.training_log[-1]["lr"] == pytest.approx(5e-4)
    for key, value in weights(full).items():
        assert np.allclose(value, weights(resumed)[key], atol=1e-6), key


LEARNED = [name for name in predictor_registry.ids() if make_predictor(name).learned]


@pytest.mark.parametrize("name", LEARNED)
def test_every_learned_predictor_has_a_converged_budget(name):
    """The `cpu-converged` budget is the `cpu` one with early stopping: same width and batch."""
    predictor = make_predictor(name)
    cpu, converged = predictor.budget_settings("cpu"), predictor.budget_settings("cpu-converged")
    assert converged["patience"] and converged["epochs"] > cpu["epochs"]
    assert converged.get("model") == cpu.get("model") and converged["batch_size"] == cpu["batch_size"]
    training.TrainConfig.from_budget(converged)  # every setting is known


@pytest.mark.parametrize("name", ["moflow", "biflow"])
def test_the_flows_cap_of_80_trains_as_the_cap_of_40_did_up_to_epoch_40(name):
    """Only the cap moved: the LR at every step of the first 40 epochs (warm-up included) is
    the one a 40-epoch cap gave, so records that stopped by patience before 40 are the same."""
    from egotraj_bench.predictors.flow_common import FLOW_BUDGETS

    predictor = make_predictor(name)
    now = training.TrainConfig.from_budget(predictor.budget_settings("cpu-converged"))
    before = training.TrainConfig.from_budget(training.converged(FLOW_BUDGETS["cpu"]))
    assert (now.epochs, before.epochs) == (80, 40) and now.patience == before.patience
    for steps_per_epoch in (1, 7, 40, 333):
        lr_now = training.WarmupCosine(now.lr, now.epochs * steps_per_epoch, now.warmup_frac,
                                       now.warmup_start_factor, now.min_lr)
        lr_before = training.WarmupCosine(before.lr, before.epochs * steps_per_epoch, before.warmup_frac,
                                          before.warmup_start_factor, before.min_lr)
        assert lr_now.warmup == lr_before.warmup
        steps = range(40 * steps_per_epoch)
        assert [lr_now(s) for s in steps] == [lr_before(s) for s in steps]


# AC-VRNN's validation curve on EgoSim-ETH-ETH-v1 (seed 0) under the first converged rule
# (patience 3): best at epoch 2, stopped at epoch 5 by noise; trained on, the same model
# reached 1.10 instead of 1.78 test minADE@20 (experiments/converged-schedule.md).
NOISY_CURVE = [2.34666, 1.98616, 2.42224, 1.99146, 2.06244]


@pytest.mark.parametrize("name", LEARNED)
def test_every_converged_budget_trains_through_noisy_validation(name):
    """No learned predictor stops on the measured noisy curve, and each still stops once six
    validated epochs bring no gain, the LR halved after the third and the sixth."""
    predictor = make_predictor(name)
    config = training.TrainConfig.from_budget(predictor.budget_settings("cpu-converged"))
    log = [{f"val_{config.select_metric}": value} for value in NOISY_CURVE]
    assert not training.Plateau.replay(log, config).should_stop(config)
    flat = log + [{f"val_{config.select_metric}": 2.0}] * 3  # six epochs since the best (1.986) without a 0.5% gain
    assert training.Plateau.replay(flat, config).should_stop(config)
    assert training.Plateau.replay(flat, config).lr_scale == 0.25
    old_rule = training.TrainConfig.from_budget(training.converged(predictor.budget_settings("cpu"), patience=3,
                                                                   plateau_patience=2))
    assert training.Plateau.replay(log, old_rule).should_stop(old_rule)  # what the curve did to the first rule


def test_validating_with_ema_weights_keeps_the_ema_weights_as_the_best(tmp_path):
    """With `eval_ema` the checkpoint kept is the one that was validated: the EMA weights,
    not the raw ones (with checkpoints on disk and in memory)."""
    train, val = synthetic(6, seed=3), synthetic(3, seed=4)
    settings_ = {**RUN, "epochs": 1, "ema_decay": 0.5, "eval_ema": True}
    on_disk = MoFlow(**TINY).fit(train, val, seed=1, checkpoint_dir=tmp_path, progress=False, **settings_)
    last = torch.load(tmp_path / training.LAST, weights_only=False)
    best = torch.load(tmp_path / training.BEST, weights_only=False)["state"]["weights"]
    for key, value in last["ema"].items():
        assert torch.equal(torch.as_tensor(best[key]), value.cpu()), key
    assert any(not torch.equal(last["ema"][k], last["model"][k]) for k in last["model"])  # EMA differs from raw
    in_memory = MoFlow(**TINY).fit(train, val, seed=1, progress=False, **settings_)
    for key, value in on_disk.model.state_dict().items():
        assert torch.allclose(in_memory.model.state_dict()[key], value), key


# ------------------------------------------------------------ validating the last part only
@pytest.mark.parametrize(("epochs", "frac", "first"), [(10, 0.5, 6), (10, 0.25, 8), (3, 0.1, 3), (4, 1.0, 1)])
def test_the_validation_window_starts_where_the_last_fraction_of_epochs_does(epochs, frac, first):
    assert training.TrainConfig(epochs=epochs, val_last_frac=frac).first_validated_epoch() == first
    assert training.TrainConfig(epochs=epochs).first_validated_epoch() == 1


@pytest.mark.parametrize("bad", [{"val_last_frac": 0.0}, {"val_last_frac": 1.5},
                                 {"val_last_frac": 0.5, "patience": 6}])
def test_a_validation_window_outside_a_fixed_schedule_is_refused(bad):
    with pytest.raises(ValueError, match="val_last_frac"):
        training.TrainConfig(epochs=4, **bad)


def test_validating_only_the_last_epochs_trains_the_same_weights_and_keeps_a_validated_epoch(data, monkeypatch,
                                                                                            tmp_path):
    """Kills: a window that still validates early epochs, skipped epochs kept as the best (their
    placeholder metric is -epoch), or validation that moves the training streams. Epochs 3-4 of 4
    are validated; the scripted metric makes epoch 3 the best; the last weights equal those of a
    run that validates every epoch, and a run killed after epoch 2 resumes to the same end."""
    train, val = data
    settings_ = {"epochs": 4, "max_steps_per_epoch": 2, "batch_size": 8, "val_max_scenes": None,
                 "patience": None, "plateau_patience": None}

    def scripted(model, metrics, seen):
        values = iter(metrics)

        def validate(scenes, seed=0, batch_size=64):
            seen.append(len(seen))
            return {"minADE@20": next(values)}
        monkeypatch.setattr(model, "validate", validate)

    every, seen_every = MoFlow(**TINY), []
    scripted(every, [5.0, 4.0, 1.0, 2.0], seen_every)
    every.fit(train, val, seed=0, progress=False, use_cache=False, **settings_)
    window, seen_window = MoFlow(**TINY), []
    scripted(window, [1.0, 2.0], seen_window)
    window.fit(train, val, seed=0, checkpoint_dir=tmp_path / "w", progress=False, val_last_frac=0.5, **settings_)
    assert len(seen_every) == 4 and len(seen_window) == 2
    assert [row["best"] for row in window.training_log] == [False, False, True, False]
    assert ["val_minADE@20" in row for row in window.training_log] == [False, False, True, True]
    last = torch.load(tmp_path / "w" / training.LAST, weights_only=False)["model"]
    every_last = MoFlow(**TINY)
    scripted(every_last, [5.0, 4.0, 3.0, 0.5], [])
    every_last.fit(train, val, seed=0, progress=False, use_cache=False, **settings_)  # keeps epoch 4
    for key, value in every_last.model.state_dict().items():
        assert torch.equal(last[key], value), key
    assert torch.load(tmp_path / "w" / training.BEST, weights_only=False)["epoch"] == 3

    class Killed(Exception):
        pass

    def kill_after_two(epoch, row):
        if epoch == 2:
            raise Killed
    resumed = MoFlow(**TINY)
    scripted(resumed, [1.0, 2.0], [])
    with pytest.raises(Killed):
        resumed.fit(train, val, seed=0, checkpoint_dir=tmp_path / "r", progress=False, val_last_frac=0.5,
                    on_epoch_end=kill_after_two, **settings_)
    again = MoFlow(**TINY)
    scripted(again, [1.0, 2.0], [])
    again.fit(train, val, seed=0, checkpoint_dir=tmp_path / "r", progress=False, val_last_frac=0.5, **settings_)
    resumed_last = torch.load(tmp_path / "r" / training.LAST, weights_only=False)["model"]
    for key, value in last.items():
        assert torch.equal(resumed_last[key], value), key
