"""The crowd simulator behind EgoSim-Crowd-v0: determinism and physical sanity of its truth."""

from __future__ import annotations

import os
import platform
import subprocess
import sys
import time

import numpy as np
import pytest

from egotraj_bench.egosim import crowd
from egotraj_bench.egosim.crowd import (
    CrowdConfig,
    CrowdRecording,
    Obstacles,
    crowd_stats,
    generate_crowd,
)

SHORT = CrowdConfig(n_steps=150, warmup_s=20.0)


@pytest.fixture(scope="module")
def default() -> CrowdRecording:
    """The default benchmark crowd, timed once (the time shows with `pytest -s`)."""
    start = time.perf_counter()
    rec = generate_crowd(seed=0)
    elapsed = time.perf_counter() - start
    print(f"\ngenerate_crowd(seed=0), default config: {elapsed:.2f} s")
    rec.info["elapsed_s"] = elapsed
    return rec


@pytest.fixture(scope="module")
def stats(default: CrowdRecording) -> dict[str, float]:
    result = crowd_stats(default)
    print("\n".join(f"  {k}: {v:.3f}" for k, v in result.items()))
    return result


def pair_distances(rec: CrowdRecording) -> np.ndarray:
    """Distances of every pair of people present at the same step, all steps together."""
    out = []
    present = rec.present
    for t in range(len(rec.positions)):
        who = np.flatnonzero(present[t])
        a, b = np.triu_indices(len(who), k=1)
        out.append(np.hypot(*(rec.positions[t, who[a]] - rec.positions[t, who[b]]).T))
    return np.concatenate(out)


def test_shapes_and_types(default: CrowdRecording) -> None:
    cfg = default.config
    t, p, two = default.positions.shape
    assert (t, two) == (cfg.n_steps, 2) and p > 100
    assert default.positions.dtype == np.float64 and default.robot.dtype == np.float64
    assert default.robot.shape == (t, 2) and default.robot_heading.shape == (t,)
    assert default.group_id.shape == (p,) and default.group_id.dtype == np.int64
    assert default.dt == pytest.approx(0.4)
    assert np.isfinite(default.robot).all() and np.isfinite(default.robot_heading).all()
    # NaN in x and y together, never one alone.
    assert np.array_equal(np.isnan(default.positions[..., 0]), np.isnan(default.positions[..., 1]))


def test_same_seed_same_arrays_different_seed_different() -> None:
    a, b, c = (generate_crowd(seed, SHORT) for seed in (7, 7, 8))
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.robot, b.robot)
    np.testing.assert_array_equal(a.group_id, b.group_id)
    assert a.positions.shape != c.positions.shape or not np.array_equal(
        a.positions, c.positions, equal_nan=True)
    assert not np.array_equal(a.robot, c.robot)


# Long enough for a last-bit difference in one force to grow into another crowd when the state
# is not put back on its grid (checked below), short enough to run in about 3 s.
CHAOTIC = CrowdConfig(n_steps=600, warmup_s=20.0)


def _positions_digest(rec: CrowdRecording) -> str:
    import hashlib

    return hashlib.sha256(np.ascontiguousarray(rec.positions).tobytes()).hexdigest()


def test_last_bit_differences_in_the_forces_do_not_change_the_crowd(monkeypatch) -> None:
    """What another CPU does to np.exp or a BLAS product: every acceleration one ulp larger.
    The grid erases it; without the grid the same nudge gives another crowd, so the test
    would catch a simulator that lost its rounding step."""
    reference = generate_crowd(3, CHAOTIC)
    exact = crowd._people_acceleration

    def nudged(*args, **kwargs):
        return exact(*args, **kwargs) * (1.0 + 2.0 ** -52)

    monkeypatch.setattr(crowd, "_people_acceleration", nudged)
    on_grid = generate_crowd(3, CHAOTIC)
    assert _positions_digest(on_grid) == _positions_digest(reference)
    np.testing.assert_array_equal(on_grid.robot_heading, reference.robot_heading)

    monkeypatch.setattr(crowd, "_on_grid", lambda value: value)
    off_grid = generate_crowd(3, CHAOTIC)
    monkeypatch.setattr(crowd, "_people_acceleration", exact)
    assert _positions_digest(off_grid) != _positions_digest(generate_crowd(3, CHAOTIC))


@pytest.mark.skipif(platform.machine() not in ("x86_64", "AMD64"), reason="OPENBLAS_CORETYPE names x86 kernels")
def test_the_crowd_is_the_same_with_another_blas_kernel() -> None:
    """The regression that made EgoSim-Crowd data differ between two machines: OpenBLAS
    picks its kernels by CPU, and the old simulator's `@` products took them."""
    script = ("import hashlib, numpy as np; from egotraj_bench.egosim.crowd import CrowdConfig, generate_crowd; "
              "rec = generate_crowd(3, CrowdConfig(n_steps=600, warmup_s=20.0)); "
              "print(hashlib.sha256(np.ascontiguousarray(rec.positions).tobytes()).hexdigest())")
    env = {**os.environ, "OPENBLAS_CORETYPE": "Prescott"}
    other = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, check=True)
    assert other.stdout.strip() == _positions_digest(generate_crowd(3, CHAOTIC))


def test_the_state_grid_is_exact() -> None:
    """Rounding to a power-of-two grid is exact arithmetic: grid points stay put, and every
    value moves by at most half a step."""
    values = np.array([0.0, 1.0, 12.345678901234, -3.0 * crowd.STATE_GRID, 19.99999999])
    rounded = crowd._on_grid(values)
    np.testing.assert_array_equal(crowd._on_grid(rounded), rounded)
    assert np.all(np.abs(rounded - values) <= crowd.STATE_GRID / 2)
    np.testing.assert_array_equal(rounded / crowd.STATE_GRID, np.round(rounded / crowd.STATE_GRID))


