"""Every registered predictor passes the shared checks (shapes, NaN, determinism, batching and
padding independence, save/load).

A new predictor is tested by registering it. Learned predictors train here with their
`test` budget (a few steps on synthetic scenes).
"""

from __future__ import annotations

import numpy as np
import pytest

import egotraj_bench as eb
from predictors.base import Predictor, pack_state
from predictors.check import check_predictor, round_trip_predictions, synthetic_scenes

NAMES = eb.list_predictors()


@pytest.mark.parametrize("name", NAMES)
def test_predictor_passes_the_checker(name):
    assert check_predictor(name) == []


@pytest.mark.parametrize("name", NAMES)
def test_save_load_round_trip_is_exact_and_pickle_free(name, tmp_path):
    """Same state and bit-identical predictions after save/load; learned ones reuse the
    checker's cached `test` run of this session."""
    model = eb.make_predictor(name)
    scenes = synthetic_scenes()
    if model.learned:
        model.fit(scenes, scenes, seed=0, budget="test", progress=False)
    folder = tmp_path / "saved"
    first, second = round_trip_predictions(model, scenes.observation(), 20, folder)
    assert sorted(p.name for p in folder.iterdir()) == ["config.json", "state.npz"]
    for field in ("trajectories", "scores", "history"):
        a, b = getattr(first, field), getattr(second, field)
        assert (a is None) == (b is None), field
        if a is not None:
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=field)
    loaded = Predictor.load(folder)
    assert type(loaded) is type(model) and loaded.get_config() == model.get_config()
    tree, arrays = pack_state(model.state())
    tree_back, arrays_back = pack_state(loaded.state())
    assert tree_back == tree and len(arrays_back) == len(arrays)
    for a, b in zip(arrays, arrays_back, strict=True):
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)


def test_cofe_table_matches_the_classes():
    """The static `+cofe` table of predictors/__init__.py is what `cofe_variants` derives."""
    import predictors
    from predictors.cofe import cofe_variants

    bases = [name for name in predictors.BUILTIN if "+cofe" not in name]
    derived = {name: kwargs["mode"] for name, _, kwargs in cofe_variants(names=bases)}
    assert derived == {f"{base}+cofe": mode for base, mode in predictors.COFE_MODES.items()}


def test_checker_catches_padding_dependence():
    """A predictor whose output depends on the batch's largest scene is reported."""

    class PaddingLeak(eb.Predictor):
        def predict(self, obs, k):
            shift = float(obs.num_peds.max())
            return eb.Prediction(np.full((obs.num_agents, k, 12, 2), shift))

    problems = check_predictor(PaddingLeak())
    assert any("padded beside a larger scene" in p for p in problems)
