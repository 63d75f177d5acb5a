"""Classical predictors against hand-computed references and an independent Kalman loop."""

from __future__ import annotations

import json

import numpy as np
import pytest
from egotraj_bench.predictors.classical import (
    ConstantVelocity,
    InterpolatedConstantVelocity,
    KalmanCV,
    interpolate_history,
)

from egotraj_bench.data.scenes import Observation
from egotraj_bench.predictor import Predictor, check_prediction

DT = 0.4
FUTURE = np.arange(1, 13, dtype=np.float64)
PREDICTORS = [ConstantVelocity, InterpolatedConstantVelocity, KalmanCV]


def make_obs(history: np.ndarray, valid: np.ndarray | None = None) -> Observation:
    """One scene holding every row; `valid` defaults to all True."""
    history = np.asarray(history, dtype=np.float32).reshape(-1, 8, 2)
    n = history.shape[0]
    valid = np.ones((n, 8), dtype=bool) if valid is None else np.asarray(valid, dtype=bool).reshape(n, 8)
    return Observation(
        history=history, valid=valid, is_ego=np.zeros(n, dtype=bool),
        seq_start_end=np.array([[0, n]], dtype=np.int64), scene_ids=np.zeros(1, dtype=np.int64),
    )


def walker(start: tuple[float, float], step: tuple[float, float]) -> np.ndarray:
    """Positions [20, 2] of a constant-velocity walker: steps 0..7 past, 8..19 future."""
    t = np.arange(20, dtype=np.float64)[:, None]
    return np.asarray(start)[None, :] + t * np.asarray(step)[None, :]


def mask(valid_steps: list[int]) -> np.ndarray:
    out = np.zeros(8, dtype=bool)
    out[valid_steps] = True
    return out


def mixed_obs() -> Observation:
    """Moving, stationary, one-valid-step, all-invalid and gappy agents together."""
    rng = np.random.default_rng(3)
    moving = walker((1.0, 2.0), (0.5, -0.2))[:8]
    still = np.full((8, 2), 3.0)
    noisy = moving + rng.normal(scale=0.05, size=(8, 2))
    history = np.stack([moving, still, noisy, noisy, noisy, moving])
    valid = np.stack([np.ones(8, bool), np.ones(8, bool), mask([4]), np.zeros(8, bool),
                      mask([0, 2, 3, 6]), mask([0, 1, 2, 3, 4])])
    return make_obs(history, valid)


# ------------------------------------------------------------------ nominal references
@pytest.mark.parametrize("cls", PREDICTORS)
def test_straight_walker_is_predicted_exactly(cls: type[Predictor]) -> None:
    track = walker((1.0, 2.0), (0.5, -0.2))
    pred = cls().predict(make_obs(track[:8]), 1)
    atol = 1e-3 if cls is KalmanCV else 1e-5
    np.testing.assert_allclose(pred.trajectories[0, 0], track[8:], atol=atol)


def test_cv_uses_last_valid_steps() -> None:
    history = np.full((8, 2), 100.0)  # garbage at invalid steps
    history[:5] = [[0, 0], [1, 0], [2, 0], [3, 0], [4, 1]]
    pred = ConstantVelocity().predict(make_obs(history, mask([0, 1, 2, 3, 4])), 1)
    # v = (4,1)-(3,0) = (1,1) per step, from step 4: step 7+j is 3+j steps ahead.
    expected = np.array([4.0, 1.0]) + (3.0 + FUTURE)[:, None] * np.array([1.0, 1.0])
    np.testing.assert_allclose(pred.trajectories[0, 0], expected, atol=1e-6)
    np.testing.assert_allclose(pred.trajectories[0, 0, [0, -1]], [[8, 5], [19, 16]], atol=1e-6)


def test_cv_divides_by_the_gap_between_valid_steps() -> None:
    history = np.full((8, 2), -50.0)
    history[2], history[5] = [2.0, 0.0], [5.0, 3.0]
    pred = ConstantVelocity().predict(make_obs(history, mask([2, 5])), 1)
    # v = ((5,3)-(2,0))/3 = (1,1); first future step is 3 steps after step 5.
    np.testing.assert_allclose(pred.trajectories[0, 0, 0], [8.0, 6.0], atol=1e-6)
    np.testing.assert_allclose(pred.trajectories[0, 0, -1], [19.0, 17.0], atol=1e-6)


