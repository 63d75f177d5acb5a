"""Noise statistics on a hand-made split."""

from __future__ import annotations

import numpy as np

from egotraj_bench.data.scenes import COL_VALID, from_clean_windows
from egotraj_bench.egosim.stats import format_statistics, noise_statistics


def test_statistics_by_hand():
    windows = np.zeros((4, 20, 2), dtype=np.float32)
    base = from_clean_windows(windows, np.array([[0, 2], [2, 4]]))
    obs = base.all_obs.copy()
    obs[0, :4, COL_VALID] = 0.0  # row 0: 4 invalid steps
    obs[0, :, 0] = 1.0  # row 0: 1 m off at every step
    obs[2, :2, COL_VALID] = 0.0  # row 2: 2 invalid steps
    is_ego = np.array([False, True, False, True])
    strata = {"occluded": np.array([2, 0, 0, 0]), "out_of_view": np.array([0, 0, 2, 0]),
              "id_switch": np.array([True, False, False, False]), "loc_error": np.array([1.0, 0, 0, 0], np.float32),
              "range": np.array([3.0, 0, 5.0, 0], np.float32)}
    scenes = type(base)(obs, base.all_pred, base.seq_start_end, is_ego, strata)
    stats = noise_statistics(scenes)
    assert stats["scenes"] == 2
    assert stats["all"]["rows"] == 4 and stats["non_ego"]["rows"] == 2
    assert np.isclose(stats["all"]["noisy_rate"], 6 / 32)
    assert np.isclose(stats["non_ego"]["noisy_rate"], 6 / 16)
    assert np.isclose(stats["all"]["history_error"], 8 / 32)
    assert np.isclose(stats["non_ego"]["history_error_valid"], 4 / 10)
    obs[2, :, 1] = 2.0  # row 2: 2 m off at every step: squared errors 1 (row 0) and 4 (row 2)
    squared = noise_statistics(type(base)(obs, base.all_pred, base.seq_start_end, is_ego, strata))["non_ego"]
    assert np.isclose(squared["history_squared_error"], (8 * 1 + 8 * 4) / 16)
    assert np.isclose(squared["history_error"], (8 * 1 + 8 * 2) / 16)
    assert np.isclose(stats["non_ego"]["id_switch_share"], 0.5)
    assert np.isclose(stats["non_ego"]["label_share"]["occluded"], 0.5)
    assert np.isclose(stats["all"]["label_share"]["out_of_view"], 0.25)
    text = format_statistics(stats, title="t")
    assert "FPV noisy rate" in text and "non-ego" in text and "history sq. error (m^2)" in text
