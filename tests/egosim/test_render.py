"""render_scene: an RGB frame of the requested size, and a valid PNG."""

from __future__ import annotations

import numpy as np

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
