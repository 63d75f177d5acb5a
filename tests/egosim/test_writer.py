"""Writer: the L2 layout, the ego row last, labels as strata."""

from __future__ import annotations

import numpy as np

from egotraj_bench.data.l2 import read_l2, write_l2
from egotraj_bench.data.scenes import COL_ID, COL_VALID, COL_YAW
from egotraj_bench.egosim.writer import (
    LABELS,
    SceneRows,
    build_scene_set,
    ego_labels,
    empty_scene_set,
)


def scene(agents: int, seed: int) -> SceneRows:
    rng = np.random.default_rng(seed)
    t = np.arange(20)[:, None] * 0.4
    clean = np.stack([np.hstack([t, t * 0 + k]) for k in range(agents + 1)])
    valid = rng.random((agents + 1, 8)) < 0.7
    valid[-1] = True
    labels = {"occluded": np.arange(agents + 1), "out_of_view": np.zeros(agents + 1, int),
              "id_switch": np.zeros(agents + 1, bool), "loc_error": np.full(agents + 1, 0.3),
              "range": np.full(agents + 1, 4.0)}
    for name, value in ego_labels().items():
        labels[name][-1] = value[0]
    return SceneRows(clean=clean, history=clean[:, :8] + 0.1, pixels=np.zeros((agents + 1, 8, 2)), valid=valid,
                     agent_id=np.append(np.arange(agents), -1), is_ego=np.arange(agents + 1) == agents, labels=labels)


def test_scene_set_layout_and_round_trip(tmp_path):
    scenes = build_scene_set([scene(2, 0), scene(4, 1)])
    assert scenes.seq_start_end.tolist() == [[0, 3], [3, 8]]
    assert scenes.is_ego.tolist() == [False, False, True, False, False, False, False, True]
    assert scenes.all_obs.dtype == np.float32 and scenes.all_pred.dtype == np.float32
    assert (scenes.all_pred[:, :, COL_VALID] == 1).all()
    np.testing.assert_allclose(scenes.all_pred[0, :, COL_YAW], 0.0)  # walking along +x
    assert scenes.all_obs[2, 0, COL_ID] == -1
    assert set(scenes.strata) == set(LABELS)
    assert scenes.strata["id_switch"].dtype == bool and scenes.strata["loc_error"].dtype == np.float32
    back = read_l2(write_l2(tmp_path / "s.npz", scenes))
    np.testing.assert_array_equal(back.all_obs, scenes.all_obs)
    np.testing.assert_array_equal(back.strata["occluded"], scenes.strata["occluded"])
    np.testing.assert_array_equal(back.is_ego, scenes.is_ego)


def test_an_empty_scene_set_is_writable(tmp_path):
    back = read_l2(write_l2(tmp_path / "e.npz", empty_scene_set(), allow_empty=True), allow_empty=True)
    assert back.num_scenes == 0 and back.all_obs.shape == (0, 8, 7)


def test_a_standing_path_keeps_its_heading_only_in_new_data_versions():
    """v0/v1 (the default) write 0 where a path stands, so their files stay byte-identical;
    `hold_heading=True` keeps the heading it last moved with (and its first one before)."""
    from egotraj_bench.egosim.writer import heading_of

    path = np.array([[0, 0], [0, 0], [0, 1], [0, 2], [1, 2], [1, 2], [1, 2], [1, 2]], float)
    np.testing.assert_allclose(np.degrees(heading_of(path)), [0, 90, 90, 45, 0, 0, 0, 0])
    up = np.array([[0, 0], [0, 1], [0, 2], [0, 2], [0, 2]], float)
    np.testing.assert_allclose(np.degrees(heading_of(up)), [90, 90, 90, 0, 0])
    np.testing.assert_allclose(np.degrees(heading_of(up, hold=True)), [90, 90, 90, 90, 90])
    np.testing.assert_allclose(np.degrees(heading_of(path, hold=True)), [90, 90, 90, 45, 0, 0, 0, 0])
    assert (heading_of(np.zeros((3, 8, 2)), hold=True) == 0).all()  # never moved: no heading to keep
    rows = scene(2, 0)
    assert build_scene_set([rows]).all_obs.tobytes() == build_scene_set([rows], hold_heading=False).all_obs.tobytes()
