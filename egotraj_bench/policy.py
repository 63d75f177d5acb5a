"""Any registered predictor as a gym policy: padded env observation -> padded action.

    env = egotraj_bench.env.make("EgoTraj-TBD-v0")
    policy = PredictorPolicy.for_env(env, "kalman")
    obs, info = env.reset()
    obs, reward, terminated, truncated, info = env.step(policy(obs, info))

The policy unpads the observation into the `Observation` a predictor gets from `evaluate`
(same float32 history, same masks), predicts, checks the prediction like `evaluate` does
and pads it back. Scores become their rank mapped into [0, 1] (best = 1), which keeps the
candidate order exactly, ties included, so the metrics are those `evaluate` computes.
It takes one observation or a batch (from `EgoTrajVectorEnv`); a batch is predicted in one
call, as `evaluate` predicts a batch of scenes.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium import spaces

from egotraj_bench.data.scenes import PRED_LEN, Observation
from egotraj_bench.predictor import Predictor, check_prediction
from egotraj_bench.registry import make_predictor


class PredictorPolicy:
    """A `Predictor` (instance or registered name) that maps env observations to actions.

    `seed` is passed to `predictor.seed` once, as `evaluate` does before its first batch.
    With `action_space` the trajectories are clipped to its bounds (a warning says when that
    changed a value); `for_env` takes K and the space from an environment. Learned
    predictors must be fitted before they are wrapped: the policy only predicts.
    """

    def __init__(self, predictor: str | Predictor, k: int = 20, *, seed: int | None = 0,
                 action_space: spaces.Dict | None = None, **config: Any):
        if isinstance(predictor, str):
            self.predictor = make_predictor(predictor, **config)
            self.name = predictor
        elif config:
            raise ValueError("config overrides apply to a predictor name, not to an instance")
        else:
            self.predictor = predictor
            self.name = getattr(predictor, "name", type(predictor).__name__)
        if int(k) < 1:
            raise ValueError(f"k must be at least 1, got {k}")
        self.k = int(k)
        self.action_space = action_space
        if seed is not None:
            self.predictor.seed(seed)

    @classmethod
    def for_env(cls, env: Any, predictor: str | Predictor, *, seed: int | None = 0, **config: Any) -> PredictorPolicy:
        """A policy with the K and action bounds of an `EgoTrajEnv` or `EgoTrajVectorEnv` (wrapped or not)."""
        base = getattr(env, "unwrapped", env)
        space = getattr(base, "single_action_space", None) or base.action_space
        return cls(predictor, base.k, seed=seed, action_space=space, **config)

    def __call__(self, observation: Mapping[str, np.ndarray], info: Mapping[str, Any] | None = None
                 ) -> dict[str, np.ndarray]:
        """The action for one observation [A, ...] or a batch [B, A, ...]."""
        batched = np.ndim(observation["history"]) == 4
        history = np.asarray(observation["history"], dtype=np.float32)
        valid = np.asarray(observation["valid"]).astype(bool)
        mask = np.asarray(observation["agent_mask"]).astype(bool)
        is_ego = np.asarray(observation["is_ego"]).astype(bool)
        if not batched:
            history, valid, mask, is_ego = history[None], valid[None], mask[None], is_ego[None]
        num_slots, max_agents = mask.shape
        trajectories = np.zeros((num_slots, max_agents, self.k, PRED_LEN, 2), dtype=np.float64)
        scores = np.zeros((num_slots, max_agents, self.k), dtype=np.float64)

        counts = mask.sum(axis=1)
        filled = np.flatnonzero(counts > 0)  # slots without agents (end of a vector episode) are skipped
        if filled.size:
            ends = np.cumsum(counts[filled])
            obs = Observation(
                history=np.ascontiguousarray(history[mask]),
                valid=valid[mask],
                is_ego=is_ego[mask],
                seq_start_end=np.stack([ends - counts[filled], ends], axis=1).astype(np.int64),
                scene_ids=_scene_ids(info, filled, num_slots, batched),
            )
            prediction = check_prediction(self.predictor.predict(obs, self.k), obs, self.k, self.name)
            trajectories[mask] = prediction.trajectories
            scores[mask] = rank_scores(prediction.scores, obs.num_agents, self.k)
        if self.action_space is not None:
            trajectories = self._clip(trajectories)
        if not batched:
            return {"trajectories": trajectories[0], "scores": scores[0]}
        return {"trajectories": trajectories, "scores": scores}

    def _clip(self, trajectories: np.ndarray) -> np.ndarray:
        box = self.action_space["trajectories"]
        clipped = np.clip(trajectories, box.low, box.high)
        if not np.array_equal(clipped, trajectories):
            warnings.warn(f"predictor {self.name!r} predicted positions outside the action space "
                          f"(beyond {box.low.min():.0f}..{box.high.max():.0f} m); they were clipped", stacklevel=3)
        return clipped

    def __repr__(self) -> str:
        return f"PredictorPolicy({self.predictor!r}, k={self.k})"


def rank_scores(scores: np.ndarray | None, num_agents: int, k: int) -> np.ndarray:
    """Scores [N, K] to their rank in [0, 1]: 1 for the best, then 1 - 1/K, ... (no ties).

    The order is the metrics' own (`argsort(-scores)`, stable), so top-k subsets and joint
    ranks are unchanged; without scores the given order is kept, as the metrics keep it.
    """
    if scores is None:
        order = np.broadcast_to(np.arange(k), (num_agents, k))
    else:
        order = np.argsort(-np.asarray(scores, dtype=np.float64), axis=1, kind="stable")
    ranked = np.empty((num_agents, k), dtype=np.float64)
    np.put_along_axis(ranked, order, 1.0 - np.arange(k, dtype=np.float64)[None, :] / k, axis=1)
    return ranked


def _scene_ids(info: Mapping[str, Any] | None, filled: np.ndarray, num_slots: int, batched: bool) -> np.ndarray:
    """Scene indices for the predictor's error messages: the observed scene of each slot."""
    if info is not None:
        value = info.get("next_scene_index", info.get("scene_index"))
        if value is not None:
            ids = np.asarray(value, dtype=np.int64).reshape(-1)
            if ids.shape[0] == num_slots:
                return ids[filled]
    return filled.astype(np.int64) if batched else np.zeros(1, dtype=np.int64)
