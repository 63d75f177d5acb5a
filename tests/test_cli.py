"""The command line: exit codes, messages without tracebacks, the main commands."""

from __future__ import annotations

import numpy as np
import pytest

from egotraj_bench.cli import main
from tests.fixtures import official_arrays, write_tbd


def test_list_shows_benchmarks_and_predictors(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    assert "EgoTraj-TBD-v0" in out and "T2FPV-ETH-Hotel-v0" in out and "kalman" in out


def test_unknown_benchmark_is_a_one_line_error(capsys):
    assert main(["evaluate", "-b", "EgoTraj-TDB-v0", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: unknown benchmark 'EgoTraj-TDB-v0'; did you mean 'EgoTraj-TBD-v0'")
    assert "Traceback" not in err


def test_evaluate_prints_a_table_and_writes_records(tmp_path, capsys):
    data = write_tbd(tmp_path / "egotraj", num_scenes=12)
    results, board = tmp_path / "results", tmp_path / "LEADERBOARD.md"
    code = main(["evaluate", "-b", "EgoTraj-TBD-v0", "-p", "cv", "kalman", "--data-dir", str(data),
                 "--results-dir", str(results), "--leaderboard", str(board), "--quiet"])
    assert code == 0
    out = capsys.readouterr().out
    assert "| Benchmark" in out and "EgoTraj-TBD-v0" in out
    assert len(list(results.rglob("*.json"))) == 2
    assert board.read_text().startswith("# ")
    assert main(["leaderboard", "--results-dir", str(results), "--out", str(tmp_path / "L2.md")]) == 0


def test_check_validates_files(tmp_path, capsys):
    good = tmp_path / "good.npz"
    np.savez(good, **official_arrays(4, 3, "last", 0))
    assert main(["check", str(good)]) == 0
    assert "OK, L2 format" in capsys.readouterr().out
    bad_arrays = official_arrays(4, 3, "last", 0)
    bad_arrays["all_obs"] = bad_arrays["all_obs"][:, :6]
    bad = tmp_path / "bad.npz"
    np.savez(bad, **bad_arrays)
    assert main(["check", str(bad)]) == 2
    assert "bad.npz, key 'all_obs': expected shape [N, 8, 7], found" in capsys.readouterr().err


def test_check_predictor(capsys):
    assert main(["check", "--predictor", "cv"]) == 0
    out = capsys.readouterr().out
    assert "cv: OK" in out
    for check in ("shapes", "determinism", "batch_invariance", "padding_invariance", "save_load"):
        assert f"cv: {check:<18} ok" in out
    assert "fit                skipped (not a learned predictor)" in out


def test_help_and_no_command(capsys):
    assert main([]) == 0
    with pytest.raises(SystemExit) as info:
        main(["evaluate", "--help"])
    assert info.value.code == 0
    assert "finished jobs are skipped" in capsys.readouterr().out


def test_train_refuses_classical_predictors(capsys):
    assert main(["train", "cv", "ETH-UCY-Hotel-v0", "--quiet"]) == 2
    assert "learns nothing" in capsys.readouterr().err
