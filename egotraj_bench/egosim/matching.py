"""Tracks to clean agents, per window, and the validity rules of the real pipelines.

Per 20-step window, the tracks seen during the 8 history steps are matched to the clean
agents by Hungarian assignment on a weighted mean squared error of position, velocity and
acceleration (EgoTraj-TBD's cost; T2FPV uses position only, i.e. zero weights on the
derivatives). A step of a matched track is *valid* when the track has a detection there,
the detection shows enough of the person (the segmentation-mask rule, >100 px) and the
implied speed from the previous valid step stays below the limit (2 m/s). An agent with
fewer than 3 valid history steps is dropped from the scene.

Invalid steps are filled like `scipy.interpolate.interp1d(kind="slinear",
fill_value="extrapolate")`: linear between valid steps, linear extrapolation of the first
(last) two valid steps before (after) them, and the nearest value when only one step is
valid. They keep `valid = 0`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

_BLOCKED = 1e12
NO_DETECTION = -2  # source code of a step without a detection (-1 is a false positive)


@dataclass(frozen=True)
class MatchingConfig:
    """Cost weights, gate and validity rules."""

    position_weight: float = 1.0
    velocity_weight: float = 0.5  # on (m/s)^2
    acceleration_weight: float = 0.1  # on (m/s^2)^2
    max_distance: float = 2.0  # m; root mean squared position error above which no match
    min_detections: int = 3  # a track needs this many detections in the history to match
    min_visible_px: float = 100.0
    max_speed: float | None = 2.0  # m/s; None switches the speed rule off
    min_valid: int = 3


@dataclass(frozen=True, eq=False)
class WindowMatch:
    """The matched, validated and filled history of the agents kept in one window."""

    agent: np.ndarray  # [A] position of each kept agent in the window's list of clean agents
    history: np.ndarray  # [A, 8, 2] filled noisy positions
    pixels: np.ndarray  # [A, 8, 2] filled image bottom-centres (0 where unknown)
    valid: np.ndarray  # [A, 8] bool
    source: np.ndarray  # [A, 8] person column behind each step's detection (-1 FP, -2 none)


def position_rms(tracks: np.ndarray, clean: np.ndarray, config: MatchingConfig) -> np.ndarray:
    """Root mean squared distance [K, A] over the steps where a track has a detection.

    A step where the track has a detection but the person is absent counts as twice the
    gate distance: a track is not matched to someone who was not there.
    """
    diff = tracks[:, None] - clean[None]  # [K, A, 8, 2]
    sq = (diff**2).sum(axis=-1)
    detected = np.isfinite(tracks[:, None, :, 0])
    absent = detected & ~np.isfinite(clean[None, :, :, 0])
    sq = np.where(absent, (2.0 * config.max_distance) ** 2, sq)
    known = detected
    total = np.where(known, sq, 0.0).sum(axis=-1)
    return np.sqrt(total / np.maximum(known.sum(axis=-1), 1))


def match_cost(tracks: np.ndarray, clean: np.ndarray, dt: float,
               config: MatchingConfig) -> tuple[np.ndarray, np.ndarray]:
    """Weighted MSE [K, A] between tracks [K, 8, 2] and people [A, 8, 2] (NaN where missing).

    Also returns the position RMS [K, A] that the gate uses.
    """
    rms = position_rms(tracks, clean, config)
    cost = config.position_weight * rms**2
    if config.velocity_weight > 0 or config.acceleration_weight > 0:
        diff = tracks[:, None] - clean[None]  # [K, A, 8, 2]
        velocity = np.diff(diff, axis=2) / dt
        if config.velocity_weight > 0:
            cost = cost + config.velocity_weight * _nan_mean_sq(velocity)
        if config.acceleration_weight > 0:
            cost = cost + config.acceleration_weight * _nan_mean_sq(np.diff(velocity, axis=2) / dt)
    return cost, rms


def _nan_mean_sq(diff: np.ndarray) -> np.ndarray:
    """Mean over steps of the squared norm, ignoring NaN steps (0 where none is known)."""
    sq = (diff**2).sum(axis=-1)
    known = np.isfinite(sq)
    total = np.where(known, sq, 0.0).sum(axis=-1)
    return total / np.maximum(known.sum(axis=-1), 1)


def assign(tracks: np.ndarray, clean: np.ndarray, dt: float, config: MatchingConfig) -> np.ndarray:
    """Track index [A] matched to each agent (-1: none), by gated Hungarian assignment."""
    result = np.full(clean.shape[0], -1, dtype=np.int64)
    if tracks.shape[0] == 0 or clean.shape[0] == 0:
        return result
    cost, rms = match_cost(tracks, clean, dt, config)
    cost = np.where(rms <= config.max_distance, cost, _BLOCKED)
    rows, cols = linear_sum_assignment(cost)
    keep = cost[rows, cols] < _BLOCKED
    result[cols[keep]] = rows[keep]
    return result


def assign_by_identity(sources: np.ndarray, agents: np.ndarray) -> np.ndarray:
    """The matching stage switched off: each agent gets the track showing it most often."""
    result = np.full(len(agents), -1, dtype=np.int64)
    if sources.shape[0] == 0:
        return result
    counts = (sources[:, None, :] == agents[None, :, None]).sum(axis=2)  # [K, A]
    best = np.argmax(counts, axis=0)
    found = counts[best, np.arange(len(agents))] > 0
    result[found] = best[found]
    return result


def speed_valid(history: np.ndarray, valid: np.ndarray, dt: float, max_speed: float | None) -> np.ndarray:
    """Drop steps whose implied speed from the previous kept step exceeds `max_speed`.

    The first kept step is checked against the next detection instead, so a wild first
    detection does not invalidate a good track.
    """
    if max_speed is None:
        return valid
    valid = valid.copy()
    rows = np.arange(history.shape[0])
    last = np.full(history.shape[0], -1)
    for t in range(history.shape[1]):
        has_last = last >= 0
        gap = np.where(has_last, t - last, 1)
        jump = np.linalg.norm(history[:, t] - history[rows, np.maximum(last, 0)], axis=1) / (gap * dt)
        too_fast = valid[:, t] & has_last & ~(jump <= max_speed)
        valid[too_fast, t] = False
        last = np.where(valid[:, t], t, last)
    # The first kept step had no predecessor: test it against the next kept step.
    first = np.argmax(valid, axis=1)
    any_valid = valid.any(axis=1)
    later = valid.copy()
    later[rows, first] = False
    second = np.argmax(later, axis=1)
    pair = any_valid & later.any(axis=1)
    jump = np.linalg.norm(history[rows, second] - history[rows, first], axis=1) / (np.maximum(second - first, 1) * dt)
    bad_first = pair & ~(jump <= max_speed)
    valid[rows[bad_first], first[bad_first]] = False
    return valid


def fill_invalid(values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Fill invalid steps of [A, T, C] values ("slinear" with extrapolation; see docstring)."""
    count, steps = valid.shape
    if count == 0:
        return values.copy()
    t = np.arange(steps)
    index = np.where(valid, t[None, :], -1)
    prev = np.maximum.accumulate(index, axis=1)
    index_next = np.where(valid, t[None, :], steps)
    nxt = np.minimum.accumulate(index_next[:, ::-1], axis=1)[:, ::-1]
    n_valid = valid.sum(axis=1)
    order = np.argsort(~valid, axis=1, kind="stable")  # valid steps first, in time order
    first, second = order[:, 0], order[:, np.minimum(1, steps - 1)]
    last_pos = np.maximum(n_valid - 1, 0)
    last = np.take_along_axis(order, last_pos[:, None], axis=1)[:, 0]
    before_last = np.take_along_axis(order, np.maximum(n_valid - 2, 0)[:, None], axis=1)[:, 0]
    single = n_valid <= 1
    second = np.where(single, first, second)
    before_last = np.where(single, last, before_last)
    i0 = np.where(prev < 0, first[:, None], np.where(nxt >= steps, before_last[:, None], prev))
    i1 = np.where(prev < 0, second[:, None], np.where(nxt >= steps, last[:, None], nxt))
    i1 = np.where((prev >= 0) & (nxt < steps) & (prev == nxt), prev, i1)
    rows = np.arange(count)[:, None]
    v0, v1 = values[rows, i0], values[rows, i1]
    span = (i1 - i0).astype(np.float64)
    weight = np.where(span != 0, (t[None, :] - i0) / np.where(span != 0, span, 1.0), 0.0)
    filled = v0 + (v1 - v0) * weight[..., None]
    return np.where(valid[..., None], values, filled)


