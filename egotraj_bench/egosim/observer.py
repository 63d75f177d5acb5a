"""The observer's pose at every step: where the camera is and where it looks.

The camera looks along the observer's walking direction: the heading of the velocity of
the Gaussian-smoothed path. While the observer stands (speed below `standing_speed`) the
last heading is held, so a waiting robot or pedestrian keeps looking the same way; before
the first movement the first moving heading is used. An optional head wobble (a smooth
random yaw, AR(1)) stands for a walking person's head motion; it is real camera motion,
so the pipeline knows it (it is not an odometry error).

Two ways to pick observers (docs/egosim.md#pipeline): `robot` (one observer per recording, whose path
is given separately; its row is kept clean) and `every-agent` (each pedestrian in turn,
T2FPV style). `auto` takes the robot when the recording has one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.ndimage import gaussian_filter1d

ObserverMode = Literal["auto", "robot", "every-agent"]


@dataclass(frozen=True)
class ObserverConfig:
    """How observers are chosen and how their heading is derived from their path."""

    mode: ObserverMode = "auto"
    smoothing_steps: float = 1.0  # Gaussian sigma of the path smoothing, in steps
    standing_speed: float = 0.2  # m/s; below it the heading is held
    head_yaw_std_deg: float = 0.0  # std of the head wobble (actual camera yaw)
    head_yaw_correlation: float = 0.7  # AR(1) coefficient of the wobble per step


@dataclass(frozen=True, eq=False)
class ObserverPose:
    """Camera pose per step of one observer (NaN position where absent)."""

    position: np.ndarray  # [T, 2]
    heading: np.ndarray  # [T] radians, world frame
    present: np.ndarray  # [T] bool


def smoothed_velocity(path: np.ndarray, dt: float, smoothing_steps: float) -> np.ndarray:
    """Velocity [T, 2] of a path [T, 2] (NaN gaps filled from the nearest present step)."""
    present = np.isfinite(path[:, 0])
    if not present.any():
        return np.zeros_like(path)
    steps = np.arange(len(path))
    filled = np.stack([np.interp(steps, steps[present], path[present, k]) for k in range(2)], axis=1)
    if smoothing_steps > 0:
        filled = gaussian_filter1d(filled, smoothing_steps, axis=0, mode="nearest")
    if len(path) < 2:
        return np.zeros_like(path)
    return np.gradient(filled, dt, axis=0)


def heading_from_path(path: np.ndarray, dt: float, config: ObserverConfig) -> np.ndarray:
    """Heading [T] from the smoothed velocity, held while standing (see module docstring)."""
    velocity = smoothed_velocity(path, dt, config.smoothing_steps)
    speed = np.linalg.norm(velocity, axis=1)
    moving = (speed >= config.standing_speed) & np.isfinite(path[:, 0])
    raw = np.arctan2(velocity[:, 1], velocity[:, 0])
    if not moving.any():
        return np.zeros(len(path))
    # Index of the last moving step at or before each step (the first moving step before it).
    last = np.where(moving, np.arange(len(path)), -1)
    last = np.maximum.accumulate(last)
    last[last < 0] = int(np.argmax(moving))
    return raw[last]


def head_wobble(steps: int, config: ObserverConfig, rng: np.random.Generator) -> np.ndarray:
    """A smooth random yaw offset [T] (radians) with the configured stationary std."""
    if config.head_yaw_std_deg <= 0 or steps == 0:
        return np.zeros(steps)
    rho = config.head_yaw_correlation
    std = math.radians(config.head_yaw_std_deg)
    shocks = rng.standard_normal(steps) * std * math.sqrt(max(1.0 - rho * rho, 1e-12))
    wobble = np.empty(steps)
    wobble[0] = rng.standard_normal() * std
    for t in range(1, steps):
        wobble[t] = rho * wobble[t - 1] + shocks[t]
    return wobble


def observer_pose(path: np.ndarray, dt: float, config: ObserverConfig,
                  rng: np.random.Generator | None = None, heading: np.ndarray | None = None) -> ObserverPose:
    """The camera pose of an observer walking `path` [T, 2] (NaN where absent).

    `heading` [T], when known (a robot that reports where it faces), replaces the heading
    derived from the path.
    """
    heading = heading_from_path(path, dt, config) if heading is None else np.asarray(heading, dtype=np.float64)
    if rng is not None:
        heading = heading + head_wobble(len(path), config, rng)
    return ObserverPose(position=path.astype(np.float64), heading=heading, present=np.isfinite(path[:, 0]))
