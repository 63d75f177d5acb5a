"""The device plumbing of the torch predictors, checked on the CPU (issue 13, "Devices").

Without a GPU the checks are: `device="cpu"` and `"auto"` train and predict bit-identically to
the default, the device never enters the checkpoint or job key, a checkpoint written on a
CUDA machine (storages tagged `cuda:0`) loads here through `map_location`, records name the
device, and `--device cuda` without CUDA is one `error:` line. The GPU run itself is
`experiments/paper_budget_gpu.py`.
"""

from __future__ import annotations

import json
from unittest import mock

import numpy as np
import pytest
import torch
from egotraj_bench.predictors import training
from egotraj_bench.predictors.torch_base import DeviceError, TorchPredictor, resolve_device

import egotraj_bench as eb
from egotraj_bench.checker import synthetic_scenes
from egotraj_bench.cli import main
from egotraj_bench.jobs import Job, plan_jobs, resolve
from egotraj_bench.predictor import Predictor

LEARNED = [name for name in eb.list_predictors() if eb.make_predictor(name).learned]
no_cuda = pytest.mark.skipif(torch.cuda.is_available(), reason="checks the machine without CUDA")


def fitted(name: str, **config) -> TorchPredictor:
    model = eb.make_predictor(name, **config)
    model.fit(synthetic_scenes(), synthetic_scenes(), seed=0, budget="test", progress=False, use_cache=False)
    return model


def predictions(model: TorchPredictor) -> list[np.ndarray]:
    model.seed(0)
    pred = model.predict(synthetic_scenes().observation(), 20)
    return [a for a in (pred.trajectories, pred.scores, pred.history) if a is not None]


def test_every_learned_predictor_is_a_torch_predictor():
    assert len(LEARNED) >= 6 and {"biflow", "moflow", "vrnn", "ac-vrnn", "sgnet", "tutr"} <= set(LEARNED)
    assert all(isinstance(eb.make_predictor(name), TorchPredictor) for name in LEARNED)


