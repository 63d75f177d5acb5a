"""CoFE: the valid-only merge, clean-history supervision, e2e / pre modes, registration."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from egotraj_bench import metrics as M
from egotraj_bench.checker import check_predictor, round_trip_predictions, synthetic_scenes
from egotraj_bench.metrics import MetricAccumulator
from egotraj_bench.predictor import check_prediction
from egotraj_bench.registry import Registry, make_predictor, predictor_registry

# Variants beyond the registered `<name>+cofe` entries (which the shared predictor tests
# cover): CoFE pretrained and frozen in front of a model that could train end to end.
VARIANTS = {
    "tutr+cofe-pre": {"base": "tutr", "mode": "pre"},
    "sgnet+cofe-pre-raw": {"base": "sgnet", "mode": "pre_raw"},
}


@pytest.fixture(scope="module", autouse=True)
def registered():
    for name, kwargs in VARIANTS.items():
        predictor_registry.register(name, "egotraj_bench.predictors.cofe:CoFE", kwargs=kwargs, replace=True)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
    for name in VARIANTS:
        predictor_registry.unregister(name)


@pytest.mark.parametrize("name", list(VARIANTS))
def test_variant_passes_the_checker(name):
    assert check_predictor(name) == []


def test_parameter_count_matches_the_spec():
    from egotraj_bench.predictors.cofe import CoFENet

    count = sum(p.numel() for p in CoFENet().parameters())
    assert abs(count - 278_000) / 278_000 < 0.01, count


def test_merge_replaces_only_invalid_steps():
    scenes = synthetic_scenes(6, seed=1)
    model = make_predictor("vrnn+cofe")
    model.fit(scenes, None, seed=0, budget="test", progress=False)
    obs = scenes.observation()
    pred = model.predict(obs, 2)
    valid = obs.valid
    np.testing.assert_allclose(pred.history[valid], obs.history[valid], atol=1e-6)
    assert not np.allclose(pred.history[~valid], obs.history[~valid])
    np.testing.assert_allclose(pred.history[obs.is_ego], obs.history[obs.is_ego], atol=1e-6)


def test_history_error_after_correction_is_reported():
    scenes = synthetic_scenes(6, seed=2)
    model = make_predictor("sgnet+cofe")
    model.fit(scenes, None, seed=0, budget="test", progress=False)
    obs = scenes.observation()
    pred = check_prediction(model.predict(obs, 3), obs, 3, "sgnet+cofe")
    acc = MetricAccumulator((1, 3))
    acc.update(pred.trajectories, pred.scores, scenes.future, scenes.seq_start_end, is_ego=scenes.is_ego,
               history=scenes.history, past=scenes.past, valid=scenes.valid, predicted_history=pred.history)
    out = acc.compute()
    assert out["pred_history_error"] == pytest.approx(M.history_error(pred.history, scenes.past).mean(), rel=1e-6)
    assert out["history_error"] == pytest.approx(M.history_error(scenes.history, scenes.past).mean(), rel=1e-6)
    assert out["pred_history_error"] != pytest.approx(out["history_error"], rel=1e-3)  # the correction changed it


# detach_correction: tests/predictors/test_cofe_pins.py calls CoFEJoint.loss itself.


def test_supervision_learns_the_clean_past():
    from egotraj_bench.predictors.cofe import CoFEModule

    scenes = synthetic_scenes(12, seed=4)
    module = CoFEModule(hidden=16, mid=8)
    module.fit(scenes, scenes, seed=0, budget="test", epochs=25, max_steps_per_epoch=3, lr=1e-2,
               progress=False)
    log = module.training_log
    assert log[-1]["cofe"] < 0.7 * log[0]["cofe"]
    assert log[-1]["val_history_error"] < 0.8 * log[0]["val_history_error"]  # the selected metric improves
    # (the supervision target itself is pinned by hand in test_cofe_pins.py)


def test_save_load_keeps_correction_and_predictions(tmp_path):
    scenes = synthetic_scenes(5, seed=5)
    model = make_predictor("tutr+cofe-pre")
    model.fit(scenes, scenes, seed=0, budget="test", progress=False)
    a, b = round_trip_predictions(model, scenes.observation(), 4, tmp_path / "m")
    np.testing.assert_allclose(a.history, b.history, atol=1e-6)
    np.testing.assert_allclose(a.trajectories, b.trajectories, atol=1e-6)


def test_config_forwards_unknown_keys_to_the_base():
    model = make_predictor("vrnn+cofe", hidden=32, latent=8)
    assert model.config["base_config"] == {"latent": 8}
    assert model.config["hidden"] == 32  # CoFE's own width
    assert model.base.config["latent"] == 8


def test_e2e_needs_a_history_hook():
    from egotraj_bench.predictors.cofe import CoFE

    with pytest.raises(ValueError, match="mode='pre'"):
        CoFE(base="tests.predictors.test_cofe:NoHook", mode="e2e")


def test_cofe_variants_cover_learned_predictors_only():
    from egotraj_bench.predictors.cofe import cofe_variants, register_cofe_variants

    registry = Registry("predictor", versioned=False)
    registry.register("cv", "egotraj_bench.predictors.classical:ConstantVelocity")
    registry.register("vrnn", "egotraj_bench.predictors.vrnn:VRNN")
    registry.register("nohook", "tests.predictors.test_cofe:NoHook")
    variants = {name: kwargs for name, _, kwargs in cofe_variants(registry)}
    assert variants == {"vrnn+cofe": {"base": "vrnn", "mode": "e2e"},
                        "nohook+cofe": {"base": "nohook", "mode": "pre"}}
    assert sorted(register_cofe_variants(registry)) == ["nohook+cofe", "vrnn+cofe"]
    assert register_cofe_variants(registry) == []  # already there
    assert "vrnn+cofe" in registry


def _no_hook_class():
    from egotraj_bench.predictors.sgnet import SGNet

    class NoHook(SGNet):
        """A learned predictor whose batches CoFE may not rewrite."""

        accepts_corrected_history = False

    return NoHook


NoHook = _no_hook_class()


def test_anchors():
    from egotraj_bench.predictors.cofe import CoFENet

    history = torch.zeros(2, 8, 2)
    history[:, :, 0] = torch.arange(8.0) + 10.0
    valid = torch.ones(2, 8)
    valid[0, :3] = 0  # row 0: first valid step is 3
    u_hat = torch.ones(2, 8, 2)
    t2fpv = CoFENet(8, 4, 1, anchor="first").reconstruct(history, u_hat, valid)
    np.testing.assert_allclose(t2fpv[0, :, 0].numpy(), 10.0 + np.arange(1, 9))
    fixed = CoFENet(8, 4, 1, anchor="first_valid").reconstruct(history, u_hat, valid)
    np.testing.assert_allclose(fixed[0, 3].numpy(), history[0, 3].numpy())  # passes through X_f
    np.testing.assert_allclose(fixed[0, :, 0].numpy(), 13.0 + np.arange(8) - 3)
    np.testing.assert_allclose(fixed[1, :, 0].numpy(), 10.0 + np.arange(8))  # f = 0
    with pytest.raises(ValueError):
        CoFENet(anchor="last")
