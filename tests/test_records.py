"""Result records: schema checks, atomic writes that never overwrite by accident, NaN as
null, loading a folder, and the upgrade of schema-1 records (numbers kept, duplicates merged)."""

from __future__ import annotations

import json
import math

import pytest

from egotraj_bench.jobs import identity_key
from egotraj_bench.records import (
    RECORD_SCHEMA,
    RecordError,
    load_records,
    migrate_folder,
    read_record,
    record_path,
    records_to_frame,
    upgrade_v1,
    write_record,
)


def record(predictor="cv", benchmark="B-v0", seed=0, ade=0.5, **extra) -> dict:
    job = {"predictor": predictor, "benchmark": benchmark, "seed": seed, "split": "test", **extra}
    return {"schema": RECORD_SCHEMA, "job": job, "job_key": identity_key(job), "predictor": predictor,
            "benchmark": benchmark, "split": "test", "seed": seed, "metrics": {"minADE@20": ade}}


def v1_record(predictor="cv", seed=0, ade=0.5, created="2026-12-01T00:00:00Z") -> dict:
    return {"schema": 1, "job_key": "old", "predictor": predictor, "benchmark": "B-v0", "suite": None,
            "split": "test", "seed": seed, "budget": None, "k_list": [1, 20], "metrics": {"minADE@20": ade},
            "predictor_config": {"window": 2}, "created": created,
            "provenance": {"package_version": "0.1.0", "benchmark_version": 0, "data_sha256": {"t.npz": "ab"}}}


def test_non_finite_metrics_are_written_as_null_and_read_back_as_nan(tmp_path):
    rec = record()
    rec["metrics"].update({"nonego/minADE@20": float("nan"), "big": float("inf")})
    path = write_record(rec, tmp_path / "r.json")
    text = path.read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text)["metrics"]["nonego/minADE@20"] is None
    frame = records_to_frame([read_record(path)])
    assert math.isnan(frame["nonego/minADE@20"].iloc[0]) and frame["minADE@20"].iloc[0] == 0.5


def test_an_existing_record_is_replaced_only_when_asked(tmp_path):
    path = write_record(record(ade=0.5), tmp_path / "r.json")
    with pytest.raises(RecordError, match="exists"):
        write_record(record(ade=0.9), path)
    assert read_record(path)["metrics"]["minADE@20"] == 0.5
    write_record(record(ade=0.9), path, overwrite=True)
    assert read_record(path)["metrics"]["minADE@20"] == 0.9
    assert not list(tmp_path.glob(".*part"))


@pytest.mark.parametrize(("content", "message"), [
    ("{ not json", "not valid JSON"),
    (json.dumps({"schema": 1}), "schema 1 is not supported"),
    (json.dumps({**record(), "job": None}), "key 'job' should be dict"),
    (json.dumps({**record(), "metrics": {"minADE@20": "0.5"}}), "metric 'minADE@20' should be a number"),
    (json.dumps([1, 2]), "expected a JSON object"),
])
def test_a_bad_record_file_is_an_error_naming_it(tmp_path, content, message):
    path = tmp_path / "bad.json"
    path.write_text(content)
    with pytest.raises(RecordError, match=message) as info:
        read_record(path)
    assert str(path) in str(info.value)


def test_an_invalid_record_is_never_written(tmp_path):
    with pytest.raises(RecordError, match="missing key 'job_key'"):
        write_record({k: v for k, v in record().items() if k != "job_key"}, tmp_path / "r.json")
    assert not (tmp_path / "r.json").exists()


def test_paths_hold_the_key_so_two_jobs_never_share_a_file(tmp_path):
    a, b = record(), record(stratify=True)
    pa = record_path(tmp_path, "B-v0", "cv", "test", 0, a["job_key"])
    pb = record_path(tmp_path, "B-v0", "cv", "test", 0, b["job_key"])
    assert pa != pb and pa.parent == pb.parent and pa.name.startswith("test-seed0-")


