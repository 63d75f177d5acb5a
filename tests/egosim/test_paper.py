"""The paper's Table I beside a split's statistics (`simulate --compare-paper`)."""

from __future__ import annotations

import numpy as np
import pytest

from egotraj_bench.data.scenes import COL_VALID, from_clean_windows
from egotraj_bench.egosim.paper import TABLE_I, compare, format_comparisons, paper_row


def two_scenes(offset_m: float, invalid_steps: int):
    """Two scenes (one non-ego row and one ego row each); non-ego rows off by `offset_m` in x at
    every history step, `invalid_steps` of their 8 steps invalid; ego rows clean."""
    base = from_clean_windows(np.zeros((4, 20, 2), dtype=np.float32), np.array([[0, 2], [2, 4]]))
    obs = base.all_obs.copy()
    is_ego = np.array([False, True, False, True])
    for row in (0, 2):
        obs[row, :, 0] = offset_m
        obs[row, :invalid_steps, COL_VALID] = 0.0
    return type(base)(obs, base.all_pred, base.seq_start_end, is_ego, {})


def test_compare_reads_the_non_ego_rows_by_hand():
    scenes = two_scenes(offset_m=2.0, invalid_steps=4)
    scenes.all_obs[2, :4, 0] = 4.0  # row 2: 4 m off on its first 4 steps, 2 m after
    c = compare(scenes, "Hotel")
    assert c.rows == 2
    assert c.noisy_rate == pytest.approx(8 / 16)  # ego rows left out (they would halve it)
    assert c.mean_distance == pytest.approx((8 * 2 + 4 * 4 + 4 * 2) / 16)
    assert c.mean_squared_distance == pytest.approx((8 * 4 + 4 * 16 + 4 * 4) / 16)


@pytest.mark.parametrize(("offset", "invalid", "rate_ok", "distance_ok"), [
    (4.55, 4, True, True),  # 0.50 vs 0.51
    (4.55 * 1.19, 4, True, True),
    (4.55 * 1.21, 4, True, False),
    (4.55 * 0.79, 4, True, False),
    (4.55, 3, False, True),  # 0.375: 0.135 off
    (4.55, 5, False, True),  # 0.625
])
def test_bands_on_the_hotel_row(offset, invalid, rate_ok, distance_ok):
    c = compare(two_scenes(offset, invalid), "Hotel")
    assert c.noisy_rate_ok == rate_ok
    assert c.history_ok(c.mean_distance) == distance_ok
    assert c.passed == (rate_ok and distance_ok)
    # The same offsets squared (about 21 m^2 and more) fail the band: the readings differ.
    assert not c.history_ok(c.mean_squared_distance)


def test_paper_rows_of_benchmark_ids():
    assert paper_row("EgoSim-ETH-Zara1-v2") == "Zara1" and paper_row("EgoSim-ETH-ETH-v1") == "ETH"
    assert paper_row("EgoSim-Crowd-v2") == "EgoTraj-TBD"
    assert paper_row("ETH-UCY-v0") is None and paper_row("EgoSim-ETH-v2") is None  # a suite: its members have rows
    assert TABLE_I["Univ"] == (0.45, 2.47) and TABLE_I["EgoTraj-TBD"] == (0.37, 0.66)
    with pytest.raises(KeyError):
        compare(two_scenes(1.0, 1), "TBD")


def test_format_marks_pass_and_fail():
    good = compare(two_scenes(0.66, 3), "EgoTraj-TBD")  # 0.375 and 0.66 m
    bad = compare(two_scenes(0.66, 6), "EgoTraj-TBD")  # 0.75
    text = format_comparisons([("EgoSim-Crowd-v2", "train", good), ("EgoSim-Crowd-v2", "test", bad)])
    lines = text.splitlines()
    assert lines[1].endswith("pass") and lines[2].endswith("FAIL")
    assert "0.375" in lines[1] and "0.37" in lines[1]
