"""Back-projection through the believed camera and pose: exact without error, worse far away."""

from __future__ import annotations

import math

import numpy as np

from egotraj_bench.egosim.backproject import (
    BackprojectConfig,
    believed_camera,
    localise,
    no_drift,
    odometry_drift,
)
from egotraj_bench.egosim.camera import Camera, CameraConfig, project, world_to_camera

CAMERA = Camera.from_config(CameraConfig())
EXACT = BackprojectConfig(focal_error=0, principal_error_px=0, distortion_error=0, height_error=0,
                          pitch_error_deg=0, pitch_jitter_deg=0, odometry_position_std=0,
                          odometry_heading_std_deg=0)


def ground_pixels(ground: np.ndarray) -> np.ndarray:
    points = np.column_stack([ground, np.zeros(len(ground))])
    return project(world_to_camera(points[None], np.zeros((1, 2)), np.zeros(1), CAMERA)[0], CAMERA)


def test_without_errors_the_ground_point_comes_back():
    ground = np.column_stack([np.linspace(2, 14, 20), np.linspace(-1, 1, 20)])
    steps = np.zeros(20, dtype=int)
    out, distance = localise(ground_pixels(ground), steps, np.zeros((1, 2)), np.zeros(1), CAMERA,
                             no_drift(1, CAMERA.pitch), EXACT, np.random.default_rng(0))
    np.testing.assert_allclose(out, ground, atol=2e-3)
    np.testing.assert_allclose(distance, np.linalg.norm(ground, axis=1), atol=2e-3)


def test_calibration_error_grows_with_range():
    rng = np.random.default_rng(0)
    near = np.column_stack([np.full(50, 3.0), np.linspace(-1, 1, 50)])
    far = np.column_stack([np.full(50, 12.0), np.linspace(-1, 1, 50)])
    config = BackprojectConfig(pitch_jitter_deg=0.0, odometry_position_std=0.0, odometry_heading_std_deg=0.0)
    errors = {"near": [], "far": []}
    for _ in range(40):
        believed = believed_camera(CAMERA, config, rng)
        drift = odometry_drift(1, 0.4, CAMERA.pitch, config, rng)
        for name, ground in (("near", near), ("far", far)):
            out, _ = localise(ground_pixels(ground), np.zeros(50, dtype=int), np.zeros((1, 2)), np.zeros(1),
                              believed, drift, config, rng)
            errors[name].append(np.nanmean(np.linalg.norm(out - ground, axis=1)))
    assert np.mean(errors["far"]) > 3 * np.mean(errors["near"])


def test_distortion_error_matters_most_near_the_image_corners():
    config = BackprojectConfig(**{**EXACT.__dict__, "distortion_error": 0.05})
    believed = believed_camera(CAMERA, config, np.random.default_rng(3))
    centre = np.array([[5.0, 0.0]])
    corner = np.array([[2.2, 1.9]])  # near the lower left corner of the image
    errs = []
    for ground in (centre, corner):
        out, _ = localise(ground_pixels(ground), np.zeros(1, dtype=int), np.zeros((1, 2)), np.zeros(1), believed,
                          no_drift(1, CAMERA.pitch), config, np.random.default_rng(0))
        errs.append(float(np.linalg.norm(out - ground)))
    assert errs[1] > 5 * errs[0]


def test_odometry_drift_starts_at_zero_and_stays_bounded():
    config = BackprojectConfig(odometry_position_std=0.05, odometry_heading_std_deg=0.5, drift_time_constant_s=10.0)
    drift = odometry_drift(5000, 0.4, 0.1, config, np.random.default_rng(0))
    assert np.allclose(drift.position[0], 0) and drift.heading[0] == 0
    stationary = 0.05 / math.sqrt(1 - math.exp(-0.08))
    assert 0.5 * stationary < drift.position[1000:].std() < 1.5 * stationary


def test_range_noise_and_height_prior_change_the_distance_only():
    ground = np.array([[8.0, 0.0]])
    config = BackprojectConfig(**{**EXACT.__dict__, "range_noise": 0.3})
    out, _ = localise(ground_pixels(ground), np.zeros(1, dtype=int), np.zeros((1, 2)), np.zeros(1), CAMERA,
                      no_drift(1, CAMERA.pitch), config, np.random.default_rng(1))
    assert abs(out[0, 1]) < 1e-6 and abs(out[0, 0] - 8.0) > 0.05  # along the ray
    sized = BackprojectConfig(**{**EXACT.__dict__, "height_prior_weight": 1.0, "assumed_height": 1.7})
    height_px = CAMERA.matrix[1, 1] * 1.7 / 8.0
    out, _ = localise(ground_pixels(ground), np.zeros(1, dtype=int), np.zeros((1, 2)), np.zeros(1), CAMERA,
                      no_drift(1, CAMERA.pitch), sized, np.random.default_rng(1), box_height=np.array([height_px]))
    np.testing.assert_allclose(out[0], [8.0, 0.0], atol=1e-3)