def test_load_records_reads_every_record_but_not_failure_logs(tmp_path):
    write_record(record(seed=0), tmp_path / "B-v0" / "cv" / "a.json")
    write_record(record(seed=1), tmp_path / "B-v0" / "cv" / "b.json")
    (tmp_path / "failed" / "B-v0" / "x").mkdir(parents=True)
    (tmp_path / "failed" / "B-v0" / "x" / "test-seed0-abc.log").write_text("Traceback ...")
    assert [r["seed"] for r in load_records(tmp_path)] == [0, 1]


def test_upgrade_of_a_schema_1_record_keeps_numbers_and_can_never_match_a_fresh_key():
    old = v1_record()
    new = upgrade_v1(old)
    assert new["schema"] == RECORD_SCHEMA and new["metrics"] == old["metrics"]
    assert new["job"]["code_sha256"] is None and new["job"]["data_sha256"] == {"t.npz": "ab"}
    assert new["job_key"] == identity_key(new["job"]) and new["migrated_from"]["job_key"] == "old"


def test_migrating_a_folder_merges_equal_duplicates_and_refuses_different_ones(tmp_path):
    (tmp_path / "flow" / "B-v0" / "cv").mkdir(parents=True)
    (tmp_path / "B-v0" / "cv").mkdir(parents=True)
    (tmp_path / "B-v0" / "cv" / "test-seed0.json").write_text(json.dumps(v1_record()))
    (tmp_path / "flow" / "B-v0" / "cv" / "test-seed0.json").write_text(
        json.dumps(v1_record(created="2026-12-02T00:00:00Z")))
    (tmp_path / "flow" / "B-v0" / "cv" / "test-seed1.json").write_text(json.dumps(v1_record(seed=1)))
    written = migrate_folder(tmp_path)
    assert len(written) == 2 and not (tmp_path / "flow").exists()
    assert sorted(r["seed"] for r in load_records(tmp_path)) == [0, 1]
    assert migrate_folder(tmp_path) == []  # already current
    (tmp_path / "x" / "B-v0" / "cv").mkdir(parents=True)
    (tmp_path / "x" / "B-v0" / "cv" / "test-seed0.json").write_text(json.dumps(v1_record(ade=0.7)))
    with pytest.raises(RecordError, match=r"test-seed0-[0-9a-f]{10}\.json are one job with different metrics; keep the right "
                                          r"one by hand$"):
        migrate_folder(tmp_path)


# ----------------------------------------------------------------------------- per agent
def test_per_agent_errors_round_trip_in_centimetres_and_a_tampered_file_is_refused(tmp_path):
    import numpy as np

    from egotraj_bench.records import per_agent_path, read_per_agent, write_per_agent

    path = tmp_path / "B-v0" / "cv" / "test-seed0-abc.json"
    arrays = {"minADE@20": np.array([0.0, 0.123, 1.005, 700.0]), "minFDE@20": np.array([0.5, 0.25, 2.0, 3.0])}
    entry = write_per_agent(arrays, path)
    assert entry["file"] == "test-seed0-abc.agents.npz" and entry["unit"] == "cm"
    assert entry["keys"] == ["minADE@20", "minFDE@20"] and per_agent_path(path).exists()
    rec = {**record(ade=float(np.mean(arrays["minADE@20"]))), "per_agent": entry}
    write_record(rec, path)
    back = read_per_agent(read_record(path), path)
    assert back["minADE@20"].tolist() == [0.0, 0.12, 1.0, 700.0]  # whole cm, above 655.35 m in a wider type
    assert back["minFDE@20"].tolist() == [0.5, 0.25, 2.0, 3.0]
    other = write_per_agent({"minADE@20": np.array([9.0, 9.0, 9.0, 9.0])}, tmp_path / "x" / "o.json")
    per_agent_path(path).write_bytes((tmp_path / "x" / other["file"]).read_bytes())
    with pytest.raises(RecordError, match=r"sha256 differs from the one in test-seed0-abc\.json; the file was "
                                          r"changed or belongs to another run \(rerun the job\)$"):
        read_per_agent(rec, path)
    restored = write_per_agent(arrays, path)
    with pytest.raises(RecordError, match=r"agents\.npz: unknown unit 'mm' \(expected 'cm'\)$"):
        read_per_agent({**rec, "per_agent": {**restored, "unit": "mm"}}, path)
    assert all(v.dtype == np.float64 for v in read_per_agent({**rec, "per_agent": restored}, path).values())
    per_agent_path(path).unlink()
    with pytest.raises(RecordError, match=r"agents\.npz: cannot read the per-agent file \(No such file or directory\)$"):
        read_per_agent(rec, path)
    with pytest.raises(RecordError, match="no per-agent file"):
        read_per_agent(record(), path)
    with pytest.raises(RecordError, match="finite"):
        write_per_agent({"minADE@20": np.array([np.nan])}, path)


