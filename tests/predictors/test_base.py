"""The predictor interface: the output check and the pickle-free save/load container."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest
from egotraj_bench.predictors.classical import ConstantVelocity, KalmanCV

from egotraj_bench.data.scenes import Observation
from egotraj_bench.errors import CheckpointError, PredictionError
from egotraj_bench.predictor import (
    MAX_ABS_METRES,
    Prediction,
    Predictor,
    check_prediction,
    pack_state,
    unpack_state,
)


class Plant:
    """A pickle that creates a marker file when it is unpickled (what must never happen)."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def two_scenes() -> Observation:
    history = np.zeros((5, 8, 2), np.float32)
    return Observation(history=history, valid=np.ones((5, 8), bool), is_ego=np.zeros(5, bool),
                       seq_start_end=np.array([[0, 2], [2, 5]], np.int64), scene_ids=np.array([7, 9], np.int64))


# ------------------------------------------------------------------- check_prediction
@pytest.mark.parametrize("value", [1e200, -1e7, np.finfo(np.float32).max])
def test_finite_but_absurd_trajectories_are_refused(value):
    obs = two_scenes()
    traj = np.zeros((5, 3, 12, 2))
    traj[3, 1, 4, 0] = value
    with pytest.raises(PredictionError) as info:
        check_prediction(Prediction(traj), obs, 3, "wild")
    message = str(info.value)
    assert type(info.value) is PredictionError
    assert "predictor 'wild' returned trajectories beyond 1e+06 m" in message
    assert "for 1 agent rows" in message and "first at row 3 of scene 9" in message


def test_absurd_history_is_refused_and_the_bound_itself_is_allowed():
    obs = two_scenes()
    traj = np.full((5, 2, 12, 2), MAX_ABS_METRES)
    history = np.zeros((5, 8, 2))
    assert check_prediction(Prediction(traj, history=history), obs, 2, "edge").trajectories.max() == 1e6
    history[0, 0, 1] = -1e200
    with pytest.raises(PredictionError, match="'edge' returned history beyond 1e.06 m .* row 0 of scene 7"):
        check_prediction(Prediction(traj, history=history), obs, 2, "edge")


def test_scores_only_need_to_be_finite():
    obs = two_scenes()
    scores = np.full((5, 2), 1e200)
    assert check_prediction(Prediction(np.zeros((5, 2, 12, 2)), scores), obs, 2, "s").scores is not None
    scores[1, 0] = np.inf
    with pytest.raises(PredictionError, match="NaN/inf scores"):
        check_prediction(Prediction(np.zeros((5, 2, 12, 2)), scores), obs, 2, "s")


# ------------------------------------------------------------------ the state container
def test_pack_and_unpack_keep_types_and_values():
    import torch
    state = {"weights": {"w": np.arange(6, dtype=np.float32).reshape(2, 3), "b": torch.ones(2, dtype=torch.float64)},
             "mask": np.array([True, False]), "count": np.int64(3), "scale": np.float32(0.5), "shape": (2, [3, 4]),
             "name": "eth", "missing": None, "nan": float("nan"), "flag": True, "empty": np.zeros((0, 2))}
    tree, arrays = pack_state(state)
    json.dumps(tree)  # the tree is plain JSON
    back = unpack_state(json.loads(json.dumps(tree)), arrays)
    assert back["weights"]["w"].dtype == np.float32 and np.array_equal(back["weights"]["w"], state["weights"]["w"])
    assert isinstance(back["weights"]["b"], np.ndarray) and back["weights"]["b"].dtype == np.float64
    assert back["mask"].dtype == bool and type(back["count"]) is np.int64 and type(back["scale"]) is np.float32
    assert back["shape"] == (2, [3, 4]) and isinstance(back["shape"], tuple)
    assert back["name"] == "eth" and back["missing"] is None and np.isnan(back["nan"]) and back["flag"] is True
    assert back["empty"].shape == (0, 2)


@pytest.mark.parametrize("bad, words", [
    ({"x": np.array([object()])}, "array of Python objects"),
    ({1: 2}, "dict key 1"),
    ({"__ndarray__": 0}, "dict key '__ndarray__'"),
    ({"f": open}, "builtin_function_or_method is not an array"),
    ({"s": {1, 2}}, "set is not an array"),
])
def test_pack_refuses_what_it_cannot_store_without_pickle(bad, words):
    with pytest.raises(TypeError, match=words):
        pack_state(bad)


class Stateful(Predictor):
    """A classical-style predictor with some learned state, to exercise the container."""

    def __init__(self, **config):
        super().__init__(**config)
        self.table = {"mean": np.zeros(2), "steps": 0, "modes": (1, 2)}

    def state(self):
        return dict(self.table)

    def load_state(self, state):
        self.table = {"mean": np.asarray(state["mean"]), "steps": int(state["steps"]), "modes": state["modes"]}

    def predict(self, obs, k):
        out = np.zeros((obs.num_agents, k, 12, 2)) + self.table["mean"]
        return Prediction(out)


def test_save_writes_no_pickle_and_round_trips(tmp_path):
    model = Stateful(alpha=1)
    model.table = {"mean": np.array([1.5, -2.0]), "steps": 12, "modes": (3, 4)}
    folder = model.save(tmp_path / "saved")
    assert sorted(p.name for p in folder.iterdir()) == ["config.json", "state.npz"]
    with np.load(folder / "state.npz", allow_pickle=False) as npz:  # readable without pickle
        assert "__tree__" in npz.files
    loaded = Predictor.load(folder)
    assert type(loaded) is Stateful and loaded.config == {"alpha": 1}
    assert np.array_equal(loaded.table["mean"], [1.5, -2.0]) and loaded.table["steps"] == 12
    assert loaded.table["modes"] == (3, 4)
    assert folder.joinpath("state.npz").read_bytes() == model.save(tmp_path / "again").joinpath("state.npz").read_bytes()


