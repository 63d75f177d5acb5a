"""The README's results section (`leaderboard/readme.py`) against hand-computed cells, and
its rewriting between the markers."""

from __future__ import annotations

import pandas as pd
import pytest
from egotraj_bench.leaderboard import long_frame, readme

from egotraj_bench.errors import EgoTrajError
from tests.test_leaderboard import make_record, parse_tables

FOLDS = [f"EgoSim-ETH-{fold}-v1" for fold in ("ETH", "Hotel", "Univ", "Zara1", "Zara2")]
SUITE, CROWD = "EgoSim-ETH-v1", "EgoSim-Crowd-v1"


def ego(predictor: str, benchmark: str, ade: float, seed: int, budget: str | None = None) -> dict:
    record = make_record(predictor, benchmark, ade, 2 * ade, seed=seed, budget=budget)
    record["suite"] = SUITE if benchmark in FOLDS else "EgoSim-ETH-v2" if benchmark.startswith("EgoSim-ETH") else None
    return record


def test_the_block_gives_the_suite_avg_per_seed_then_mean_and_std_and_how_far_the_run_is():
    records = [ego("cv", fold, 1.0 + i / 10 + seed / 50, seed) for seed in (0, 1) for i, fold in enumerate(FOLDS)]
    records += [ego("cv", CROWD, 0.5 + seed / 10, seed) for seed in (0, 1, 2)]
    # vrnn: seed 0 on every fold, seed 1 on two: the AVG rests on seed 0 alone
    records += [ego("vrnn", fold, 2.0, 0, "cpu") for fold in FOLDS]
    records += [ego("vrnn", fold, 3.0, 1, "cpu") for fold in FOLDS[:2]]
    records.append(ego("tutr", FOLDS[0], 0.9, 0, "cpu"))
    header, rows = parse_tables(readme.results_block(long_frame(records)))[0]
    assert header == ["Predictor", "EgoSim-ETH-v1 AVG", "folds (seeds)", "EgoSim-Crowd-v1"]
    table = {row[0]: row[1:] for row in rows}
    # cv AVG per seed: mean(1.0..1.4) + seed/50 = 1.20, 1.22 -> 1.21 ± 0.014; FDE twice that: 2.42 ± 0.028
    assert table["cv"] == ["1.21 ± 0.01 / 2.42 ± 0.03 (2)", "5/5 (2 seeds)", "0.60 ± 0.10 / 1.20 ± 0.20 (3)"]
    assert table["vrnn"] == ["2.00 / 4.00 (1)", "5/5 (1-2 seeds)", "–"]
    assert table["tutr"] == ["–", "1/5 (1 seed)", "–"]
    assert list(table) == ["cv", "vrnn", "tutr"]  # the paper's row order: classical, then end-to-end


def test_the_headline_is_the_newest_version_the_records_hold():
    """v1 records alone: v1; a v2 record beside them: v2 (a leaderboard shows one version); none:
    the defaults. Kills a headline fixed to one version, or one ordered as text (v10 < v2)."""
    v1 = [ego("cv", FOLDS[0], 1.0, 0), ego("cv", CROWD, 1.0, 0)]
    assert readme.headline(long_frame(v1)) == (SUITE, CROWD)
    v2 = v1 + [ego("cv", "EgoSim-ETH-Hotel-v2", 1.0, 0), ego("cv", "EgoSim-Crowd-v2", 1.0, 0)]
    assert readme.headline(long_frame(v2)) == ("EgoSim-ETH-v2", "EgoSim-Crowd-v2")
    v10 = v2 + [ego("cv", "EgoSim-Crowd-v10", 1.0, 0)]
    assert readme.headline(long_frame(v10))[1] == "EgoSim-Crowd-v10"
    assert readme.headline(pd.DataFrame()) == (readme.SUITE, readme.CROWD)
    assert f"No records on {readme.SUITE} or {readme.CROWD} yet." in readme.results_block(pd.DataFrame())


def test_update_rewrites_only_between_the_markers_and_is_idempotent(tmp_path):
    long = long_frame([ego("cv", fold, 1.0, 0) for fold in FOLDS])
    path = tmp_path / "README.md"
    path.write_text(f"# Title\n\nbefore\n\n{readme.START}\nold numbers 9.99\n{readme.END}\n\nafter\n")
    readme.update(path, long)
    text = path.read_text()
    assert text.startswith("# Title\n\nbefore\n\n" + readme.START) and text.endswith(readme.END + "\n\nafter\n")
    assert "9.99" not in text and "| cv " in text
    readme.update(path, long)
    assert path.read_text() == text


def test_a_readme_without_markers_is_one_error_saying_what_to_add(tmp_path):
    path = tmp_path / "README.md"
    path.write_text("# no section\n")
    with pytest.raises(EgoTrajError, match="has no results section: add the two lines"):
        readme.update(path, long_frame([ego("cv", FOLDS[0], 1.0, 0)]))
    assert path.read_text() == "# no section\n"  # nothing lost


def test_the_block_has_the_verdict_table_and_points_to_the_evidence():
    """One seed per side and no per-agent files: BiFlow ranks first on EgoSim-ETH-v1, but
    neither test can be made, so nothing is confirmed; the table names each claim's source."""
    records = [ego(name, fold, ade, 0, "cpu") for name, ade in (("biflow", 0.6), ("moflow", 0.7)) for fold in FOLDS]
    text = readme.results_block(long_frame(records))
    tables = parse_tables(text)
    header, rows = tables[-1]
    assert header == ["#", "Claim", "Source", "Suite(s)", "Rows", "Bootstrap", "Seed test", "Verdict"]
    best = next(row for row in rows if row[1] == "BiFlow is the best method")
    assert best[2] == "both" and best[7] == "**not measured**"  # EgoSim-Crowd-v1 has no records
    line = next(row for row in rows if row[0] == best[0] + "a")
    assert line[3:] == ["ETH-v1", "all", "no per-agent files", "1 seed", "not significant"]
    assert "LEADERBOARD.md#findings-the-papers-claims-measured-here" in text
    assert max(len(line) for line in text.splitlines() if line.startswith("|")) <= 140


def test_the_ablation_claims_come_from_the_run_files_own_sections():
    """The ablation's records live in their own folder: its claims reach the README only
    through `sections`, never from the main records."""
    main = long_frame([ego(name, fold, 0.7, 0, "cpu") for name in ("biflow", "moflow") for fold in FOLDS])
    ablation = long_frame([make_record(name, CROWD, ade, seed=0, **{"minADE@1": 2 * ade})
                           for name, ade in (("moflow", 0.8), ("biflow-si", 0.7), ("biflow-si-ea", 0.65),
                                             ("biflow", 0.6))])
    assert "Social interaction helps" not in readme.results_block(main)
    rows = parse_tables(readme.results_block(main, sections=[ablation]))[-1][1]
    steps = [row for row in rows if row[1] in ("Social interaction helps", "EgoAnchor helps",
                                                 "The shared encoder helps")]
    # one seed per side and no per-agent files: not significant, on EgoSim-Crowd-v1, from Table III (TBD)
    assert [(row[2], row[3], row[7]) for row in steps] == [("TBD", "Crowd-v1", "**not significant**")] * 3