def test_evaluate_saves_per_agent_errors_whose_means_are_the_metrics(tmp_path):
    import numpy as np

    from egotraj_bench.evaluate import evaluate
    from egotraj_bench.records import read_per_agent
    from tests.fixtures import write_tbd

    data = write_tbd(tmp_path / "tbd", num_scenes=6)
    frame = evaluate("EgoTraj-TBD-v0", ["cv"], results_dir=tmp_path / "r", benchmark_options={"data_dir": str(data)},
                     progress=False)
    [path] = list((tmp_path / "r").rglob("*.json"))
    saved = read_record(path)
    assert saved["per_agent"]["keys"] == ["minADE@1", "minADE@20", "minFDE@1", "minFDE@20"]
    assert "_per_agent" not in saved and "_per_agent" not in frame.attrs["records"][0]
    values = read_per_agent(saved, path)
    assert len(values["minADE@20"]) == saved["num_agents"]
    for key, array in values.items():  # cm rounding moves a mean by at most 0.5 cm
        assert abs(np.mean(array) - saved["metrics"][key]) <= 0.005


# ------------------------------------------------------------ exact checks and messages
@pytest.mark.parametrize(("change", "message"), [
    (lambda r: [], "expected a JSON object, got list"),
    (lambda r: {**r, "schema": 1}, "schema 1 is not supported (this version reads schema 2; older records are "
                                   "upgraded by `egotraj-bench migrate-records`)"),
    (lambda r: {k: v for k, v in r.items() if k != "seed"}, "missing key 'seed'"),
    (lambda r: {**r, "seed": "0"}, "key 'seed' should be int, got str '0'"),
    (lambda r: {**r, "seed": True}, "key 'seed' should be int, got bool True"),
    (lambda r: {**r, "split": ""}, "key 'split' is empty"),
    (lambda r: {**r, "suite": 3}, "key 'suite' should be a string or null, got int"),
    (lambda r: {**r, "provenance": [1]}, "key 'provenance' should be an object or null, got list"),
    (lambda r: {**r, "training": "x"}, "key 'training' should be an object or null, got str"),
    (lambda r: {**r, "metrics": {"a": "1"}}, "metric 'a' should be a number or null, got str"),
    (lambda r: {**r, "metrics": {"a": False}}, "metric 'a' should be a number or null, got bool"),
    (lambda r: {**r, "strata": {"occluded=yes": 3}}, "stratum 'occluded=yes' should be an object, got int"),
])
def test_each_schema_problem_has_its_own_message(change, message):
    from egotraj_bench.records import record_problem

    assert record_problem(change(record())) == message


def test_valid_optional_fields_are_no_problem():
    from egotraj_bench.records import record_problem

    good = {**record(), "suite": "S", "strata": {"occluded=yes": {"minADE@20": 1.0}}, "provenance": None,
            "metrics": {"a": None, "b": 1, "c": 2.5}}
    assert record_problem(good) is None


def test_jsonable_turns_numpy_values_into_plain_json():
    import numpy as np

    from egotraj_bench.records import jsonable

    out = jsonable({"a": np.arange(3), "b": np.float32(0.5), "c": (np.int64(2), float("nan")), 4: np.bool_(True)})
    assert out == {"a": [0, 1, 2], "b": 0.5, "c": [2, None], "4": True}
    assert type(out["a"][0]) is int and type(out["b"]) is float and type(out["4"]) is bool


