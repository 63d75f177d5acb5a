"""CoFE pins against hand-computed values: the supervision target (clean past), the history
the base model sees at prediction and in `pre` training, and `detach_correction` through
`CoFEJoint.loss` itself. Each test names the bug (mutant) it catches."""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import numpy as np
import pytest
import torch
from egotraj_bench.predictors.cofe import CoFE, CoFEJoint, CoFENet, correct_history

import egotraj_bench as eb
from egotraj_bench.checker import synthetic_scenes


@dataclasses.dataclass
class Batch:
    """The fields CoFE reads from a training batch."""

    history: torch.Tensor
    valid: torch.Tensor
    past: torch.Tensor

    def with_history(self, history):
        return dataclasses.replace(self, history=history)


def tiny_batch() -> Batch:
    gen = torch.Generator().manual_seed(0)
    past = torch.cumsum(torch.rand(3, 8, 2, generator=gen), dim=1)
    history = past + 0.5 * torch.randn(3, 8, 2, generator=gen)
    valid = torch.ones(3, 8)
    valid[:, :4] = 0
    return Batch(history, valid, past)


def hand_supervision(u_hat: np.ndarray, positions: np.ndarray) -> float:
    """sum over t of the RMSE (over rows and x/y) of u_hat against the displacements."""
    steps = np.zeros_like(positions)
    steps[:, 1:] = positions[:, 1:] - positions[:, :-1]
    return float(sum(np.sqrt(np.mean((u_hat[:, t] - steps[:, t]) ** 2)) for t in range(positions.shape[1])))


def test_supervision_is_against_the_clean_past_by_hand():
    """Kills: the loss computed against the noisy history (or any other target)."""
    batch = tiny_batch()
    net = CoFENet(8, 4, 1)
    loss, parts = net.loss(batch)
    loss = loss.detach()
    u_hat = net(batch.history).detach().numpy()
    assert float(loss) == pytest.approx(hand_supervision(u_hat, batch.past.numpy()), rel=1e-5)
    assert float(loss) != pytest.approx(hand_supervision(u_hat, batch.history.numpy()), rel=1e-2)
    assert parts["cofe"] == pytest.approx(float(loss))


class SquareBase(torch.nn.Module):
    """A base model whose loss is the mean squared merged history, so its gradient reaches
    CoFE only through the merged (corrected) history."""

    def __init__(self):
        super().__init__()
        self.scale = torch.nn.Parameter(torch.tensor(1.0))

    def loss(self, batch):
        value = self.scale * (batch.history ** 2).mean()
        return value, {"base": float(value.detach())}


@pytest.mark.parametrize("anchor", ["first", "first_valid"])
@pytest.mark.parametrize("detach", [True, False])
def test_joint_loss_by_hand_and_detach_correction(detach, anchor):
    """Kills: `detach_correction` ignored, the wrong loss weight, the correction supervised
    with the history, and (first_valid) a reconstruction that ignores the valid mask; calls
    `CoFEJoint.loss` itself."""
    torch.manual_seed(0)
    batch = tiny_batch()
    cofe = CoFENet(8, 4, 1, anchor=anchor)
    joint = CoFEJoint(cofe, SquareBase(), weight=0.25, detach=detach)
    loss, parts = joint.loss(batch)
    with torch.no_grad():
        u_hat = cofe(batch.history)
        merged = CoFENet.merge(batch.history, batch.valid, cofe.reconstruct(batch.history, u_hat, batch.valid))
    cofe_loss = hand_supervision(u_hat.numpy(), batch.past.numpy())
    assert float(loss) == pytest.approx(float((merged ** 2).mean()) + 0.25 * cofe_loss, rel=1e-5)
    assert parts["cofe"] == pytest.approx(cofe_loss, rel=1e-5)
    loss.backward()
    got = [p.grad.clone() for p in cofe.parameters()]
    # the gradient CoFE gets from its own supervision alone
    cofe.zero_grad()
    (0.25 * CoFENet.supervision(cofe(batch.history), batch.past)).backward()
    alone = [p.grad.clone() for p in cofe.parameters()]
    same = all(torch.allclose(a, b, atol=1e-7) for a, b in zip(got, alone, strict=True))
    assert same == detach


