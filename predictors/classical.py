"""Classical, mask-aware baselines: constant velocity, interpolated CV and a CV Kalman filter.

They learn nothing, so they are the floor every learned model must beat. Each one respects
`Observation.valid`: the filled-in history is used only for an agent with no valid step at
all. For K > 1 each spreads a deterministic fan of candidates around its nominal velocity,
ordered and scored by closeness to the nominal, so K = 1 (and top-1 by score) is the nominal.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np

from egotraj_bench.data.scenes import OBS_LEN, PRED_LEN, Observation
from egotraj_bench.predictor import Prediction, Predictor

DT = 0.4  # seconds per step
STATIONARY_DIRECTIONS = 8  # candidates per ring of the fan for a (nearly) stationary agent
_FUTURE_STEPS = np.arange(1, PRED_LEN + 1, dtype=np.float64)  # j = 1..12
_STEPS = np.arange(OBS_LEN, dtype=np.float64)  # history step indices 0..7


class _FanPredictor(Predictor):
    """Shared fan of K candidates around a nominal constant velocity (subclasses give the nominal).

    Moving agent: candidate velocities are `f * R(theta) v` over a grid of speed factors `f`
    and heading offsets `theta`, sorted by `|f R(theta) u - u|` for a unit `u` (relative
    distance from the nominal; nominal first). Stationary agent (speed below `min_speed` m/s):
    the nominal is kept first and further candidates add `min_speed * ring` in 8 fixed
    directions per ring, so a fan exists even without a reliable heading.
    """

    own_keys: ClassVar[tuple[str, ...]] = ()  # a subclass's config keys beyond the fan's

    def __init__(
        self,
        *,
        speed_factors: Sequence[float] = (0.5, 0.75, 1.0, 1.25, 1.5),
        max_heading_deg: float = 30.0,
        num_headings: int = 5,
        min_speed: float = 0.2,
        **config: Any,
    ):
        unknown = sorted(set(config) - set(self.own_keys))
        if unknown:  # a typo would otherwise enter the job key and change nothing
            known = sorted(["speed_factors", "max_heading_deg", "num_headings", "min_speed", *self.own_keys])
            raise TypeError(f"{type(self).__name__} got unknown config {unknown}; known: {known} "
                            "(a subclass names its own keys in `own_keys`)")
        factors = [float(f) for f in speed_factors]
        if 1.0 not in factors or min(factors) < 0.0 or len(set(factors)) != len(factors):
            raise ValueError(f"speed_factors must be distinct, non-negative and include 1.0, got {factors}")
        if num_headings < 1 or num_headings % 2 == 0:
            raise ValueError(f"num_headings must be odd (0 offset included), got {num_headings}")
        if max_heading_deg < 0.0 or min_speed <= 0.0:
            raise ValueError("max_heading_deg must be >= 0 and min_speed > 0")
        super().__init__(
            speed_factors=factors, max_heading_deg=float(max_heading_deg),
            num_headings=int(num_headings), min_speed=float(min_speed), **config,
        )
        self._factors, self._angles, self._distance = _fan_grid(
            np.asarray(factors), np.deg2rad(float(max_heading_deg)), int(num_headings)
        )

    # ------------------------------------------------------------ subclass api
    def nominal(self, obs: Observation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(anchor [N, 2], velocity per step [N, 2], steps ahead of anchor [N, 12]) in metres."""
        raise NotImplementedError

    # ------------------------------------------------------------------ predict
    def predict(self, obs: Observation, k: int) -> Prediction:
        if k < 1:
            raise ValueError(f"k must be at least 1, got {k}")
        anchor, velocity, steps = self.nominal(obs)
        cand_vel, scores = self._fan(velocity, k)  # [N, K, 2], [N, K]
        trajectories = (
            anchor[:, None, None, :] + cand_vel[:, :, None, :] * steps[:, None, :, None]
        )
        return Prediction(trajectories=trajectories.astype(np.float64, copy=False), scores=scores)

    def _fan(self, velocity: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """K candidate velocities per agent `[N, K, 2]` and their scores `[N, K]`."""
        n = velocity.shape[0]
        grid = len(self._factors)
        # Beyond the grid size, repeat it; each repeat cycle scores below the whole previous one.
        index = np.arange(k) % grid
        cycle = np.arange(k) // grid
        factors, angles = self._factors[index], self._angles[index]
        moving_dist = self._distance[index] + cycle * (self._distance.max() + 1.0)
        cos, sin = np.cos(angles)[None, :], np.sin(angles)[None, :]
        vx, vy = velocity[:, 0:1], velocity[:, 1:2]
        moving = np.stack([factors * (cos * vx - sin * vy), factors * (sin * vx + cos * vy)], axis=-1)

        # Stationary fan: candidate i >= 1 lies on ring (i-1)//8 + 1, rotated half a step per ring.
        rank = np.arange(k)
        ring = np.where(rank == 0, 0, (rank - 1) // STATIONARY_DIRECTIONS + 1).astype(np.float64)
        step = 2.0 * np.pi / STATIONARY_DIRECTIONS
        theta = ((rank - 1) % STATIONARY_DIRECTIONS) * step + (ring - 1) * step / 2.0
        speed = self.config["min_speed"] * DT * ring  # metres per step
        offset = np.stack([speed * np.cos(theta), speed * np.sin(theta)], axis=-1)  # [K, 2]
        still = velocity[:, None, :] + offset[None]  # the nominal (offset 0) stays first

        is_still = np.hypot(velocity[:, 0], velocity[:, 1]) < self.config["min_speed"] * DT
        cand = np.where(is_still[:, None, None], still, moving)
        scores = -np.where(is_still[:, None], ring[None, :], moving_dist[None, :])
        return cand.reshape(n, k, 2), scores.reshape(n, k)


def _fan_grid(factors: np.ndarray, max_heading: float, num_headings: int) -> tuple[np.ndarray, ...]:
    """Grid (speed factor, heading offset) sorted by relative distance from the nominal (1, 0)."""
    angles = np.linspace(-max_heading, max_heading, num_headings) if num_headings > 1 else np.zeros(1)
    f, a = np.meshgrid(factors, angles, indexing="ij")
    f, a = f.ravel(), a.ravel()
    keep = (f > 0.0) | (a == 0.0)  # speed 0 is the same candidate for every heading
    f, a = f[keep], a[keep]
    distance = np.sqrt(np.maximum(f**2 + 1.0 - 2.0 * f * np.cos(a), 0.0))
    order = np.lexsort((a, f, np.abs(a), distance))  # closest first; ties in a fixed order
    return f[order], a[order], distance[order]


def _effective_valid(obs: Observation) -> np.ndarray:
    """Validity mask where an agent with no valid step counts as all valid (filled history)."""
    valid = np.asarray(obs.valid, dtype=bool)
    return valid | ~valid.any(axis=1, keepdims=True)


class ConstantVelocity(_FanPredictor):
    """Constant velocity from the last `window` valid steps, extrapolated from the last valid one.

    `window=2` is the velocity between the last two valid steps (divided by their gap); a
    larger window is a least-squares slope over the last `window` valid steps. One valid
    step gives zero velocity.
    """

    name: ClassVar[str] = "cv"
    own_keys: ClassVar[tuple[str, ...]] = ("window",)

    def __init__(self, *, window: int = 2, **fan: Any):
        if int(window) < 2:
            raise ValueError(f"window must be at least 2, got {window}")
        super().__init__(window=int(window), **fan)

    def nominal(self, obs: Observation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        history = np.asarray(obs.history, dtype=np.float64)
        valid = _effective_valid(obs)
        n = history.shape[0]
        # Count valid steps from the end: the last `window` valid ones have count <= window.
        from_end = np.cumsum(valid[:, ::-1], axis=1)[:, ::-1]
        weight = (valid & (from_end <= self.config["window"])).astype(np.float64)  # [N, 8]
        total = np.maximum(weight.sum(axis=1), 1.0)
        t_mean = (weight * _STEPS).sum(axis=1) / total
        x_mean = np.einsum("nt,ntd->nd", weight, history) / total[:, None]
        centred = _STEPS[None, :] - t_mean[:, None]
        var = (weight * centred**2).sum(axis=1)
        cov = np.einsum("nt,ntd->nd", weight * centred, history - x_mean[:, None, :])
        velocity = np.where(var[:, None] > 0.0, cov / np.where(var > 0.0, var, 1.0)[:, None], 0.0)
        last = OBS_LEN - 1 - np.argmax(valid[:, ::-1], axis=1)  # t2
        anchor = history[np.arange(n), last]
        steps = (OBS_LEN - 1 - last)[:, None] + _FUTURE_STEPS[None, :]
        return anchor, velocity, steps


class InterpolatedConstantVelocity(_FanPredictor):
    """Interpolate invalid steps linearly (nearest valid value at the ends), then CV from 6->7."""

    name: ClassVar[str] = "interp-cv"

    def interpolate(self, obs: Observation) -> np.ndarray:
        """Per-agent `np.interp` of the valid steps over 0..7, vectorised: `[N, 8, 2]` float64."""
        return interpolate_history(np.asarray(obs.history, dtype=np.float64), _effective_valid(obs))

    def nominal(self, obs: Observation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        track = self.interpolate(obs)
        velocity = track[:, -1] - track[:, -2]
        steps = np.broadcast_to(_FUTURE_STEPS, (track.shape[0], PRED_LEN))
        return track[:, -1], velocity, steps


def interpolate_history(history: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Linear interpolation between valid steps, held flat before the first/after the last.

    Every row needs at least one valid step. Matches `np.interp(t, t[valid], x[valid])` per row.
    """
    n, length = valid.shape
    t = np.arange(length)
    prev = np.maximum.accumulate(np.where(valid, t, -1), axis=1)
    nxt = np.minimum.accumulate(np.where(valid, t, length)[:, ::-1], axis=1)[:, ::-1]
    prev = np.where(prev < 0, nxt, prev)  # before the first valid step: hold it
    nxt = np.where(nxt >= length, prev, nxt)  # after the last valid step: hold it
    gap = (nxt - prev).astype(np.float64)
    frac = np.where(gap > 0, (t[None, :] - prev) / np.where(gap > 0, gap, 1.0), 0.0)
    rows = np.arange(n)[:, None]
    return history[rows, prev] + frac[..., None] * (history[rows, nxt] - history[rows, prev])


class KalmanCV(_FanPredictor):
    """Constant-velocity Kalman filter over the 8 steps; invalid steps are predict-only.

    State (x, y, vx, vy) in metres and m/s; white-acceleration process noise of std `q`
    (m/s^2), position measurement noise of std `r` (m). Initialised at the first valid step
    with zero velocity of std `init_velocity_std` (m/s), large so the data decide it.
    """

    name: ClassVar[str] = "kalman"
    own_keys: ClassVar[tuple[str, ...]] = ("q", "r", "init_velocity_std")

    def __init__(self, *, q: float = 0.5, r: float = 0.1, init_velocity_std: float = 5.0, **fan: Any):
        if q < 0.0 or r <= 0.0 or init_velocity_std <= 0.0:
            raise ValueError("need q >= 0, r > 0 and init_velocity_std > 0")
        super().__init__(q=float(q), r=float(r), init_velocity_std=float(init_velocity_std), **fan)

    def filter(self, obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        """Filtered state `[N, 4]` and covariance `[N, 4, 4]` at the last history step."""
        history = np.asarray(obs.history, dtype=np.float64)
        valid = _effective_valid(obs)
        n = history.shape[0]
        trans, noise = cv_model(DT, self.config["q"])
        obs_mat = np.eye(2, 4)
        meas = self.config["r"] ** 2 * np.eye(2)
        first = np.argmax(valid, axis=1)

        state = np.zeros((n, 4))
        state[:, :2] = history[np.arange(n), first]
        r2, v2 = self.config["r"] ** 2, self.config["init_velocity_std"] ** 2
        cov = np.tile(np.diag([r2, r2, v2, v2]), (n, 1, 1))
        for t in range(1, OBS_LEN):  # loop over 8 steps, vectorised over agents
            active = (t > first)[:, None]
            pred_state = state @ trans.T
            pred_cov = trans @ cov @ trans.T + noise
            state = np.where(active, pred_state, state)
            cov = np.where(active[..., None], pred_cov, cov)

            innov = history[:, t] - state @ obs_mat.T  # [N, 2]
            s = obs_mat @ cov @ obs_mat.T + meas  # [N, 2, 2]
            gain = np.swapaxes(np.linalg.solve(s, obs_mat @ cov), 1, 2)  # P H' S^-1, P and S symmetric
            joseph = np.eye(4) - gain @ obs_mat
            upd_state = state + np.einsum("nij,nj->ni", gain, innov)
            upd_cov = joseph @ cov @ np.swapaxes(joseph, 1, 2) + gain @ meas @ np.swapaxes(gain, 1, 2)
            update = (active[:, 0] & valid[:, t])[:, None]
            state = np.where(update, upd_state, state)
            cov = np.where(update[..., None], upd_cov, cov)
        return state, cov

    def nominal(self, obs: Observation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        state, _ = self.filter(obs)
        # The mean of 12 CV predict steps is linear in the step count, so the fan applies as is.
        steps = np.broadcast_to(_FUTURE_STEPS, (state.shape[0], PRED_LEN))
        return state[:, :2], state[:, 2:] * DT, steps


def cv_model(dt: float, q: float) -> tuple[np.ndarray, np.ndarray]:
    """Transition `F` and process noise `Q` of a 2-D CV model with white acceleration std `q`."""
    trans = np.eye(4)
    trans[0, 2] = trans[1, 3] = dt
    per_axis = q**2 * np.array([[dt**4 / 4.0, dt**3 / 2.0], [dt**3 / 2.0, dt**2]])
    noise = np.zeros((4, 4))
    noise[np.ix_([0, 2], [0, 2])] = per_axis
    noise[np.ix_([1, 3], [1, 3])] = per_axis
    return trans, noise
