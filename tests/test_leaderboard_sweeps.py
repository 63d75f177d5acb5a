"""Robustness curves from hand-made sweep records: the curve cells, the paired sensitivity
(rows matched by key, seeds resampled together) and the rendered figure and table."""

from __future__ import annotations

import numpy as np
import pytest
from egotraj_bench.leaderboard import sweeps as board
from egotraj_bench.leaderboard.aggregate import long_frame, read_folder
from egotraj_bench.leaderboard.significance import CompareError

from egotraj_bench.egosim.sweeps import LEVELS, sweep_id
from egotraj_bench.records import write_per_agent, write_record
from egotraj_bench.rows import digest
from tests.test_leaderboard import make_record

BASE = "EgoSim-Crowd-v2"


def add(folder, predictor, level, errors, keys, seed=0, stage="miss"):
    """One record of `predictor` at one level: per-agent minADE@20 `errors`, minADE@1 twice
    those, its test split's row keys saved as `write_row_keys` saves them."""
    benchmark = sweep_id(BASE, stage, level)
    data = f"{stage}-{level:g}"
    record = make_record(predictor, benchmark, float(np.mean(errors)), seed=seed, data=data,
                         agents=len(errors), **{"minADE@1": float(np.mean(2 * errors))})
    path = folder / benchmark / predictor / f"test-seed{seed}.json"
    record["per_agent"] = write_per_agent({"minADE@20": errors, "minADE@1": 2 * errors}, path)
    write_record(record, path)
    (folder / board.ROW_KEYS_DIR).mkdir(exist_ok=True)
    np.save(folder / board.ROW_KEYS_DIR / f"{digest({f'{benchmark}.npz': data})}.npy", np.asarray(keys, np.uint64))


@pytest.fixture
def folder(tmp_path):
    """cv: +0.5 m on the 40 rows levels 0 and 2 share; level 2 drops 10 rows and adds 10 rows
    that err 100 m (never paired). vrnn, two seeds: +0.3 and +0.7 m."""
    errors = np.linspace(0.2, 2.0, 50)
    low_keys, high_keys = np.arange(50), np.arange(10, 60)
    high = np.concatenate([errors[10:] + 0.5, np.full(10, 100.0)])
    for level in LEVELS:
        if level in (0.0, 2.0):
            continue
        add(tmp_path, "cv", level, errors + 0.25 * level, low_keys)
        for seed in (0, 1):
            add(tmp_path, "vrnn", level, errors + 0.2 * level, low_keys, seed=seed)
    add(tmp_path, "cv", 0.0, errors, low_keys)
    add(tmp_path, "cv", 2.0, high, high_keys)
    for seed, shift in ((0, 0.3), (1, 0.7)):
        add(tmp_path, "vrnn", 0.0, errors, low_keys, seed=seed)
        add(tmp_path, "vrnn", 2.0, np.concatenate([errors[10:] + shift, np.full(10, 100.0)]), high_keys, seed=seed)
    return tmp_path


def test_the_curve_has_a_point_per_level_with_the_seed_spread(folder):
    frame = board.sweep_frame(long_frame(read_folder(folder)))
    assert set(frame["base"]) == {BASE} and set(frame["stage"]) == {"miss"}
    cells = board.curve_cells(frame)
    cv = cells[cells["row"] == "cv"].set_index("level")
    assert list(cv.index) == list(LEVELS)
    assert cv.loc[1.0, "minADE@20"] == pytest.approx(np.linspace(0.2, 2.0, 50).mean() + 0.25)
    assert np.isnan(cv.loc[1.0, "minADE@20 std"]) and cv.loc[1.0, "seeds"] == 1
    vrnn = cells[cells["row"] == "vrnn"].set_index("level")
    assert vrnn.loc[2.0, "seeds"] == 2
    assert vrnn.loc[2.0, "minADE@20 std"] == pytest.approx(np.std([0.3 * 40 / 50, 0.7 * 40 / 50], ddof=1))


def test_the_base_record_stands_for_level_1_unless_the_level_has_its_own(folder):
    """Level 1 is the base's test split, so no job scores it (`with_sweeps`): the base benchmark's
    record is the curve's level-1 point, for every stage swept; a level-1 record made under the
    sweep's id (the classical sweeps have them) wins, never counted twice."""
    for path in (folder / sweep_id(BASE, "miss", 1.0) / "vrnn").glob("*.json"):
        path.unlink()  # vrnn: no level-1 record of its own
    for seed, value in ((0, 0.9), (1, 1.1)):
        write_record(make_record("vrnn", BASE, value, seed=seed), folder / BASE / "vrnn" / f"test-seed{seed}.json")
    write_record(make_record("cv", BASE, 5.0), folder / BASE / "cv" / "test-seed0.json")
    cells = board.curve_cells(board.sweep_frame(long_frame(read_folder(folder))))
    vrnn = cells[cells["row"] == "vrnn"].set_index("level")
    assert list(vrnn.index) == list(LEVELS) and vrnn.loc[1.0, "minADE@20"] == pytest.approx(1.0)
    assert vrnn.loc[1.0, "seeds"] == 2
    cv = cells[cells["row"] == "cv"].set_index("level")
    assert cv.loc[1.0, "minADE@20"] == pytest.approx(np.linspace(0.2, 2.0, 50).mean() + 0.25)  # its own, not 5.0


