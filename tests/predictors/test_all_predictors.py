"""Every registered predictor passes the shared checks (shapes, NaN, determinism, save/load).

A new predictor is tested by registering it. Learned predictors train here with their
`test` budget (a few steps on synthetic scenes).
"""

from __future__ import annotations

import numpy as np
import pytest

import egotraj_bench as eb
from predictors.base import check_prediction
from predictors.check import check_predictor, synthetic_scenes

NAMES = eb.list_predictors()


@pytest.mark.parametrize("name", NAMES)
def test_predictor_passes_the_checker(name):
    assert check_predictor(name) == []


@pytest.mark.parametrize("name", NAMES)
def test_padding_rows_of_other_scenes_do_not_matter(name):
    """A scene's prediction is the same alone or batched with a larger scene."""
    model = eb.make_predictor(name)
    if not model.batch_invariant:
        pytest.skip(f"{name} draws its sampling noise per batch; its own tests fix the noise and check padding")
    scenes = synthetic_scenes(6, seed=5, max_agents=6)
    if model.learned:
        model.fit(scenes, scenes, seed=0, budget="test")
    small = int(np.argmin(scenes.num_peds))
    large = int(np.argmax(scenes.num_peds))
    model.seed(0)
    alone = check_prediction(model.predict(scenes.observation([small]), 3), scenes.observation([small]), 3, name)
    model.seed(0)
    both_obs = scenes.observation([small, large])
    both = check_prediction(model.predict(both_obs, 3), both_obs, 3, name)
    np.testing.assert_allclose(both.trajectories[: scenes.num_peds[small]], alone.trajectories, atol=1e-5)


def test_cofe_table_matches_the_classes():
    """The static `+cofe` table of predictors/__init__.py is what `cofe_variants` derives."""
    import predictors
    from predictors.cofe import cofe_variants

    bases = [name for name in predictors.BUILTIN if "+cofe" not in name]
    derived = {name: kwargs["mode"] for name, _, kwargs in cofe_variants(names=bases)}
    assert derived == {f"{base}+cofe": mode for base, mode in predictors.COFE_MODES.items()}
