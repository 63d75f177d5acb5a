"""The command line: exit codes, messages without tracebacks, the main commands."""

from __future__ import annotations

from pathlib import Path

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
    assert "| Predictor" in out and "EgoTraj-TBD" in out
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


def test_evaluate_writes_to_results_in_the_working_folder_by_default(tmp_path, monkeypatch, capsys):
    data = write_tbd(tmp_path / "egotraj", num_scenes=8)
    monkeypatch.chdir(tmp_path)
    assert main(["evaluate", "-b", "EgoTraj-TBD-v0", "-p", "cv", "--data-dir", str(data), "--quiet"]) == 0
    assert len(list((tmp_path / "results").rglob("*.json"))) == 1
    assert main(["evaluate", "-b", "EgoTraj-TBD-v0", "-p", "cv", "--data-dir", str(data)]) == 0
    assert "1 job(s) skipped: their records exist" in capsys.readouterr().err


def test_dry_run_lists_the_plan_and_runs_nothing(tmp_path, capsys):
    data = write_tbd(tmp_path / "egotraj", num_scenes=8)
    results = tmp_path / "r"
    args = ["evaluate", "-b", "EgoTraj-TBD-v0", "-p", "cv", "kalman", "--data-dir", str(data),
            "--results-dir", str(results), "--quiet"]
    assert main([*args, "-p", "cv", "--quiet"]) == 0  # one earlier record: cv
    capsys.readouterr()
    assert main([*args, "--seeds", "0", "1", "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "4 job(s) planned: 3 to run, 1 skipped" in out
    assert "skip (record exists)" in out  # cv seed 1 estimated from the cv record here, kalman from the committed
    assert "for 3 job(s) with earlier records (2 of them from the committed leaderboard records)" in out
    assert len(list(results.rglob("*.json"))) == 1


def test_evaluate_with_a_time_limit_past_says_what_it_left_and_fails_nothing(tmp_path, capsys):
    data = write_tbd(tmp_path / "egotraj", num_scenes=8)
    args = ["evaluate", "-b", "EgoTraj-TBD-v0", "-p", "cv", "kalman", "--data-dir", str(data),
            "--results-dir", str(tmp_path / "r"), "--quiet"]
    assert main([*args, "--time-limit", "0.001"]) == 0  # over before the first job could start
    out = capsys.readouterr().out
    assert "2 job(s) not started" in out and "no results" not in out
    assert not list((tmp_path / "r").rglob("*.json"))


@pytest.mark.parametrize(("extra", "message"), [
    (["--seeds", "-1"], "error: seeds must be whole numbers >= 0, got -1"),
    (["--k", "-3"], "error: K values must be whole numbers >= 1, got -3"),
    (["--timeout", "0"], "error: timeout must be a positive number of seconds"),
])
def test_bad_settings_are_one_line_errors(tmp_path, capsys, extra, message):
    data = write_tbd(tmp_path / "egotraj", num_scenes=8)
    code = main(["evaluate", "-b", "EgoTraj-TBD-v0", "-p", "cv", "--data-dir", str(data),
                 "--results-dir", str(tmp_path / "r"), "--quiet", *extra])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith(message) and len(err.strip().splitlines()) == 1


def test_egosim_crowd_with_a_data_dir_is_a_clear_error(capsys):
    assert main(["evaluate", "-b", "EgoSim-Crowd-v0", "--data-dir", "X", "--dry-run"]) == 2
    assert capsys.readouterr().err.startswith("error: EgoSim-Crowd-v0 takes no option data_dir")


def test_a_file_as_results_folder_is_refused_before_work(tmp_path, capsys):
    data = write_tbd(tmp_path / "egotraj", num_scenes=8)
    (tmp_path / "file").write_text("")
    assert main(["evaluate", "-b", "EgoTraj-TBD-v0", "-p", "cv", "--data-dir", str(data),
                 "--results-dir", str(tmp_path / "file"), "--quiet"]) == 2
    assert "is a file; choose a folder with --results-dir" in capsys.readouterr().err


def test_keep_going_reports_failures_and_exits_1(tmp_path, capsys):
    import egotraj_bench as eb
    from egotraj_bench.registry import predictor_registry

    class Broken(eb.Predictor):
        def predict(self, obs, k):
            raise RuntimeError("broken model")

    predictor_registry.register("broken", Broken)
    try:
        data = write_tbd(tmp_path / "egotraj", num_scenes=8)
        code = main(["evaluate", "-b", "EgoTraj-TBD-v0", "-p", "broken", "cv", "--data-dir", str(data),
                     "--results-dir", str(tmp_path / "r"), "--keep-going", "--quiet"])
        captured = capsys.readouterr()
        assert code == 1 and "| Predictor" in captured.out
        assert "broken on EgoTraj-TBD-v0/test seed 0: RuntimeError: broken model" in captured.err
        code = main(["evaluate", "-b", "EgoTraj-TBD-v0", "-p", "broken", "cv", "--data-dir", str(data),
                     "--results-dir", str(tmp_path / "r2"), "--quiet"])
        assert code == 1 and "tracebacks in" in capsys.readouterr().err
    finally:
        predictor_registry.unregister("broken")


def test_migrate_records_upgrades_a_folder(tmp_path, capsys):
    import json

    old = {"schema": 1, "predictor": "cv", "benchmark": "B-v0", "split": "test", "seed": 0,
           "metrics": {"minADE@20": 0.5}, "provenance": {}}
    (tmp_path / "B-v0" / "cv").mkdir(parents=True)
    (tmp_path / "B-v0" / "cv" / "test-seed0.json").write_text(json.dumps(old))
    assert main(["migrate-records", str(tmp_path)]) == 0
    assert "1 record(s) upgraded" in capsys.readouterr().out
    assert main(["leaderboard", "--results-dir", str(tmp_path), "--out", str(tmp_path / "L.md")]) == 0


# ------------------------------------------------------------------------- scale-out
def _tbd_args(tmp_path, *extra):
    data = write_tbd(tmp_path / "egotraj", num_scenes=12)
    return ["evaluate", "-b", "EgoTraj-TBD-v0", "-p", "cv", "kalman", "interp-cv", "--seeds", "0", "1",
            "--data-dir", str(data), "--results-dir", str(tmp_path / "r"), "--quiet", *extra]


def test_shards_run_disjoint_slices_into_one_folder(tmp_path, capsys):
    planned = []
    for index in range(2):
        assert main(_tbd_args(tmp_path, "--shard", f"{index}/2", "--dry-run")) == 0
        planned.append(capsys.readouterr().out.split("job(s) planned")[0].rsplit("\n", 1)[-1])
        assert main(_tbd_args(tmp_path, "--shard", f"{index}/2")) == 0
    assert sum(int(n) for n in planned) == 6  # the dry runs list each shard's jobs only
    assert len(list((tmp_path / "r").rglob("*.json"))) == 6
    capsys.readouterr()
    assert main(_tbd_args(tmp_path)[:-1]) == 0  # without --quiet: says what it skipped
    assert "6 job(s) skipped: their records exist" in capsys.readouterr().err


@pytest.mark.parametrize("shard", ["2/2", "1", "x/4"])
def test_a_bad_shard_is_a_one_line_error(tmp_path, capsys, shard):
    assert main(_tbd_args(tmp_path, "--shard", shard)) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: shard must be I/N with 0 <= I < N (0-based") and len(err.splitlines()) == 1


def test_process_workers_and_threads(tmp_path, capsys):
    assert main(_tbd_args(tmp_path, "--executor", "process", "--workers", "2", "--threads-per-worker", "1")) == 0
    assert len(list((tmp_path / "r").rglob("*.json"))) == 6


def test_workers_need_a_parallel_executor(tmp_path, capsys):
    assert main(_tbd_args(tmp_path, "--workers", "2")) == 2
    assert capsys.readouterr().err.startswith("error: --workers and --threads-per-worker need --executor process")


def test_executor_ray_without_ray_is_one_error_line(tmp_path, capsys, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    assert main(_tbd_args(tmp_path, "--executor", "ray")) == 2
    assert capsys.readouterr().err == "error: ray is not installed; pip install 'egotraj-bench[ray]'\n"
    assert not (tmp_path / "r").exists()  # refused before any work


def test_executor_ray_starts_a_local_cluster_and_shuts_it_down(tmp_path, capsys, monkeypatch):
    ray = pytest.importorskip("ray", reason="the Ray executor needs ray: pip install 'egotraj-bench[ray]'")
    if ray.is_initialized():
        pytest.skip("another test's Ray cluster is running in this process")
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    assert main(_tbd_args(tmp_path, "--executor", "ray", "--workers", "2")) == 0
    assert len(list((tmp_path / "r").rglob("*.json"))) == 6
    assert not ray.is_initialized()  # the cluster it started is gone


def test_leaderboard_and_compare_read_where_evaluate_writes(tmp_path, monkeypatch, capsys):
    """./results is the one default: `leaderboard` and `compare` never fall back on other records."""
    import re

    monkeypatch.chdir(tmp_path)
    data = write_tbd(tmp_path / "egotraj", num_scenes=12)
    for command in (["leaderboard"], ["compare", "kalman", "cv"]):
        assert main(command) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: no result records under results")
        assert "--results-dir leaderboard/results" in err[0]
    assert main(["evaluate", "-b", "EgoTraj-TBD-v0", "-p", "cv", "kalman", "--data-dir", str(data), "--quiet"]) == 0
    capsys.readouterr()
    assert main(["compare", "kalman", "cv", "-b", "EgoTraj-TBD-v0"]) == 0
    assert "| kalman | cv | EgoTraj-TBD-v0 |" in re.sub(r" +", " ", capsys.readouterr().out)
    assert main(["leaderboard"]) == 0
    assert (tmp_path / "results" / "LEADERBOARD.md").is_file() and (tmp_path / "results" / "RUNS.md").is_file()
    steps = [line.split(" (")[0] for line in capsys.readouterr().err.splitlines()]  # each long step, said
    assert steps[:3] == ["leaderboard: drawing figures beside LEADERBOARD.md", "leaderboard: RUNS.md: 2 record(s)",
                         "leaderboard: tables of LEADERBOARD.md"]
    assert "leaderboard: significance: paired bootstraps of the main pairs" in steps


def test_a_dry_run_of_everything_plans_in_one_summary_with_a_progress_bar(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("EGOTRAJ_BENCH_DATA", str(tmp_path / "no-data"))
    monkeypatch.chdir(tmp_path)
    assert main(["evaluate", "-b", "all", "-p", "cv", "kalman", "--dry-run"]) == 0
    out, err = capsys.readouterr()
    assert "planning" in err  # the bar over the benchmarks
    warnings = [line for line in err.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 1 and "benchmark(s) whose data is not here" in warnings[0]
    assert "run (data is generated on first use)" in out and "EgoSim-Crowd-v1" in out
    assert "job(s) on data generated on first use" in out
    assert not (tmp_path / "results").exists()


# ------------------------------------------------- faults of the machine and of the input: one line
def _one_error_line(err: str) -> str:
    assert "Traceback" not in err, err
    (line,) = err.strip().splitlines()
    assert line.startswith("error: "), line
    return line


def test_a_full_disk_is_one_error_line_and_the_records_before_it_are_kept(tmp_path, monkeypatch, capsys):
    import errno
    import importlib

    evaluate_module = importlib.import_module("egotraj_bench.evaluate")
    real, calls = evaluate_module.save_record, []

    def full_after_one(record, path, overwrite=False):
        calls.append(path)
        if len(calls) > 1:
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real(record, path, overwrite)

    monkeypatch.setattr(evaluate_module, "save_record", full_after_one)
    data = write_tbd(tmp_path / "egotraj", num_scenes=6)
    code = main(["evaluate", "-b", "EgoTraj-TBD-v0", "-p", "cv", "kalman", "--data-dir", str(data),
                 "--results-dir", str(tmp_path / "r"), "--quiet"])
    line = _one_error_line(capsys.readouterr().err)
    assert code == 2 and "No space left on device" in line and "the 1 record(s) this run saved" in line
    assert len(list((tmp_path / "r").rglob("*.json"))) == 1


def test_an_unwritable_cache_is_one_error_line_before_any_simulation(tmp_path, monkeypatch, capsys):
    import os

    if os.geteuid() == 0:  # root writes anywhere chmod forbids; sysfs refuses even root
        cache = Path("/sys/egotraj-bench-test-cache")
        if not Path("/sys").is_dir() or os.access("/sys", os.W_OK) and _mkdir_works(cache):
            pytest.skip("no folder here that refuses writes to root")
    else:
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o555)
        cache = locked / "cache"
    monkeypatch.setenv("EGOTRAJ_BENCH_CACHE", str(cache))
    import egotraj_bench.egosim.pipeline as pipeline

    monkeypatch.setattr(pipeline, "simulate_with_index",
                        lambda *a, **k: pytest.fail("simulated before finding the cache unwritable"))
    code = main(["evaluate", "-b", "EgoSim-Crowd-v0", "-p", "cv", "--results-dir", str(tmp_path / "r"), "--quiet"])
    line = _one_error_line(capsys.readouterr().err)
    assert code == 2 and "set EGOTRAJ_BENCH_CACHE to a writable folder" in line and str(cache) in line


def _mkdir_works(path: Path) -> bool:
    try:
        path.mkdir()
    except OSError:
        return False
    path.rmdir()
    return True


def test_a_syntax_error_in_an_import_file_is_one_error_line(tmp_path, capsys):
    bad = tmp_path / "broken.py"
    bad.write_text("import egotraj_bench\n\ndef oops(:\n    pass\n")
    assert main(["list", "predictors", "--import", str(bad)]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "SyntaxError" in line and "line 3" in line and str(bad) in line
    raises = tmp_path / "raises.py"
    raises.write_text("raise RuntimeError('no GPU here')\n")
    assert main(["list", "predictors", "--import", str(raises)]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "RuntimeError: no GPU here" in line and "line 1" in line


def test_an_id_longer_than_a_file_name_is_one_error_line(capsys):
    assert main(["evaluate", "-b", "A" * 300 + "-v0", "--dry-run"]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "unknown" in line and "File name too long" not in line


@pytest.mark.parametrize("command", [["evaluate", "--dry-run"], ["leaderboard"], ["migrate-records"]])
def test_an_empty_results_folder_is_refused_not_read_as_the_current_one(command, capsys):
    argv = [*command, ""] if command == ["migrate-records"] else [*command, "--results-dir", ""]
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    assert "an empty folder name" in capsys.readouterr().err


def test_evaluate_refuses_an_empty_results_folder(tmp_path, monkeypatch):
    import egotraj_bench as eb

    data = write_tbd(tmp_path / "egotraj", num_scenes=4)
    (tmp_path / "here").mkdir()
    monkeypatch.chdir(tmp_path / "here")
    with pytest.raises(eb.EgoTrajError, match="empty path"):
        eb.evaluate("EgoTraj-TBD-v0", ["cv"], results_dir="", progress=False,
                    benchmark_options={"data_dir": str(data)})
    assert list((tmp_path / "here").iterdir()) == []