def test_read_record_messages(tmp_path):
    with pytest.raises(RecordError, match=r"missing\.json: cannot read the record \(No such file or directory\)$"):
        read_record(tmp_path / "missing.json")
    bad = tmp_path / "latin.json"
    bad.write_bytes(b'{"a": "\xe9"}')
    with pytest.raises(RecordError, match=r"latin\.json: not UTF-8 text \(invalid continuation byte\); delete it "
                                          r"or restore it from git$"):
        read_record(bad)
    with pytest.raises(RecordError, match=r"^results folder .*nothing does not exist; give the folder"):
        load_records(tmp_path / "nothing")


def test_a_predictor_folder_named_failed_is_still_read(tmp_path):
    """Only the top-level `failed/` holds failure logs."""
    rec = record(predictor="failed")
    write_record(rec, record_path(tmp_path, "B-v0", "failed", "test", 0, rec["job_key"]))
    assert [r["predictor"] for r in load_records(tmp_path)] == ["failed"]


def test_records_to_frame_columns_and_objects():
    a = {**record(ade=0.5), "strata": {"x=yes": {"minADE@20": 1.0}}}
    a["metrics"] = {"minADE@20": 0.5, "seed": 99.0, "provenance": 1.0, "MR@20": None}
    b = record(predictor="kalman", ade=0.25)
    frame = records_to_frame([a, b])
    assert list(frame.columns) == ["predictor", "benchmark", "suite", "split", "seed", "budget", "num_scenes",
                                   "num_agents", "elapsed_s", "job_key", "minADE@20", "MR@20", "strata",
                                   "provenance", "predictor_config"]
    assert frame["seed"].tolist() == [0, 0]  # a metric named like a column never replaces it
    assert frame["minADE@20"].tolist() == [0.5, 0.25] and math.isnan(frame["MR@20"].iloc[0])
    assert frame["strata"].tolist() == [{"x=yes": {"minADE@20": 1.0}}, {}]
    assert frame["provenance"].tolist() == [{}, {}] and frame["job_key"].tolist() == [a["job_key"], b["job_key"]]
    assert list(records_to_frame([]).columns)[:10] == ["predictor", "benchmark", "suite", "split", "seed", "budget",
                                                       "num_scenes", "num_agents", "elapsed_s", "job_key"]
    with pytest.raises(RecordError, match=r"^record 1 \(kalman/B-v0\): missing key 'seed'$"):
        records_to_frame([a, {k: v for k, v in b.items() if k != "seed"}])
    with pytest.raises(RecordError, match=r"^record 0: expected a JSON object, got str$"):
        records_to_frame(["x"])


def test_upgrade_v1_builds_the_identity_by_hand():
    import hashlib

    old = v1_record(seed=3)
    old["budget"], old["strata"] = "cpu", {"x=yes": {}}
    new = upgrade_v1(old)
    identity = {"predictor": "cv", "config": {"window": 2}, "budget": "cpu", "code_sha256": None,
                "benchmark": "B-v0", "benchmark_version": 0, "benchmark_options": None,
                "data_sha256": {"t.npz": "ab"}, "split": "test", "seed": 3, "k_list": [1, 20],
                "stratify": True, "package_version": "0.1.0"}
    assert new["job"] == identity
    text = json.dumps(identity, sort_keys=True, separators=(",", ":"))
    assert new["job_key"] == hashlib.sha256(text.encode()).hexdigest()[:16]
    assert new["schema"] == RECORD_SCHEMA and new["stratify"] is True
    assert new["migrated_from"] == {"schema": 1, "job_key": "old"}
    assert new["provenance"] == {**old["provenance"], "code_sha256": None}
    assert new["metrics"] == old["metrics"] and new["created"] == old["created"]
    bare = {k: v for k, v in v1_record().items() if k not in ("schema", "predictor_config", "provenance", "split",
                                                                "budget", "k_list")}
    minimal = upgrade_v1(bare)
    assert minimal["job"]["config"] == {} and minimal["job"]["split"] == "test"
    assert minimal["job"]["benchmark_version"] is None and minimal["job"]["data_sha256"] == {}
    assert minimal["job"]["budget"] is None and minimal["job"]["k_list"] is None
    assert minimal["job"]["package_version"] is None and minimal["job"]["stratify"] is False
    assert minimal["migrated_from"] == {"schema": 1, "job_key": "old"} and minimal["provenance"] == {"code_sha256": None}


