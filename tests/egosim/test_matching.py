"""Matching to truth: Hungarian on position/velocity/acceleration, validity rules, filling."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import interp1d

from egotraj_bench.egosim.matching import (
    MatchingConfig,
    assign,
    fill_invalid,
    match_window,
    speed_valid,
)


def test_fill_matches_scipy_slinear_with_extrapolation_and_nearest_for_one_step():
    rng = np.random.default_rng(0)
    values = rng.normal(size=(300, 8, 2))
    valid = rng.random((300, 8)) < 0.45
    valid[:, 4] = True
    valid[:5] = False
    valid[:5, 2] = True  # a single valid step
    filled = fill_invalid(values, valid)
    for row in range(300):
        idx = np.flatnonzero(valid[row])
        if len(idx) == 1:
            expected = np.repeat(values[row, idx], 8, axis=0)
        else:
            expected = interp1d(idx, values[row, idx], kind="slinear", axis=0, fill_value="extrapolate")(np.arange(8))
        np.testing.assert_allclose(filled[row], expected, atol=1e-12)


def test_assignment_prefers_the_track_that_moves_like_the_agent():
    t = np.arange(8)[:, None] * 0.4
    agent_a = np.hstack([t * 1.0, 0 * t])
    agent_b = np.hstack([t * 1.0, 0 * t + 1.5])
    tracks = np.stack([agent_b + 0.1, agent_a - 0.1])
    chosen = assign(tracks, np.stack([agent_a, agent_b]), 0.4, MatchingConfig())
    assert chosen.tolist() == [1, 0]


def test_far_tracks_are_not_matched():
    t = np.arange(8)[:, None] * 0.4
    agent = np.hstack([t, 0 * t])
    chosen = assign((agent + 5.0)[None], agent[None], 0.4, MatchingConfig(max_distance=2.0))
    assert chosen.tolist() == [-1]


def test_a_jump_faster_than_the_speed_limit_is_invalid():
    history = np.zeros((1, 8, 2))
    history[0, :, 0] = np.arange(8) * 0.4  # 1 m/s
    history[0, 5, 0] += 2.0  # a wild detection
    valid = speed_valid(history, np.ones((1, 8), dtype=bool), 0.4, 2.0)
    assert valid[0].tolist() == [True] * 5 + [False] + [True] * 2
    assert speed_valid(history, np.ones((1, 8), dtype=bool), 0.4, None).all()


def window(track_pos: np.ndarray, area: float = 500.0):
    k = track_pos.shape[0]
    return dict(track_pos=track_pos, track_source=np.zeros((k, 8), dtype=int),
                track_area=np.full((k, 8), area), track_pixels=np.zeros((k, 8, 2)))


@pytest.mark.parametrize("detected_steps, kept", [(2, False), (3, True)])
def test_agents_need_three_valid_steps(detected_steps: int, kept: bool):
    t = np.arange(8)[:, None] * 0.4
    clean = np.hstack([t, 0 * t])[None]
    track = clean.copy()
    track[0, detected_steps:] = np.nan
    match = match_window(**window(track), clean=clean, agents=np.array([0]), dt=0.4,
                         config=MatchingConfig(min_detections=1))
    assert (len(match.agent) == 1) is kept
    if kept:
        assert match.valid[0].tolist() == [True] * 3 + [False] * 5
        np.testing.assert_allclose(match.history[0], clean[0], atol=1e-12)  # linear motion extrapolates exactly


def test_small_visible_area_is_invalid():
    t = np.arange(8)[:, None] * 0.4
    clean = np.hstack([t, 0 * t])[None]
    match = match_window(**window(clean.copy(), area=50.0), clean=clean, agents=np.array([0]), dt=0.4,
                         config=MatchingConfig())
    assert len(match.agent) == 0


def test_matching_off_uses_identities_and_keeps_every_detection():
    t = np.arange(8)[:, None] * 0.4
    clean = np.hstack([t, 0 * t])[None]
    track = clean + 10.0  # far away: the Hungarian gate would refuse it
    match = match_window(**window(track, area=1.0), clean=clean, agents=np.array([0]), dt=0.4,
                         config=MatchingConfig(), enabled=False)
    assert len(match.agent) == 1 and match.valid.all()
