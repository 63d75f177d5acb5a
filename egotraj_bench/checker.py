"""`check_predictor`: the checks every predictor must pass, like gymnasium's env checker.

Runs a predictor on small synthetic scenes with padding-sized differences, invalid steps
and ego rows, and reports problems as readable lines (empty list = all good): output shape
and finiteness for several K, determinism after `seed`, independence from scene batching and
from padding beside a larger scene (for `batch_invariant` predictors), and save/load identity.
"""

from __future__ import annotations

import os
import tempfile
from typing import Any

import numpy as np

from egotraj_bench.data.scenes import COL_VALID, NUM_COLUMNS, OBS_LEN, SEQ_LEN, SceneSet
from egotraj_bench.errors import EgoTrajError
from egotraj_bench.predictor import Predictor, check_prediction


def synthetic_scenes(num_scenes: int = 12, seed: int = 0, max_agents: int = 5) -> SceneSet:
    """Walkers on straight lines with noise, random invalid steps, the ego row last."""
    rng = np.random.default_rng(seed)
    counts = rng.integers(1, max_agents + 1, size=num_scenes)
    n = int(counts.sum())
    start = rng.uniform(-5, 5, size=(n, 1, 2))
    velocity = rng.normal(0, 0.5, size=(n, 1, 2))
    steps = np.arange(SEQ_LEN)[None, :, None]
    clean = start + velocity * steps
    all_pred = np.zeros((n, SEQ_LEN, NUM_COLUMNS), np.float32)
    all_pred[:, :, :2] = clean
    all_pred[:, :, COL_VALID] = 1
    all_obs = all_pred[:, :OBS_LEN].copy()
    all_obs[:, :, :2] += rng.normal(0, 0.1, size=(n, OBS_LEN, 2))
    valid = rng.random((n, OBS_LEN)) > 0.3
    valid[:, -1] |= rng.random(n) > 0.5
    ends = np.cumsum(counts)
    sse = np.stack([ends - counts, ends], axis=1).astype(np.int64)
    is_ego = np.zeros(n, bool)
    is_ego[ends - 1] = True
    all_obs[is_ego, :, :2] = all_pred[is_ego, :OBS_LEN, :2]
    valid[is_ego] = True
    all_obs[:, :, COL_VALID] = valid
    return SceneSet(all_obs, all_pred, sse, is_ego, provenance={"benchmark": "synthetic"})


def round_trip_predictions(model: Predictor, obs: Any, k: int, folder: str | os.PathLike,
                           seed: int = 0) -> tuple[Any, Any]:
    """Predictions of `model` and of its saved-and-loaded copy, both seeded alike."""
    model.save(folder)
    loaded = Predictor.load(folder)
    model.seed(seed)
    loaded.seed(seed)
    return model.predict(obs, k), loaded.predict(obs, k)


def check_predictor(predictor: str | Predictor, scenes: SceneSet | None = None,
                    k_list: tuple[int, ...] = (1, 20)) -> list[str]:
    """Problems found with a predictor (a registered name or an instance); [] when it passes."""
    from egotraj_bench.registry import make_predictor

    problems: list[str] = []
    model = make_predictor(predictor) if isinstance(predictor, str) else predictor
    name = getattr(model, "name", type(model).__name__)
    scenes = scenes or synthetic_scenes()
    if model.learned:
        try:
            model.fit(scenes, scenes, seed=0, budget="test")
        except Exception as exc:  # report, don't crash: this is a checker
            return [f"fit failed on synthetic scenes: {exc!r}"]
    obs = scenes.observation()
    outputs = {}
    for k in k_list:
        try:
            model.seed(0)
            outputs[k] = check_prediction(model.predict(obs, k), obs, k, name)
        except EgoTrajError as exc:
            problems.append(str(exc))
        except Exception as exc:
            problems.append(f"predict(obs, k={k}) raised {exc!r}")
    if problems:
        return problems
    k = max(k_list)
    model.seed(0)
    again = model.predict(obs, k)
    if not np.array_equal(np.asarray(again.trajectories), outputs[k].trajectories):
        problems.append("not deterministic: two predictions after seed(0) differ")
    half = scenes.num_scenes // 2
    model.seed(0)
    parts = [model.predict(scenes.observation(np.arange(half)), k),
             model.predict(scenes.observation(np.arange(half, scenes.num_scenes)), k)]
    joined = np.concatenate([np.asarray(p.trajectories) for p in parts])
    if model.batch_invariant and not np.allclose(joined, outputs[k].trajectories, atol=1e-6):
        problems.append("predictions of a scene depend on which other scenes share its batch")
    if model.batch_invariant:
        small, large = int(np.argmin(scenes.num_peds)), int(np.argmax(scenes.num_peds))
        model.seed(0)
        alone = np.asarray(model.predict(scenes.observation([small]), k).trajectories)
        model.seed(0)
        padded = np.asarray(model.predict(scenes.observation([small, large]), k).trajectories)
        if not np.allclose(padded[: scenes.num_peds[small]], alone, atol=1e-5):
            problems.append("a scene's predictions change when it is padded beside a larger scene")
    try:
        with tempfile.TemporaryDirectory() as folder:
            first, second = round_trip_predictions(model, obs, k, folder)
        if not np.allclose(np.asarray(first.trajectories), np.asarray(second.trajectories), atol=1e-6):
            problems.append("save/load changes the predictions")
    except Exception as exc:
        problems.append(f"save/load failed: {exc!r}")
    return problems
