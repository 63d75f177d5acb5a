"""The L2 reader/writer: official layout, validation errors, the ego-row rule, exact bytes."""

from __future__ import annotations

import numpy as np
import pytest

from egotraj_bench.data.l2 import find_ego_rows, read_l2, validate_l2, write_l2
from egotraj_bench.errors import DataFormatError
from tests.fixtures import official_arrays


@pytest.fixture
def arrays():
    return official_arrays(num_scenes=6, max_agents=5, ego="last", seed=1)


def save(tmp_path, arrays, name="split.npz"):
    path = tmp_path / name
    np.savez(path, **arrays)
    return path


def test_reads_official_keys_without_extras(tmp_path, arrays):
    scenes = read_l2(save(tmp_path, arrays))
    assert scenes.num_scenes == 6
    assert scenes.num_agents == arrays["all_obs"].shape[0]
    np.testing.assert_array_equal(scenes.history, arrays["all_obs"][:, :, :2])
    np.testing.assert_array_equal(scenes.future, arrays["all_pred"][:, 8:, :2])
    np.testing.assert_array_equal(scenes.valid, arrays["all_obs"][:, :, 5] == 1)
    assert scenes.provenance["ego_source"] == "rule:auto"
    assert len(scenes.provenance["sha256"]) == 64


def test_round_trip_keeps_extras_and_official_dtypes(tmp_path, arrays):
    scenes = read_l2(save(tmp_path, arrays))
    labelled = type(scenes)(scenes.all_obs, scenes.all_pred, scenes.seq_start_end, scenes.is_ego,
                            {"occluded": np.arange(scenes.num_agents) % 3}, {})
    path = write_l2(tmp_path / "out.npz", labelled)
    with np.load(path) as npz:
        assert npz["all_obs"].dtype == np.float32 and npz["all_pred"].dtype == np.float32
        assert npz["num_peds"].dtype.kind == "i" and npz["seq_start_end"].dtype.kind == "i"
        assert npz["is_ego"].dtype == bool
        assert "strata_occluded" in npz.files
    again = read_l2(path)
    assert again.provenance["ego_source"] == "key"
    np.testing.assert_array_equal(again.all_obs, scenes.all_obs)
    np.testing.assert_array_equal(again.is_ego, scenes.is_ego)
    np.testing.assert_array_equal(again.strata["occluded"], labelled.strata["occluded"])


def test_equal_data_gives_equal_bytes(tmp_path, arrays):
    scenes = read_l2(save(tmp_path, arrays))
    first = write_l2(tmp_path / "a.npz", scenes).read_bytes()
    second = write_l2(tmp_path / "b.npz", scenes).read_bytes()
    assert first == second


@pytest.mark.parametrize(
    "mutate, key, words",
    [
        (lambda a: a.pop("num_peds"), "num_peds", "missing key"),
        (lambda a: a.update(all_obs=a["all_obs"][:, :7]), "all_obs", "expected shape [N, 8, 7], found"),
        (lambda a: a.update(all_pred=a["all_pred"][:-1]), "all_pred", "expected shape"),
        (lambda a: a.update(all_obs=a["all_obs"][..., :6]), "all_obs", "found"),
        (lambda a: a.update(num_peds=a["num_peds"] + 1), "seq_start_end", "num_peds says"),
        (lambda a: a.update(seq_start_end=a["seq_start_end"][::-1].copy(), num_peds=a["num_peds"][::-1].copy()),
         "seq_start_end", "contiguously"),
        (lambda a: a["all_obs"].__setitem__((0, 0, 0), np.nan), "all_obs", "NaN/inf"),
        (lambda a: a["all_pred"].__setitem__((2, 3, 1), np.inf), "all_pred", "NaN/inf"),
        (lambda a: a["all_obs"].__setitem__((0, 0, 5), 0.5), "all_obs", "valid flags"),
        (lambda a: a.update(num_peds=a["num_peds"].astype(np.float32)), "num_peds", "expected int dtype"),
    ],
)
def test_malformed_files_name_file_key_and_problem(tmp_path, arrays, mutate, key, words):
    mutate(arrays)
    path = save(tmp_path, arrays, "broken.npz")
    with pytest.raises(DataFormatError) as info:
        read_l2(path)
    message = str(info.value)
    assert "broken.npz" in message and f"'{key}'" in message and words in message
    assert info.value.key == key


def test_not_an_npz_file(tmp_path):
    path = tmp_path / "junk.npz"
    path.write_bytes(b"not a zip")
    with pytest.raises(DataFormatError, match="junk.npz: not a readable npz"):
        read_l2(path)


def test_validate_accepts_extras():
    arrays = official_arrays(3, 4, "first", 0)
    arrays["is_ego"] = np.zeros(arrays["all_obs"].shape[0], bool)
    validate_l2(arrays)
    arrays["is_ego"] = arrays["is_ego"][:-1]
    with pytest.raises(DataFormatError, match="is_ego"):
        validate_l2(arrays)


@pytest.mark.parametrize("convention", ["first", "last"])
def test_ego_rule_finds_the_clean_row_in_both_conventions(convention):
    arrays = official_arrays(num_scenes=20, max_agents=6, ego=convention, seed=3)
    sse = arrays["seq_start_end"]
    is_ego = find_ego_rows(arrays["all_obs"], arrays["all_pred"], sse)
    expected = sse[:, 0] if convention == "first" else sse[:, 1] - 1
    np.testing.assert_array_equal(np.flatnonzero(is_ego), expected)


def test_ego_rule_on_clean_scenes_prefers_last_then_first():
    arrays = official_arrays(num_scenes=2, max_agents=3, ego="last", seed=0)
    obs, pred, sse = arrays["all_obs"], arrays["all_pred"], arrays["seq_start_end"]
    obs[:, :, :2] = pred[:, :8, :2]  # every row clean: ambiguous, the last row wins
    obs[:, :, 5] = 1
    assert np.flatnonzero(find_ego_rows(obs, pred, sse)).tolist() == (sse[:, 1] - 1).tolist()
    obs[sse[:, 1] - 1, 0, 0] += 1.0  # last rows no longer clean: the first row is taken
    assert np.flatnonzero(find_ego_rows(obs, pred, sse)).tolist() == sse[:, 0].tolist()
    assert not find_ego_rows(obs, pred, sse, rule="none").any()