class Recorder(eb.Predictor):
    """A learned base that remembers the histories it is fitted on and predicts with."""

    learned = True
    budgets: ClassVar[dict] = {"test": {}}
    seen: ClassVar[dict] = {}

    def fit(self, train, val=None, *, seed=0, budget="cpu", **options):
        Recorder.seen["train"] = train.history.copy()
        return self

    def predict(self, obs, k):
        Recorder.seen["predict"] = obs.history.copy()
        return eb.Prediction(np.repeat(np.repeat(obs.history[:, -1][:, None, None], 12, 2), k, 1))


def fitted_cofe(mode: str, scenes):
    model = CoFE(base="tests.predictors.test_cofe_pins:Recorder", mode=mode, hidden=8, mid=4, layers=1)
    model.fit(scenes, scenes, seed=0, budget="test", progress=False, use_cache=False)
    return model


@pytest.mark.parametrize("mode", ["pre", "pre_raw"])
def test_pre_trains_the_base_on_corrected_scenes_and_pre_raw_on_raw(mode):
    """Kills: `pre` training the base on uncorrected scenes (or `pre_raw` on corrected)."""
    scenes = synthetic_scenes(6, seed=11)
    model = fitted_cofe(mode, scenes)
    corrected = correct_history(model.cofe_net, scenes.history, scenes.valid)
    assert not np.allclose(corrected, scenes.history)
    expected = corrected if mode == "pre" else scenes.history
    np.testing.assert_allclose(Recorder.seen["train"], expected, atol=1e-6)


def test_the_base_predicts_from_the_corrected_history():
    """Kills: the raw history fed to the base at prediction time."""
    scenes = synthetic_scenes(6, seed=12)
    model = fitted_cofe("pre_raw", scenes)
    obs = scenes.observation()
    pred = model.predict(obs, 2)
    corrected = correct_history(model.cofe_net, obs.history, obs.valid)
    np.testing.assert_allclose(Recorder.seen["predict"], corrected, atol=1e-6)
    np.testing.assert_allclose(pred.history, corrected, atol=1e-6)
    raw = model.base.predict(obs, 2)  # the same base without the correction predicts otherwise
    assert not np.allclose(raw.trajectories, pred.trajectories)


# ------------------------------------------------------------------ config, state, registry
def test_cofe_widths_come_from_the_defaults_then_the_module_budget_then_the_user():
    model = CoFE(base="vrnn")
    defaults = {k: CoFE.default_config[k] for k in ("hidden", "mid", "layers", "anchor")}
    assert model.cofe_config() == defaults
    assert model.cofe_config("cpu") == defaults  # a budget without a "model" entry
    assert model.cofe_config("no-such-budget") == defaults
    assert model.cofe_config("test") == {**defaults, "hidden": 16, "mid": 8}
    assert CoFE(base="vrnn", hidden=24).cofe_config("test") == {**defaults, "hidden": 24, "mid": 8}


def test_the_model_config_records_base_cofe_and_the_joint_settings():
    model = CoFE(base="vrnn", loss_weight=0.5, detach_correction=False)
    config = model.model_config("test")
    assert config == {"base": model.base.model_config("test"), "cofe": model.cofe_config("test"), "mode": "e2e",
                      "loss_weight": 0.5, "detach_correction": False}
    assert config["base"] != model.base.model_config(None)  # the test budget shrinks the base
    assert CoFE(base="vrnn", detach_correction=True).model_config("test")["detach_correction"] is True


def test_e2e_setup_gives_the_base_its_budget_and_trains_one_joint_module():
    scenes = synthetic_scenes(4, seed=11)
    model = CoFE(base="vrnn", loss_weight=0.5, detach_correction=False)
    model.setup(scenes, "test")
    assert model.base.budget == "test" and model.extra == {}
    assert model.resolved == model.model_config("test")
    assert isinstance(model.model, CoFEJoint) and model.model.base is model.base.model
    assert model.model.weight == 0.5 and model.model.detach is False
    assert [p.shape for p in model.cofe_net.parameters()] == [p.shape for p in CoFENet(16, 8, 2).parameters()]

    def order(predictor, seed, bucket):
        return [b.history.numpy().tobytes() for b in predictor.train_batches(2, np.random.default_rng(seed), bucket)]

    assert order(model, 0, 0) == order(model.base, 0, 0)  # the base's batches, with the rng given
    assert order(model, 0, 0) != order(model, 1, 0)
    assert order(model, 0, 3) == order(model.base, 0, 3)


