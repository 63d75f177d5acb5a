"""The command line read as a new user meets it (issue 37, items 11-17): exports name their K,
errors are one line naming the option, `list` says what is ready, every option has help."""

from __future__ import annotations

from egotraj_bench.cli import main
from egotraj_bench.records import write_record
from tests.test_leaderboard import make_record


def one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in err, err
    return lines[0]


def test_leaderboard_export_of_an_unevaluated_k_names_the_ks_there(tmp_path, capsys):
    write_record(make_record("cv", "EgoTraj-TBD-v0", 0.5), tmp_path / "r" / "EgoTraj-TBD-v0" / "cv" / "a.json")
    assert main(["leaderboard", "--results-dir", str(tmp_path / "r"), "--format", "latex", "--k", "7"]) == 2
    assert "the records here have K = 20" in one_error_line(capsys)
    assert main(["leaderboard", "--results-dir", str(tmp_path / "r"), "--format", "latex", "--k", "20"]) == 0
    assert "minADE@20/minFDE@20" in capsys.readouterr().out
