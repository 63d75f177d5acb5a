"""Bring your own data: an L2 file or folder as a benchmark, register_benchmark(l2_files=...),
user code through --import, and settings through --set / --benchmark-option."""

from __future__ import annotations

import json

import numpy as np
import pytest

import egotraj_bench as eb
from egotraj_bench import metrics as M
from egotraj_bench.cli import main
from egotraj_bench.registry import benchmark_registry
from tests.conftest import REPO_ROOT
from tests.fixtures import official_arrays, write_tbd

EXAMPLES = REPO_ROOT / "examples"


@pytest.fixture
def cleanup_ids():
    ids = []
    yield ids
    for benchmark_id in ids:
        benchmark_registry.unregister(benchmark_id)


def test_an_l2_file_is_a_benchmark_on_the_command_line(tmp_path, capsys, cleanup_ids):
    path = tmp_path / "mine.npz"
    np.savez(path, **official_arrays(9, 5, "last", 3))
    cleanup_ids.append("mine-v0")
    results = tmp_path / "r"
    assert main(["evaluate", "-b", str(path), "-p", "cv", "kalman", "--results-dir", str(results), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "mine-v0 (n=29)" in out
    records = [json.loads(p.read_text()) for p in results.rglob("*.json")]
    assert len(records) == 2 and {r["benchmark"] for r in records} == {"mine-v0"}
    scenes = eb.read_l2(path)
    assert records[0]["provenance"]["data_sha256"] == {"mine.npz": scenes.provenance["sha256"]}
    cv = next(r for r in records if r["predictor"] == "cv")
    pred = eb.make_predictor("cv").predict(scenes.observation(), 20)
    assert cv["metrics"]["minADE@20"] == pytest.approx(M.min_ade(pred.trajectories, scenes.future, pred.scores, 20).mean())


def test_a_folder_with_train_val_test_trains_a_learned_predictor(tmp_path, cleanup_ids):
    folder = write_tbd(tmp_path / "myfolder", num_scenes=10)
    cleanup_ids.append("myfolder-v0")
    frame = eb.evaluate(str(folder), ["vrnn", "cv"], budget="test", results_dir=tmp_path / "r", progress=False)
    assert sorted(frame["predictor"]) == ["cv", "vrnn"]
    record = next(r for r in frame.attrs["records"] if r["predictor"] == "vrnn")
    assert set(record["job"]["data_sha256"]) == {"test", "train", "val"}
    assert set(record["provenance"]["data_sha256"]) == {f"egotraj_tbd_{s}.npz" for s in ("train", "val", "test")}
    assert np.isfinite(record["metrics"]["minADE@20"])


def test_a_test_file_alone_cannot_train(tmp_path, cleanup_ids):
    path = tmp_path / "only.npz"
    np.savez(path, **official_arrays(4, 3, "last", 0))
    cleanup_ids.append("only-v0")
    with pytest.raises(eb.DataNotFoundError, match="only-v0 has no train split"):
        eb.evaluate(str(path), ["vrnn"], budget="test", progress=False)


def test_register_benchmark_with_l2_files_and_a_suite(tmp_path, cleanup_ids):
    from egotraj_bench.custom import register_l2_suite

    for i in range(2):
        np.savez(tmp_path / f"part{i}.npz", **official_arrays(6, 4, "last", i))
        eb.register_benchmark(f"Part{i}-v0", l2_files={"test": tmp_path / f"part{i}.npz"}, suite="Parts-v0")
        cleanup_ids.append(f"Part{i}-v0")
    register_l2_suite("Parts-v0", ["Part0-v0", "Part1-v0"])
    cleanup_ids.append("Parts-v0")
    frame = eb.evaluate("Parts-v0", ["cv"], results_dir=tmp_path / "r", progress=False)
    assert frame["benchmark"].tolist() == ["Part0-v0", "Part1-v0"]
    assert set(frame["suite"]) == {"Parts-v0"}


def test_a_loader_returning_read_l2_as_it_is_works(tmp_path, cleanup_ids):
    path = tmp_path / "plain.npz"
    np.savez(path, **official_arrays(5, 3, "last", 1))

    def factory():
        return eb.Benchmark("Plain-v0", "plain", "custom", loader=lambda split: eb.read_l2(path))

    eb.register_benchmark("Plain-v0", factory)
    cleanup_ids.append("Plain-v0")
    frame = eb.evaluate("Plain-v0", ["cv"], results_dir=tmp_path / "r", progress=False)
    assert frame.attrs["records"][0]["provenance"]["data_sha256"] == {"plain.npz": eb.read_l2(path).provenance["sha256"]}


def test_a_missing_path_or_a_non_npz_file_is_a_clear_error(tmp_path, capsys):
    assert main(["evaluate", "-b", str(tmp_path / "nope.npz"), "--quiet"]) == 2
    assert "no such L2 file or folder" in capsys.readouterr().err
    (tmp_path / "notes.txt").write_text("x")
    assert main(["evaluate", "-b", str(tmp_path / "notes.txt"), "--quiet"]) == 2
    assert "an L2 .npz file or a folder" in capsys.readouterr().err


def test_import_makes_a_users_predictor_visible_to_the_cli(capsys):
    example = EXAMPLES / "custom_predictor.py"
    assert main(["check", "--import", str(example), "--predictor", "stand-still"]) == 0
    assert "stand-still: OK" in capsys.readouterr().out
    assert main(["list", "predictors", "--import", str(example)]) == 0
    assert "damped-cv" in capsys.readouterr().out
    assert main(["check", "--import", "no_such_module_xyz", "--predictor", "cv"]) == 2
    assert "cannot import it" in capsys.readouterr().err


def test_set_and_benchmark_option_reach_the_job_identity(tmp_path, capsys):
    data = write_tbd(tmp_path / "egotraj", num_scenes=8)
    results = tmp_path / "r"
    base = ["evaluate", "-b", "EgoTraj-TBD-v0", "-p", "kalman", "--data-dir", str(data), "--results-dir",
            str(results), "--quiet"]
    assert main(base) == 0
    assert main([*base, "--set", "kalman.q=2.5"]) == 0
    records = sorted((json.loads(p.read_text()) for p in results.rglob("*.json")), key=lambda r: r["job"]["config"]["q"])
    assert [r["job"]["config"]["q"] for r in records] == [0.5, 2.5]
    assert records[0]["metrics"]["minADE@20"] != records[1]["metrics"]["minADE@20"]
    assert main([*base, "--set", "q=1"]) == 2
    assert "expected PREDICTOR.KEY=VALUE" in capsys.readouterr().err
    assert main([*base, "--benchmark-option", "seed=1"]) == 2
    assert "takes no option seed" in capsys.readouterr().err


# ------------------------------------------------------------------------- predictions files
def _truth_shifted(scenes, metres: float, k: int = 20):
    future = scenes.future.astype(np.float64)
    shifted = future + np.array([metres, 0.0])
    return np.repeat(shifted[:, None], k, axis=1)


def test_a_predictions_file_of_the_truth_shifted_by_1m_scores_exactly_1(tmp_path, capsys):
    from egotraj_bench.jobs import split_checksums
    from egotraj_bench.predictions import write_predictions

    data = write_tbd(tmp_path / "egotraj", num_scenes=10)
    options = {"data_dir": str(data)}
    scenes = eb.load("EgoTraj-TBD-v0", "test", **options)
    preds = tmp_path / "preds.npz"
    write_predictions(preds, _truth_shifted(scenes, 1.0), None, benchmark="EgoTraj-TBD-v0", split="test",
                      data_sha256=split_checksums("EgoTraj-TBD-v0", options, "test"))
    results = tmp_path / "r"
    assert main(["score", str(preds), "-b", "EgoTraj-TBD-v0", "--data-dir", str(data), "--name", "shifted",
                 "--results-dir", str(results)]) == 0
    record = json.loads(next(results.rglob("*.json")).read_text())
    assert record["predictor"] == "shifted"
    assert record["metrics"]["minADE@20"] == pytest.approx(1.0, abs=1e-6)
    assert record["metrics"]["minFDE@20"] == pytest.approx(1.0, abs=1e-6)
    assert "1.00/1.00" in capsys.readouterr().out


@pytest.mark.parametrize("predictor", ["cv", "tutr"])
def test_save_predictions_then_score_reproduces_the_record(tmp_path, predictor):
    from egotraj_bench.predictions import score

    data = write_tbd(tmp_path / "egotraj", num_scenes=10)
    options = {"data_dir": str(data)}
    results = tmp_path / "r"
    frame = eb.evaluate("EgoTraj-TBD-v0", [predictor], budget="test", benchmark_options=options,
                        results_dir=results, save_predictions=True, progress=False)
    original = frame.attrs["records"][0]
    preds = next(results.rglob("*.predictions.npz"))
    assert original["predictions_file"]["file"] == preds.name
    scored = score("EgoTraj-TBD-v0", preds, f"{predictor}-file", results_dir=tmp_path / "s",
                   benchmark_options=options).attrs["records"][0]
    for key, value in original["metrics"].items():
        assert scored["metrics"][key] == pytest.approx(value, abs=1e-5), key


def test_bad_predictions_files_are_one_line_errors(tmp_path, capsys):
    from egotraj_bench.jobs import split_checksums
    from egotraj_bench.predictions import write_predictions

    data = write_tbd(tmp_path / "egotraj", num_scenes=6)
    other = write_tbd(tmp_path / "other", num_scenes=6, seed=9)
    options = {"data_dir": str(data)}
    scenes = eb.load("EgoTraj-TBD-v0", "test", **options)
    sums = split_checksums("EgoTraj-TBD-v0", options, "test")
    good = _truth_shifted(scenes, 0.5)
    cases = {
        "shape": (good[:, :, :8], sums, "trajectories must be float"),
        "rows": (good[:-1], sums, "rows; EgoTraj-TBD-v0/test has"),
        "more rows": (np.concatenate([good, good[:1]]), sums, "rows; EgoTraj-TBD-v0/test has"),
        "nan": (np.where(np.arange(len(good))[:, None, None, None] == 0, np.nan, good), sums, "NaN/inf"),
        "data": (good, split_checksums("EgoTraj-TBD-v0", {"data_dir": str(other)}, "test"), "made for other data"),
    }
    for name, (trajectories, checksums, message) in cases.items():
        path = tmp_path / f"{name}.npz"
        write_predictions(path, trajectories, None, benchmark="EgoTraj-TBD-v0", split="test", data_sha256=checksums)
        code = main(["score", str(path), "-b", "EgoTraj-TBD-v0", "--data-dir", str(data), "--name", "x",
                     "--results-dir", str(tmp_path / "r")])
        err = capsys.readouterr().err
        assert code == 2 and message in err and len(err.strip().splitlines()) == 1, (name, err)
    fine = tmp_path / "fine.npz"
    write_predictions(fine, good, None, benchmark="EgoTraj-TBD-v0", split="test", data_sha256=sums)
    assert main(["score", str(fine), "-b", "EgoTraj-TBD-v0", "--data-dir", str(data), "--name", "cv"]) == 2
    assert "'cv' is a registered predictor" in capsys.readouterr().err


def _scored_file(tmp_path, k: int, with_scores: bool, num_scenes: int = 10):
    """A file of k candidates per row: candidate j is the truth shifted by (j + 1) x the
    row's own offset (rows differ, so a row read in another row's place shows)."""
    from egotraj_bench.jobs import split_checksums
    from egotraj_bench.predictions import write_predictions

    data = write_tbd(tmp_path / "egotraj", num_scenes=num_scenes)
    options = {"data_dir": str(data)}
    scenes = eb.load("EgoTraj-TBD-v0", "test", **options)
    offset = 0.1 + 0.01 * np.arange(scenes.num_agents)  # metres, per row
    steps = np.arange(1, k + 1)[::-1] if with_scores else np.arange(1, k + 1)  # scored: the best is last
    shifts = offset[:, None] * steps[None, :]
    trajectories = scenes.future.astype(np.float64)[:, None] + np.stack([shifts, 0 * shifts], axis=-1)[:, :, None]
    scores = -shifts if with_scores else None  # higher score = nearer the truth
    path = tmp_path / f"k{k}.npz"
    write_predictions(path, trajectories, scores, benchmark="EgoTraj-TBD-v0", split="test",
                      data_sha256=split_checksums("EgoTraj-TBD-v0", options, "test"))
    return path, options, offset


def test_a_k_above_the_files_candidates_is_one_error_line(tmp_path, capsys):
    path, options, _ = _scored_file(tmp_path, 5, with_scores=False)
    for ks, hint in ((["1", "5", "20"], "--k 1 5"), (["20"], "K values up to 5")):
        code = main(["score", str(path), "-b", "EgoTraj-TBD-v0", "--data-dir", options["data_dir"], "--name", "five",
                     "--results-dir", str(tmp_path / "r"), "--k", *ks])
        err = capsys.readouterr().err
        assert code == 2 and len(err.strip().splitlines()) == 1, err
        assert "has 5 candidates per agent, fewer than K = 20" in err and hint in err
    assert not list((tmp_path / "r").rglob("*.json"))  # nothing scored at fewer K than asked


@pytest.mark.parametrize("with_scores", [False, True])
def test_a_file_with_more_candidates_than_the_largest_k_scores_its_best(tmp_path, with_scores):
    from egotraj_bench.predictions import score

    path, options, offset = _scored_file(tmp_path, 5, with_scores)
    record = score("EgoTraj-TBD-v0", path, "five", k_list=(1, 3), results_dir=tmp_path / "r",
                   benchmark_options=options).attrs["records"][0]
    # the best candidate is the truth shifted by the row's offset (it is the first, or the top-scored)
    assert record["metrics"]["minADE@1"] == pytest.approx(offset.mean(), abs=1e-5)
    assert record["metrics"]["minADE@3"] == pytest.approx(offset.mean(), abs=1e-5)


def test_a_predictions_file_is_scored_row_for_row_across_batches(tmp_path):
    from egotraj_bench.predictions import score

    path, options, offset = _scored_file(tmp_path, 1, with_scores=False, num_scenes=12)
    one = score("EgoTraj-TBD-v0", path, "one", k_list=(1,), results_dir=tmp_path / "a",
                benchmark_options=options).attrs["records"][0]
    many = score("EgoTraj-TBD-v0", path, "many", k_list=(1,), results_dir=tmp_path / "b",
                 benchmark_options=options, batch_size=5).attrs["records"][0]
    for record in (one, many):  # each row is its own offset away from the truth, in any batching
        assert record["metrics"]["minADE@1"] == pytest.approx(offset.mean(), abs=1e-5)
        assert record["metrics"]["minFDE@1"] == pytest.approx(offset.mean(), abs=1e-5)


def test_show_draws_a_records_saved_predictions(tmp_path, cleanup_ids):
    path = tmp_path / "scenes.npz"
    np.savez(path, **official_arrays(5, 4, "last", 2))
    cleanup_ids.append("scenes-v0")
    results = tmp_path / "r"
    eb.evaluate(str(path), ["kalman"], results_dir=results, save_predictions=True, progress=False)
    record = next(p for p in results.rglob("*.json"))
    out = tmp_path / "scene.png"
    assert main(["show", str(path), "--scene", "1", "--result", str(record), "--out", str(out)]) == 0
    assert out.stat().st_size > 1000
    bare = tmp_path / "bare.json"
    bare.write_text(json.dumps({k: v for k, v in json.loads(record.read_text()).items() if k != "predictions_file"}))
    assert main(["show", str(path), "--scene", "1", "--result", str(bare), "--out", str(out)]) == 2


def test_bad_files_and_an_unversioned_suite_id_fail_when_registered(tmp_path, cleanup_ids):
    """Registration checks what it can at once, so a mistake is not found hours later in a job."""
    good = tmp_path / "good.npz"
    np.savez(good, **official_arrays(4, 3, "last", 0))
    text = tmp_path / "notes.npz"
    text.write_text("not a zip")
    partial = tmp_path / "partial.npz"
    np.savez(partial, all_obs=np.zeros((1, 8, 7)))
    for files, message in (({"test": tmp_path / "nothere.npz"}, "does not exist"),
                           ({"test": good, "val": text}, "is not an .npz file"),
                           ({"test": partial}, "lacks all_pred, num_peds, seq_start_end")):
        with pytest.raises(eb.EgoTrajError, match=message):
            eb.register_benchmark("Mine-bad-v0", l2_files=files)
        assert "Mine-bad-v0" not in benchmark_registry
    from egotraj_bench.custom import register_l2_suite

    for name in ("Mine-A-v0", "Mine-B-v0"):
        eb.register_benchmark(name, l2_files={"test": good})
        cleanup_ids.append(name)
    with pytest.raises(eb.EgoTrajError, match="'Mine-v0-suite-v0'"):
        register_l2_suite("Mine-v0-suite", ["Mine-A-v0", "Mine-B-v0"])
    with pytest.raises(eb.EgoTrajError, match="unknown benchmark 'Mine-C-v0'"):
        register_l2_suite("Mine-suite-v0", ["Mine-A-v0", "Mine-C-v0"])
    cleanup_ids.append(register_l2_suite("Mine-suite-v0", ["Mine-A-v0", "Mine-B-v0"]))
    assert [bench.id for bench in eb.expand("Mine-suite-v0")] == ["Mine-A-v0", "Mine-B-v0"]
MODEL_FILE = """import egotraj_bench as eb
import numpy as np

from my_helper import step


@eb.register_predictor("my-model", replace=True)
class MyModel(eb.Predictor):
    def predict(self, obs, k):
        last = obs.history[:, -1].astype(np.float64)
        future = last[:, None, None] + step() * np.arange(1, 13)[None, None, :, None]
        return eb.Prediction(np.repeat(future, k, axis=1))
"""


def _cli(args, cwd):
    import os
    import subprocess
    import sys

    env = {**os.environ, "PYTHONPATH": str(REPO_ROOT)}
    done = subprocess.run([sys.executable, "-m", "egotraj_bench.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    return done.stderr + done.stdout


def test_an_imported_model_file_resumes_in_a_new_process_and_its_edited_helper_is_new_code(tmp_path):
    """Issue 37.1 / 38.2: `--import my_model.py` must name the module alike in every process
    (no `hash()`), share its key with `import my_model` from Python, and hash the helper
    module beside it, which lies outside the predictor's own package."""
    import subprocess
    import sys

    data = write_tbd(tmp_path / "egotraj", num_scenes=6)
    (tmp_path / "my_model.py").write_text(MODEL_FILE)
    (tmp_path / "my_helper.py").write_text("def step():\n    return 0.1\n")
    args = ["evaluate", "-b", "EgoTraj-TBD-v0", "--data-dir", str(data), "-p", "my-model", "--import",
            "my_model.py", "--results-dir", "r"]
    _cli(args, tmp_path)
    first = sorted((tmp_path / "r").rglob("*.json"))
    assert len(first) == 1
    said = _cli(args, tmp_path)  # a second process: the same key, so the job is skipped
    assert "1 job(s) skipped" in said and sorted((tmp_path / "r").rglob("*.json")) == first, said
    key = json.loads(first[0].read_text())["job_key"]
    plan = ("import sys; sys.path.insert(0, '.'); import my_model; from egotraj_bench.jobs import plan_jobs; "
            f"print(plan_jobs('EgoTraj-TBD-v0', ['my-model'], benchmark_options={{'data_dir': {str(data)!r}}})[0].key)")
    from_python = subprocess.run([sys.executable, "-c", plan], cwd=tmp_path, capture_output=True, text=True,
                                 timeout=300, env={**__import__("os").environ, "PYTHONPATH": str(REPO_ROOT)})
    assert from_python.stdout.strip() == key, from_python.stderr
    (tmp_path / "my_helper.py").write_text("def step():\n    return 0.2\n")  # an edit outside the model file
    said = _cli(args, tmp_path)
    records = sorted((tmp_path / "r").rglob("*.json"))
    assert len(records) == 2 and "written beside them" in said
    ades = sorted(json.loads(p.read_text())["metrics"]["minADE@20"] for p in records)
    assert ades[0] != ades[1]  # the new record holds the edited code's numbers


def test_a_predictions_file_that_would_unpack_to_gigabytes_is_refused_before_inflating(tmp_path, monkeypatch):
    """Issue 38.9: `score` reads the zip directory first; a kB-sized file of zeros claiming
    tens of MB is one error, and no member is inflated (it was 1 GB of RSS for 863 kB)."""
    from egotraj_bench.predictions import PredictionsFileError, read_predictions
    from tests.data.test_l2 import _zero_bomb, count_inflations

    path = _zero_bomb(tmp_path / "preds.npz", "trajectories", 48, shape_tail=(20, 12, 2))
    calls = count_inflations(monkeypatch)
    with pytest.raises(PredictionsFileError, match=r"preds.npz, key 'trajectories': \d+ packed bytes unpack to "
                                                   r"\d+ \(\d+:1, data packs at most ~30:1\)"):
        read_predictions(path)
    assert calls == []
