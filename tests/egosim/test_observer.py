"""Observer pose: heading from the smoothed path, held while standing."""

from __future__ import annotations

import math

import numpy as np

from egotraj_bench.egosim.observer import (
    ObserverConfig,
    head_wobble,
    heading_from_path,
    observer_pose,
)


def test_heading_follows_the_walking_direction():
    t = np.arange(20)[:, None] * 0.4
    path = np.hstack([t * np.cos(0.7), t * np.sin(0.7)])
    np.testing.assert_allclose(heading_from_path(path, 0.4, ObserverConfig()), 0.7, atol=1e-9)


def test_heading_is_held_while_standing():
    path = np.zeros((20, 2))
    path[:10, 1] = np.arange(10) * 0.5  # walk north, then stand
    path[10:, 1] = path[9, 1]
    heading = heading_from_path(path, 0.4, ObserverConfig(smoothing_steps=0.0))
    assert np.allclose(heading[:9], math.pi / 2)
    assert np.allclose(heading[12:], math.pi / 2)


def test_before_moving_the_first_moving_heading_is_used():
    path = np.zeros((20, 2))
    path[10:, 0] = -np.arange(10) * 0.5  # stand, then walk west
    heading = heading_from_path(path, 0.4, ObserverConfig(smoothing_steps=0.0))
    assert np.allclose(np.abs(heading), math.pi)


def test_head_wobble_has_the_configured_spread_and_a_known_heading_wins():
    wobble = head_wobble(20000, ObserverConfig(head_yaw_std_deg=10.0), np.random.default_rng(0))
    assert abs(math.degrees(wobble.std()) - 10.0) < 1.0
    pose = observer_pose(np.zeros((5, 2)), 0.4, ObserverConfig(), heading=np.full(5, 1.0))
    assert np.allclose(pose.heading, 1.0) and pose.present.all()