def test_cv_window_least_squares() -> None:
    history = np.zeros((8, 2))
    history[:5, 0] = [0.0, 9.0, 2.0, 3.0, 5.0]
    pred = ConstantVelocity(window=3).predict(make_obs(history, mask([0, 1, 2, 3, 4])), 1)
    # Slope over steps 2,3,4 of x = 2,3,5 is 1.5; from x = 5 at step 4, 4 steps to step 8.
    np.testing.assert_allclose(pred.trajectories[0, 0, 0], [11.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(pred.trajectories[0, 0, -1], [27.5, 0.0], atol=1e-6)


def test_cv_single_valid_step_stays_put() -> None:
    history = np.arange(16, dtype=np.float64).reshape(8, 2)
    pred = ConstantVelocity().predict(make_obs(history, mask([3])), 1)
    np.testing.assert_allclose(pred.trajectories[0, 0], np.tile(history[3], (12, 1)), atol=1e-6)


def test_all_invalid_uses_filled_history() -> None:
    track = walker((0.0, 1.0), (0.3, 0.1))[:8]
    for cls in PREDICTORS:
        none_valid = cls().predict(make_obs(track, np.zeros(8, bool)), 3)
        all_valid = cls().predict(make_obs(track), 3)
        np.testing.assert_allclose(none_valid.trajectories, all_valid.trajectories)


def test_interpolation_fills_a_hole() -> None:
    history = np.full((1, 8, 2), 99.0)
    history[0, [0, 1, 2, 5, 6, 7]] = [[0, 0], [1, 0], [2, 0], [8, 3], [9, 3], [10, 3]]
    filled = interpolate_history(history, mask([0, 1, 2, 5, 6, 7])[None])
    np.testing.assert_allclose(filled[0, 3:5], [[4.0, 1.0], [6.0, 2.0]])
    np.testing.assert_allclose(filled[0, [0, 1, 2, 5, 6, 7]], history[0, [0, 1, 2, 5, 6, 7]])


def test_interpolation_holds_the_ends_and_matches_np_interp() -> None:
    history = np.full((1, 8, 2), 99.0)
    history[0, 1:6] = [[1, 1], [2, 1], [3, 1], [4, 1], [5, 2]]
    valid = mask([1, 2, 3, 4, 5])
    filled = interpolate_history(history, valid[None])
    np.testing.assert_allclose(filled[0, 0], [1, 1])
    np.testing.assert_allclose(filled[0, 6:], [[5, 2], [5, 2]])
    pred = InterpolatedConstantVelocity().predict(make_obs(history, valid), 1)
    np.testing.assert_allclose(pred.trajectories[0, 0], np.tile([5.0, 2.0], (12, 1)), atol=1e-6)

    rng = np.random.default_rng(0)
    hist = rng.normal(size=(50, 8, 2))
    valid = rng.random((50, 8)) < 0.5
    valid[:, 0] |= ~valid.any(axis=1)
    got = interpolate_history(hist, valid)
    t = np.arange(8)
    for i in range(50):
        for d in range(2):
            np.testing.assert_allclose(got[i, :, d], np.interp(t, t[valid[i]], hist[i, valid[i], d]))


def test_interp_cv_extrapolates_from_interpolated_last_steps() -> None:
    history = np.full((8, 2), 7.0)
    history[:6] = walker((0.0, 0.0), (1.0, 0.0))[:6]
    history[7] = [9.0, 2.0]
    pred = InterpolatedConstantVelocity().predict(make_obs(history, mask([0, 1, 2, 3, 4, 5, 7])), 1)
    # Step 6 filled as the mean of (5,0) and (9,2) = (7,1); v = (2,1) per step from (9,2).
    expected = np.array([9.0, 2.0]) + FUTURE[:, None] * np.array([2.0, 1.0])
    np.testing.assert_allclose(pred.trajectories[0, 0], expected, atol=1e-6)


# ------------------------------------------------------------------ Kalman reference
def reference_kalman(history: np.ndarray, valid: np.ndarray, q: float, r: float,
                     v_std: float) -> np.ndarray:
    """Straightforward per-agent loop: predict every step, update at valid steps, 12 ahead."""
    f = np.array([[1, 0, DT, 0], [0, 1, 0, DT], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=np.float64)
    g = np.array([[DT**2 / 2, 0], [0, DT**2 / 2], [DT, 0], [0, DT]])
    qm = q**2 * g @ g.T
    h = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]])
    rm = r**2 * np.eye(2)
    steps = np.flatnonzero(valid) if valid.any() else np.arange(8)
    x = np.array([history[steps[0], 0], history[steps[0], 1], 0.0, 0.0])
    p = np.diag([r**2, r**2, v_std**2, v_std**2])
    for t in range(steps[0] + 1, 8):
        x = f @ x
        p = f @ p @ f.T + qm
        if t in steps:
            s = h @ p @ h.T + rm
            gain = p @ h.T @ np.linalg.inv(s)
            x = x + gain @ (history[t] - h @ x)
            p = (np.eye(4) - gain @ h) @ p
    out = []
    for _ in range(12):
        x = f @ x
        out.append(x[:2].copy())
    return np.array(out)