def test_a_sensitivity_pairs_only_the_rows_both_levels_kept(folder):
    frame = board.sweep_frame(long_frame(read_folder(folder)))
    found = {(s.row, s.metric): s for s in board.sensitivities(frame, board.read_row_keys(folder))}
    cv = found[("cv", "minADE@20")]
    assert (cv.agents, cv.seeds) == (40, 1) and cv.share == pytest.approx(40 / 60)
    assert (cv.diff, cv.low, cv.high) == pytest.approx((0.5, 0.5, 0.5), abs=1e-9)  # the 100 m rows are not paired
    assert found[("cv", "minADE@1")].diff == pytest.approx(1.0, abs=1e-9)
    vrnn = found[("vrnn", "minADE@20")]
    assert vrnn.seeds == 2 and vrnn.diff == pytest.approx(0.5, abs=1e-9)
    assert 0.3 - 1e-9 <= vrnn.low < 0.5 < vrnn.high <= 0.7 + 1e-9  # seeds resampled: the interval has width


def test_a_sensitivity_without_row_keys_or_with_other_seeds_is_refused(folder):
    frame = board.sweep_frame(long_frame(read_folder(folder)))
    with pytest.raises(CompareError, match="no row keys"):
        board.sensitivities(frame, {})
    add(folder, "vrnn", 2.0, np.linspace(0.2, 2.0, 50), np.arange(10, 60), seed=2)
    frame = board.sweep_frame(long_frame(read_folder(folder)))
    with pytest.raises(CompareError, match="same seeds"):
        board.sensitivities(frame, board.read_row_keys(folder))


def test_render_writes_the_figure_and_the_table(folder):
    pytest.importorskip("matplotlib")
    written = board.render(folder)
    assert [p.name for p in written] == [f"sweeps_{BASE}.png", "SWEEPS.md"]
    assert written[0].stat().st_size > 10_000
    text = written[1].read_text()
    assert f"![sweeps_{BASE}](sweeps_{BASE}.png)" in text
    cells = [[c.strip() for c in line.strip("|").split("|")] for line in text.splitlines() if line.startswith("| Ego")]
    paired = np.linspace(0.2, 2.0, 50)[10:].mean()  # the shared rows' error at level 0
    assert ["EgoSim-Crowd-v2", "cv", "miss", "minADE@20", "40 (67%)", "1", f"{paired:.3f}", f"{paired + 0.5:.3f}",
            "+0.500 [+0.500, +0.500]"] in cells


def test_the_leaderboard_section_links_the_figures_and_shows_the_extremes(folder, tmp_path_factory):
    """The robustness section of a leaderboard in the folder's parent: the figure and SWEEPS.md
    linked relative to the document, and of three sensitivities (kalman +0.1, cv and vrnn +0.5)
    with shown=1 the strongest and the weakest; an empty folder says so. Kills absolute or
    folder-relative links, and a table that keeps every row when told to show the extremes."""
    pytest.importorskip("matplotlib")
    errors = np.linspace(0.2, 2.0, 50)
    add(folder, "kalman", 0.0, errors, np.arange(50))
    add(folder, "kalman", 2.0, np.concatenate([errors[10:] + 0.1, np.full(10, 100.0)]), np.arange(10, 60))
    board.render(folder)
    text = board.leaderboard_section(folder, folder.parent, shown=1)
    assert text.startswith("## Robustness: one noise stage at a time")
    assert f"[SWEEPS.md]({folder.name}/SWEEPS.md)" in text
    assert f"![Robustness curves of {BASE}]({folder.name}/sweeps_{BASE}.png)" in text
    rows = [[c.strip() for c in line.strip("|").split("|")] for line in text.splitlines() if line.startswith("| Ego")]
    assert len(rows) == 2 and rows[0][1] in ("cv", "vrnn") and rows[0][-1].startswith("+0.500")  # cv, vrnn tie
    assert (rows[1][1], rows[1][-1]) == ("kalman", "+0.100 [+0.100, +0.100]")
    assert "strongest and the 1 weakest" in text and "of 3" in text
    empty = tmp_path_factory.mktemp("none")
    assert "No sweep records" in board.leaderboard_section(empty, empty.parent)


