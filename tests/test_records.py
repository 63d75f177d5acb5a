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
    with pytest.raises(RecordError, match="different metrics"):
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
    rec = {**record(), "per_agent": entry}
    write_record(rec, path)
    back = read_per_agent(read_record(path), path)
    assert back["minADE@20"].tolist() == [0.0, 0.12, 1.0, 655.35]  # whole cm, clipped at 655.35 m
    assert back["minFDE@20"].tolist() == [0.5, 0.25, 2.0, 3.0]
    other = write_per_agent({"minADE@20": np.array([9.0, 9.0, 9.0, 9.0])}, tmp_path / "x" / "o.json")
    per_agent_path(path).write_bytes((tmp_path / "x" / other["file"]).read_bytes())
    with pytest.raises(RecordError, match="sha256 differs"):
        read_per_agent(rec, path)
    per_agent_path(path).unlink()
    with pytest.raises(RecordError, match="cannot read the per-agent file"):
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
