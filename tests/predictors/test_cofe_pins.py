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


@pytest.mark.parametrize("detach", [True, False])
def test_joint_loss_by_hand_and_detach_correction(detach):
    """Kills: `detach_correction` ignored, the wrong loss weight, and the correction
    supervised with the history; calls `CoFEJoint.loss` itself."""
    torch.manual_seed(0)
    batch = tiny_batch()
    cofe = CoFENet(8, 4, 1)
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
