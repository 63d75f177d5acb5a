"""The L2 reader/writer: official layout, validation errors, the ego-row rule, exact bytes."""

from __future__ import annotations

import numpy as np
import pytest

from egotraj_bench.data.l2 import find_ego_rows, read_l2, sha256_of, validate_l2, write_l2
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
        (lambda a: a.update(all_obs=a["all_obs"].astype(np.int64)), "all_obs", "expected float dtype, found int64"),
        (lambda a: a.update(all_pred=a["all_pred"].astype(np.int32)), "all_pred", "expected float dtype"),
        (lambda a: a.update(seq_start_end=a["seq_start_end"].astype(np.float64)), "seq_start_end",
         "expected int dtype"),
        (lambda a: a["all_obs"].__setitem__((1, 2, 0), np.nan), "all_obs", "1 NaN/inf values, first at index (1, 2, 0)"),
        (lambda a: a["all_obs"].__setitem__((0, 0, 5), 0.5), "all_obs", "found [0.5]"),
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


def test_validate_refuses_an_empty_split_by_default():
    empty = {k: v[:0] for k, v in official_arrays(2, 3, "last", 0).items()}
    with pytest.raises(DataFormatError, match="no scenes"):
        validate_l2(empty)
    validate_l2(empty, allow_empty=True)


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


def test_a_row_with_invalid_steps_is_no_ego_even_if_its_filled_history_is_the_clean_past():
    """The rule asks for all 8 steps valid *and* the history equal to the clean past: a row
    whose invalid steps were filled with exactly the clean values is not a candidate."""
    arrays = official_arrays(num_scenes=2, max_agents=3, ego="last", seed=0)
    obs, pred, sse = arrays["all_obs"], arrays["all_pred"], arrays["seq_start_end"]
    obs[:, :, 5] = 1
    for start, end in sse:  # in each scene, the first and the last rows are clean
        obs[[start, end - 1], :, :2] = pred[[start, end - 1], :8, :2]
    first0, last0, last1 = sse[0, 0], sse[0, 1] - 1, sse[1, 1] - 1
    obs[last0, 2, 5] = 0  # scene 0: the last row has an invalid step, its fill equal to the clean past
    np.testing.assert_array_equal(np.flatnonzero(find_ego_rows(obs, pred, sse)), [first0, last1])
    obs[first0, [0, 7], 5] = 0  # scene 0's first row too (its ends invalid): no row there qualifies
    np.testing.assert_array_equal(np.flatnonzero(find_ego_rows(obs, pred, sse)), [last1])


