"""The predictor interface every model implements, and the output check that guards it.

A predictor sees an `Observation` (noisy histories, validity, ego flags, scene index; no
future) and returns a `Prediction`: K candidate futures per agent row in world metres and,
optionally, a score per candidate (higher = more likely; used to pick the top-K subset).
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from egotraj_bench.data.l2 import read_npz_arrays, write_npz
from egotraj_bench.data.scenes import OBS_LEN, PRED_LEN, Observation, SceneSet
from egotraj_bench.errors import CheckpointError, DataFormatError, PredictionError
from egotraj_bench.fileio import atomic_open, atomic_write_text

# The largest |coordinate| a prediction may hold, in metres: 1000 km, far beyond any scene
# (ETH-UCY and TBD scenes span tens of metres), and small enough that squared errors stay finite.
MAX_ABS_METRES = 1e6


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
        """Write `config.json` and `state.npz` (arrays plus a JSON tree; no pickle) into a folder."""
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        tree, arrays = pack_state(self.state())
        members = {f"{ARRAY_PREFIX}{i}": array for i, array in enumerate(arrays)}
        members[TREE_KEY] = np.frombuffer(json.dumps(tree, sort_keys=True).encode(), dtype=np.uint8)
        with atomic_open(path / STATE_FILE, "wb") as handle:
            write_npz(handle, members)
        atomic_write_text(path / CONFIG_FILE, json.dumps(
            {"class": f"{type(self).__module__}:{type(self).__qualname__}", "name": self.name,
             "config": self.get_config(), "budget": self.budget}, indent=2, sort_keys=True))
        (path / LEGACY_STATE_FILE).unlink(missing_ok=True)
        return path

    @classmethod
    def load(cls, path: str | Path) -> Predictor:
        """Rebuild a saved predictor; any unreadable or foreign file raises CheckpointError.

        Nothing is unpickled: the state is read from npz with `allow_pickle=False` and JSON.
        """
        from egotraj_bench.registry import load_target

        path = Path(path)
        if not path.is_dir():
            raise CheckpointError(f"{path}: not a saved predictor (save() writes a folder holding "
                                  f"{CONFIG_FILE} and {STATE_FILE})")
        meta = _read_config(path / CONFIG_FILE)
        state_path = path / STATE_FILE
        if not state_path.is_file():
            if (path / LEGACY_STATE_FILE).exists():
                raise CheckpointError(
                    f"{path / LEGACY_STATE_FILE}: a pickled state of an older egotraj-bench; pickles are never "
                    f"loaded (unpickling can run code). Retrain the predictor, or re-save it from a trusted copy "
                    f"with an older version's load() and this version's save()")
            raise CheckpointError(f"{state_path}: missing; {path} is not a complete saved predictor")
        try:
            klass = load_target(meta["class"])
        except (ImportError, ValueError) as exc:
            raise CheckpointError(f"{path / CONFIG_FILE}: its class {meta['class']!r} cannot be imported ({exc})") from exc
        if not (isinstance(klass, type) and issubclass(klass, cls)):
            raise CheckpointError(f"{path / CONFIG_FILE}: names {meta['class']!r}, which is not a {cls.__name__}")
        state = _read_state(state_path)
        predictor = klass(**meta["config"])
        predictor.name = meta.get("name", predictor.name)
        predictor.budget = meta.get("budget")
        try:
            predictor.load_state(state)
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise CheckpointError(f"{state_path}: does not hold a {klass.__name__} state "
                                  f"({type(exc).__name__}: {exc})") from exc
        return predictor

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_config().items())
        return f"{type(self).__name__}({args})"


# ---------------------------------------------------------------- the state container
CONFIG_FILE = "config.json"
STATE_FILE = "state.npz"
LEGACY_STATE_FILE = "state.pkl"  # written by older versions; refused, never unpickled
TREE_KEY = "__tree__"
ARRAY_PREFIX = "a"
_ARRAY, _SCALAR, _TUPLE = "__ndarray__", "__npscalar__", "__tuple__"
_SAVE_HINT = "Save the predictor again, or retrain it"


def pack_state(state: Any) -> tuple[Any, list[np.ndarray]]:
    """Split a state into a JSON-able tree and its arrays (tensors become numpy arrays).

    Leaves may be None, bool, int, float, str, numpy arrays and scalars, or torch tensors;
    containers dicts with string keys, lists and tuples. Anything else is refused here, at
    save time, rather than silently pickled.
    """
    arrays: list[np.ndarray] = []

    torch = sys.modules.get("torch")  # only a torch predictor's state holds tensors

    def walk(value: Any, where: str) -> Any:
        if torch is not None and isinstance(value, torch.Tensor):
            value = value.detach().cpu().numpy()
        if isinstance(value, np.ndarray | np.generic):
            if value.dtype.hasobject:
                raise TypeError(f"cannot save {where}: an array of Python objects")
            arrays.append(np.ascontiguousarray(value) if isinstance(value, np.ndarray) else np.asarray(value))
            return {(_ARRAY if isinstance(value, np.ndarray) else _SCALAR): len(arrays) - 1}
        if value is None or isinstance(value, bool | int | float | str):
            return value
        if isinstance(value, list | tuple):
            items = [walk(v, f"{where}[{i}]") for i, v in enumerate(value)]
            return {_TUPLE: items} if isinstance(value, tuple) else items
        if isinstance(value, dict):
            for key in value:
                if not isinstance(key, str) or key in (_ARRAY, _SCALAR, _TUPLE):
                    raise TypeError(f"cannot save {where}: dict key {key!r} (keys must be plain strings)")
            return {key: walk(v, f"{where}[{key!r}]") for key, v in value.items()}
        raise TypeError(f"cannot save {where}: {type(value).__name__} is not an array or a plain value")

    return walk(state, "state"), arrays


def unpack_state(tree: Any, arrays: list[np.ndarray]) -> Any:
    """The inverse of `pack_state` (tensors come back as numpy arrays)."""
    if isinstance(tree, list):
        return [unpack_state(v, arrays) for v in tree]
    if isinstance(tree, dict):
        if len(tree) == 1 and _ARRAY in tree:
            return arrays[tree[_ARRAY]]
        if len(tree) == 1 and _SCALAR in tree:
            return arrays[tree[_SCALAR]][()]
        if len(tree) == 1 and _TUPLE in tree:
            return tuple(unpack_state(v, arrays) for v in tree[_TUPLE])
        return {k: unpack_state(v, arrays) for k, v in tree.items()}
    return tree


def _read_config(path: Path) -> dict[str, Any]:
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise CheckpointError(f"{path}: missing; {path.parent} is not a saved predictor") from exc
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"{path}: not readable JSON ({exc}). {_SAVE_HINT}") from exc
    if not (isinstance(meta, dict) and isinstance(meta.get("class"), str) and isinstance(meta.get("config"), dict)):
        raise CheckpointError(f"{path}: not a saved predictor's config (needs 'class' and 'config'). {_SAVE_HINT}")
    return meta


def _read_state(path: Path) -> Any:
    try:
        members = read_npz_arrays(path, hint=_SAVE_HINT)
    except DataFormatError as exc:
        raise CheckpointError(str(exc)) from exc
    tree_bytes = members.pop(TREE_KEY, None)
    try:
        if tree_bytes is None or tree_bytes.dtype != np.uint8 or tree_bytes.ndim != 1:
            raise ValueError(f"no {TREE_KEY} entry")
        tree = json.loads(tree_bytes.tobytes().decode("utf-8"))
        arrays = [members[f"{ARRAY_PREFIX}{i}"] for i in range(len(members))]
        return unpack_state(tree, arrays)
    except (ValueError, KeyError, IndexError, TypeError) as exc:
        raise CheckpointError(f"{path}: not a saved predictor state ({type(exc).__name__}: {exc}). "
                              f"{_SAVE_HINT}") from exc


def check_prediction(prediction: Prediction, obs: Observation, k: int, name: str) -> Prediction:
    """Stop a predictor that returns the wrong type, shape, NaN, inf or absurd positions.

    Positions (trajectories, history) beyond MAX_ABS_METRES are refused: they are finite, but
    squared errors of them overflow to inf and would reach result JSON as `Infinity`. Scores
    only rank candidates, so they only need to be finite.
    """
    if not isinstance(prediction, Prediction):
        raise PredictionError(f"predictor {name!r} returned {type(prediction).__name__}, expected a Prediction")
    traj = np.asarray(prediction.trajectories)
    expected = (obs.num_agents, k, PRED_LEN, 2)
    if traj.shape != expected:
        raise PredictionError(
            f"predictor {name!r} returned trajectories of shape {list(traj.shape)}, expected "
            f"{list(expected)} (agents, K, {PRED_LEN} steps, xy) for scenes {_scene_span(obs)}"
        )
    _check_finite(traj.reshape(obs.num_agents, -1), obs, name, "trajectories", MAX_ABS_METRES)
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
        _check_finite(history.reshape(obs.num_agents, -1), obs, name, "history", MAX_ABS_METRES)
    return Prediction(traj.astype(np.float64, copy=False), scores, history)


def _check_finite(values: np.ndarray, obs: Observation, name: str, what: str,
                  bound: float | None = None) -> None:
    """NaN/inf anywhere, or (with `bound`) a magnitude no position in metres can have."""
    bad_rows = ~np.isfinite(values).all(axis=1)
    if bad_rows.any():
        row = int(np.argmax(bad_rows))
        scene = int(obs.scene_ids[obs.scene_of_row[row]])
        raise PredictionError(
            f"predictor {name!r} returned NaN/inf {what} for {int(bad_rows.sum())} agent rows; "
            f"first at row {row} of scene {scene}"
        )
    if bound is None:
        return
    huge_rows = (np.abs(values) > bound).any(axis=1)
    if huge_rows.any():
        row = int(np.argmax(huge_rows))
        scene = int(obs.scene_ids[obs.scene_of_row[row]])
        worst = float(np.abs(values[row]).max())
        raise PredictionError(
            f"predictor {name!r} returned {what} beyond {bound:g} m in magnitude for {int(huge_rows.sum())} "
            f"agent rows (up to {worst:.3g}); first at row {row} of scene {scene}"
        )


def _scene_span(obs: Observation) -> str:
    if obs.num_scenes == 0:
        return "[]"
    return f"{int(obs.scene_ids[0])}..{int(obs.scene_ids[-1])}"