def test_migrate_folder_paths_logs_and_schemas(tmp_path):
    root = tmp_path / "r"
    (root / "old" / "deep").mkdir(parents=True)
    (root / "failed" / "B-v0").mkdir(parents=True)
    (root / "failed" / "B-v0" / "x.json").write_text("not json: a failure folder is never read")
    old = {k: v for k, v in v1_record(seed=4).items() if k != "schema"}  # no schema: schema 1
    (root / "old" / "deep" / "a.json").write_text(json.dumps(old))
    (root / "zz.json").write_text(json.dumps(v1_record(predictor="kalman")))
    written = migrate_folder(root)
    upgraded = upgrade_v1(old)
    target = root / "B-v0" / "cv" / f"test-seed4-{upgraded['job_key'][:10]}.json"
    assert target in written and len(written) == 2 and all(p.exists() for p in written)
    got = read_record(target)
    assert got["migrated_from"] == {"schema": 1, "job_key": "old", "path": "old/deep/a.json"}
    assert not (root / "old").exists() and not (root / "zz.json").exists()  # moved, empty folders removed
    assert (root / "failed" / "B-v0" / "x.json").exists()
    assert migrate_folder(root) == []  # schema 2 now: nothing to do
    (root / "odd.json").write_text(json.dumps({**v1_record(), "schema": 7}))
    with pytest.raises(RecordError, match=r"odd\.json: unknown schema 7$"):
        migrate_folder(root)
    (root / "odd.json").write_text("[1, 2]")  # not an object: left alone
    assert migrate_folder(root) == []
    (root / "odd.json").write_text("{")
    with pytest.raises(RecordError, match=r"odd\.json: cannot read it \("):
        migrate_folder(root)


def test_the_written_text_is_indented_sorted_json_and_load_frame_reads_it(tmp_path):
    from egotraj_bench.records import load_frame

    rec = {**record(), "metrics": {"minADE@20": 0.5, "b": 1.0}, "provenance": {"z": 1, "a": "é"}}
    path = write_record(rec, tmp_path / "B-v0" / "cv" / "r.json")
    assert path.read_text(encoding="utf-8") == json.dumps(rec, indent=2, sort_keys=True) + "\n"
    frame = load_frame(tmp_path)
    assert frame.to_dict() == records_to_frame([rec]).to_dict()


def test_per_agent_values_are_stored_as_uint16_centimetres_clipped_at_zero(tmp_path):
    import numpy as np

    from egotraj_bench.records import per_agent_path, read_per_agent, write_per_agent

    path = tmp_path / "r.json"
    entry = write_per_agent({"minADE@20": [-0.5, 0.014, 2]}, path)
    with np.load(per_agent_path(path)) as stored:
        assert stored["minADE@20"].dtype == np.uint16 and stored["minADE@20"].tolist() == [0, 1, 200]
    assert read_per_agent({"per_agent": entry}, path)["minADE@20"].tolist() == [0.0, 0.01, 2.0]


def test_upgrade_v1_keeps_the_split():
    assert upgrade_v1({**v1_record(), "split": "val"})["job"]["split"] == "val"


# ------------------------------------------------------------------- integrity (issue 38.8)
def _record_with_per_agent(folder, ade=1.0):
    import numpy as np

    from egotraj_bench.evaluate import PER_AGENT_KEY, save_record

    values = np.array([ade - 0.5, ade + 0.5])
    path = record_path(folder, "B-v0", "cv", "test", 0, record()["job_key"])
    rec = {**record(ade=float(values.mean())), PER_AGENT_KEY: {"minADE@20": values}}
    save_record(rec, path)
    return path


def test_a_metric_edited_in_the_json_disagrees_with_the_per_agent_file_and_is_refused(tmp_path):
    path = _record_with_per_agent(tmp_path)
    assert read_record(path)["metrics"]["minADE@20"] == 1.0
    text = path.read_text()
    path.write_text(text.replace('"minADE@20": 1.0', '"minADE@20": 0.5'))
    with pytest.raises(RecordError, match=r"metric 'minADE@20' is 0.5 but its per-agent file averages 1.0000"):
        load_records(tmp_path)
    path.write_text(text.replace('"minADE@20": 1.0', '"minADE@20": 1.004'))  # within the half centimetre
    assert load_records(tmp_path)[0]["metrics"]["minADE@20"] == 1.004