def match_window(track_pos: np.ndarray, track_source: np.ndarray, track_area: np.ndarray,
                 track_pixels: np.ndarray, clean: np.ndarray, agents: np.ndarray, dt: float,
                 config: MatchingConfig, enabled: bool = True) -> WindowMatch:
    """Match, validate and fill one window.

    Track arrays cover the 8 history steps: positions [K, 8, 2] (NaN: no detection),
    sources [K, 8], visible areas [K, 8], pixels [K, 8, 2]; `clean` [A, 8, 2] is the clean
    past (NaN where absent) of everyone present during the history, whose run columns are
    `agents` [A]: a track of someone who later leaves must not be given to somebody else.
    With `enabled=False` the matching stage is off: tracks are picked by true identity and
    the only rule is 'has a detection'.
    """
    detected = np.isfinite(track_pos[..., 0])
    if enabled:
        usable = detected.sum(axis=1) >= config.min_detections
        usable_index = np.flatnonzero(usable)
        chosen = assign(track_pos[usable_index], clean, dt, config)
        chosen = np.where(chosen >= 0, usable_index[np.maximum(chosen, 0)] if len(usable_index) else -1, -1)
    else:
        chosen = assign_by_identity(np.where(detected, track_source, NO_DETECTION), agents)
    keep = chosen >= 0
    k = chosen[keep]
    history = track_pos[k]
    valid = detected[k]
    if enabled:
        valid &= track_area[k] >= config.min_visible_px
        valid = speed_valid(np.where(np.isnan(history), 0.0, history), valid, dt, config.max_speed)
        enough = valid.sum(axis=1) >= config.min_valid
    else:
        enough = valid.any(axis=1)
    k, valid, history = k[enough], valid[enough], history[enough]
    # Positions and pixels are filled together; a detection without a pixel (the camera
    # stages off) has pixel 0.
    both = np.concatenate([history, track_pixels[k]], axis=-1)
    both = fill_invalid(np.where(np.isnan(both), 0.0, both), valid)
    source = np.where(detected[k], track_source[k], NO_DETECTION)
    return WindowMatch(agent=np.flatnonzero(keep)[enough], history=both[..., :2], pixels=both[..., 2:],
                       valid=valid, source=source)