@pytest.mark.parametrize("cls", [ConstantVelocity, KalmanCV])
def test_classical_predictors_round_trip_exactly(tmp_path, cls):
    from egotraj_bench.checker import round_trip_predictions, synthetic_scenes

    obs = synthetic_scenes(4).observation()
    first, second = round_trip_predictions(cls(), obs, 5, tmp_path)
    assert np.array_equal(first.trajectories, second.trajectories)
    assert np.array_equal(first.scores, second.scores)


def _saved(tmp_path) -> Path:
    return ConstantVelocity().save(tmp_path / "saved")


# Each plant puts a pickle somewhere and returns (the path to load, the file the error must name).
def _pickle_as_state_npz(folder: Path, marker: Path) -> tuple[Path, Path]:
    (folder / "state.npz").write_bytes(pickle.dumps(Plant(marker)))
    return folder, folder / "state.npz"


def _pickle_as_legacy_state(folder: Path, marker: Path) -> tuple[Path, Path]:
    (folder / "state.npz").unlink()
    (folder / "state.pkl").write_bytes(pickle.dumps(Plant(marker)))
    return folder, folder / "state.pkl"


def _pickle_as_the_folder(folder: Path, marker: Path) -> tuple[Path, Path]:
    path = folder.parent / "model.pkl"
    path.write_bytes(pickle.dumps(Plant(marker)))
    return path, path


def _pickle_inside_npz(folder: Path, marker: Path) -> tuple[Path, Path]:
    import zipfile

    with zipfile.ZipFile(folder / "state.npz", "w") as archive:
        archive.writestr("__tree__.npy", pickle.dumps(Plant(marker)))
    return folder, folder / "state.npz"


def _pickled_object_array(folder: Path, marker: Path) -> tuple[Path, Path]:
    np.savez(folder / "state.npz", __tree__=np.array([Plant(marker)], dtype=object))
    return folder, folder / "state.npz"


@pytest.mark.parametrize("plant", [_pickle_as_state_npz, _pickle_as_legacy_state, _pickle_as_the_folder,
                                   _pickle_inside_npz, _pickled_object_array])
def test_a_pickle_where_a_saved_predictor_should_be_is_never_executed(tmp_path, plant):
    marker = tmp_path / "marker"
    Plant(marker).__reduce__()[0](marker)  # the payload works ...
    assert marker.exists()
    marker.unlink()
    target, named = plant(_saved(tmp_path), marker)
    with pytest.raises(CheckpointError) as info:
        Predictor.load(target)
    assert str(info.value).startswith(f"{named}") and type(info.value) is CheckpointError
    assert any(word in str(info.value) for word in ("pickle", "not a saved predictor", "not a readable .npy"))
    assert not marker.exists()  # ... but loading never ran it


@pytest.mark.parametrize("damage, name, words", [
    (lambda f: f.joinpath("state.npz").write_bytes(f.joinpath("state.npz").read_bytes()[:40]), "state.npz",
     "truncated zip archive"),
    (lambda f: f.joinpath("state.npz").write_bytes(b""), "state.npz", "the file is empty"),
    (lambda f: f.joinpath("state.npz").unlink(), "state.npz", "missing"),
    (lambda f: f.joinpath("config.json").write_text("{not json"), "config.json", "not readable JSON"),
    (lambda f: f.joinpath("config.json").unlink(), "config.json", "missing"),
    (lambda f: f.joinpath("config.json").write_text('{"class": "egotraj_bench.predictors.classical:NoSuch", "config": {}}'),
     "config.json", "cannot be imported"),
    (lambda f: np.savez(f / "state.npz", other=np.zeros(3)), "state.npz", "no __tree__ entry"),
])
def test_damaged_saved_predictors_raise_one_checkpoint_error(tmp_path, damage, name, words):
    folder = _saved(tmp_path)
    damage(folder)
    with pytest.raises(CheckpointError) as info:
        Predictor.load(folder)
    assert type(info.value) is CheckpointError
    assert str(folder / name) in str(info.value) and words in str(info.value), str(info.value)


def test_a_config_naming_a_foreign_class_is_refused_before_it_is_called(tmp_path):
    folder = _saved(tmp_path)
    marker = tmp_path / "marker"
    folder.joinpath("config.json").write_text(json.dumps(
        {"class": "subprocess:Popen", "config": {"args": ["touch", str(marker)]}}))
    with pytest.raises(CheckpointError, match="config.json: names 'subprocess:Popen', which is not a Predictor"):
        Predictor.load(folder)
    assert not marker.exists()


def test_a_state_of_another_class_is_refused(tmp_path):
    model = Stateful()
    folder = model.save(tmp_path / "saved")
    config = json.loads(folder.joinpath("config.json").read_text())
    config["class"] = "egotraj_bench.predictors.classical:ConstantVelocity"
    folder.joinpath("config.json").write_text(json.dumps(config))
    with pytest.raises(CheckpointError, match="state.npz: does not hold a ConstantVelocity state"):
        Predictor.load(folder)
