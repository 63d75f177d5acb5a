"""Visibility: field of view, range, occlusion by nearer people, image borders."""

from __future__ import annotations

import numpy as np

from egotraj_bench.egosim.camera import Camera, CameraConfig, person_boxes
from egotraj_bench.egosim.visibility import VisibilityConfig, compute_visibility, everyone_visible

CAMERA = Camera.from_config(CameraConfig())


def visibility_of(people: np.ndarray, config: VisibilityConfig | None = None):
    steps, count = people.shape[:2]
    boxes = person_boxes(people, np.full(count, 0.25), np.full(count, 1.7), np.zeros((steps, 2)), np.zeros(steps),
                         CAMERA)
    return compute_visibility(boxes, CAMERA.width, CAMERA.height, config or VisibilityConfig())


def test_a_person_behind_a_nearer_one_is_fully_hidden():
    vis = visibility_of(np.array([[[4.0, 0.0], [8.0, 0.0]]]))
    assert vis.visible_fraction[0, 0] == 1.0
    assert vis.visible_fraction[0, 1] == 0.0 and vis.occluded_fraction[0, 1] == 1.0
    assert vis.in_view[0, 1] and vis.occluded[0, 1]  # in view, but hidden
    assert np.isnan(vis.visible_box[0, 1]).all()


def test_partial_occlusion_hides_part_and_raises_the_visible_box_bottom():
    # A nearer person standing half in front of a farther one.
    vis = visibility_of(np.array([[[4.0, 0.15], [7.0, 0.0]]]))
    assert 0.0 < vis.visible_fraction[0, 1] < 1.0
    # Alone, the farther person is fully visible with its full box.
    alone = visibility_of(np.array([[[7.0, 0.0]]]))
    assert alone.visible_fraction[0, 0] == 1.0
    assert vis.visible_area[0, 1] < alone.visible_area[0, 0]


def test_legs_hidden_move_the_box_bottom_up():
    # A low obstacle-like nearer person: a child-sized body hides the legs of the one behind.
    people = np.array([[[3.0, 0.0], [6.0, 0.0]]])
    boxes = person_boxes(people, np.array([0.35, 0.25]), np.array([0.9, 1.7]), np.zeros((1, 2)), np.zeros(1), CAMERA)
    vis = compute_visibility(boxes, CAMERA.width, CAMERA.height, VisibilityConfig())
    assert vis.visible_box[0, 1, 3] < boxes.box[0, 1, 3] - 20  # bottom clearly higher in the image
    assert vis.visible_fraction[0, 1] > 0.3


def test_outside_the_field_of_view_or_range_is_not_in_view():
    people = np.array([[[1.0, 6.0], [-5.0, 0.0], [20.0, 0.0], [6.0, 0.5]]])
    vis = visibility_of(people, VisibilityConfig(max_range=12.0))
    assert vis.in_view[0].tolist() == [False, False, False, True]


def test_truncation_at_the_image_border():
    # Close and to the side: part of the body leaves the image.
    vis = visibility_of(np.array([[[2.0, 1.9]]]))
    assert vis.in_view[0, 0]
    assert 0.0 < vis.visible_fraction[0, 0] < 1.0
    assert vis.visible_box[0, 0, 0] < 20.0  # cut at the left border (to a raster cell)


def test_absent_people_are_not_visible_and_the_stage_can_be_off():
    people = np.array([[[np.nan, np.nan], [5.0, 0.0]]])
    vis = visibility_of(people)
    assert not vis.in_view[0, 0] and vis.visible_fraction[0, 0] == 0.0
    off = everyone_visible(np.array([[False, True]]))
    assert off.in_view.tolist() == [[False, True]] and off.visible_fraction[0, 1] == 1.0


def test_many_steps_give_the_same_result_as_one_step_at_a_time():
    rng = np.random.default_rng(0)
    people = rng.uniform((2, -4), (12, 4), size=(30, 12, 2))
    people[rng.random((30, 12)) < 0.2] = np.nan
    together = visibility_of(people)
    for t in (0, 7, 29):
        alone = visibility_of(people[t:t + 1])
        np.testing.assert_allclose(together.visible_fraction[t], alone.visible_fraction[0])
        np.testing.assert_array_equal(together.in_view[t], alone.in_view[0])
