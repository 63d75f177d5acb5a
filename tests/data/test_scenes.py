"""SceneSet views, subsets, padding and the Observation's lack of future."""

from __future__ import annotations

import numpy as np

from egotraj_bench.checker import synthetic_scenes
from egotraj_bench.data.scenes import Observation, concatenate


def test_observation_carries_no_future_or_clean_past():
    obs = synthetic_scenes(4).observation()
    assert isinstance(obs, Observation)
    for hidden in ("future", "past", "all_pred"):
        assert not hasattr(obs, hidden)


def test_subset_reorders_scenes_and_rebuilds_index():
    scenes = synthetic_scenes(6, seed=2)
    sub = scenes.subset([4, 1])
    assert sub.num_scenes == 2
    np.testing.assert_array_equal(sub.num_peds, scenes.num_peds[[4, 1]])
    np.testing.assert_array_equal(sub.all_obs[sub.scene_rows(0)], scenes.all_obs[scenes.scene_rows(4)])
    np.testing.assert_array_equal(sub.all_pred[sub.scene_rows(1)], scenes.all_pred[scenes.scene_rows(1)])
    assert sub.seq_start_end[0, 0] == 0 and sub.seq_start_end[-1, 1] == sub.num_agents


def test_padding_round_trip_and_mask():
    scenes = synthetic_scenes(5, seed=4)
    obs = scenes.observation()
    padded = obs.padded(max_agents=7)
    assert padded.history.shape == (5, 7, 8, 2)
    np.testing.assert_array_equal(padded.agent_mask.sum(axis=1), scenes.num_peds)
    np.testing.assert_array_equal(padded.unpad(padded.history), obs.history)
    assert (padded.history[~padded.agent_mask] == 0).all()


def test_batches_cover_every_scene_once():
    scenes = synthetic_scenes(11)
    seen = np.concatenate([index for index, _ in scenes.batches(4)])
    np.testing.assert_array_equal(seen, np.arange(11))
    index, obs = next(iter(scenes.batches(4)))
    np.testing.assert_array_equal(obs.scene_ids, index)


def test_concatenate_offsets_rows():
    a, b = synthetic_scenes(3, seed=0), synthetic_scenes(2, seed=1)
    joined = concatenate([a, b])
    assert joined.num_scenes == 5 and joined.num_agents == a.num_agents + b.num_agents
    np.testing.assert_array_equal(joined.all_obs[joined.scene_rows(3)], b.all_obs[b.scene_rows(0)])
