"""The leaderboard figures (`leaderboard/figures.py`): one visual language, a figure per
suite and lone benchmark, missing cells said, seed spread drawn, small bins marked, ~1000 px."""

from __future__ import annotations

import colorsys
import warnings

import pytest
from egotraj_bench.leaderboard import figures, long_frame
from matplotlib.colors import to_rgb
from PIL import Image

from tests.test_leaderboard import FOLDS, SUITE, make_record

pytest.importorskip("matplotlib")


def hue(color: str) -> float:
    return round(colorsys.rgb_to_hsv(*to_rgb(color))[0], 2)


def frame_with(records: list[dict]):
    return long_frame(records)


def board() -> list[dict]:
    """cv on every fold; tutr (+cofe, +cofe-fv) three seeds on every fold; vrnn two settings
    (paper budget on every fold, cpu on Hotel only); kalman on Hotel only; strata with one small bin."""
    strata = {"range=0-3m": {"minADE@20": 1.0, "minFDE@20": 2.0, "num_agents": 35},
              "range=3-6m": {"minADE@20": 1.5, "minFDE@20": 2.5, "num_agents": 5}}
    records = []
    for i, fold in enumerate(FOLDS):
        records.append(make_record("cv", fold, 2.0 + i / 10, strata=strata))
        for seed in (0, 1, 2):
            for j, name in enumerate(("tutr", "tutr+cofe", "tutr+cofe-fv")):
                records.append(make_record(name, fold, 1.0 + i / 10 + seed / 10 + j / 100, seed=seed, budget="cpu",
                                           strata=strata))
        records.append(make_record("vrnn", fold, 1.4, budget="paper"))
    records.append(make_record("vrnn", FOLDS[1], 1.6, budget="cpu"))
    records.append(make_record("kalman", FOLDS[1], 0.5))
    records += [make_record("cv", bench, 0.7, strata=strata) for bench in ("EgoSim-Crowd-v1", "EgoTraj-TBD-v0")]
    return records


def test_a_family_shares_a_hue_cofe_is_dashed_and_another_setting_is_pale_and_hollow():
    long = frame_with(board())
    styles = figures.style_of(long)
    assert hue(styles["tutr"].color) == hue(styles["tutr+cofe"].color) == hue(styles["tutr+cofe-fv"].color)
    assert len({styles[r].color for r in ("tutr", "tutr+cofe", "tutr+cofe-fv")}) == 3  # shades differ
    assert styles["tutr"].linestyle == "-" and styles["tutr+cofe"].linestyle == "--"
    assert styles["tutr+cofe-fv"].linestyle not in ("-", "--") and styles["tutr+cofe-fv"].hatch
    assert styles["vrnn (paper)"].filled and not styles["vrnn (cpu)"].filled
    assert hue(styles["vrnn (paper)"].color) == hue(styles["vrnn (cpu)"].color)
    assert sum(to_rgb(styles["vrnn (cpu)"].color)) > sum(to_rgb(styles["vrnn (paper)"].color))  # paler
    assert hue(styles["vrnn (paper)"].color) != hue(styles["tutr"].color)
    looks = [(s.color, s.linestyle, s.marker, s.filled) for s in styles.values()]
    assert len(set(looks)) == len(looks)  # no two rows look alike


def test_every_suite_and_lone_benchmark_has_a_bar_figure_with_its_own_alt_text():
    pictures = figures.catalog(frame_with(board()))
    keys = [p.key for p in pictures]
    assert [k for k in keys if k.startswith("bars_")] == [f"bars_{SUITE}", "bars_EgoSim-Crowd-v1",
                                                           "bars_EgoTraj-TBD-v0"]
    assert {f"strata_{SUITE}", "strata_EgoSim-Crowd-v1"} <= set(keys)
    alts = [p.alt for p in pictures]
    assert len(set(alts)) == len(alts) and all(len(a) > 80 for a in alts)
    assert "EgoSim-Crowd-v1" in pictures[keys.index("bars_EgoSim-Crowd-v1")].alt


def captured(monkeypatch) -> list:
    """The matplotlib figures `_save` is given, kept open instead of written."""
    kept = []
    monkeypatch.setattr(figures, "_save", lambda fig, path: kept.append(fig) or path)
    return kept


