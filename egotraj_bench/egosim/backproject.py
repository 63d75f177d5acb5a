"""Box bottoms to the ground plane, through the camera and pose the pipeline *believes*.

A real pipeline knows its camera from a calibration and its own pose from odometry, and
both are a little wrong. Here the believed camera differs from the true one by a fixed
calibration error (focal length, principal point, distortion, mount height, pitch) drawn
once per observer run, plus an unknown tilt: a slow wander (uneven floors, braking and
accelerating; the ground-plane assumption is never exact) and a per-step jitter
(vibration, gait). The believed
pose differs from the true pose by odometry drift: a random walk in position and heading
that re-localisation pulls back with a time constant (pure random walk when infinite).

The distance along the ray comes from where the box bottom meets the ground. A monocular
3D detector (the T2FPV-like preset) also reads distance from apparent size: an upright
person of the assumed height spans `fy * H / z` pixels at depth `z`; `height_prior_weight`
blends that estimate in. It is wrong for tall or short people and for half-hidden ones
(a box cut by an occluder looks far away). An optional log-normal range noise stands for
what is left; it is correlated in time per person (a detector misjudges the same person
the same way for a while), which is what makes it a bias of a track rather than jitter. Everything else comes from geometry, so the error grows with range (the
ground is seen at a grazing angle far away) and near the image corners (where a
distortion error matters most).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter

from egotraj_bench.egosim.camera import Camera, back_project_to_ground


@dataclass(frozen=True)
class BackprojectConfig:
    """Calibration error, per-step tilt, odometry drift and optional range noise (stds)."""

    focal_error: float = 0.01  # relative
    principal_error_px: float = 4.0
    distortion_error: float = 0.02  # added to k1 (half of it to k2)
    height_error: float = 0.03  # m
    pitch_error_deg: float = 0.4  # fixed per run
    pitch_jitter_deg: float = 0.3  # per step
    pitch_wander_deg: float = 0.0  # slow tilt (uneven floor, braking), stationary std
    pitch_wander_s: float = 5.0  # its correlation time
    yaw_jitter_deg: float = 0.0  # per step, unknown to the pipeline
    odometry_position_std: float = 0.02  # m per step
    odometry_heading_std_deg: float = 0.2  # degrees per step
    drift_time_constant_s: float = 20.0
    height_prior_weight: float = 0.0  # 0: ground contact only; 1: apparent height only
    assumed_height: float = 1.7  # m, the height prior of the size-based distance
    range_noise: float = 0.0  # relative std of the distance along the ray
    range_noise_correlation: float = 0.0  # AR(1) coefficient per step of each person's range noise
    max_range: float = 30.0  # farther ground points are discarded


@dataclass(frozen=True, eq=False)
class Drift:
    """Believed minus true observer pose, per step."""

    position: np.ndarray  # [T, 2] m, world frame
    heading: np.ndarray  # [T] radians
    pitch: np.ndarray  # [T] radians (fixed calibration error plus per-step tilt)


def believed_camera(camera: Camera, config: BackprojectConfig, rng: np.random.Generator) -> Camera:
    """The calibrated camera: the true one with a random calibration error."""
    draw = rng.standard_normal(6)
    matrix = camera.matrix.copy()
    matrix[0, 0] *= 1.0 + config.focal_error * draw[0]
    matrix[1, 1] = matrix[0, 0]
    matrix[0, 2] += config.principal_error_px * draw[1]
    matrix[1, 2] += config.principal_error_px * draw[2]
    distortion = camera.distortion.copy()
    distortion[0] += config.distortion_error * draw[3]
    distortion[1] += 0.5 * config.distortion_error * draw[4]
    height = camera.mount_height + config.height_error * draw[5]
    return Camera(matrix, distortion, camera.width, camera.height, height, camera.pitch, camera.near)


def odometry_drift(steps: int, dt: float, pitch: float, config: BackprojectConfig,
                   rng: np.random.Generator) -> Drift:
    """Mean-reverting random walks of position and heading, zero at the first step."""
    shocks = rng.standard_normal((steps, 6))
    tau = config.drift_time_constant_s
    keep = math.exp(-dt / tau) if math.isfinite(tau) and tau > 0 else 1.0
    increments = shocks[:, :3].copy()
    increments[:1] = 0.0  # the pose is exact at the first step
    walk = lfilter([1.0], [1.0, -keep], increments, axis=0) if steps else np.zeros((0, 3))
    position = walk[:, :2] * config.odometry_position_std
    heading = walk[:, 2] * math.radians(config.odometry_heading_std_deg)
    heading = heading + shocks[:, 3] * math.radians(config.yaw_jitter_deg)
    fixed = rng.standard_normal() * math.radians(config.pitch_error_deg)
    tilt = pitch + fixed + shocks[:, 4] * math.radians(config.pitch_jitter_deg)
    if config.pitch_wander_deg > 0 and steps:
        rho = math.exp(-dt / max(config.pitch_wander_s, 1e-9))
        innovation = shocks[:, 5] * math.sqrt(1.0 - rho * rho)
        innovation[0] = shocks[0, 5]  # start from the stationary distribution
        wander = lfilter([1.0], [1.0, -rho], innovation)
        tilt = tilt + wander * math.radians(config.pitch_wander_deg)
    return Drift(position=position, heading=heading, pitch=tilt)


def no_drift(steps: int, pitch: float) -> Drift:
    """A perfectly known pose (the back-projection stage switched off, or tests)."""
    return Drift(np.zeros((steps, 2)), np.zeros(steps), np.full(steps, pitch))


def range_noise_draws(step: np.ndarray, person: np.ndarray | None, steps: int, correlation: float,
                      rng: np.random.Generator) -> np.ndarray:
    """Standard normal draws [D]; AR(1) in time per person when `correlation` > 0."""
    independent, field = range_noise_field(step, person, steps, correlation, rng)
    if field is None:
        return independent
    real = person >= 0
    return np.where(real, field[step, np.maximum(person, 0)], independent)


def range_noise_field(step: np.ndarray, person: np.ndarray | None, steps: int, correlation: float,
                      rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray | None]:
    """The draws behind `range_noise_draws`: one independent normal per detection [D] and,
    when the noise is correlated, each person's AR(1) series [T, people] (else None)."""
    independent = rng.standard_normal(len(step))
    if person is None or correlation <= 0 or len(step) == 0:
        return independent, None
    people = int(person.max(initial=-1)) + 1
    shocks = rng.standard_normal((steps, max(people, 1)))
    shocks[1:] *= math.sqrt(1.0 - correlation * correlation)
    return independent, lfilter([1.0], [1.0, -correlation], shocks, axis=0)


