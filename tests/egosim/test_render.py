"""render_scene: an RGB frame of the requested size, and a valid PNG."""

from __future__ import annotations

import numpy as np
import pytest

from egotraj_bench.egosim.pipeline import simulate
from egotraj_bench.egosim.render import render_scene

from .scenarios import walkers


def test_render_scene_writes_a_png_of_the_expected_size(tmp_path):
    scenes = simulate(walkers(20, 60, seed=5), "tbd-like", 0)
    out = tmp_path / "scene.png"
    image = render_scene(scenes, 0, candidates=np.repeat(scenes.future[:, None], 2, axis=1), out=out,
                         size=(800, 600))
    assert image.shape == (600, 800, 3) and image.dtype == np.uint8
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    from matplotlib.image import imread

    assert imread(out).shape[:2] == (600, 800)
    assert image.std() > 0  # something was drawn


def standing_observer_scene(hold_heading: bool = False):
    """One agent walking +x; the observer walks +y for 5 steps and then stands (3 steps)."""
    from egotraj_bench.egosim.writer import SceneRows, build_scene_set, ego_labels

    t = np.arange(20) * 0.4
    agent = np.stack([t, np.full(20, 3.0)], axis=1)
    ego_y = np.minimum(np.arange(20), 4) * 0.5
    ego = np.stack([np.zeros(20), ego_y], axis=1)
    clean = np.stack([agent, ego])
    labels = {name: np.concatenate([value, value]) for name, value in ego_labels().items()}
    rows = SceneRows(clean=clean, history=clean[:, :8], pixels=np.zeros((2, 8, 2)), valid=np.ones((2, 8), bool),
                     agent_id=np.array([0, -1]), is_ego=np.array([False, True]), labels=labels)
    return build_scene_set([rows], {"camera": {"hfov_deg": 60.0, "max_range": 8.0}}, hold_heading=hold_heading)


def test_the_view_wedge_faces_the_way_a_standing_observer_last_walked_and_a_legend_names_the_marks():
    from matplotlib.patches import Wedge

    from egotraj_bench.data.scenes import COL_YAW
    from egotraj_bench.egosim.render import scene_figure

    scenes = standing_observer_scene()
    assert scenes.all_obs[1, -1, COL_YAW] == 0.0  # the v0/v1 yaw column: 0 (+x) for a standing path
    ax = scene_figure(scenes, 0).axes[0]
    wedge = next(p for p in ax.patches if isinstance(p, Wedge))
    assert (wedge.theta1, wedge.theta2) == pytest.approx((60.0, 120.0))  # 90 degrees (+y) +- half the 60 degree view
    labels = [text.get_text() for text in ax.get_legend().get_texts()]
    assert labels == ["clean past", "noisy history (observed)", "invalid step", "clean future", "observer (ego)",
                      "observer's field of view"]
