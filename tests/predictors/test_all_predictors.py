"""Every registered predictor passes the shared checks (shapes, NaN, determinism, batching and
padding independence, save/load).

A new predictor is tested by registering it. Learned predictors train here with their
`test` budget (a few steps on synthetic scenes).
"""

from __future__ import annotations

import numpy as np
import pytest

import egotraj_bench as eb
from egotraj_bench.checker import check_predictor

NAMES = eb.list_predictors()


@pytest.mark.parametrize("name", NAMES)
def test_predictor_passes_the_checker(name):
    assert check_predictor(name) == []


def test_cofe_table_matches_the_classes():
    """The static `+cofe` table of predictors/__init__.py is what `cofe_variants` derives."""
    import egotraj_bench.predictors as predictors
    from egotraj_bench.predictors.cofe import cofe_variants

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
