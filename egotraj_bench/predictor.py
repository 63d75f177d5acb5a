"""The predictor interface every model implements, and the output check that guards it.

A predictor sees an `Observation` (noisy histories, validity, ego flags, scene index; no
future) and returns a `Prediction`: K candidate futures per agent row in world metres and,
optionally, a score per candidate (higher = more likely; used to pick the top-K subset).
"""

from __future__ import annotations

import json
import pickle
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from egotraj_bench.data.scenes import OBS_LEN, PRED_LEN, Observation, SceneSet
from egotraj_bench.errors import PredictionError


@dataclass(frozen=True, eq=False)
class Prediction:
    """Candidate futures `[N, K, 12, 2]` (world metres), optional scores `[N, K]`.

    `history` is a predictor's own estimate of the clean past `[N, 8, 2]` where it makes one
    (BiFlow's history stream, CoFE's correction); evaluation reports its error.
    """

    trajectories: np.ndarray
    scores: np.ndarray | None = None
    history: np.ndarray | None = None

    @property
    def k(self) -> int:
        return int(self.trajectories.shape[1])


class Predictor:
    """Base class: override `predict`; learned predictors also override `fit`, `state`.

    Config is the keyword arguments of the constructor; it is recorded in every result,
    so keep it JSON-serialisable. `budgets` maps a budget name (`cpu`, `paper`) to the
    training settings it implies; classical predictors have none.
    """

    name: ClassVar[str] = "predictor"
    learned: ClassVar[bool] = False
    # A scene's prediction does not depend on which other scenes share its batch. Samplers
    # that draw one noise tensor per batch (the flow models) set this False.
    batch_invariant: ClassVar[bool] = True
    budgets: ClassVar[dict[str, dict[str, Any]]] = {}

    def __init__(self, **config: Any):
        self.config: dict[str, Any] = dict(config)
        self.rng = np.random.default_rng(0)
        self.budget: str | None = None

    # ---------------------------------------------------------------- api
    def fit(self, train: SceneSet, val: SceneSet | None = None, *, seed: int = 0, budget: str = "cpu",
            **options: Any) -> Predictor:
        """Learn from a training split; the default (classical predictors) learns nothing."""
        self.seed(seed)
        return self

    def predict(self, obs: Observation, k: int) -> Prediction:
        raise NotImplementedError(f"{type(self).__name__} must implement predict(obs, k)")

    def seed(self, seed: int) -> None:
        """Reset every random source this predictor uses."""
        self.rng = np.random.default_rng(seed)

    # ---------------------------------------------------------- persistence
    def get_config(self) -> dict[str, Any]:
        return dict(self.config)

    def state(self) -> dict[str, Any]:
        """Learned state to persist (arrays or plain values); empty for classical ones."""
        return {}

    def load_state(self, state: dict[str, Any]) -> None:
        if state:
            raise ValueError(f"{type(self).__name__} has no learned state to load")

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        (path / "config.json").write_text(json.dumps(
            {"class": f"{type(self).__module__}:{type(self).__qualname__}", "name": self.name,
             "config": self.get_config(), "budget": self.budget}, indent=2, sort_keys=True))
        with open(path / "state.pkl", "wb") as handle:
            pickle.dump(self.state(), handle)
        return path

    @classmethod
    def load(cls, path: str | Path) -> Predictor:
        from egotraj_bench.registry import load_target

        path = Path(path)
        meta = json.loads((path / "config.json").read_text())
        klass = load_target(meta["class"])
        if not issubclass(klass, cls):
            raise TypeError(f"{path} holds a {klass.__name__}, not a {cls.__name__}")
        predictor = klass(**meta["config"])
        predictor.name = meta.get("name", predictor.name)
        predictor.budget = meta.get("budget")
        with open(path / "state.pkl", "rb") as handle:
            predictor.load_state(pickle.load(handle))
        return predictor

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_config().items())
        return f"{type(self).__name__}({args})"


def check_prediction(prediction: Prediction, obs: Observation, k: int, name: str) -> Prediction:
    """Stop a predictor that returns the wrong type, shape, NaN or inf; name it and the scene."""
    if not isinstance(prediction, Prediction):
        raise PredictionError(f"predictor {name!r} returned {type(prediction).__name__}, expected a Prediction")
    traj = np.asarray(prediction.trajectories)
    expected = (obs.num_agents, k, PRED_LEN, 2)
    if traj.shape != expected:
        raise PredictionError(
            f"predictor {name!r} returned trajectories of shape {list(traj.shape)}, expected "
            f"{list(expected)} (agents, K, {PRED_LEN} steps, xy) for scenes {_scene_span(obs)}"
        )
    _check_finite(traj.reshape(obs.num_agents, -1), obs, name, "trajectories")
    scores = prediction.scores
    if scores is not None:
        scores = np.asarray(scores, dtype=np.float64)
        if scores.shape != (obs.num_agents, k):
            raise PredictionError(
                f"predictor {name!r} returned scores of shape {list(scores.shape)}, expected {[obs.num_agents, k]}"
            )
        _check_finite(scores, obs, name, "scores")
    history = prediction.history
    if history is not None:
        history = np.asarray(history, dtype=np.float64)
        if history.shape != (obs.num_agents, OBS_LEN, 2):
            raise PredictionError(
                f"predictor {name!r} returned a history of shape {list(history.shape)}, expected {[obs.num_agents, OBS_LEN, 2]}"
            )
        _check_finite(history.reshape(obs.num_agents, -1), obs, name, "history")
    return Prediction(traj.astype(np.float64, copy=False), scores, history)


def _check_finite(values: np.ndarray, obs: Observation, name: str, what: str) -> None:
    bad_rows = ~np.isfinite(values).all(axis=1)
    if bad_rows.any():
        row = int(np.argmax(bad_rows))
        scene = int(obs.scene_ids[obs.scene_of_row[row]])
        raise PredictionError(
            f"predictor {name!r} returned NaN/inf {what} for {int(bad_rows.sum())} agent rows; "
            f"first at row {row} of scene {scene}"
        )


def _scene_span(obs: Observation) -> str:
    if obs.num_scenes == 0:
        return "[]"
    return f"{int(obs.scene_ids[0])}..{int(obs.scene_ids[-1])}"