def test_the_command_says_what_is_wrong_in_one_line(tmp_path, capsys):
    assert board.main([str(tmp_path)]) == 2
    assert capsys.readouterr().err.startswith("error: no sweep records in")


def test_a_gain_change_is_the_difference_of_two_paired_sensitivities(folder):
    """kalman errs +0.1 m at 2x on the shared rows where cv errs +0.5 m, so its gain over cv
    grows by 0.4 m exactly (both deterministic: a degenerate interval, no seed test); vrnn's
    two seeds err +0.3 and +0.7 m, so its gain over cv changes by 0 on average, and its seeds
    give the interval its width."""
    errors = np.linspace(0.2, 2.0, 50)
    add(folder, "kalman", 0.0, errors, np.arange(50))
    add(folder, "kalman", 2.0, np.concatenate([errors[10:] + 0.1, np.full(10, 50.0)]), np.arange(10, 60))
    frame = board.sweep_frame(long_frame(read_folder(folder)))
    claims = (board.GainClaim("kalman", "cv", "miss", True, "kalman gains"),
              board.GainClaim("vrnn", "cv", "miss", True, "vrnn gains"),
              board.GainClaim("vrnn", "cv", "miss", False, "vrnn flat"),
              board.GainClaim("kalman", "cv", "miss", False, "kalman flat"),
              board.GainClaim("kalman", "cv", "occlusion", True, "not swept"))
    found = {(g.claim.text, g.metric): g for g in board.gain_changes(frame, board.read_row_keys(folder), claims)}
    assert {text for text, _ in found} == {"kalman gains", "vrnn gains", "vrnn flat", "kalman flat"}  # no occlusion
    kalman = found[("kalman gains", "minADE@20")]
    assert kalman.agents == 40 and kalman.seeds == (1, 1) and kalman.seed is None
    assert (kalman.gain_low, kalman.gain_high) == pytest.approx((0.0, 0.4), abs=1e-9)
    assert (kalman.change, kalman.low, kalman.high) == pytest.approx((0.4, 0.4, 0.4), abs=1e-9)
    assert kalman.verdict == "confirmed"
    assert found[("kalman flat", "minADE@20")].verdict == "refuted (the gain grows)"
    assert found[("kalman gains", "minADE@1")].change == pytest.approx(0.8, abs=1e-9)  # minADE@1 is twice minADE@20
    vrnn = found[("vrnn gains", "minADE@20")]
    assert vrnn.seeds == (2, 1) and vrnn.seed is None  # cv has one seed: no seed-level test
    assert vrnn.change == pytest.approx(0.0, abs=1e-9) and vrnn.low < 0 < vrnn.high
    assert vrnn.verdict == "not shown (0 is inside)"
    flat = found[("vrnn flat", "minADE@20")]
    assert (flat.low, flat.high) == (vrnn.low, vrnn.high), (flat.low, flat.high, vrnn.low, vrnn.high)
    assert flat.verdict == "consistent (no change detected)"


def test_a_gain_change_tests_seeds_as_the_unit_when_both_have_several(folder):
    """Two seeded predictors: the seed test is Welch's over their per-seed sensitivities."""
    errors = np.linspace(0.2, 2.0, 50)
    for seed, shift in ((0, 0.0), (1, 0.1)):
        add(folder, "tutr", 0.0, errors, np.arange(50), seed=seed)
        add(folder, "tutr", 2.0, np.concatenate([errors[10:] + shift, np.full(10, 50.0)]), np.arange(10, 60), seed=seed)
    frame = board.sweep_frame(long_frame(read_folder(folder)))
    claim = board.GainClaim("tutr", "vrnn", "miss", True, "tutr over vrnn")
    (change,) = [g for g in board.gain_changes(frame, board.read_row_keys(folder), (claim,)) if g.metric == "minADE@20"]
    assert change.seeds == (2, 2)
    assert change.change == pytest.approx(0.5 - 0.05, abs=1e-9)  # vrnn's mean sensitivity minus tutr's
    from scipy import stats
    welch = stats.ttest_ind([0.3, 0.7], [0.0, 0.1], equal_var=False)
    assert change.seed.estimate == pytest.approx(0.45) and change.seed.p == pytest.approx(welch.pvalue)


def test_rows_with_the_same_key_pair_in_order_of_occurrence():
    """A standing person seen by a standing observer in several windows has one key per
    window: the n-th such row of one level pairs the n-th of the other (np.intersect1d with
    assume_unique would have paired by a wrong index)."""
    low, high = board.match_rows(np.array([5, 7, 5, 9], np.uint64), np.array([7, 5, 5, 5, 1], np.uint64))
    assert low.tolist() == [0, 1, 2] and high.tolist() == [1, 0, 2]
