"""Detector: misses, box noise, occlusion bias of the box bottom, false positives."""

from __future__ import annotations

import numpy as np

from egotraj_bench.egosim.camera import Camera, CameraConfig, person_boxes
from egotraj_bench.egosim.detector import (
    DetectorConfig,
    detect,
    detection_probability,
    perfect_detections,
    pixel_noise_std,
)
from egotraj_bench.egosim.visibility import VisibilityConfig, compute_visibility

CAMERA = Camera.from_config(CameraConfig())


def run(people: np.ndarray, config: DetectorConfig, seed: int = 0):
    steps, count = people.shape[:2]
    position, heading = np.zeros((steps, 2)), np.zeros(steps)
    boxes = person_boxes(people, np.full(count, 0.25), np.full(count, 1.7), position, heading, CAMERA)
    vis = compute_visibility(boxes, CAMERA.width, CAMERA.height, VisibilityConfig())
    return boxes, vis, detect(boxes, vis, CAMERA, position, heading, config, np.random.default_rng(seed))


def test_a_person_fully_hidden_behind_a_nearer_one_is_not_detected():
    people = np.tile(np.array([[[4.0, 0.0], [8.0, 0.0]]]), (200, 1, 1))
    _, vis, det = run(people, DetectorConfig(false_positive_rate=0.0))
    assert (vis.visible_fraction[:, 1] == 0).all()
    assert not (det.person == 1).any()
    assert (det.person == 0).sum() > 150


def test_misses_depend_on_the_visible_fraction():
    p = detection_probability(np.array([0.0, 0.1, 0.35, 0.9, 1.0]), np.full(5, 100.0), DetectorConfig())
    assert p[0] == 0.0 and np.all(np.diff(p) > 0)
    assert detection_probability(np.array([1.0]), np.array([5.0]), DetectorConfig())[0] == 0.0  # too small


def test_box_noise_grows_as_the_box_shrinks():
    std = pixel_noise_std(np.array([400.0, 200.0, 50.0]), DetectorConfig(pixel_noise=1.0))
    assert std[0] < std[1] < std[2]


def test_detected_boxes_jitter_around_the_true_box():
    people = np.tile(np.array([[[6.0, 0.0]]]), (400, 1, 1))
    boxes, _, det = run(people, DetectorConfig(pixel_noise=2.0, false_positive_rate=0.0, max_detection_rate=1.0))
    error = det.box - boxes.box[det.step, det.person]
    assert abs(error.mean()) < 0.3 and 1.0 < error.std() < 4.0


def test_amodal_switch_keeps_the_full_body_bottom_under_occlusion():
    people = np.tile(np.array([[[3.0, 0.0], [6.0, 0.0]]]), (50, 1, 1))
    steps = len(people)
    boxes = person_boxes(people, np.array([0.35, 0.25]), np.array([0.9, 1.7]), np.zeros((steps, 2)),
                         np.zeros(steps), CAMERA)
    vis = compute_visibility(boxes, CAMERA.width, CAMERA.height, VisibilityConfig())
    quiet = DetectorConfig(pixel_noise=0.0, false_positive_rate=0.0, max_detection_rate=1.0, miss_half_fraction=0.0,
                           miss_slope=0.01)
    visible_only = detect(boxes, vis, CAMERA, np.zeros((steps, 2)), np.zeros(steps), quiet, np.random.default_rng(0))
    amodal = detect(boxes, vis, CAMERA, np.zeros((steps, 2)), np.zeros(steps),
                    DetectorConfig(**{**quiet.__dict__, "amodal": 1.0}), np.random.default_rng(0))
    far = visible_only.person == 1
    assert (visible_only.box[far, 3] < boxes.box[0, 1, 3] - 20).all()  # bottom moved up
    np.testing.assert_allclose(amodal.box[amodal.person == 1, 3], boxes.box[0, 1, 3])


def test_false_positives_come_at_the_configured_rate():
    people = np.full((2000, 1, 2), np.nan)
    _, _, det = run(people, DetectorConfig(false_positive_rate=0.1))
    assert (det.person == -1).all()
    assert 120 < len(det) < 280


def test_perfect_detections_report_everyone_in_view():
    people = np.tile(np.array([[[4.0, 0.0], [8.0, 0.0]]]), (3, 1, 1))
    boxes, vis, _ = run(people, DetectorConfig())
    det = perfect_detections(vis, boxes)
    assert len(det) == 6  # hidden or not, the detector stage off sees everyone in view
