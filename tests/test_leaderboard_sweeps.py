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


def test_the_command_says_what_is_wrong_in_one_line(tmp_path, capsys):
    assert board.main([str(tmp_path)]) == 2
    assert capsys.readouterr().err.startswith("error: no sweep records in")
