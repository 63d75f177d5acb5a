"""`egotraj-bench perf --profile-job`: one real tiny training job, its time split measured.

Checked against the trainer's own clocks (the log's train_time_s and val_time_s), not against
speed figures: timings are never asserted as targets."""

from __future__ import annotations

import json

import pytest
import torch
from egotraj_bench.predictors import job_profile, training

from egotraj_bench.cli import main

TRAINING_PARTS = ("batching", "forward+loss", "backward", "optimizer")


@pytest.mark.parametrize("predictor", ["vrnn", "tutr+cofe"])
def test_a_tiny_job_is_split_into_every_part_that_adds_up_to_its_wall_time(folder_benchmark, predictor):
    result = job_profile.profile_job(predictor, folder_benchmark, budget="test", overrides={"epochs": 2})
    seconds = result["seconds"]
    assert set(seconds) == set(job_profile.CATEGORIES)
    assert all(seconds[part] > 0 for part in job_profile.CATEGORIES), seconds  # every part measured
    assert sum(seconds.values()) == pytest.approx(result["wall_s"], rel=1e-9)
    assert sum(v for k, v in seconds.items() if k != "other") <= result["wall_s"]
    # the trainer's own clocks: validation is what it timed; its epochs hold the training parts
    assert seconds["validation"] == pytest.approx(result["log_val_s"], abs=0.01 + 0.05 * result["log_val_s"])
    assert sum(seconds[k] for k in TRAINING_PARTS) <= result["log_train_s"] + 0.01
    assert result["calls"]["validation"] == result["epochs"] == 2
    assert result["calls"]["backward"] == result["steps"] > 0
    assert result["train_rows"] > 0 and result["rows_per_s"] > 0


def test_the_profile_leaves_nothing_patched_and_writes_no_cache_checkpoint(folder_benchmark, tmp_path):
    def cached() -> set:  # the test session's cache is shared: other tests' checkpoints may be there
        root = training.checkpoint_root()
        return set(root.rglob("*")) if root.exists() else set()

    before = (torch.Tensor.backward, torch.nn.utils.clip_grad_norm_, training.fit_predictor,
              training.make_optimizer, training.atomic_torch_save, training.checkpoint_root, training.EMA.update)
    files = cached()
    job_profile.profile_job("vrnn", folder_benchmark, budget="test")
    after = (torch.Tensor.backward, torch.nn.utils.clip_grad_norm_, training.fit_predictor,
             training.make_optimizer, training.atomic_torch_save, training.checkpoint_root, training.EMA.update)
    assert after == before
    assert cached() == files  # a fresh temporary folder, nothing written to the shared cache


def test_the_profile_command_prints_the_split_and_the_machine(folder_benchmark, capsys):
    assert main(["perf", "--profile-job", "vrnn", folder_benchmark, "--budget", "test", "--max-steps", "1"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith(f"vrnn on {folder_benchmark}, budget test (max_steps_per_epoch=1), seed 0")
    assert lines[1].startswith("machine: ") and "native bf16: " in lines[1] and "load " in lines[1]
    parts = {line.split()[0] for line in lines[3:]}
    assert {"data", "model", "batching", "forward+loss", "backward", "optimizer", "validation", "checkpoints",
            "test", "other", "wall"} <= parts
    assert main(["perf", "--profile-job", "vrnn", folder_benchmark, "--budget", "test", "--epochs", "1",
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["epochs"] == 1 and out["overrides"] == {"epochs": 1} and isinstance(out["machine"]["native_bf16"], bool)


@pytest.mark.parametrize("argv, words", [
    (["nosuch", "{bench}"], "unknown predictor 'nosuch'"),
    (["vrnn", "NoSuch-v0"], "unknown benchmark 'NoSuch-v0'"),
    (["cv", "{bench}"], "learns nothing"),
    (["vrnn", "{bench}", "--budget", "nosuch"], "no budget 'nosuch'"),
])
def test_bad_input_is_one_error_line_and_exit_2(folder_benchmark, capsys, argv, words):
    argv = [a.replace("{bench}", folder_benchmark) for a in argv]
    assert main(["perf", "--profile-job", *argv[:2], *argv[2:]]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and words in err[0], err
    assert captured.out == ""