def test_kalman_skips_invalid_steps_like_a_plain_loop() -> None:
    rng = np.random.default_rng(1)
    n = 12
    base = np.cumsum(rng.normal(scale=0.4, size=(n, 8, 2)), axis=1)
    valid = rng.random((n, 8)) < 0.6
    valid[0], valid[1] = False, mask([5])
    garbage = np.where(valid[..., None], base, rng.normal(scale=30.0, size=base.shape))
    predictor = KalmanCV(q=0.7, r=0.2, init_velocity_std=3.0)
    pred = predictor.predict(make_obs(garbage, valid), 1)
    for i in range(n):
        expected = reference_kalman(garbage[i].astype(np.float32).astype(np.float64), valid[i], 0.7, 0.2, 3.0)
        np.testing.assert_allclose(pred.trajectories[i, 0], expected, atol=1e-5)
    # Values at invalid steps never matter.
    other = np.where(valid[..., None], base, 0.0)
    again = predictor.predict(make_obs(other, valid), 1)
    np.testing.assert_allclose(again.trajectories[2:], pred.trajectories[2:], atol=1e-5)


def test_kalman_single_valid_step_stays_put() -> None:
    history = np.arange(16, dtype=np.float64).reshape(8, 2)
    pred = KalmanCV().predict(make_obs(history, mask([6])), 1)
    np.testing.assert_allclose(pred.trajectories[0, 0], np.tile(history[6], (12, 1)), atol=1e-6)


# ------------------------------------------------------------------ fan and scores
@pytest.mark.parametrize("cls", PREDICTORS)
def test_k1_is_the_nominal_and_first_candidate(cls: type[Predictor]) -> None:
    obs = mixed_obs()
    one = cls().predict(obs, 1)
    many = cls().predict(obs, 20)
    np.testing.assert_array_equal(many.trajectories[:, :1], one.trajectories)
    np.testing.assert_array_equal(np.argmax(many.scores, axis=1), np.zeros(obs.num_agents))
    # Candidates are already in score order, so a smaller K is a prefix of a larger one.
    np.testing.assert_array_equal(cls().predict(obs, 5).trajectories, many.trajectories[:, :5])
    assert (np.diff(many.scores, axis=1) <= 0).all()
    assert (many.scores[:, 0] > many.scores[:, 1]).all()


@pytest.mark.parametrize("cls", PREDICTORS)
@pytest.mark.parametrize("k", [1, 3, 5, 20, 30])
def test_shapes_and_finite(cls: type[Predictor], k: int) -> None:
    obs = mixed_obs()
    pred = check_prediction(cls().predict(obs, k), obs, k, cls.name)
    assert pred.trajectories.shape == (obs.num_agents, k, 12, 2)
    assert pred.trajectories.dtype == np.float64
    assert pred.scores is not None and pred.scores.shape == (obs.num_agents, k)
    assert np.isfinite(pred.trajectories).all() and np.isfinite(pred.scores).all()