def test_the_leaderboard_refuses_an_edited_record_in_one_line(tmp_path, capsys):
    from egotraj_bench.cli import main

    path = _record_with_per_agent(tmp_path / "r")
    path.write_text(path.read_text().replace('"minADE@20": 1.0', '"minADE@20": 0.1'))
    assert main(["leaderboard", "--results-dir", str(tmp_path / "r"), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "per-agent file averages" in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("constant", ["Infinity", "-Infinity", "NaN"])
def test_non_json_numbers_fail_validation(tmp_path, constant):
    path = tmp_path / "B-v0" / "cv" / "r.json"
    write_record(record(), path)
    path.write_text(path.read_text().replace('"minADE@20": 0.5', f'"minADE@20": {constant}'))
    with pytest.raises(RecordError, match=f"not valid JSON \\({constant} is not a JSON number"):
        read_record(path)


def test_hostile_files_in_a_results_tree_are_one_clear_error_without_hanging(tmp_path):
    import os
    import threading

    from egotraj_bench.evaluate import estimate
    from egotraj_bench.jobs import Job

    root = tmp_path / "r"
    write_record(record(), root / "B-v0" / "cv" / "a.json")
    bomb = root / "B-v0" / "cv" / "bomb.json"
    bomb.write_text("[" * 200_000)
    cases = {"bomb": (bomb, "nested too deeply")}
    zero = root / "B-v0" / "cv" / "zero.json"
    zero.symlink_to("/dev/zero")
    cases["zero"] = (zero, "is a device, not a regular file")
    fifo = root / "B-v0" / "cv" / "fifo.json"
    os.mkfifo(fifo)
    cases["fifo"] = (fifo, "is a FIFO, not a regular file")
    outcome = {}

    def attempt():
        for name, (path, words) in cases.items():
            try:
                read_record(path)
            except RecordError as exc:
                outcome[name] = words in str(exc) and str(exc).startswith(str(path))
        outcome["estimate"] = estimate(Job("cv", "B-v0", identity={"x": 1}), root)  # skips them all
        try:
            load_records(root)
        except RecordError as exc:
            outcome["load"] = str(exc)

    thread = threading.Thread(target=attempt, daemon=True)
    thread.start()
    thread.join(60)
    assert not thread.is_alive(), "reading the results tree hangs"
    assert outcome["bomb"] and outcome["zero"] and outcome["fifo"], outcome
    assert outcome["estimate"] == (None, None) and "bomb.json: not a record" in outcome["load"]


def test_a_record_whose_identity_names_another_job_is_not_reused(tmp_path):
    """The file at cv's path holds kalman's record with cv's key pasted in: its own identity
    does not hash to that key, so evaluate refuses it rather than reusing it."""
    import egotraj_bench as eb
    from egotraj_bench.evaluate import existing_record
    from egotraj_bench.jobs import Job, resolve
    from tests.fixtures import write_tbd

    options = {"data_dir": str(write_tbd(tmp_path / "egotraj", num_scenes=5))}
    results = tmp_path / "r"
    eb.evaluate("EgoTraj-TBD-v0", ["cv", "kalman"], benchmark_options=options, results_dir=results, progress=False)
    cv = resolve(Job("cv", "EgoTraj-TBD-v0", benchmark_options=options))
    kalman = resolve(Job("kalman", "EgoTraj-TBD-v0", benchmark_options=options))
    forged = {**read_record(kalman.record_path(results)), "job_key": cv.key}
    forged.pop("per_agent")
    write_record(forged, cv.record_path(results), overwrite=True)
    with pytest.raises(RecordError, match="does not hash to its key .* it was edited or copied from another record"):
        existing_record(cv, results)
    forged["predictor"] = "cv"
    forged["job"] = {**forged["job"], "predictor": "cv"}  # relabelled, still kalman's config and code
    write_record(forged, cv.record_path(results), overwrite=True)
    with pytest.raises(RecordError, match="does not hash to its key"):
        eb.evaluate("EgoTraj-TBD-v0", ["cv"], benchmark_options=options, results_dir=results, progress=False)
