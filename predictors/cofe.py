"""CoFE (T2FPV's Correction of FPV Errors, docs/predictors.md#cofe) as a wrapper around any predictor.

`CoFENet` is CoFE-rel: a GRU encoder over the per-step displacements of the imputed noisy
history and a free-running GRU decoder that regenerates 8 displacements; they are
integrated from the first noisy point and replace only the invalid steps (the valid-only
merge; valid steps, and so the ego, stay untouched). It is supervised by the clean past
(`SceneSet.past`, training only): L = sum_t RMSE_t of the displacements.

`CoFE(base=..., mode=...)` wraps a predictor:

* `e2e` (T2FPV `*_corr_e2e`): CoFE and the predictor train together with one optimiser
  and the predictor's budget; the predictor sees the current CoFE's corrected history on
  every batch; loss = L_pred + loss_weight * L_CoFE. `detach_correction=True` (T2FPV's
  released code) stops the prediction loss at the correction; False lets it flow into
  CoFE (ablation). Needs a base whose training batches carry the history
  (`accepts_corrected_history`, e.g. every `SequencePredictor`).
* `pre` (`*_corr_pre_e2e`): train CoFE alone first (T2FPV's `module` trainer, 30 epochs at
  1e-4 in the paper budget), freeze it, then train the predictor on corrected histories.
  Works with any predictor (it only sees a corrected `SceneSet`).
* `pre_raw` (`*_corr_pre`): the frozen CoFE in front of a predictor trained on raw data.

Predictions carry the corrected history in `Prediction.history`, so evaluation reports
`pred_history_error` (after correction) next to `history_error` (before).
Not provided: the `full` / `res` input variants (yaw and ego-camera ResNet features are not
part of an `Observation`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
from egotraj_bench.predictors.recurrent_common import (
    RowBatch,
    SequencePredictor,
    displacements,
    mlp,
)
from egotraj_bench.predictors.torch_base import TorchPredictor, autocast
from egotraj_bench.predictors.training import converged
from torch import nn

from egotraj_bench import metrics
from egotraj_bench.data.scenes import COL_X, COL_Y, Observation, SceneSet
from egotraj_bench.predictor import Prediction, Predictor

MODES = ("e2e", "pre", "pre_raw")
ANCHORS = ("first", "first_valid")
ARCH_KEYS = ("hidden", "mid", "layers", "anchor")
COFE_KEYS = (*ARCH_KEYS, "loss_weight", "detach_correction")
CORRECT_ROWS = 4096  # rows per CoFE forward pass when correcting a whole split


class CoFENet(nn.Module):
    """CoFE-rel: displacement encoder-decoder (hidden 96, 2-layer GRUs, shared feature MLP)."""

    def __init__(self, hidden: int = 96, mid: int = 64, layers: int = 2, anchor: str = "first"):
        super().__init__()
        if anchor not in ANCHORS:
            raise ValueError(f"anchor must be one of {ANCHORS}, got {anchor!r}")
        self.anchor = anchor
        self.phi = mlp([2, hidden, hidden])
        self.enc_mlp = mlp([2 * hidden, hidden, mid, hidden])
        self.enc_rnn = nn.GRU(hidden, hidden, layers)
        self.dec_mlp = mlp([hidden, mid, hidden, 2])
        self.dec_rnn = nn.GRU(hidden, hidden, layers)

    def forward(self, history: torch.Tensor) -> torch.Tensor:
        """Regenerated displacements u_hat [N, 8, 2] of a noisy history [N, 8, 2]."""
        u = displacements(history)
        state = history.new_zeros(self.enc_rnn.num_layers, history.shape[0], self.enc_rnn.hidden_size)
        for t in range(history.shape[1]):
            e = self.enc_mlp(torch.cat([self.phi(u[:, t]), state[-1]], dim=-1))
            _, state = self.enc_rnn(e[None], state)
        out = []
        for _ in range(history.shape[1]):
            step = self.dec_mlp(state[-1])
            out.append(step)
            _, state = self.dec_rnn(self.phi(step)[None], state)
        return torch.stack(out, dim=1)

    def reconstruct(self, history: torch.Tensor, u_hat: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """Integrate u_hat from an anchor point.

        `first` (T2FPV): X_hat_t = X_0 + sum_{tau <= t} u_hat_tau, anchored at the first noisy
        point even when it is an extrapolated (invalid) one. `first_valid`: anchored at the
        first valid step f, X_hat_t = X_f + sum_{tau <= t} u_hat_tau - sum_{tau <= f} u_hat_tau
        (rows without a valid step use step 0).
        """
        total = torch.cumsum(u_hat, dim=1)
        if self.anchor == "first":
            return history[:, :1] + total
        first = torch.argmax((valid > 0.5).to(torch.int64), dim=1)  # 0 when no step is valid
        rows = torch.arange(history.shape[0], device=history.device)
        return (history[rows, first] - total[rows, first])[:, None] + total

    @staticmethod
    def merge(history: torch.Tensor, valid: torch.Tensor, reconstruction: torch.Tensor) -> torch.Tensor:
        """Replace only invalid steps: m X + (1 - m) X_hat."""
        m = valid[..., None].to(history.dtype)
        return m * history + (1.0 - m) * reconstruction

    @staticmethod
    def supervision(u_hat: torch.Tensor, past: torch.Tensor) -> torch.Tensor:
        """sum_t RMSE_t against the clean past displacements (all rows, all steps)."""
        err = (u_hat - displacements(past)) ** 2
        return torch.sqrt(err.mean(dim=(0, 2)) + 1e-12).sum()

    def loss(self, batch: RowBatch) -> tuple[torch.Tensor, dict[str, float]]:
        value = self.supervision(self(batch.history), batch.past)
        return value, {"cofe": float(value.detach())}


def correct_history(net: CoFENet, history: np.ndarray, valid: np.ndarray, precision: str = "fp32") -> np.ndarray:
    """The merged corrected history [N, 8, 2] of numpy inputs (no gradient, in chunks, on the
    net's device; `precision` "bf16" runs the net under bfloat16 autocast, the output is float32)."""
    net.eval()
    device = next(net.parameters()).device
    out = np.zeros(history.shape, np.float32)
    with torch.no_grad(), autocast(device, precision):
        for start in range(0, len(history), CORRECT_ROWS):
            h = torch.as_tensor(np.asarray(history[start:start + CORRECT_ROWS], np.float32), device=device)
            v = torch.as_tensor(np.asarray(valid[start:start + CORRECT_ROWS], np.float32), device=device)
            merged = CoFENet.merge(h, v, net.reconstruct(h, net(h), v))
            out[start:start + CORRECT_ROWS] = merged.float().cpu().numpy()
    return out


def corrected_scenes(net: CoFENet, scenes: SceneSet, tag: str | None, precision: str = "fp32") -> SceneSet:
    """A copy of `scenes` whose noisy history holds CoFE's corrected one (benchmark id tagged)."""
    all_obs = np.array(scenes.all_obs, copy=True)
    all_obs[:, :, COL_X:COL_Y + 1] = correct_history(net, scenes.history, scenes.valid, precision)
    provenance = dict(scenes.provenance)
    if provenance.get("benchmark") is not None and tag is not None:
        provenance["benchmark"] = f"{provenance['benchmark']}+{tag}"  # own checkpoint-cache key
    return dataclasses.replace(scenes, all_obs=all_obs, provenance=provenance)


# ------------------------------------------------------------------ CoFE trained alone
class CoFEModule(SequencePredictor):
    """CoFE alone (T2FPV's `module` trainer), selected on val history error; not a predictor."""

    name: ClassVar[str] = "cofe-module"
    default_config: ClassVar[dict[str, Any]] = {"hidden": 96, "mid": 64, "layers": 2, "anchor": "first",
                                                "rotate_augment": False}
    budgets: ClassVar[dict[str, dict[str, Any]]] = {
        "paper": {"epochs": 30, "batch_size": 32, "lr": 1e-4, "min_lr": 1e-4, "weight_decay": 0.01,
                  "warmup_frac": 0.0, "warmup_start_factor": 1.0, "clip_norm": 10.0, "ema_decay": None,
                  "select_metric": "history_error"},
        "cpu": {"epochs": 6, "batch_size": 16, "lr": 1e-3, "min_lr": 1e-5, "weight_decay": 0.01,
                "warmup_frac": 0.03, "clip_norm": 10.0, "ema_decay": None, "max_steps_per_epoch": 150,
                "val_max_scenes": 300, "select_metric": "history_error"},
        "test": {"epochs": 2, "batch_size": 4, "lr": 1e-3, "min_lr": 1e-5, "max_steps_per_epoch": 2,
                 "val_max_scenes": 4, "ema_decay": None, "select_metric": "history_error",
                 "model": {"hidden": 16, "mid": 8}},
    }
    budgets["cpu-converged"] = converged(budgets["cpu"])  # docs/predictors.md#budgets

    def make_model(self, train: SceneSet | None, config: dict[str, Any]) -> nn.Module:
        return CoFENet(int(config["hidden"]), int(config["mid"]), int(config["layers"]), str(config["anchor"]))

    def validate(self, val: SceneSet, seed: int = 0, batch_size: int = 64) -> dict[str, float]:
        corrected = correct_history(self.require_model(), val.history, val.valid, self.precision)
        return {"history_error": float(metrics.history_error(corrected, val.past).mean()),
                "history_error_before": float(metrics.history_error(val.history, val.past).mean())}

    def predict(self, obs: Observation, k: int) -> Prediction:
        raise NotImplementedError("CoFEModule corrects histories; wrap a predictor with CoFE(base=...)")


# ------------------------------------------------------------------------ the wrapper
class CoFEJoint(nn.Module):
    """CoFE + a base model trained together (e2e): the base loss sees the merged history."""

    def __init__(self, cofe: CoFENet, base: nn.Module, weight: float, detach: bool):
        super().__init__()
        self.cofe = cofe
        self.base = base
        self.weight = weight
        self.detach = detach

    def loss(self, batch: Any) -> tuple[torch.Tensor, dict[str, float]]:
        u_hat = self.cofe(batch.history)
        reconstruction = self.cofe.reconstruct(batch.history, u_hat, batch.valid)
        if self.detach:
            reconstruction = reconstruction.detach()
        merged = CoFENet.merge(batch.history, batch.valid, reconstruction)
        cofe_loss = CoFENet.supervision(u_hat, batch.past)
        loss, parts = self.base.loss(batch.with_history(merged))
        return loss + self.weight * cofe_loss, {**parts, "cofe": float(cofe_loss.detach())}


def make_base(base: str, config: dict[str, Any]) -> Predictor:
    """The wrapped predictor: a registered name or a `module:Class` target."""
    from egotraj_bench.registry import load_target, make_predictor

    if ":" in base:
        predictor = load_target(base)(**config)
        return predictor
    return make_predictor(base, **config)


class CoFE(TorchPredictor):
    """Any predictor behind T2FPV's CoFE correction (`e2e`, `pre` or `pre_raw`).

    Config: `base` (registered name or `module:Class`), `mode`, `base_config` (the base's
    own keyword arguments; unknown keywords given here are forwarded to it as well), and
    CoFE's `hidden`, `mid`, `layers`, `loss_weight`, `detach_correction`. The budgets are
    the base's; in `pre` modes CoFE alone trains with `CoFEModule`'s budget of that name.
    """

    name: ClassVar[str] = "cofe"
    default_config: ClassVar[dict[str, Any]] = {
        "base": "vrnn", "mode": "e2e", "base_config": {}, "hidden": 96, "mid": 64, "layers": 2,
        "anchor": "first",  # "first_valid" anchors the reconstruction at the first valid step
        "loss_weight": 1.0, "detach_correction": True,
    }

    def __init__(self, base: str = "vrnn", mode: str = "e2e", base_config: dict[str, Any] | None = None,
                 **config: Any):
        if mode not in MODES:
            raise ValueError(f"CoFE mode must be one of {MODES}, got {mode!r}")
        own = {key: config.pop(key) for key in list(config) if key in (*COFE_KEYS, *self.runtime_keys)}
        forwarded = {**(base_config or {}), **config}
        super().__init__(base=base, mode=mode, base_config=forwarded, **own)
        self.base = make_base(base, forwarded)
        if isinstance(self.base, TorchPredictor):  # CoFE and its base run on one device, in one precision
            if "device" in own:
                self.base.to(own["device"])
            if "precision" in own:
                self.base.set_precision(own["precision"])
        if mode == "e2e" and not getattr(self.base, "accepts_corrected_history", False):
            raise ValueError(f"{base!r} cannot train end-to-end with CoFE (its batches do not carry the history); "
                             "use mode='pre'")
        self.budgets = self.base.budgets
        self.batch_invariant = self.base.batch_invariant  # the wrapped model's sampling decides
        self.cofe_net: CoFENet | None = None

    # ------------------------------------------------------------------ config
    def setting(self, key: str) -> Any:
        return self.config.get(key, self.default_config[key])

    def user_cofe_config(self) -> dict[str, Any]:
        """CoFE architecture settings the user set explicitly (they beat any budget's)."""
        return {k: self.config[k] for k in ARCH_KEYS if k in self.config}

    def cofe_config(self, budget: str | None = None) -> dict[str, Any]:
        """CoFE's widths: defaults, then `CoFEModule`'s budget entry (tiny for `test`), then the user's."""
        config = {k: self.default_config[k] for k in ARCH_KEYS}
        if budget is not None:
            config.update(CoFEModule.budgets.get(budget, {}).get("model", {}))
        config.update(self.user_cofe_config())
        return config

    def model_config(self, budget: str | None = None) -> dict[str, Any]:
        base = self.base.model_config(budget) if isinstance(self.base, TorchPredictor) else self.base.get_config()
        return {"base": base, "cofe": self.cofe_config(budget), "mode": self.setting("mode"),
                "loss_weight": float(self.setting("loss_weight")),
                "detach_correction": bool(self.setting("detach_correction"))}

    # ---------------------------------------------------------------- training
    def _joint(self) -> nn.Module:
        base_model = getattr(self.base, "model", None)
        if base_model is None:
            return self.cofe_net
        return CoFEJoint(self.cofe_net, base_model, float(self.setting("loss_weight")),
                         bool(self.setting("detach_correction")))

    def setup(self, train: SceneSet, budget: str) -> None:
        """e2e: a fresh base model and a fresh CoFE, trained as one module."""
        self.resolved = self.model_config(budget)
        self.extra = {}
        self.base.setup(train, budget)
        self.base.budget = budget
        self.cofe_net = CoFENet(**self.cofe_config(budget)).to(self.device)
        self.model = self._joint()

    def num_train_scenes(self) -> int:
        return self.base.num_train_scenes()

    def train_batches(self, batch_size: int, rng: np.random.Generator, bucket: int = 0) -> Iterator[Any]:
        return self.base.train_batches(batch_size, rng, bucket)

    def batch_rows(self, batch: Any) -> int:
        return self.base.batch_rows(batch)

    def fit(self, train: SceneSet, val: SceneSet | None = None, *, seed: int = 0, budget: str = "cpu",
            checkpoint_dir: str | Path | None = None, progress: bool = True, use_cache: bool = True,
            **options: Any) -> CoFE:
        if self.setting("mode") == "e2e":
            super().fit(train, val, seed=seed, budget=budget, checkpoint_dir=checkpoint_dir, progress=progress,
                        use_cache=use_cache, **options)
            return self
        self.budget_settings(budget)  # unknown budget: fail before any work
        self.budget = budget
        folder = Path(checkpoint_dir) if checkpoint_dir is not None else None
        module = CoFEModule(**self.user_cofe_config(), device=self.config.get("device", "cpu"),
                            precision=self.precision)
        module_budget = budget if budget in module.budgets else "paper"
        module.fit(train, val, seed=seed, budget=module_budget, progress=progress, use_cache=use_cache,
                   checkpoint_dir=folder / "cofe" if folder else None)
        self.cofe_net = module.require_model()
        base_train, base_val = train, val
        if self.setting("mode") == "pre":
            from egotraj_bench.jobs import (
                code_fingerprint,  # edited CoFE code: new corrections, new base checkpoint
            )

            tag = "cofe-" + hashlib.sha256(json.dumps(
                {"cofe": module.resolved, "budget": module_budget, "seed": seed, "code": code_fingerprint(module)},
                sort_keys=True).encode()
            ).hexdigest()[:8]
            base_train = corrected_scenes(self.cofe_net, train, tag, self.precision)
            base_val = corrected_scenes(self.cofe_net, val, tag, self.precision) if val is not None else None
        kwargs: dict[str, Any] = {"seed": seed, "budget": budget}
        if isinstance(self.base, TorchPredictor):
            kwargs.update(progress=progress, use_cache=use_cache, checkpoint_dir=folder / "base" if folder else None,
                          **options)
        self.base.fit(base_train, base_val, **kwargs)
        self.resolved = self.model_config(budget)
        self.model = self._joint()
        self.model.eval()
        self.training_log = list(getattr(module, "training_log", [])) + list(getattr(self.base, "training_log", []))
        base_summary = getattr(self.base, "training_summary", None)
        self.training_summary = {**(base_summary or module.training_summary or {}), "cofe": module.training_summary}
        self.seed(seed)
        return self

    # ----------------------------------------------------------------- predict
    def correct(self, obs: Observation) -> np.ndarray:
        """CoFE's merged history [N, 8, 2] for an observation (invalid steps replaced)."""
        if self.cofe_net is None:
            raise RuntimeError("CoFE is not trained: call fit() or load() first")
        return correct_history(self.cofe_net, obs.history, obs.valid, self.precision)

    def predict(self, obs: Observation, k: int) -> Prediction:
        history = self.correct(obs)
        inner = self.base.predict(dataclasses.replace(obs, history=history), k)
        return Prediction(inner.trajectories, inner.scores, history=history.astype(np.float64))

    def seed(self, seed: int) -> None:
        super().seed(seed)
        self.base.seed(seed)

    # ------------------------------------------------------------- persistence
    def state(self, as_numpy: bool = True) -> dict[str, Any]:
        if self.cofe_net is None:
            raise RuntimeError("CoFE is not trained: call fit() or load() first")
        weights = {k: v.detach().cpu().clone() for k, v in self.cofe_net.state_dict().items()}
        if as_numpy:
            weights = {k: v.numpy() for k, v in weights.items()}
        return {"model_config": dict(self.resolved), "cofe": weights, "base": self.base.state(),
                "budget": self.budget}

    def load_state(self, state: dict[str, Any]) -> None:
        self.resolved = dict(state["model_config"])
        self.budget = state.get("budget", self.budget)
        self.cofe_net = CoFENet(**self.resolved["cofe"])
        self.cofe_net.load_state_dict({k: torch.as_tensor(np.asarray(v)) for k, v in state["cofe"].items()})
        self.cofe_net.to(self.device)
        self.base.load_state(state["base"])
        self.model = self._joint()
        self.model.eval()

    def parameter_count(self) -> int:
        return sum(p.numel() for p in self.require_model().parameters())

    def to(self, device: str) -> CoFE:
        """CoFE and its base (when it is a torch one) move together."""
        super().to(device)
        if self.cofe_net is not None:
            self.cofe_net.to(self.device)
        if isinstance(self.base, TorchPredictor):
            self.base.to(device)
        return self

    def set_precision(self, precision: str) -> CoFE:
        """CoFE and its base (when it is a torch one) switch precision together."""
        super().set_precision(precision)
        if isinstance(self.base, TorchPredictor):
            self.base.set_precision(precision)
        return self


# --------------------------------------------------------------------- registration
def cofe_variants(registry: Any = None, names: list[str] | None = None) -> list[tuple[str, str, dict[str, Any]]]:
    """`(name + "+cofe", target, kwargs)` for every learned (torch) predictor of a registry.

    Bases whose batches carry the history train end-to-end (`mode="e2e"`); the others get
    `mode="pre"` (CoFE trained first, then frozen). Loading each target imports its module.
    """
    from egotraj_bench.registry import predictor_registry

    registry = registry if registry is not None else predictor_registry
    out = []
    for name in names if names is not None else list(registry.ids()):
        if "+cofe" in name:
            continue
        target = registry.spec(name).load()
        if not (isinstance(target, type) and issubclass(target, TorchPredictor)) or issubclass(target, CoFE):
            continue
        mode = "e2e" if getattr(target, "accepts_corrected_history", False) else "pre"
        out.append((f"{name}+cofe", "egotraj_bench.predictors.cofe:CoFE", {"base": name, "mode": mode}))
    return out


def register_cofe_variants(registry: Any = None, names: list[str] | None = None, replace: bool = False) -> list[str]:
    """Register every `cofe_variants` entry; returns the names registered."""
    from egotraj_bench.registry import predictor_registry

    registry = registry if registry is not None else predictor_registry
    done = []
    for name, target, kwargs in cofe_variants(registry, names):
        if name in registry and not replace:
            continue
        registry.register(name, target, kwargs=kwargs, replace=replace,
                          summary=f"{kwargs['base']} behind T2FPV's CoFE history correction ({kwargs['mode']})")
        done.append(name)
    return done


__all__ = ["CoFE", "CoFEModule", "CoFENet", "cofe_variants", "register_cofe_variants"]