def localise(pixels: np.ndarray, step: np.ndarray, position: np.ndarray, heading: np.ndarray,
             camera: Camera, drift: Drift, config: BackprojectConfig,
             rng: np.random.Generator, box_height: np.ndarray | None = None,
             person: np.ndarray | None = None,
             range_draws: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Ground points [D, 2] and believed distances [D] of bottom-centre `pixels` [D, 2].

    `step` [D] indexes the true observer pose (`position` [T, 2], `heading` [T]); the
    believed pose adds the drift. `box_height` [D] (px) feeds the height prior; `person`
    [D] (-1 for false positives) lets the range noise follow each person in time. NaN
    where the ray misses the ground or goes past `max_range`. `range_draws` [D]: the range
    noise's normal draws when given (a severity sweep keeps the base run's), else drawn here.
    """
    range_draw = range_draws if range_draws is not None else \
        range_noise_draws(step, person, len(heading), config.range_noise_correlation, rng)
    if len(step) == 0:
        return np.zeros((0, 2)), np.zeros(0)
    believed_position = position[step] + drift.position[step]
    believed_heading = heading[step] + drift.heading[step]
    ground, _ = back_project_to_ground(pixels, believed_position, believed_heading, camera, drift.pitch[step])
    offset = ground - believed_position
    distance = np.linalg.norm(offset, axis=1)
    if config.height_prior_weight > 0 and box_height is not None:
        sized = camera.matrix[1, 1] * config.assumed_height / np.maximum(box_height, 1.0)
        w = config.height_prior_weight
        blended = (1.0 - w) * distance + w * sized
        ground = believed_position + offset * (blended / np.maximum(distance, 1e-9))[:, None]
        distance = blended
        offset = ground - believed_position
    if config.range_noise > 0:
        factor = np.exp(config.range_noise * range_draw)
        ground = believed_position + offset * factor[:, None]
        distance = distance * factor
    far = ~(distance <= config.max_range)
    ground[far] = np.nan
    distance[far] = np.nan
    return ground, distance
