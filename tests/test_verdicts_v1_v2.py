"""The v1-against-v2 verdict script (experiments/verdicts_v1_v2.py) on hand-made boards:
claims matched by statement and suite line, a changed verdict flagged, a claim one board
lacks shown as `-`, and the Kendall tau lines of the ranking finding picked up."""

from __future__ import annotations

import pytest

from tests import experiment_scripts

HEADER = ("| #   | Claim | Source | Suite(s) | Rows | Bootstrap | Seed test | Verdict |\n"
          "|:----|:------|:-------|:---------|:-----|:----------|:----------|:--------|\n")


@pytest.fixture(scope="module")
def script():
    return experiment_scripts.load("verdicts_v1_v2")


def board(rows: str, tau: str = "") -> str:
    return (f"# Board\n\n## Main tables\n\n| a | b |\n|---|---|\n| 1 | 2 |\n\n## Findings: the paper's claims\n\n"
            f"{HEADER}{rows}\nEvidence, numbered as the table:\n\n1. **x**.\n{tau}\n## Next section\n\n"
            "| 9 | Claim in another section | T2FPV | ETH-v1 | all | - | - | **confirmed** |\n")


V1 = board("| 1 | TUTR beats recurrent models | T2FPV | ETH-v1 | all | -0.15 | p 0.010 | **confirmed** |\n"
           "| 2 | BiFlow is the best method | both | ETH + Crowd | all | | | **confirmed** |\n"
           "| 2a | | | ETH-v1 | all | -0.07 | p 0.015 | confirmed |\n"
           "| 2b | | | Crowd-v1 | all | -0.06 | p 0.002 | confirmed |\n",
           "    - 16a, EgoSim-ETH-v1 (confirmed): Kendall tau 0.89 (p < 0.001) over 11 methods.\n")
V2 = board("| 1 | TUTR beats recurrent models | T2FPV | ETH-v2 | all | -0.02 | p 0.300 | **not significant** |\n"
           "| 2 | BiFlow is the best method | both | ETH + Crowd | all | | | **confirmed** |\n"
           "| 2a | | | ETH-v2 | all | -0.05 | p 0.011 | confirmed |\n"
           "| 2b | | | Crowd-v2 | all | -0.04 | p 0.020 | confirmed |\n"
           "| 3 | EgoAnchor helps | TBD | Crowd-v2 | all | -0.01 | p 0.04 | **confirmed** |\n")


def test_verdicts_are_matched_by_claim_and_suite_line(script):
    rows = script.findings_rows(V1)
    assert rows == {("TUTR beats recurrent models", ""): ("ETH-v1", "confirmed"),
                    ("BiFlow is the best method", ""): ("ETH + Crowd", "confirmed"),
                    ("BiFlow is the best method", "a"): ("ETH-v1", "confirmed"),
                    ("BiFlow is the best method", "b"): ("Crowd-v1", "confirmed")}  # not the next section's


def test_the_table_flags_a_changed_verdict_and_shows_a_claim_one_board_lacks(script):
    lines = script.table(V1, V2).splitlines()
    assert "| TUTR beats recurrent models | ETH-v1 | confirmed | ETH-v2 | not significant | yes |" in lines
    assert "| BiFlow is the best method (b) | Crowd-v1 | confirmed | Crowd-v2 | confirmed |  |" in lines
    assert "| EgoAnchor helps | - | - | Crowd-v2 | confirmed |  |" in lines  # only v2 tests it: not "changed"
    assert len(lines) == 2 + 5


def test_the_kendall_tau_lines_and_a_board_without_findings(script, tmp_path, capsys):
    assert script.taus(V1) == ["16a, EgoSim-ETH-v1 (confirmed): Kendall tau 0.89 (p < 0.001) over 11 methods."]
    assert script.findings_rows("# Board\n\n## Main tables\n") == {}
    (tmp_path / "v1.md").write_text(V1)
    (tmp_path / "v2.md").write_text("# Board\n")
    script.main(["--v1", str(tmp_path / "v1.md"), "--v2", str(tmp_path / "v2.md")])
    out = capsys.readouterr().out
    assert "| TUTR beats recurrent models | ETH-v1 | confirmed | - | - |  |" in out
    assert "v2:\n- none yet" in out
