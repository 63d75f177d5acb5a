"""The command line read as a new user meets it (issue 37, items 11-17): exports name their K,
errors are one line naming the option, `list` says what is ready, every option has help."""

from __future__ import annotations

import pytest

from egotraj_bench.cli import main
from egotraj_bench.records import write_record
from tests.fixtures import write_tbd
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


@pytest.mark.parametrize(("argv", "expected"), [
    (["evaluate", "-p", "kalman", "--set", "kalman.q=abc", "--dry-run"],
     "error: --set kalman.q=abc: q takes a number (default 0.5), e.g. --set kalman.q=0.5"),
    (["evaluate", "-p", "cv", "--set", "kalman.q=1", "--dry-run"],
     "error: --set kalman.q=1: 'kalman' is not among the predictors run (-p cv); add it to -p or drop the --set"),
    (["evaluate", "-p", "kalman", "--set", "kalman.nosuch=1", "--dry-run"],
     "error: --set kalman.nosuch=1: KalmanCV got unknown config ['nosuch']; known: ['init_velocity_std', "
     "'max_heading_deg', 'min_speed', 'num_headings', 'q', 'r', 'speed_factors']"),
    (["train", "kalman", "EgoSim-Crowd-v0", "--set", "kalman.r=x"],
     "error: --set kalman.r=x: r takes a number (default 0.1), e.g. --set kalman.r=0.1"),
    (["evaluate", "-p", "cv", "--benchmark-option", "seed=abc", "--dry-run"],
     "error: benchmark option seed='abc' of EgoSim-Crowd-v0 must be a whole number (default 0), e.g. seed=0"),
    (["simulate", "nothere.txt"], "error: nothere.txt: no such file or folder; simulate takes a Social-GAN .txt "
     "file or a folder of them, an L2 .npz, or a benchmark id (`egotraj-bench list benchmarks`)"),
    (["simulate", "EgoSim-Crowd-v0", "--set", "detector.nosuch=2"],
     "error: --set detector.nosuch=2: unknown preset key 'detector.nosuch'; detector has amodal,"),
])
def test_bad_options_are_one_error_line_naming_the_option(argv, expected, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    line = one_error_line(capsys)
    assert line.startswith(expected), line
    assert "own_keys" not in line and "predictor_config" not in line


def test_a_bad_duration_is_one_line_not_the_usage(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["evaluate", "--time-limit", "2x"])
    assert stop.value.code == 2
    assert one_error_line(capsys) == ("error: argument --time-limit: '2x' is not a duration; write e.g. 90m, 2h, "
                                      "1h30m or 3600 (seconds) (`egotraj-bench evaluate --help` lists the options)")


def test_a_text_file_to_score_and_a_file_as_results_folder_say_what_they_are(tmp_path, capsys):
    notes = tmp_path / "notes.txt"
    notes.write_text("hello\n")
    assert main(["score", str(notes), "-b", "EgoSim-Crowd-v0", "--name", "x",
                 "--results-dir", str(tmp_path / "r")]) == 2
    line = one_error_line(capsys)
    assert "it is a text file, not a zip archive" in line and "allow_pickle" not in line
    assert "--save-predictions" in line
    assert main(["leaderboard", "--results-dir", str(notes)]) == 2
    assert one_error_line(capsys) == f"error: --results-dir {notes} is a file, not a folder of result records"


def listed(capsys) -> dict[str, str]:
    """`list benchmarks` output as {id: its data line}."""
    lines = capsys.readouterr().out.splitlines()[1:]
    return {first.split()[0]: second.split("data: ", 1)[1] for first, second in zip(lines[::2], lines[1::2],
                                                                                   strict=True)}


def test_list_says_which_benchmarks_are_ready_need_a_download_or_are_generated(tmp_path, monkeypatch, capsys):
    from egotraj_bench import benchmarks
    from egotraj_bench.data.scenes import SPLITS

    monkeypatch.setenv("EGOTRAJ_BENCH_DATA", str(tmp_path / "data"))
    monkeypatch.setenv("EGOTRAJ_BENCH_CACHE", str(tmp_path / "cache"))
    assert main(["list", "benchmarks"]) == 0
    status = listed(capsys)
    assert status["EgoTraj-TBD-v0"] == "needs a download (`egotraj-bench download EgoTraj-TBD-v0`)"
    assert status["ETH-UCY-Hotel-v0"] == "needs a download (`egotraj-bench download ETH-UCY-v0`)"
    assert status["EgoSim-ETH-Hotel-v1"] == ("needs a download (`egotraj-bench download ETH-UCY-v0`), then "
                                             "generated on first use")
    assert status["EgoSim-Crowd-v0"] == "generated on first use (~18 s)"
    assert status["EgoSim-Crowd-v1"] == "generated on first use (~152 s)"
    write_tbd(tmp_path / "data" / "egotraj", num_scenes=4)
    folder = benchmarks.get("EgoSim-Crowd-v0").cache_dir
    folder.mkdir(parents=True)
    for split in SPLITS:
        (folder / f"{split}.npz").write_bytes(b"")
    assert main(["list", "benchmarks"]) == 0
    status = listed(capsys)
    assert status["EgoTraj-TBD-v0"] == "ready" and status["EgoSim-Crowd-v0"] == "ready"


def test_list_shows_an_imported_module_from_the_current_folder_by_its_docstring(tmp_path, monkeypatch, capsys):
    import sys

    from egotraj_bench.registry import predictor_registry

    (tmp_path / "my_model_for_list.py").write_text(
        'import egotraj_bench as eb\n'
        'from egotraj_bench.predictors.classical import ConstantVelocity\n\n\n'
        '@eb.register_predictor("my-model-for-list")\n'
        'class Mine(ConstantVelocity):\n'
        '    """Constant velocity, slowed down.\n\n    More words.\n    """\n')
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", str(tmp_path))])
    try:
        assert main(["list", "predictors", "--import", "my_model_for_list"]) == 0
        lines = [line.split(None, 1) for line in capsys.readouterr().out.splitlines()[1:]]
        assert dict(lines)["my-model-for-list"] == "Constant velocity, slowed down."
        assert not [summary for _, summary in lines if "<class" in summary]
    finally:
        predictor_registry.unregister("my-model-for-list")
        sys.modules.pop("my_model_for_list", None)


def test_a_limited_smoke_run_has_its_own_key_and_never_reaches_a_leaderboard(tmp_path, capsys):
    import json

    data = write_tbd(tmp_path / "egotraj", num_scenes=12)
    results = tmp_path / "r"
    base = ["evaluate", "-b", "EgoTraj-TBD-v0", "-p", "cv", "--data-dir", str(data), "--results-dir", str(results),
            "--quiet"]
    assert main([*base, "--limit", "3"]) == 0
    assert "smoke run: the first 3 scene(s)" in capsys.readouterr().out
    (smoke,) = [json.loads(p.read_text()) for p in results.rglob("*.json")]
    assert smoke["num_scenes"] == 3 and smoke["scene_limit"] == 3 and smoke["job"]["scene_limit"] == 3
    assert main([*base, "--limit", "3"]) == 0
    assert len(list(results.rglob("*.json"))) == 1  # the same smoke run resumes
    assert main(base) == 0  # a full run is not taken for done by the smoke record
    capsys.readouterr()
    records = sorted((json.loads(p.read_text()) for p in results.rglob("*.json")), key=lambda r: r["num_scenes"])
    assert [r["num_scenes"] for r in records] == [3, 12] and "scene_limit" not in records[1]["job"]
    assert main(["leaderboard", "--results-dir", str(results), "--out", str(tmp_path / "B.md")]) == 2
    assert "1 record(s) of smoke runs (evaluate --limit" in one_error_line(capsys)
    assert main([*base, "--limit", "3", "--leaderboard", str(tmp_path / "B.md")]) == 2
    assert "--leaderboard with --limit" in one_error_line(capsys)