# ----------------------------------------------------------------- unreadable and unsafe files
def _deflated_npz_without_end(path):
    """An npz whose deflate stream stops early and whose size field points past the file's end."""
    import struct
    import zipfile
    import zlib
    from io import BytesIO

    raw = BytesIO()
    np.lib.format.write_array(raw, np.zeros((50, 8, 7), np.float32))
    raw = raw.getvalue()
    squeeze = zlib.compressobj(6, zlib.DEFLATED, -15)
    partial = squeeze.compress(raw[: len(raw) // 2]) + squeeze.flush(zlib.Z_SYNC_FLUSH)
    out = BytesIO()
    with zipfile.ZipFile(out, "w", zipfile.ZIP_STORED) as archive:
        archive.writestr("all_obs.npy", partial)
    data = bytearray(out.getvalue())
    fields = (zlib.crc32(raw), len(partial) + 10**6, len(raw))
    local, central = data.index(b"PK\x03\x04"), data.index(b"PK\x01\x02")
    struct.pack_into("<H", data, local + 8, zipfile.ZIP_DEFLATED)
    struct.pack_into("<III", data, local + 14, *fields)
    struct.pack_into("<H", data, central + 10, zipfile.ZIP_DEFLATED)
    struct.pack_into("<III", data, central + 16, *fields)
    path.write_bytes(bytes(data))


def _npz_with_header(path, key, header_shape, data_rows):
    """An npz whose member's .npy header claims `header_shape` but holds `data_rows` rows."""
    import zipfile

    body = np.zeros((data_rows, 8, 7), np.float32)
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as archive, archive.open(f"{key}.npy", "w") as member:
        np.lib.format.write_array_header_1_0(member, {"descr": "<f4", "fortran_order": False, "shape": header_shape})
        member.write(body.tobytes())


def _corrupt_deflate(tmp_path, arrays):
    path = tmp_path / "bad.npz"
    np.savez_compressed(path, **arrays)
    data = bytearray(path.read_bytes())
    middle = len(data) // 3
    data[middle:middle + 64] = bytes(64)
    path.write_bytes(bytes(data))
    return path


def _truncated(tmp_path, arrays):
    path = tmp_path / "bad.npz"
    np.savez_compressed(path, **arrays)
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    return path


def _object_member(tmp_path, arrays):
    path = tmp_path / "bad.npz"
    np.savez(path, **{**arrays, "strata_note": np.array([{"a": 1}] * len(arrays["all_obs"]), dtype=object)})
    return path


def _make(writer):
    def build(tmp_path, arrays):
        path = tmp_path / "bad.npz"
        writer(path, arrays)
        return path
    return build


@pytest.mark.parametrize(
    "build, words",
    [
        (_make(lambda p, a: p.write_bytes(b"")), "the file is empty"),
        (_make(lambda p, a: p.write_text("frame ped x y\n1 2 3.0 4.0\n")), "it is a text file"),
        (_make(lambda p, a: np.save(open(p, "wb"), a["all_obs"])), "a single .npy array, not an npz archive"),
        (_make(lambda p, a: np.save(open(p, "wb"), np.array([object()]), allow_pickle=True)), "single .npy"),
        (_make(lambda p, a: p.write_bytes(__import__("pickle").dumps(a))), "pickled Python objects"),
        (_make(lambda p, a: p.write_bytes(bytes(range(256)) * 4)), "not a zip archive"),
        (_truncated, "truncated zip archive"),
        (_corrupt_deflate, "truncated or corrupt"),
        (_make(lambda p, a: _deflated_npz_without_end(p)), "truncated or corrupt (EOFError"),
        (_object_member, "holds Python objects"),
        (_make(lambda p, a: _npz_with_header(p, "all_obs", (10**12, 8, 7), 4)), "claims shape [1000000000000, 8, 7]"),
        (_make(lambda p, a: _npz_with_header(p, "all_obs", (3, 8, 7), 4)), "the file is truncated or corrupt"),
    ],
    ids=["empty", "text", "npy-renamed", "pickled-npy", "pickle", "binary", "truncated", "corrupt-deflate",
         "eof", "object-array", "huge-header", "short-header"],
)
def test_unreadable_files_raise_one_data_format_error(tmp_path, arrays, build, words):
    path = build(tmp_path, arrays)
    with pytest.raises(DataFormatError) as info:
        read_l2(path)
    message = str(info.value)
    assert message.startswith(f"{path}") and words in message, message
    assert type(info.value) is DataFormatError


def test_absurd_header_is_refused_before_allocating(tmp_path, monkeypatch):
    path = tmp_path / "huge.npz"
    _npz_with_header(path, "all_obs", (10**12, 8, 7), 2)
    calls = count_inflations(monkeypatch)
    with pytest.raises(DataFormatError, match="huge.npz, key 'all_obs': the .npy header claims"):
        read_l2(path)
    assert calls == []


def test_unreadable_file_message_says_what_to_do(tmp_path, arrays):
    path = _truncated(tmp_path, arrays)
    with pytest.raises(DataFormatError, match="re-download it .*egotraj-bench download"):
        read_l2(path)


def test_cli_check_prints_one_line_for_a_corrupt_file(tmp_path, arrays, capsys):
    from egotraj_bench.cli import main

    path = _truncated(tmp_path, arrays)
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {path}: not a readable npz file") and err.count("\n") == 1
    assert "Traceback" not in err


def inner_gap(a):
    """A one-row gap after scene 0 while the first scene starts at 0 and the last ends at N
    (the last scene is one row shorter), so only the contiguity check can see it."""
    sse = a["seq_start_end"].copy()
    sse[1:] += 1
    sse[-1, 1] -= 1
    num_peds = a["num_peds"].copy()
    num_peds[-1] -= 1
    return {"seq_start_end": sse, "num_peds": num_peds}


@pytest.mark.parametrize(
    "mutate, key, words",
    [
        (lambda a: a.update(num_peds=a["num_peds"][:0], seq_start_end=a["seq_start_end"][:0]), "num_peds",
         "rows not covered by scenes"),
        (lambda a: a.update(all_obs=a["all_obs"][:0], all_pred=a["all_pred"][:0], num_peds=a["num_peds"][:0],
                            seq_start_end=a["seq_start_end"][:0]), "num_peds", "no scenes"),
        (lambda a: a.update(num_peds=np.concatenate([a["num_peds"], [0]]),
                            seq_start_end=np.concatenate([a["seq_start_end"], [[len(a["all_obs"])] * 2]])),
         "num_peds", "scene 6 has 0"),
        (lambda a: a.update(seq_start_end=a["seq_start_end"] + np.array([[0, 0]] + [[1, 1]] * 5)), "seq_start_end",
         "without gaps"),
        (lambda a: a.update(**inner_gap(a)), "seq_start_end", "without gaps"),
        (lambda a: a.update(strata_occluded=np.zeros(len(a["all_obs"]) - 1, bool)), "strata_occluded",
         "expected shape ["),
        (lambda a: a.update(is_ego=np.zeros(len(a["all_obs"]), np.float32)), "is_ego", "expected bool dtype"),
        (lambda a: a.update(is_ego=np.full(len(a["all_obs"]), 2, np.int64)), "is_ego", "found values [2]"),
    ],
    ids=["rows-without-scenes", "empty", "zero-agent-scene", "gap", "inner-gap", "strata-length", "float-ego",
         "int-ego-2"],
)
def test_inconsistent_scenes_are_rejected(tmp_path, arrays, mutate, key, words):
    mutate(arrays)
    path = save(tmp_path, arrays, "broken.npz")
    with pytest.raises(DataFormatError) as info:
        read_l2(path)
    message = str(info.value)
    assert "broken.npz" in message and f"'{key}'" in message and words in message, message


def test_is_ego_as_zero_one_integers_is_accepted(tmp_path, arrays):
    ego = np.zeros(len(arrays["all_obs"]), np.int64)
    ego[arrays["seq_start_end"][:, 1] - 1] = 1
    scenes = read_l2(save(tmp_path, {**arrays, "is_ego": ego}))
    assert scenes.is_ego.dtype == bool and scenes.is_ego.sum() == 6


def test_empty_files_are_written_and_read_only_when_allowed(tmp_path, arrays):
    empty = read_l2(save(tmp_path, arrays)).subset([])
    with pytest.raises(DataFormatError, match="out.npz, key 'num_peds': no scenes"):
        write_l2(tmp_path / "out.npz", empty)
    assert not (tmp_path / "out.npz").exists()
    path = write_l2(tmp_path / "out.npz", empty, allow_empty=True)
    with pytest.raises(DataFormatError, match="no scenes"):
        read_l2(path)
    assert read_l2(path, allow_empty=True).num_scenes == 0


def test_explicit_ego_rules_mark_first_last_or_no_row():
    arrays = official_arrays(4, 4, "last", 3)
    sse = arrays["seq_start_end"]
    n = len(arrays["all_obs"])
    for rule, rows in (("first", sse[:, 0]), ("last", sse[:, 1] - 1), ("none", [])):
        is_ego = find_ego_rows(arrays["all_obs"], arrays["all_pred"], sse, rule=rule)
        assert is_ego.dtype == bool and sorted(np.flatnonzero(is_ego)) == sorted(int(r) for r in rows), rule
        assert is_ego.shape == (n,)
    with pytest.raises(ValueError, match="unknown ego rule"):
        find_ego_rows(arrays["all_obs"], arrays["all_pred"], sse, rule="middle")


def test_npy_members_in_format_version_2_are_read(tmp_path, arrays):
    import zipfile

    path = tmp_path / "v2.npz"
    with zipfile.ZipFile(path, "w") as archive:
        for key, value in arrays.items():
            with archive.open(f"{key}.npy", "w") as member:
                np.lib.format.write_array(member, value, version=(2, 0))
    scenes = read_l2(path)
    np.testing.assert_array_equal(scenes.history, arrays["all_obs"][:, :, :2])


def test_sha256_of_is_the_digest_of_the_whole_file_across_read_blocks(tmp_path):
    import hashlib

    path = tmp_path / "blob.bin"
    path.write_bytes(np.random.default_rng(0).bytes(3 * (1 << 20) + 17))  # three blocks and a bit
    assert sha256_of(path) == hashlib.sha256(path.read_bytes()).hexdigest()
    (tmp_path / "empty").write_bytes(b"")
    assert sha256_of(tmp_path / "empty") == hashlib.sha256(b"").hexdigest()


def test_a_row_exactly_at_the_tolerance_is_still_clean():
    obs = np.zeros((2, 8, 7), np.float32)
    obs[:, :, 5] = 1.0
    pred = np.zeros((2, 20, 7), np.float32)
    obs[1, :, 0] = 0.5  # row 1 off by exactly the tolerance, row 0 off by more
    obs[0, :, 0] = 0.75
    sse = np.array([[0, 2]])
    np.testing.assert_array_equal(find_ego_rows(obs, pred, sse, tol=0.5), [False, True])
    np.testing.assert_array_equal(find_ego_rows(obs, pred, sse, tol=0.25), [False, False])


def test_written_files_hold_float32_whatever_the_scene_sets_dtype(tmp_path, arrays):
    scenes = read_l2(save(tmp_path, arrays))
    wide = type(scenes)(scenes.all_obs.astype(np.float64), scenes.all_pred.astype(np.float64), scenes.seq_start_end,
                        scenes.is_ego, {}, {})
    with np.load(write_l2(tmp_path / "out.npz", wide)) as npz:
        assert npz["all_obs"].dtype == np.float32 and npz["all_pred"].dtype == np.float32


def test_written_members_carry_the_fixed_zip_timestamp(tmp_path, arrays):
    import zipfile

    path = write_l2(tmp_path / "out.npz", read_l2(save(tmp_path, arrays)))
    with zipfile.ZipFile(path) as archive:
        infos = archive.infolist()
    assert [i.filename for i in infos] == ["all_obs.npy", "all_pred.npy", "num_peds.npy", "seq_start_end.npy",
                                           "is_ego.npy"]
    assert {i.date_time for i in infos} == {(1980, 1, 1, 0, 0, 0)}
    assert {i.compress_type for i in infos} == {zipfile.ZIP_DEFLATED}


def test_object_strata_are_never_pickled_into_a_file(tmp_path, arrays):
    scenes = read_l2(save(tmp_path, arrays))
    labelled = type(scenes)(scenes.all_obs, scenes.all_pred, scenes.seq_start_end, scenes.is_ego,
                            {"tag": np.array([{"a": 1}] * scenes.num_agents, dtype=object)}, {})
    with pytest.raises(ValueError, match="allow_pickle"):
        write_l2(tmp_path / "out.npz", labelled)
    assert not (tmp_path / "out.npz").exists()


def test_validating_bare_arrays_names_them_as_arrays(arrays):
    with pytest.raises(DataFormatError, match="^<arrays>, key .num_peds.: missing key"):
        validate_l2({k: v for k, v in arrays.items() if k != "num_peds"})


def test_a_missing_file_is_named(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"absent\.npz: no such L2 file$"):
        read_l2(tmp_path / "absent.npz")


def test_wider_floats_in_a_file_are_read_as_float32(tmp_path, arrays):
    wide = {**arrays, "all_obs": arrays["all_obs"].astype(np.float64), "all_pred": arrays["all_pred"].astype(np.float64)}
    scenes = read_l2(save(tmp_path, wide))
    assert scenes.all_obs.dtype == np.float32 and scenes.all_pred.dtype == np.float32


@pytest.mark.parametrize(("head", "said"), [
    (b"\x93NUMPY\x01\x00" + b"x" * 56, "it is a single .npy array, not an npz archive (an .npy renamed to .npz?)"),
    (b"PK\x03\x04" + b"\x00" * 60, "it is a truncated zip archive (its directory at the end is missing)"),
    (b"\x80\x04\x95" + b"\x00" * 61, "it holds pickled Python objects, which are never loaded (unpickling can run code)"),
    (b"hello, this is a text file of many words\n" + b"y" * 23, "it is a text file, not a zip archive (it starts with "
                                                                "'hello, this is a tex')"),
    (bytes(range(64)), r"it is not a zip archive (it starts with b'\x00\x01\x02\x03\x04\x05\x06\x07')"),
    # a two-byte character cut at byte 64 is ignored: 63 bytes of text
    (b"a" * 63 + "é".encode()[:1], "it is a text file, not a zip archive (it starts with 'aaaaaaaaaaaaaaaaaaaa')"),
    # 61 characters in 64 bytes (three of two bytes) still read as text, 60 in 64 do not
    ("ééé".encode() + b"b" * 58, "it is a text file, not a zip archive (it starts with 'ééébbbbbbbbbbbbbbbbb')"),
    ("éééé".encode() + b"b" * 56, "it is not a zip archive (it starts with b'\\xc3\\xa9\\xc3\\xa9\\xc3\\xa9\\xc3\\xa9')"),
    ("é".encode() * 32, "it is not a zip archive (it starts with b'\\xc3\\xa9\\xc3\\xa9\\xc3\\xa9\\xc3\\xa9')"),
])
def test_what_a_file_that_is_not_an_npz_holds(head, said):
    from egotraj_bench.data.l2 import _what_it_is

    assert _what_it_is(head) == said


def _npz_with_member(path, name, payload):
    import zipfile

    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr(name, payload)
    return path


def test_an_npy_member_of_an_unknown_format_version_is_named(tmp_path):
    path = _npz_with_member(tmp_path / "v9.npz", "all_obs.npy", b"\x93NUMPY\x09\x00" + b"\x00" * 64)
    with pytest.raises(DataFormatError) as info:
        read_l2(path)
    assert str(info.value).startswith(f"{path}, key 'all_obs': not a readable .npy array (unsupported .npy format "
                                      "version (9, 0)). Check it is an L2 npz file")


def test_a_pickled_member_is_named_and_never_loaded(tmp_path):
    import io

    buffer = io.BytesIO()
    np.save(buffer, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    path = _npz_with_member(tmp_path / "obj.npz", "is_ego.npy", buffer.getvalue())
    with pytest.raises(DataFormatError) as info:
        read_l2(path)
    assert str(info.value).startswith(f"{path}, key 'is_ego': holds Python objects (pickled data), which are never "
                                      "loaded (unpickling can run code). Check it is")


def _tile(arrays, num_peds):
    """The arrays re-cut into scenes of `num_peds` rows each (same rows)."""
    ends = np.cumsum(num_peds)
    return {**arrays, "num_peds": np.asarray(num_peds, np.int64),
            "seq_start_end": np.stack([ends - num_peds, ends], 1).astype(np.int64)}


def test_validation_messages_name_the_first_bad_scene_and_values(arrays):
    n = len(arrays["all_obs"])
    rows = {k: v for k, v in arrays.items()}
    with pytest.raises(DataFormatError, match=r"rows not covered by scenes: \d+ rows but zero scenes \(num_peds and "
                                              r"seq_start_end are empty\)$"):
        validate_l2({**rows, "num_peds": rows["num_peds"][:0], "seq_start_end": rows["seq_start_end"][:0]})
    with pytest.raises(DataFormatError, match=r"scene 2 has 0$"):
        validate_l2(_tile(rows, [1, 1, 0, n - 2]))
    tiled = _tile(rows, [2, 1, n - 3])
    tiled["num_peds"] = np.array([2, 2, n - 3])
    with pytest.raises(DataFormatError, match=r"'seq_start_end': scene 1 spans 1 rows but num_peds says 2$"):
        validate_l2(tiled)
    gap = {**rows, "num_peds": np.array([1, 1, 1, 1, n - 5]),
           "seq_start_end": np.array([[0, 1], [2, 3], [3, 4], [4, 5], [5, n]])}  # row 1 in no scene
    with pytest.raises(DataFormatError, match=r"\(found \[\[0, 1\], \[2, 3\], \[3, 4\]\]\.\.\.\)$"):
        validate_l2(gap)
    obs = rows["all_obs"].copy()
    obs[:6, 0, 5] = [2, 3, 4, 5, 6, 7]
    with pytest.raises(DataFormatError, match=r"must be 0 or 1, found \[2\.0, 3\.0, 4\.0, 5\.0, 6\.0\]$"):
        validate_l2({**rows, "all_obs": obs})
    ego = np.zeros(n, np.int64)
    ego[:7] = [0, 1, 2, 3, 4, 5, 6]
    with pytest.raises(DataFormatError, match=r"found values \[2, 3, 4, 5, 6\]$"):
        validate_l2({**rows, "is_ego": ego})


def _zero_bomb(path, key, megabytes, shape_tail=(8, 7)):
    """An npz whose one member is `megabytes` of zeros: a few kB on disk, its header honest."""
    import zipfile

    rows = (megabytes << 20) // (4 * int(np.prod(shape_tail)))
    chunk = bytes(1 << 20)
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as archive, \
            archive.open(f"{key}.npy", "w", force_zip64=True) as member:
        np.lib.format.write_array_header_1_0(member, {"descr": "<f4", "fortran_order": False,
                                                      "shape": (rows, *shape_tail)})
        written = 0
        while written < rows * 4 * int(np.prod(shape_tail)):
            part = chunk[: rows * 4 * int(np.prod(shape_tail)) - written]
            member.write(part)
            written += len(part)
    return path


def count_inflations(monkeypatch) -> list[int]:
    """A list that grows by one each time an npz member is inflated (numpy's read_array)."""
    calls: list[int] = []
    real = np.lib.format.read_array
    monkeypatch.setattr(np.lib.format, "read_array", lambda *a, **k: calls.append(1) or real(*a, **k))
    return calls


def test_a_decompression_bomb_is_refused_from_the_zip_directory_before_inflating(tmp_path, monkeypatch):
    """Issue 38.9: 64 MB of zeros packed into ~64 kB; refused without reading the member."""
    path = _zero_bomb(tmp_path / "bomb.npz", "all_obs", 64)
    assert path.stat().st_size < 200_000
    calls = count_inflations(monkeypatch)
    with pytest.raises(DataFormatError, match=r"bomb.npz, key 'all_obs': \d+ packed bytes unpack to 671089\d\d "
                                              r"\(\d+:1, data packs at most ~30:1\): a decompression bomb"):
        read_l2(path)
    assert calls == []


def test_check_refuses_coordinates_no_scene_has(tmp_path, arrays, capsys):
    """Issue 38.9: a unit or offset error (1e30 m) is the file's fault, said by `check`, not a
    prediction error evaluate would blame on the predictor later."""
    from egotraj_bench.cli import main

    far = {**arrays, "all_pred": arrays["all_pred"].copy()}
    far["all_pred"][2, 15, 0] = 1e30
    path = save(tmp_path, far)
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert "key 'all_pred': 1 x/y values beyond 10000 m (first 1e+30 at index (2, 15, 0))" in err
    assert len(err.strip().splitlines()) == 1
    near = {**arrays, "all_obs": arrays["all_obs"].copy()}
    near["all_obs"][:, :, 3] = 4000.0  # image columns are pixels, not metres: not checked
    assert main(["check", str(save(tmp_path, near, "near.npz"))]) == 0


def test_an_archive_holding_one_key_twice_is_refused(tmp_path, arrays):
    """Issue 38.9: a zip may hold two members of one name, and numpy keeps the later one."""
    import io
    import warnings
    import zipfile

    path = save(tmp_path, arrays)
    other = io.BytesIO()
    np.lib.format.write_array(other, arrays["all_pred"] + 1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # zipfile warns of the duplicate name
        with zipfile.ZipFile(path, "a") as archive:
            archive.writestr("all_pred.npy", other.getvalue())
    with pytest.raises(DataFormatError, match=r"key 'all_pred': the archive holds two members named 'all_pred.npy'"):
        read_l2(path)