@no_cuda
@pytest.mark.parametrize("name", LEARNED)
def test_cpu_and_auto_train_and_predict_exactly_as_the_default(name):
    default = fitted(name)
    auto = fitted(name, device="auto")
    assert default.device == auto.device == torch.device("cpu")
    assert all(p.device.type == "cpu" for p in auto.require_model().parameters())
    assert [r["loss"] for r in auto.training_log] == [r["loss"] for r in default.training_log]
    for a, b in zip(predictions(default), predictions(auto), strict=True):
        np.testing.assert_array_equal(a, b)
    cpu = eb.make_predictor(name, device="cpu")  # the default's weights, loaded on device="cpu"
    if hasattr(cpu, "fold"):
        cpu.fold = default.fold
    cpu.load_state(default.state())
    for a, b in zip(predictions(default), predictions(cpu), strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("name", ["biflow", "vrnn", "vrnn+cofe"])
def test_the_device_is_in_no_key_and_not_saved(name, tmp_path):
    config = training.TrainConfig.from_budget(eb.make_predictor(name).budget_settings("test"))
    payloads = [training.key_payload(eb.make_predictor(name, **kw), "test", config, "synthetic", 0)
                for kw in ({}, {"device": "cpu"}, {"device": "auto"})]
    assert payloads[0] == payloads[1] == payloads[2]
    model = fitted(name, device="cpu")
    assert model.get_config()["device"] == "cpu"  # recorded with the run ...
    model.save(tmp_path / "saved")
    saved = json.loads((tmp_path / "saved" / "config.json").read_text())
    assert "device" not in saved["config"]  # ... but a saved model is for any machine
    assert model.get_config()["device"] == "cpu"
    loaded = Predictor.load(tmp_path / "saved")
    assert loaded.device == torch.device("cpu")
    for a, b in zip(predictions(model), predictions(loaded), strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_checkpoint_written_on_cuda_loads_here_with_map_location(tmp_path):
    """Every tensor storage of the run is tagged `cuda:0`, as on a GPU machine: torch.load
    without map_location refuses it here, the cached run still loads (and is not retrained)."""
    scenes = synthetic_scenes()
    folder = tmp_path / "run"
    with mock.patch("torch.serialization.location_tag", lambda storage: "cuda:0"):
        trained = eb.make_predictor("biflow", device="cpu")
        trained.fit(scenes, scenes, seed=0, budget="test", progress=False, checkpoint_dir=folder)
    if not torch.cuda.is_available():
        with pytest.raises(RuntimeError, match="CUDA"):
            torch.load(folder / training.BEST, weights_only=True)
    loaded = eb.make_predictor("biflow", device="auto")
    with mock.patch.object(training, "_train_epoch", side_effect=AssertionError("retrained")):
        loaded.fit(scenes, scenes, seed=0, budget="test", progress=False, checkpoint_dir=folder)
    assert all(p.device == loaded.device for p in loaded.require_model().parameters())
    for a, b in zip(predictions(trained), predictions(loaded), strict=True):
        np.testing.assert_array_equal(a, b)


def test_resume_after_a_cuda_tagged_last_checkpoint(tmp_path):
    """A run stopped after epoch 1 on a "GPU" resumes here to the weights of an uninterrupted run."""
    scenes = synthetic_scenes()
    whole = eb.make_predictor("vrnn")
    whole.fit(scenes, scenes, seed=0, budget="test", progress=False, checkpoint_dir=tmp_path / "whole")
    folder = tmp_path / "cut"

    def stop(epoch, row):
        raise KeyboardInterrupt

    with mock.patch("torch.serialization.location_tag", lambda storage: "cuda:0"), pytest.raises(KeyboardInterrupt):
        eb.make_predictor("vrnn").fit(scenes, scenes, seed=0, budget="test", progress=False,
                                      checkpoint_dir=folder, on_epoch_end=stop)
    resumed = eb.make_predictor("vrnn", device="auto")
    resumed.fit(scenes, scenes, seed=0, budget="test", progress=False, checkpoint_dir=folder)
    assert [r["loss"] for r in resumed.training_log] == [r["loss"] for r in whole.training_log]
    for a, b in zip(predictions(whole), predictions(resumed), strict=True):
        np.testing.assert_array_equal(a, b)


def test_bad_devices_are_refused():
    with pytest.raises(ValueError, match="device must be one of"):
        eb.make_predictor("vrnn", device="tpu")
    assert resolve_device("auto") == torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if not torch.cuda.is_available():
        with pytest.raises(DeviceError, match="CUDA is not available"):
            eb.make_predictor("biflow", device="cuda")


def test_the_job_key_ignores_the_device(folder_benchmark):
    jobs = [resolve(Job("vrnn", folder_benchmark, budget="test", predictor_config=config))
            for config in ({}, {"device": "cpu"}, {"device": "auto"})]
    assert len({job.key for job in jobs}) == 1
    assert all("device" not in job.identity["config"] for job in jobs)


def test_the_record_names_the_device_and_device_runs_reuse_records(folder_benchmark, cli_records):
    records = cli_records("--device", "auto")
    assert set(records) == {"vrnn", "cv"}
    assert records["vrnn"]["provenance"]["device"] == str(resolve_device("auto"))
    assert records["vrnn"]["predictor_config"]["device"] == "auto"
    assert records["cv"]["provenance"]["device"] == "cpu" and "device" not in records["cv"]["predictor_config"]
    keys = {r["job_key"] for r in records.values()}
    plan = plan_jobs(benchmarks=[folder_benchmark], predictors=["vrnn", "cv"], budget="test", k_list=(1, 20))
    assert {job.key for job in plan} == keys  # the same jobs without --device: the records are reused


@no_cuda
@pytest.mark.parametrize("command", [["evaluate", "-p", "biflow", "cv"], ["train", "biflow", "EgoSim-Crowd-v0"]])
def test_device_cuda_without_cuda_is_one_error_line(command, capsys):
    assert main([*command, "--device", "cuda"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "CUDA is not available" in err[0]


def _paper_script():
    from tests import experiment_scripts

    return experiment_scripts.load("paper_budget_gpu")


@no_cuda
def test_the_paper_script_plans_without_cuda_and_runs_only_with_it(data_root, capsys):
    # EgoSim-ETH-Hotel-v1 is simulated from the real ETH-UCY files: `data_root` skips without them
    script = _paper_script()
    assert script.main(["--dry-run"]) == 0  # a dry run names the job on any machine
    out = capsys.readouterr().out
    assert "budget paper," in out and "cuda" in out and script.BENCHMARK in out and "job " in out
    assert script.main(["--quiet"]) == 2  # the real run needs CUDA: one error line
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ")


def test_the_paper_script_smoke_run_files_a_record_and_never_replaces_it_unasked(folder_benchmark, tmp_path,
                                                                                capsys):
    script = _paper_script()
    argv = ["--device", "cpu", "--epochs", "1", "-b", folder_benchmark, "--results-dir", str(tmp_path / "r"),
            "--quiet"]
    assert script.main(argv) == 0
    records = list((tmp_path / "r").rglob("*.json"))
    assert len(records) == 1
    record = json.loads(records[0].read_text())
    assert record["budget"] == script.SMOKE_BUDGET and record["predictor"] == "biflow"
    written = records[0].read_bytes()
    capsys.readouterr()
    assert script.main(argv) == 0  # the record exists: skipped, said, untouched
    assert "skipped: the record exists" in capsys.readouterr().out
    assert records[0].read_bytes() == written
    assert script.main([*argv, "--force"]) == 0  # asked for: evaluated again and replaced
    assert "record written to" in capsys.readouterr().out
