"""Validation of the same weights twice gives the same numbers (the schedule study's "less noisy
validation", issue 40): the val subset is fixed by `val_seed`, and every model's sampling noise
is reseeded by `validate`, so epoch-to-epoch changes of the val curve are the weights' alone; and
validating draws nothing from the random streams training uses, so validating less often (an
overhead cut the study weighs) would train the same weights."""

from __future__ import annotations

import random

import numpy as np
import pytest
import torch
from egotraj_bench.predictors import training

from egotraj_bench import benchmarks
from egotraj_bench.registry import make_predictor

LEARNED = ("vrnn", "ac-vrnn", "sgnet", "tutr", "moflow", "biflow", "tutr+cofe")


@pytest.mark.parametrize("name", LEARNED)
def test_validating_the_same_weights_twice_gives_the_same_numbers(folder_benchmark, name):
    bench = benchmarks.get(folder_benchmark)
    train, val = bench.load("train"), bench.load("val")
    predictor = make_predictor(name).fit(train, val, budget="test", use_cache=False, progress=False)
    first = predictor.validate(val, seed=0, batch_size=4)
    predictor.predict(val.observation(), 20)  # draws noise in between, as training steps do
    second = predictor.validate(val, seed=0, batch_size=4)
    assert first == second and all(np.isfinite(list(first.values())))


@pytest.mark.parametrize("name", LEARNED)
def test_validating_leaves_the_training_streams_alone(folder_benchmark, name):
    """Training draws from torch's, numpy's and python's global generators (dropout, latent
    samples, flow times) and the trainer's own data generator; `validate` draws from the
    predictor's own, reseeded generators only."""
    bench = benchmarks.get(folder_benchmark)
    train, val = bench.load("train"), bench.load("val")
    predictor = make_predictor(name).fit(train, val, budget="test", use_cache=False, progress=False)
    torch.manual_seed(123)
    np.random.seed(123)
    random.seed(123)
    before = (torch.get_rng_state().clone(), np.random.get_state()[1].copy(), random.getstate())
    predictor.validate(val, seed=0, batch_size=4)
    after = (torch.get_rng_state(), np.random.get_state()[1], random.getstate())
    assert torch.equal(before[0], after[0]) and np.array_equal(before[1], after[1]) and before[2] == after[2]


def test_the_validation_subset_is_fixed_by_its_seed(folder_benchmark):
    val = benchmarks.get(folder_benchmark).load("val")
    config = training.TrainConfig(val_max_scenes=3, val_seed=0)
    a, b = training._validation_subset(val, config), training._validation_subset(val, config)
    assert a.num_scenes == 3 and np.array_equal(a.future, b.future)
    assert training._validation_subset(val, training.TrainConfig(val_max_scenes=None)) is val
