"""Social-GAN windowing of the ETH-UCY text files, on hand-made tables and the real folds."""

from __future__ import annotations

import numpy as np
import pytest

from egotraj_bench.data import eth_ucy
from egotraj_bench.errors import DataFormatError, DataNotFoundError


def table_of(tracks: dict[int, range]) -> np.ndarray:
    """Rows (frame, ped, x, y) with frames 10 apart; x encodes the frame, y the ped."""
    rows = [(10.0 * f, float(p), float(f), float(p)) for p, frames in tracks.items() for f in frames]
    return np.array(sorted(rows))


def test_windows_keep_pedestrians_present_in_all_20_frames():
    # ped 1: frames 0..24; ped 2: frames 0..21; ped 3: frames 3..24 (never a full window from 0..2)
    table = table_of({1: range(25), 2: range(22), 3: range(3, 25)})
    traj, sse, ids, first = eth_ucy.windows_from_table(table)
    # 25 frames -> windows starting at 0..5. Window w holds ped 1 always, ped 2 when w <= 2,
    # ped 3 when w >= 3: every window has exactly 2 pedestrians.
    assert sse.tolist() == [[0, 2], [2, 4], [4, 6], [6, 8], [8, 10], [10, 12]]
    assert ids.tolist() == [1, 2, 1, 2, 1, 2, 1, 3, 1, 3, 1, 3]
    assert first.tolist() == [0, 10, 20, 30, 40, 50]
    np.testing.assert_array_equal(traj[0, :, 0], np.arange(20))  # x = frame index
    np.testing.assert_array_equal(traj[7, :, 1], 3)  # ped 3's y


def test_windows_need_two_pedestrians_and_follow_distinct_frames():
    # A lone pedestrian gives no window; frames with gaps still count as consecutive frames.
    lone = table_of({1: range(30)})
    assert eth_ucy.windows_from_table(lone)[1].shape == (0, 2)
    gap = table_of({1: range(20), 2: range(20)})
    gap[gap[:, 0] >= 100, 0] += 500  # a hole in the frame ids, nobody annotated during it
    traj, sse, _, _ = eth_ucy.windows_from_table(gap)
    assert sse.tolist() == [[0, 2]]


def test_short_files_give_no_windows():
    assert eth_ucy.windows_from_table(table_of({1: range(19), 2: range(19)}))[0].shape == (0, 20, 2)


def test_malformed_text_file(tmp_path):
    bad = tmp_path / "bad.txt"
    bad.write_text("0\t1\t2.0\n10\t1\t2.5\n")
    with pytest.raises(DataFormatError, match="bad.txt"):
        eth_ucy.read_trajectory_file(bad)
    nan = tmp_path / "nan.txt"
    nan.write_text("0\t1\tnan\t2\n")
    with pytest.raises(DataFormatError, match="NaN"):
        eth_ucy.read_trajectory_file(nan)


def test_missing_fold_names_the_download_command(tmp_path):
    with pytest.raises(DataNotFoundError, match="egotraj-bench download ETH-UCY-v0"):
        eth_ucy.load_fold(tmp_path, "hotel", "test")


# Scene and agent counts of the real folds, from our own run of the Social-GAN windowing
# (egotraj_bench.data.eth_ucy.load_fold). How they arise: each file is windowed on its own
# (20 consecutive distinct frame ids, stride 1, pedestrians present in all 20 frames, windows
# with >= 2 of them), and a split joins the windows of its files. ETH test = biwi_eth.txt:
# 876 distinct frames give 857 candidate windows, of which 70 keep >= 2 full pedestrians
# (181 agent rows); Hotel test = biwi_hotel.txt gives 301 scenes / 1,053 rows; these two
# equal the counts of MoFlow's Social-GAN-style test pickles (docs/protocol.md#eth-ucy-windowing), and the Univ
# test (students001 + students003) gives 24,334 rows, the LED univ test count. Train/val
# files are cut at a frame cutoff, so each part is windowed separately (no window crosses
# the cut).
EXPECTED_COUNTS = {
    ("eth", "train"): (2785, 29809), ("eth", "val"): (660, 5349), ("eth", "test"): (70, 181),
    ("hotel", "train"): (2594, 29152), ("hotel", "val"): (621, 5136), ("hotel", "test"): (301, 1053),
    ("univ", "train"): (2076, 9231), ("univ", "val"): (530, 2708), ("univ", "test"): (947, 24334),
    ("zara1", "train"): (2322, 28010), ("zara1", "val"): (605, 5118), ("zara1", "test"): (602, 2253),
    ("zara2", "train"): (2112, 25507), ("zara2", "val"): (501, 4173), ("zara2", "test"): (921, 5833),
}


@pytest.mark.parametrize("fold, split", sorted(EXPECTED_COUNTS))
def test_real_fold_counts(eth_ucy_dir, fold, split):
    scenes = eth_ucy.load_fold(eth_ucy_dir, fold, split)
    assert (scenes.num_scenes, scenes.num_agents) == EXPECTED_COUNTS[fold, split]
    assert scenes.valid.all() and not scenes.is_ego.any()
    np.testing.assert_array_equal(scenes.history, scenes.past)
    assert (scenes.num_peds >= 2).all()
    assert all(len(s) == 64 for s in scenes.provenance["sha256"].values())


def test_eth_windows_match_a_direct_count(eth_ucy_dir):
    """Independent reference: count windows of biwi_eth with plain Python sets."""
    table = eth_ucy.read_trajectory_file(eth_ucy_dir / "raw" / "biwi_eth.txt")
    frames = sorted(set(table[:, 0]))
    present = {f: set(table[table[:, 0] == f, 1]) for f in frames}
    scenes = rows = 0
    for w in range(len(frames) - 19):
        full = set.intersection(*(present[f] for f in frames[w : w + 20]))
        if len(full) >= 2:
            scenes += 1
            rows += len(full)
    assert (scenes, rows) == (70, 181)


def test_a_person_twice_in_one_frame_is_refused(tmp_path):
    """Issue 38.9: two rows for one (frame, ped) would be silently resolved to the later one."""
    twice = tmp_path / "twice.txt"
    twice.write_text("0\t1\t2.0\t3.0\n10\t1\t2.5\t3.0\n10\t1\t9.0\t9.0\n10\t2\t1.0\t1.0\n")
    with pytest.raises(DataFormatError, match=r"twice.txt: 1 \(frame, ped\) pairs appear on more than one row, "
                                              r"first frame 10 ped 1 on rows \[2, 3\]"):
        eth_ucy.read_trajectory_file(twice)
