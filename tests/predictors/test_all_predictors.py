"""Every registered predictor passes the shared checks (shapes, NaN, determinism, batching and
padding independence, save/load).

A new predictor is tested by registering it. Learned predictors train here with their
`test` budget (a few steps on synthetic scenes).
"""

from __future__ import annotations

import numpy as np
import pytest

import egotraj_bench as eb
from egotraj_bench.checker import (
    check_batch_invariance,
    check_determinism,
    check_predictor,
    check_save_load,
    round_trip_predictions,
    run_checks,
    synthetic_scenes,
)
from egotraj_bench.predictor import Predictor, pack_state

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


@pytest.mark.parametrize("name", NAMES)
def test_an_unknown_config_key_is_refused_not_recorded(name):
    """A misspelt key (`windw=3`) must fail, not enter the job key and change nothing."""
    with pytest.raises(TypeError, match=r"unknown config \['no_such_key'\]"):
        eb.make_predictor(name, no_such_key=1)


def test_cofe_table_matches_the_classes():
    """The `+cofe` / `+cofe-fv` entries of egotraj_bench/builtin.py are what the classes imply."""
    from egotraj_bench.predictors.cofe import cofe_variants

    from egotraj_bench.registry import predictor_registry

    table = {name: predictor_registry.spec(name).kwargs["mode"] for name in NAMES if name.endswith("+cofe")}
    bases = [name for name in NAMES if "+cofe" not in name]
    derived = {name: kwargs["mode"] for name, _, kwargs in cofe_variants(names=bases)}
    assert derived == table
    first_valid = {name for name in NAMES if name.endswith("+cofe-fv")}
    assert first_valid == {f"{name}-fv" for name, mode in table.items() if mode == "e2e"}


def test_checker_catches_padding_dependence():
    """A predictor whose output depends on the batch's largest scene is reported."""

    class PaddingLeak(eb.Predictor):
        def predict(self, obs, k):
            shift = float(obs.num_peds.max())
            return eb.Prediction(np.full((obs.num_agents, k, 12, 2), shift))

    problems = check_predictor(PaddingLeak())
    assert any("padded beside a larger scene" in p for p in problems)


class Jitter(eb.Predictor):
    """Candidates from an unseeded global random source: not deterministic."""

    def predict(self, obs, k):
        last = np.asarray(obs.history, dtype=np.float64)[:, -1]
        paths = np.repeat(last[:, None, None], 12, axis=2) + np.random.normal(size=(obs.num_agents, 1, 12, 2))
        return eb.Prediction(np.repeat(paths, k, axis=1))


def test_each_check_runs_alone():
    scenes = synthetic_scenes(6)
    cv = eb.make_predictor("cv")
    assert check_determinism(cv, scenes) == [] and check_batch_invariance(cv, scenes) == []
    assert check_save_load(cv, scenes, k=3) == []
    assert check_determinism(Jitter(), scenes) == ["not deterministic: two predictions after seed(0) differ"]


def test_run_checks_names_every_check_and_skips_what_does_not_apply():
    results = {result.name: result for result in run_checks("cv")}
    assert list(results) == ["fit", "shapes", "determinism", "batch_invariance", "padding_invariance", "save_load"]
    assert results["fit"].skipped and all(r.status == "ok" for name, r in results.items() if name != "fit")

    class PerBatchNoise(Jitter):
        batch_invariant = False

    results = {result.name: result for result in run_checks(PerBatchNoise())}
    assert results["batch_invariance"].skipped and results["padding_invariance"].skipped
    assert results["determinism"].problems and results["shapes"].status == "ok"