def test_walking_speeds_are_realistic(default: CrowdRecording, stats: dict[str, float]) -> None:
    assert 0.3 < stats["step_median_m"] < 0.7
    steps = np.hypot(*np.diff(default.positions, axis=0).transpose(2, 0, 1))
    steps = steps[~np.isnan(steps)]
    cfg = default.config
    assert steps.max() <= cfg.max_speed_factor * cfg.speed_max * cfg.dt + 0.1  # no teleports
    assert np.mean(steps > 0.1) > 0.9  # people walk, they do not loiter


def test_nobody_inside_obstacles(default: CrowdRecording) -> None:
    points = default.positions[default.present]
    assert default.obstacles.signed_distance(points).min() > -0.05
    assert default.obstacles.signed_distance(default.robot).min() > 0.0


def test_everyone_stays_in_the_hall(default: CrowdRecording) -> None:
    cfg = default.config
    points = default.positions[default.present]
    assert points[:, 0].min() >= 0.0 and points[:, 0].max() <= cfg.width
    assert points[:, 1].min() >= 0.0 and points[:, 1].max() <= cfg.height


def test_people_rarely_overlap(default: CrowdRecording) -> None:
    dist = pair_distances(default)
    assert np.mean(dist < 0.3) < 0.01
    assert np.mean(dist < 0.5) < 0.02


def test_people_keep_off_the_robot(default: CrowdRecording) -> None:
    dist = np.hypot(*(default.positions - default.robot[:, None, :]).transpose(2, 0, 1))
    dist = dist[~np.isnan(dist)]
    assert np.mean(dist < 0.5) < 0.001


def test_groups_walk_together(default: CrowdRecording, stats: dict[str, float]) -> None:
    gid = default.group_id
    groups, sizes = np.unique(gid[gid >= 0], return_counts=True)
    assert len(groups) > 20
    np.testing.assert_array_equal(groups, np.arange(len(groups)))  # dense ids
    assert sizes.min() >= 2 and sizes.max() <= 3
    assert stats["group_median_m"] < 1.5


def test_presence_is_one_long_interval(default: CrowdRecording) -> None:
    present = default.present
    padded = np.pad(present.astype(np.int8), ((1, 1), (0, 0)))
    starts = (np.diff(padded, axis=0) == 1).sum(axis=0)
    assert np.all(starts == 1)  # one contiguous interval per person, never empty
    assert np.mean(present.sum(axis=0) >= 20) > 0.8


def test_population_stays_in_range(default: CrowdRecording) -> None:
    count = default.present.sum(axis=1)
    assert np.percentile(count, 1) >= 5
    assert count.max() <= 25
    assert 10 <= np.median(count) <= 18


def test_robot_walks_through_the_hall(default: CrowdRecording, stats: dict[str, float]) -> None:
    cfg = default.config
    robot = default.robot
    assert robot[:, 0].min() > 0.0 and robot[:, 0].max() < cfg.width
    assert robot[:, 1].min() > 0.0 and robot[:, 1].max() < cfg.height
    steps = np.hypot(*np.diff(robot, axis=0).T)
    assert steps.max() <= cfg.robot_speed * cfg.dt + 0.05
    assert stats["robot_path_m"] > 0.4 * cfg.robot_speed * cfg.n_steps * cfg.dt
    assert 0.5 < np.mean(steps > 0.05) < 0.99  # mostly walking, sometimes standing
    # It covers the hall rather than circling one spot.
    assert np.ptp(robot[:, 0]) > 0.5 * cfg.width and np.ptp(robot[:, 1]) > 0.5 * cfg.height


def test_robot_faces_where_it_walks(default: CrowdRecording) -> None:
    move = np.diff(default.robot, axis=0)
    walking = np.hypot(move[:, 0], move[:, 1]) > 0.2
    heading = default.robot_heading[:-1][walking]
    facing = np.cos(np.arctan2(move[walking, 1], move[walking, 0]) - heading)
    assert np.median(facing) > 0.95 and np.mean(facing > 0.5) > 0.95


def test_obstacle_signed_distance() -> None:
    obstacles = Obstacles(circles=np.array([[0.0, 0.0, 1.0]]),
                          rectangles=np.array([[2.0, 0.0, 4.0, 1.0]]))
    points = np.array([[0.0, 2.0], [0.5, 0.0], [3.0, 0.5], [5.0, 0.5], [3.0, 3.0]])
    expected = np.array([[1.0, np.hypot(2.0, 1.0)], [-0.5, 1.5], [np.hypot(3.0, 0.5) - 1.0, -0.5],
                         [np.hypot(5.0, 0.5) - 1.0, 1.0], [np.hypot(3.0, 3.0) - 1.0, 2.0]])
    np.testing.assert_allclose(obstacles.signed_distance(points), expected)
    assert obstacles.signed_distance(points.reshape(5, 1, 2)).shape == (5, 1, 2)


@pytest.mark.parametrize("change", [
    {"dt": 0.35},
    {"group_size_probs": (0.5, 0.3, 0.1)},
    {"entries": ((3.0, 3.0), (20.0, 7.0))},
    {"robot_waypoints": ((30.0, 1.0), (2.0, 2.0))},
    {"max_population": 5},
])
def test_bad_config_is_refused(change: dict) -> None:
    with pytest.raises(ValueError):
        CrowdConfig(**change)