def test_a_missing_cell_says_no_record_and_panels_share_one_x_scale(monkeypatch, tmp_path):
    long = frame_with(board())
    kept = captured(monkeypatch)
    bars = next(p for p in figures.catalog(long) if p.key == f"bars_{SUITE}")
    bars.draw(tmp_path)
    axes = [ax for ax in kept[0].axes if ax.get_visible()]
    assert len(axes) == 6  # five folds and AVG
    assert len({ax.get_xlim() for ax in axes}) == 1
    eth, hotel, avg = axes[0], axes[1], axes[5]
    # rows: cv, kalman, vrnn (paper), vrnn (cpu), tutr, tutr+cofe, tutr+cofe-fv
    assert [t.get_text() for t in eth.texts] == ["no record", "no record"]  # kalman, vrnn (cpu)
    assert len(eth.patches) == 5 and len(hotel.patches) == 7 and not hotel.texts
    assert sorted(t.get_text() for t in avg.texts) == ["no AVG: 1/5 folds", "no AVG: 1/5 folds"]
    # tutr's AVG error bar: std over seeds of the per-seed AVG (1.2, 1.3, 1.4) = 0.1
    spread = figures.avg_spread(long, SUITE, ["minADE@20"])
    assert spread.loc["tutr", "minADE@20"] == pytest.approx(0.1)
    assert spread["minADE@20"].isna().loc["cv"]  # one seed: no bar


def test_a_suite_no_row_has_every_fold_of_draws_its_avg_panel_empty_without_a_warning(monkeypatch, tmp_path):
    """A run part-way (the v2 clean suite, one fold per predictor so far): every AVG cell is missing."""
    records = [make_record("cv", fold, 1.0 + i / 10) for i, fold in enumerate(FOLDS[:2])]
    kept = captured(monkeypatch)
    bars = next(p for p in figures.catalog(frame_with(records)) if p.key == f"bars_{SUITE}")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy's "All-NaN slice" on the empty AVG column
        bars.draw(tmp_path)
    avg = [ax for ax in kept[0].axes if ax.get_visible()][-1]
    assert [t.get_text() for t in avg.texts] == ["no AVG: 2/5 folds"]
    assert avg.get_xlim()[1] >= 1.1  # the scale is the folds' (cv's 1.1 on Hotel)


def test_small_bins_are_marked_and_seed_bands_drawn(monkeypatch, tmp_path):
    kept = captured(monkeypatch)
    strata = next(p for p in figures.catalog(frame_with(board())) if p.key == f"strata_{SUITE}")
    assert "1 bin(s) with fewer than 50 agents" in strata.alt
    strata.draw(tmp_path)
    panel = kept[0].axes[0]
    labels = [t.get_text() for t in panel.get_xticklabels()]
    assert labels == ["0-3m\nn=175", "3-6m\nn=25 (few)"]  # five folds pooled: 5 x 35 and 5 x 5 agents
    assert panel.collections  # seed bands (fill_between) for the three-seed rows


def test_every_figure_is_about_1000_pixels_wide(tmp_path):
    for picture in figures.catalog(frame_with(board())):
        path = picture.draw(tmp_path)
        width, _ = Image.open(path).size
        assert 500 <= width <= 1000, (picture.key, width)


def test_the_committed_figures_are_those_of_the_committed_records():
    """No stale PNG beside each committed document (the live board and its history), none missing
    (the anchor test compares the markdown that links them)."""
    from pathlib import Path

    from egotraj_bench.leaderboard import runfile

    board = Path(__file__).resolve().parents[1] / "leaderboard"
    for document in runfile.documents(runfile.load(board / "runs.toml")):
        names = {picture.filename for picture in figures.catalog(document.long)}
        assert {path.name for path in document.path.parent.glob("*.png")} == names, document.path


def test_a_render_removes_the_figures_it_no_longer_draws_and_keeps_other_pictures(tmp_path):
    """A board whose records moved to its history must not keep their bars beside it."""
    from egotraj_bench.leaderboard import write

    for name in ("bars_ETH-UCY-v0.png", "bars_EgoSim-ETH-v1.png", "strata_EgoSim-ETH-v1.png", "by_k.png",
                 "degradation.png", "logo.png"):
        (tmp_path / name).write_bytes(b"old")
    write(board(), tmp_path / "LEADERBOARD.md", progress=False)
    drawn = {picture.filename for picture in figures.catalog(frame_with(board()))}
    assert {path.name for path in tmp_path.glob("*.png")} == drawn | {"logo.png"}
    assert "bars_EgoSim-ETH-v1.png" not in drawn  # stale: removed
    assert "bars_ETH-UCY-v0.png" in drawn and (tmp_path / "bars_ETH-UCY-v0.png").read_bytes() != b"old"  # redrawn
    write([], tmp_path / "LEADERBOARD.md", progress=False)  # an empty board draws nothing
    assert {path.name for path in tmp_path.glob("*.png")} == {"logo.png"}