@pytest.mark.parametrize("cls", PREDICTORS)
def test_stationary_agent_gets_a_finite_fan(cls: type[Predictor]) -> None:
    obs = make_obs(np.full((8, 2), 3.0))
    pred = cls(min_speed=0.25).predict(obs, 20)
    traj = pred.trajectories[0]
    np.testing.assert_allclose(traj[0], 3.0, atol=1e-6)  # the nominal stays put
    ends = traj[:, -1]
    assert len(np.unique(np.round(ends, 6), axis=0)) == 20
    # First ring: 0.25 m/s for 12 steps of 0.4 s is 1.2 m from the start.
    np.testing.assert_allclose(np.linalg.norm(ends[1:9] - 3.0, axis=1), 1.2, atol=1e-3)


def test_moving_fan_spreads_speed_and_heading() -> None:
    obs = make_obs(walker((0.0, 0.0), (0.4, 0.0))[:8])  # 1 m/s along +x
    pred = ConstantVelocity(speed_factors=[0.5, 1.0, 1.5], max_heading_deg=20.0, num_headings=3)
    traj = pred.predict(obs, 9).trajectories[0]
    displacement = traj[:, -1] - np.array([2.8, 0.0])
    speeds = np.linalg.norm(displacement, axis=1) / (12 * 0.4)
    headings = np.degrees(np.arctan2(displacement[:, 1], displacement[:, 0]))
    np.testing.assert_allclose(np.sort(np.unique(np.round(speeds, 4))), [0.5, 1.0, 1.5], atol=1e-4)
    np.testing.assert_allclose(np.sort(np.unique(np.round(headings, 3))), [-20.0, 0.0, 20.0], atol=1e-3)
    assert speeds[0] == pytest.approx(1.0) and headings[0] == pytest.approx(0.0)


@pytest.mark.parametrize("cls", PREDICTORS)
def test_deterministic_and_config_round_trip(cls: type[Predictor]) -> None:
    obs = mixed_obs()
    predictor = cls()
    first, second = predictor.predict(obs, 20), predictor.predict(obs, 20)
    np.testing.assert_array_equal(first.trajectories, second.trajectories)
    np.testing.assert_array_equal(first.scores, second.scores)
    config = json.loads(json.dumps(predictor.config))
    rebuilt = cls(**config).predict(obs, 20)
    np.testing.assert_array_equal(rebuilt.trajectories, first.trajectories)


@pytest.mark.parametrize("cls", PREDICTORS)
def test_empty_observation(cls: type[Predictor]) -> None:
    obs = Observation(
        history=np.zeros((0, 8, 2), np.float32), valid=np.zeros((0, 8), bool),
        is_ego=np.zeros(0, bool), seq_start_end=np.zeros((0, 2), np.int64),
        scene_ids=np.zeros(0, np.int64),
    )
    assert cls().predict(obs, 4).trajectories.shape == (0, 4, 12, 2)


def test_bad_config_is_refused() -> None:
    with pytest.raises(ValueError):
        ConstantVelocity(window=1)
    with pytest.raises(ValueError):
        ConstantVelocity(speed_factors=[0.5, 1.5])
    with pytest.raises(ValueError):
        KalmanCV(num_headings=4)
    with pytest.raises(ValueError):
        KalmanCV(r=0.0)
    with pytest.raises(ValueError):
        InterpolatedConstantVelocity().predict(mixed_obs(), 0)


@pytest.mark.parametrize("cls", PREDICTORS)
def test_slow_agent_keeps_its_nominal_first(cls: type[Predictor]) -> None:
    track = walker((1.0, 1.0), (0.01, 0.0))  # 0.025 m/s, below the default min_speed
    pred = cls().predict(make_obs(track[:8]), 10)
    atol = 1e-3 if cls is KalmanCV else 1e-5
    np.testing.assert_allclose(pred.trajectories[0, 0], track[8:], atol=atol)
    assert np.isfinite(pred.trajectories).all()
