"""VRNN, A-VRNN, SGNet-CVAE and TUTR: the shared predictor checks, sizes, and model details.

The shared checks (shapes, NaN, determinism, save/load, padding) run for every registered
predictor in test_all_predictors.py; this file adds what is particular to the baselines.
Everything trains with the tiny `test` budget on synthetic scenes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from egotraj_bench.checker import check_predictor, synthetic_scenes
from egotraj_bench.registry import make_predictor

BASELINES = {
    "vrnn": "egotraj_bench.predictors.vrnn:VRNN",
    "ac-vrnn": "egotraj_bench.predictors.ac_vrnn:ACVRNN",
    "sgnet": "egotraj_bench.predictors.sgnet:SGNet",
    "tutr": "egotraj_bench.predictors.tutr:TUTR",
}
# Reference counts (docs/predictors.md#sizes-and-speed), counted analytically; ours from the modules.
SPEC_PARAMS = {"vrnn": 234_000, "ac-vrnn": 259_000, "sgnet": 247_000, "tutr": 441_000}


@pytest.mark.parametrize("name", list(BASELINES))
def test_every_budget_is_declared(name):
    model = make_predictor(name)
    assert {"paper", "cpu", "test"} <= set(model.budgets)


def paper_model(name: str):
    model = make_predictor(name)
    if name == "tutr":
        model.extra["modes"] = np.zeros((90, 12, 2), np.float32)
    model.build(None, model.model_config("paper"))
    return model


@pytest.mark.parametrize("name", list(BASELINES))
def test_parameter_count_matches_the_spec(name):
    count = paper_model(name).parameter_count()
    assert abs(count - SPEC_PARAMS[name]) / SPEC_PARAMS[name] < 0.01, count


def test_tutr_small_width_matches_the_spec():
    model = make_predictor("tutr", hidden=64)
    model.extra["modes"] = np.zeros((70, 12, 2), np.float32)
    model.build(None, model.model_config("paper"))
    assert abs(model.parameter_count() - 114_000) < 1_000


def test_sampling_noise_depends_on_scene_not_batch():
    from egotraj_bench.predictors.recurrent_common import SceneNoise

    alone = SceneNoise(3, np.array([7]), np.array([2])).draw("gaussian", 4, 5)
    mixed = SceneNoise(3, np.array([1, 7]), np.array([3, 2])).draw("gaussian", 4, 5)
    np.testing.assert_array_equal(alone.numpy(), mixed[3:].numpy())
    other_seed = SceneNoise(4, np.array([7]), np.array([2])).draw("gaussian", 4, 5)
    assert not torch.equal(alone, other_seed)
    uniform = SceneNoise(3, np.array([7]), np.array([2])).draw("uniform", 1000)
    assert float(uniform.min()) >= 0.0 and float(uniform.max()) < 1.0


def test_vrnn_noise_flag_changes_samples():
    scenes = synthetic_scenes(4, seed=1)
    out = {}
    for noise in ("gaussian", "uniform"):
        model = make_predictor("vrnn", noise=noise)
        model.fit(scenes, None, seed=0, budget="test", progress=False)
        model.seed(0)
        out[noise] = model.predict(scenes.observation(), 4).trajectories
    assert not np.allclose(out["gaussian"], out["uniform"])


@pytest.mark.parametrize("future_loss", ["none", "teacher", "variety"])
def test_vrnn_future_losses_see_the_future_only_when_asked(future_loss):
    """`none` never reads the future (moving it changes no loss), `teacher` and `variety` do;
    `variety` adds variety_weight x the best-of-K ADE of the rollouts, recomputed here with a
    plain loop over the same rollouts (same global RNG state)."""
    import dataclasses

    from egotraj_bench.predictors.recurrent_common import PRED_LEN, training_noise

    scenes = synthetic_scenes(4, seed=2)
    model = make_predictor("vrnn", future_loss=future_loss, variety_weight=0.5)
    model.fit(scenes, None, seed=0, budget="test", progress=False)
    assert ("variety" in model.training_log[-1]) == (future_loss == "variety")
    model.setup(scenes, "test")
    net = model.model.eval()
    batch = next(iter(model.train_batches(4, np.random.default_rng(0))))
    moved = dataclasses.replace(batch, future=batch.future + 1.0)

    def loss(b):
        torch.manual_seed(0)
        with torch.no_grad():
            return net.loss(b)

    (total, parts), (total_moved, _) = loss(batch), loss(moved)
    assert (float(total) == float(total_moved)) == (future_loss == "none")
    if future_loss != "variety":
        return
    torch.manual_seed(0)  # replay the loss's draws: the history pass, then the rollouts
    with torch.no_grad():
        eps = training_noise("gaussian", batch.history.new_zeros(*batch.history.shape[:2], net.latent))
        h, losses = net.observe(batch, batch.history, eps, with_loss=True)
        k = int(net.config["variety_samples"])
        paths = net.rollout(h, batch.history[:, -1], training_noise(
            "gaussian", batch.history.new_zeros(batch.history.shape[0], k, PRED_LEN, net.latent)), batch)
    paths, future = paths.numpy(), batch.future.numpy()
    best = [min(np.mean([np.hypot(*(paths[i, j, t] - future[i, t])) for t in range(PRED_LEN)]) for j in range(k))
            for i in range(len(future))]
    assert parts["variety"] == pytest.approx(np.mean(best), rel=1e-5)
    base = float(net.config["kl_weight"]) * losses["kl"] + losses["nll"] + losses["map"]
    assert float(total) == pytest.approx(float(base) + 0.5 * np.mean(best), rel=1e-5)


def test_vrnn_samples_differ_across_k_and_start_at_the_last_position():
    scenes = synthetic_scenes(3, seed=3)
    model = make_predictor("vrnn")
    model.fit(scenes, None, seed=0, budget="test", progress=False)
    obs = scenes.observation()
    pred = model.predict(obs, 5)
    assert pred.scores is None
    assert np.std(pred.trajectories[:, :, -1], axis=1).min() > 0  # K independent rollouts
    # with the decoder's last layer zeroed every step moves by 0: the rollout stays on the
    # point it starts from, which must be the last observed one (not the first)
    last = model.model.decoder[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.zero_()
    still = model.predict(obs, 5).trajectories
    np.testing.assert_allclose(still, np.broadcast_to(obs.history[:, None, None, -1], still.shape), atol=1e-5)
    assert np.abs(obs.history[:, -1] - obs.history[:, 0]).max() > 0.1  # the two would differ


def test_acvrnn_gat_keeps_scenes_apart_and_uses_neighbours():
    from egotraj_bench.predictors.ac_vrnn import SceneGAT

    gat = SceneGAT(6, 2, 2, 0.2).eval()
    x = torch.randn(2, 3, 6)
    mask = torch.tensor([[True, True, False], [True, True, True]])
    out = gat(x, mask)
    assert torch.all(out[0, 2] == 0)  # padding slot stays empty
    moved = x.clone()
    moved[1, 2] += 5.0  # another scene's agent moves: scene 0 is unchanged
    np.testing.assert_allclose(gat(moved, mask)[0].detach(), out[0].detach(), atol=1e-6)
    moved0 = x.clone()
    moved0[0, 1] += 5.0  # a neighbour in the same scene changes agent 0's output
    assert not torch.allclose(gat(moved0, mask)[0, 0], out[0, 0])


def test_acvrnn_belief_maps_train_and_predict():
    from egotraj_bench.predictors.ac_vrnn import build_belief_grid

    tracks = np.cumsum(np.full((4, 20, 2), 0.3), axis=1)
    maps = build_belief_grid(tracks, cell=0.25, smoothing=1.0)
    np.testing.assert_allclose(maps["belief_grid"].sum(-1), 1.0, atol=1e-5)
    scenes = synthetic_scenes(4, seed=4)
    model = make_predictor("ac-vrnn", belief_maps=True, map_samples=4, map_embedding=8)
    assert check_predictor(model, scenes) == []
    assert model.training_log[-1]["map"] > 0


def test_sgnet_targets_and_features():
    from egotraj_bench.predictors.sgnet import motion_features, step_targets

    track = torch.arange(20, dtype=torch.float32)[None, :, None].repeat(1, 1, 2) * torch.tensor([1.0, 2.0])
    targets = step_targets(track[:, :8], track[:, 8:])
    assert targets.shape == (1, 8, 12, 2)
    np.testing.assert_allclose(targets[0, 3, :, 0].numpy(), np.arange(1, 13))  # p_{t+j} - p_t = j
    feats = motion_features(track[:, :8])
    np.testing.assert_allclose(feats[0, 0].numpy(), 0.0)
    np.testing.assert_allclose(feats[0, 4].numpy(), [1.0, 2.0, 0.0, 0.0])


def test_sgnet_training_uses_the_posterior_and_kl():
    import dataclasses

    scenes = synthetic_scenes(4, seed=6)
    model = make_predictor("sgnet")
    model.fit(scenes, None, seed=0, budget="test", progress=False)
    row = model.training_log[-1]
    assert row["goal"] > 0 and row["dec"] > 0
    # the KL is against the posterior q(z | x, y): it changes with the future y (a KL that
    # only ever sits on its clamp, 8 x 1e-3, or ignores y, would not)
    model.setup(scenes, "test")  # a fresh model with its training data (fit releases it)
    batch = next(iter(model.train_batches(4, np.random.default_rng(0))))
    torch.manual_seed(0)
    _, parts = model.model.loss(batch)
    torch.manual_seed(0)
    _, moved = model.model.loss(dataclasses.replace(batch, future=batch.future + 1.0))
    assert parts["kl"] > 8e-3 + 1e-4 and abs(parts["kl"] - moved["kl"]) > 1e-4


def test_tutr_modes_fold_settings_and_scores():
    from egotraj_bench.predictors.tutr import fold_of, motion_modes

    assert fold_of("ETH-UCY-Hotel-v0") == "hotel"
    assert fold_of("T2FPV-ETH-ETH-v0") == "eth"
    assert fold_of("EgoSim-ETH-Zara1-v0") == "zara1"
    assert fold_of("EgoTraj-TBD-v0") == "default"
    scenes = synthetic_scenes(10, seed=7)
    modes = motion_modes(scenes.history, scenes.future, 12, True, 3, seed=1, iterations=5)
    again = motion_modes(scenes.history, scenes.future, 12, True, 3, seed=1, iterations=5)
    assert modes.shape == (12, 12, 2)
    np.testing.assert_array_equal(modes, again)
    model = make_predictor("tutr")
    model.fold = "zara1"
    assert model.budget_settings("paper")["lr"] == 3e-4
    assert model.model_config("paper")["hidden"] == 64 and model.model_config("paper")["num_modes"] == 70
    model = make_predictor("tutr")
    model.fit(scenes, None, seed=0, budget="test", progress=False)
    pred = model.predict(scenes.observation(), 30)  # more candidates than the 24 modes
    assert pred.scores is not None
    assert np.all(np.diff(pred.scores, axis=1) <= 1e-9)  # ranked by score


def test_tutr_modes_are_clustered_once_per_split_and_settings(tmp_path, monkeypatch):
    """Kills: a memo that returns another split's or another setting's centres, one that keeps
    clustering (no saving), or one that trusts a damaged file. The memo's centres equal a
    fresh `motion_modes` to the bit; a second call does not cluster; other futures or another
    mode count cluster anew; a truncated file is recomputed and rewritten."""
    from egotraj_bench.predictors import tutr

    monkeypatch.setenv("EGOTRAJ_BENCH_CACHE", str(tmp_path))
    scenes, other = synthetic_scenes(10, seed=7), synthetic_scenes(10, seed=9)
    args = (12, True, 3, 1, 5)
    fresh = tutr.motion_modes(scenes.history, scenes.future, *args)
    calls = []
    real = tutr.motion_modes
    monkeypatch.setattr(tutr, "motion_modes", lambda *a, **k: calls.append(a) or real(*a, **k))
    first = tutr.memoised_motion_modes(scenes.history, scenes.future, *args)
    again = tutr.memoised_motion_modes(scenes.history, scenes.future, *args)
    assert len(calls) == 1
    np.testing.assert_array_equal(first, fresh)
    np.testing.assert_array_equal(again, fresh)
    np.testing.assert_array_equal(tutr.memoised_motion_modes(other.history, other.future, *args),
                                  real(other.history, other.future, *args))
    assert tutr.memoised_motion_modes(scenes.history, scenes.future, 8, True, 3, 1, 5).shape == (8, 12, 2)
    assert len(calls) == 3
    files = sorted((tmp_path / "tutr-modes").glob("*.npy"))
    assert len(files) == 3
    for path in files:
        path.write_bytes(path.read_bytes()[:40])
    np.testing.assert_array_equal(tutr.memoised_motion_modes(scenes.history, scenes.future, *args), fresh)
    assert len(calls) == 4
    np.testing.assert_array_equal(tutr.memoised_motion_modes(scenes.history, scenes.future, *args), fresh)
    assert len(calls) == 4
    edited = tmp_path / "tutr_edited.py"  # the module's source is in the key: edited clustering code clusters anew
    edited.write_bytes(Path(tutr.__file__).read_bytes() + b"# edited\n")
    monkeypatch.setattr(tutr, "__file__", str(edited))
    tutr.memoised_motion_modes(scenes.history, scenes.future, *args)
    assert len(calls) == 5


def test_tutr_best_of_k_regression_is_the_min_over_the_top_scored_modes():
    """best_of_k regresses the best of the K top-scored modes: on one batch with the same
    weights, the loss can only fall as K grows (top-1 within top-5 within all modes), the
    best of all modes is at most the closest mode's, and K matters (a best_of that is
    ignored, or a mean instead of the min, breaks one of these)."""
    scenes = synthetic_scenes(4, seed=8)
    model = make_predictor("tutr", regression="best_of_k", best_of=5)
    model.fit(scenes, None, seed=0, budget="test", progress=False)
    assert model.model.config["regression"] == "best_of_k" and model.model.config["best_of"] == 5
    model.setup(scenes, "test")
    net = model.model.eval()  # no dropout: one forward per setting
    batch = next(iter(model.train_batches(4, np.random.default_rng(0))))
    num_modes = net.modes.shape[0]

    def reg(regression: str, best_of: int) -> float:
        net.config.update(regression=regression, best_of=best_of)
        torch.manual_seed(0)  # the same scale augmentation each time
        with torch.no_grad():
            return net.loss(batch)[1]["reg"]

    top1, top5, every = reg("best_of_k", 1), reg("best_of_k", 5), reg("best_of_k", num_modes)
    closest = reg("closest", 5)
    assert top1 >= top5 >= every and top1 > every + 1e-6
    assert every <= closest + 1e-9


def test_tutr_soft_mode_labels_favour_the_modes_nearest_the_truth():
    """The classification target is softmax(-distance) over the modes: scores confident in the
    modes nearest the true future cost less cross-entropy than scores confident in the
    farthest (a softmax(+distance) target would reverse it)."""
    scenes = synthetic_scenes(4, seed=8)
    model = make_predictor("tutr")
    model.fit(scenes, None, seed=0, budget="test", progress=False)
    model.setup(scenes, "test")
    net = model.model.eval()
    net.config["scale_std"] = 0.0  # no scale augmentation: the loss sees the batch as given
    batch = next(iter(model.train_batches(4, np.random.default_rng(0))))
    x = net.inputs(batch)
    n = x["future"].shape[0]
    dist = (x["future"].reshape(n, 1, -1) - net.modes.reshape(1, net.modes.shape[0], -1)).norm(dim=-1)
    encode = net.encode

    def cls(scores: torch.Tensor) -> float:
        net.encode = lambda obs: (encode(obs)[0], scores)
        with torch.no_grad():
            return net.loss(batch)[1]["cls"]

    near, far = cls(-10.0 * dist), cls(10.0 * dist)
    soft = torch.softmax(-dist, dim=-1)  # hand-computed: the cross-entropy of the nearest-first target
    expected = float(-(soft * torch.log_softmax(-10.0 * dist, dim=-1)).sum(-1).mean())
    assert near == pytest.approx(expected, rel=1e-5) and near < far