def test_untrained_cofe_says_what_to_do():
    model = CoFE(base="vrnn")
    obs = synthetic_scenes(2, seed=1).observation()
    for call in (lambda: model.correct(obs), model.state):
        with pytest.raises(RuntimeError, match=r"^CoFE is not trained: call fit\(\) or load\(\) first$"):
            call()


def test_state_round_trip_keeps_the_budget_and_the_scores(tmp_path):
    scenes = synthetic_scenes(4, seed=12)
    model = CoFE(base="tutr", mode="pre")
    model.fit(scenes, None, seed=0, budget="test", progress=False)
    assert model.state()["budget"] == "test"
    again = CoFE(base="tutr", mode="pre")
    again.load_state(model.state())
    assert again.budget == "test"
    obs = scenes.observation()
    model.seed(0)
    again.seed(0)
    ours, base = model.predict(obs, 3), model.base.predict(dataclasses.replace(obs, history=model.correct(obs)), 3)
    assert ours.scores is not None and np.array_equal(ours.scores, base.scores)  # TUTR ranks its modes
    assert ours.history.dtype == np.float64
    np.testing.assert_array_equal(again.predict(obs, 3).trajectories, ours.trajectories)


def test_bf16_reaches_the_correction():
    scenes = synthetic_scenes(4, seed=13)
    model = CoFE(base="vrnn")
    model.fit(scenes, None, seed=0, budget="test", progress=False)
    obs = scenes.observation()
    fp32 = model.correct(obs)
    model.set_precision("bf16")
    bf16 = model.correct(obs)
    assert not np.array_equal(fp32, bf16) and np.abs(fp32 - bf16).max() < 0.5
    from egotraj_bench.predictors.cofe import corrected_scenes

    assert not np.array_equal(corrected_scenes(model.cofe_net, scenes, None, "bf16").history,
                              corrected_scenes(model.cofe_net, scenes, None, "fp32").history)


def test_corrected_scenes_copy_and_tag_their_benchmark():
    from egotraj_bench.predictors.cofe import corrected_scenes

    scenes = synthetic_scenes(3, seed=14)
    scenes = dataclasses.replace(scenes, provenance={**scenes.provenance, "benchmark": "Toy-v0", "other": 1})
    before = scenes.history.copy()
    net = CoFENet(8, 4, 1)
    tagged = corrected_scenes(net, scenes, "cofe-ab12", "fp32")
    assert tagged.provenance == {**scenes.provenance, "benchmark": "Toy-v0+cofe-ab12"}
    assert scenes.provenance["benchmark"] == "Toy-v0" and np.array_equal(scenes.history, before)
    np.testing.assert_allclose(tagged.history, correct_history(net, before, scenes.valid), atol=0)
    assert corrected_scenes(net, scenes, None).provenance["benchmark"] == "Toy-v0"  # no tag: unchanged
    untitled = dataclasses.replace(scenes, provenance={"other": 1})
    assert corrected_scenes(net, untitled, "cofe-ab12").provenance == {"other": 1}


def test_variants_and_their_registration_by_hand():
    from egotraj_bench.predictors.cofe import cofe_variants, register_cofe_variants

    from egotraj_bench.registry import Registry

    registry = Registry("predictor", versioned=False)
    registry.register("vrnn+cofe", "egotraj_bench.predictors.cofe:CoFE", kwargs={"base": "vrnn"})  # first: skipped
    registry.register("vrnn", "egotraj_bench.predictors.vrnn:VRNN")
    registry.register("moflow", "egotraj_bench.predictors.moflow:MoFlow")  # no history hook attribute: pre
    registry.register("cv", "egotraj_bench.predictors.classical:ConstantVelocity")
    target = "egotraj_bench.predictors.cofe:CoFE"
    assert cofe_variants(registry) == [("vrnn+cofe", target, {"base": "vrnn", "mode": "e2e"}),
                                       ("moflow+cofe", target, {"base": "moflow", "mode": "pre"})]
    assert cofe_variants(registry, names=["moflow"]) == [("moflow+cofe", target, {"base": "moflow", "mode": "pre"})]
    assert ("vrnn+cofe", target, {"base": "vrnn", "mode": "e2e"}) in cofe_variants()  # the global registry
    assert register_cofe_variants(registry, names=["cv", "moflow"]) == ["moflow+cofe"]
    spec = registry.spec("moflow+cofe")
    assert (spec.target, spec.kwargs) == (target, {"base": "moflow", "mode": "pre"})
    assert spec.metadata.get("summary") == "moflow behind T2FPV's CoFE history correction (pre)"
    assert registry.spec("vrnn+cofe").kwargs == {"base": "vrnn"}  # an existing entry is kept ...
    assert register_cofe_variants(registry, replace=True) == ["vrnn+cofe", "moflow+cofe"]
    assert registry.spec("vrnn+cofe").kwargs == {"base": "vrnn", "mode": "e2e"}  # ... unless replace=True


def test_fit_hands_cofe_and_the_base_their_settings(monkeypatch, tmp_path):
    """pre mode: CoFE alone trains first (its budget of that name, else `paper`) with the
    caller's seed, progress, cache and a `cofe/` checkpoint folder; the base then trains on
    corrected train and val scenes tagged with the CoFE cache key, in `base/`, with the
    caller's options. e2e: the shared trainer gets all of them unchanged."""
    import hashlib
    import json

    from egotraj_bench.predictors.cofe import CoFEModule
    from egotraj_bench.predictors.torch_base import TorchPredictor

    from egotraj_bench.jobs import code_fingerprint
    from egotraj_bench.registry import make_predictor

    calls: dict = {}
    real_module_fit, tutr_class = CoFEModule.fit, type(make_predictor("tutr"))
    real_base_fit = tutr_class.fit

    def module_fit(self, train, val=None, **kw):
        calls["module"] = (self, train, val, kw)
        return real_module_fit(self, train, val, **{**kw, "budget": "test", "checkpoint_dir": None})

    def base_fit(self, train, val=None, **kw):
        calls["base"] = (train, val, kw)
        return real_base_fit(self, train, val, **{**kw, "budget": "test", "checkpoint_dir": None})

    monkeypatch.setattr(CoFEModule, "fit", module_fit)
    monkeypatch.setattr(tutr_class, "fit", base_fit)
    train, val = synthetic_scenes(4, seed=21), synthetic_scenes(3, seed=22)
    train = dataclasses.replace(train, provenance={**train.provenance, "benchmark": "Toy-v0"})
    val = dataclasses.replace(val, provenance={**val.provenance, "benchmark": "Toy-v0"})
    model = CoFE(base="tutr", mode="pre")
    model.fit(train, val, seed=3, budget="cpu", checkpoint_dir=tmp_path, progress=False, use_cache=False,
              max_steps_per_epoch=1)
    module, got_train, got_val, kw = calls["module"]
    assert got_train is train and got_val is val and model.budget == "cpu"
    assert kw == {"seed": 3, "budget": "cpu", "progress": False, "use_cache": False, "checkpoint_dir": tmp_path / "cofe"}
    # the tag has CoFE's code: edited CoFE code corrects otherwise, so its base trains anew
    tag = "cofe-" + hashlib.sha256(json.dumps({"cofe": module.resolved, "budget": "cpu", "seed": 3,
                                               "code": code_fingerprint(module)},
                                              sort_keys=True).encode()).hexdigest()[:8]
    base_train, base_val, kw = calls["base"]
    assert base_train.provenance["benchmark"] == base_val.provenance["benchmark"] == f"Toy-v0+{tag}"
    assert not np.array_equal(base_train.history, train.history) and not np.array_equal(base_val.history, val.history)
    assert kw == {"seed": 3, "budget": "cpu", "progress": False, "use_cache": False,
                  "checkpoint_dir": tmp_path / "base", "max_steps_per_epoch": 1}
    # a budget CoFE alone does not have: it trains with its paper one
    monkeypatch.setattr(CoFEModule, "budgets", {k: v for k, v in CoFEModule.budgets.items() if k != "cpu"})
    CoFE(base="tutr", mode="pre").fit(train, None, seed=3, budget="cpu", progress=False, use_cache=False)
    assert calls["module"][3]["budget"] == "paper" and calls["module"][3]["checkpoint_dir"] is None
    assert calls["base"][1] is None  # no val: none corrected
    # e2e: the shared trainer gets the caller's settings unchanged (defaults: progress and cache on)
    seen = {}
    monkeypatch.setattr(TorchPredictor, "fit", lambda self, train, val=None, **kw: seen.update(
        train=train, val=val, **kw) or self)
    CoFE(base="vrnn").fit(train, val, seed=5, budget="test", checkpoint_dir=tmp_path, max_steps_per_epoch=2)
    assert seen == {"train": train, "val": val, "seed": 5, "budget": "test", "checkpoint_dir": tmp_path,
                    "progress": True, "use_cache": True, "max_steps_per_epoch": 2}
