"""`TorchPredictor`: the base of every learned predictor that trains with `egotraj_bench.predictors.training`.

A subclass provides four things: `default_config` (model hyper-parameters), `build(train,
model_config)` (make `self.model`, an `nn.Module` with `loss(batch) -> (loss, parts)`, and
any data statistics), `train_batches` (what `loss` eats) and `predict`. Everything else is
here: budgets resolved into model + training settings, the checkpoint cache, validation
with `egotraj_bench.metrics`, seeding, and save/load of weights plus statistics.

Config precedence for the model: `default_config`, then the budget's `model` entry, then
the constructor's keyword arguments (what the user asked for always wins).

Devices: every torch predictor takes `device="cpu" | "cuda" | "auto"` (default "cpu", so
results stay those of today unless a GPU is asked for; "auto" picks CUDA when available).
It is where the model runs, not what it is: it is left out of the checkpoint key, of the
model config and of `save()`, so a checkpoint trained on one device loads on the other.
Batches are moved by `to_device`; prediction noise is drawn on the CPU (seeded generator)
and then moved, so a seeded prediction uses the same noise on every device.

Precision: every torch predictor also takes `precision="fp32" | "bf16" | "auto"` (default
"fp32"). bf16 runs the forward passes of training and prediction under
`torch.autocast(device, bfloat16)`; weights, optimizer state, losses and outputs stay
float32. "auto" is bf16 where it is fast (CUDA, or a CPU with AMX / AVX512-BF16: without
them bfloat16 matmuls are emulated and several times slower than float32) and fp32
elsewhere. Unlike the device it changes the numbers, so the *resolved* precision is part
of the checkpoint and job keys (only when it is not fp32, so fp32 keys are those of before)
and of the record; like the device it is left out of the model config and of `save()`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager
from functools import cache
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
from egotraj_bench.predictors import training

from egotraj_bench import metrics
from egotraj_bench.data.scenes import SceneSet
from egotraj_bench.errors import EgoTrajError
from egotraj_bench.predictor import Predictor

DEVICES = ("cpu", "cuda", "auto")
PRECISIONS = ("fp32", "bf16", "auto")
CPU_BF16_FLAGS = ("amx_bf16", "avx512_bf16")  # /proc/cpuinfo flags of native bfloat16 matmuls
CPUINFO = Path("/proc/cpuinfo")


class DeviceError(EgoTrajError, RuntimeError):
    """A device that this machine does not have (e.g. `cuda` without CUDA)."""


def resolve_device(name: str) -> torch.device:
    """`cpu`, `cuda` (or `cuda:N`), or `auto` (CUDA when available, else CPU) as a torch device."""
    if not isinstance(name, str) or not (name in DEVICES or name.startswith("cuda:")):
        raise ValueError(f"device must be one of {', '.join(DEVICES)} (or cuda:N), got {name!r}")
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise DeviceError(f"device {name!r} was asked for, but CUDA is not available here "
                          f"(torch {torch.__version__}); use device 'cpu' or 'auto'")
    return torch.device(name)


@cache
def cpu_has_fast_bf16() -> bool:
    """True when this CPU multiplies bfloat16 natively (AMX or AVX512-BF16)."""
    if "AMX" in torch.backends.cpu.get_cpu_capability().upper():
        return True
    try:
        with CPUINFO.open(encoding="utf-8") as handle:
            flags = next((line.split(":", 1)[1].split() for line in handle if line.startswith("flags")), [])
    except OSError:
        return False
    return any(flag in flags for flag in CPU_BF16_FLAGS)


def resolve_precision(name: str, device: torch.device) -> str:
    """`fp32`, `bf16`, or `auto` (bf16 on CUDA or a CPU with native bf16, else fp32) as fp32/bf16."""
    if name not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {name!r}")
    if name == "auto":
        return "bf16" if device.type == "cuda" or cpu_has_fast_bf16() else "fp32"
    return name


def autocast(device: torch.device, precision: str) -> AbstractContextManager:
    """Autocast to bfloat16 on `device` for precision "bf16"; a no-op context for "fp32"."""
    return torch.autocast(device.type, dtype=torch.bfloat16, enabled=precision == "bf16")


def to_device(obj: Any, device: torch.device) -> Any:
    """Tensors inside `obj` (a tensor, dataclass, dict, list or tuple) moved to `device`;
    numpy arrays and plain values stay. On the CPU it returns `obj` itself (nothing to copy)."""
    if device.type == "cpu":
        return obj
    if isinstance(obj, torch.Tensor):
        return obj.to(device, non_blocking=True)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return dataclasses.replace(obj, **{f.name: to_device(getattr(obj, f.name), device)
                                           for f in dataclasses.fields(obj) if f.init})
    if isinstance(obj, dict):
        return {key: to_device(value, device) for key, value in obj.items()}
    if isinstance(obj, list | tuple):
        return type(obj)(to_device(value, device) for value in obj)
    return obj


class TorchPredictor(Predictor):
    """A learned predictor with a torch model; `fit` runs the shared trainer."""

    learned: ClassVar[bool] = True
    default_config: ClassVar[dict[str, Any]] = {}
    num_candidates: ClassVar[int] = 20  # candidates validation asks for (minADE@20)
    inference_only: ClassVar[tuple[str, ...]] = ()  # config keys that do not change training
    # how it runs: not in the model config nor in save(); the resolved precision enters the keys itself
    runtime_keys: ClassVar[tuple[str, ...]] = ("device", "precision")

    def __init__(self, **config: Any):
        unknown = sorted(set(config) - set(self.default_config) - set(self.runtime_keys))
        if unknown:
            raise TypeError(f"{type(self).__name__} got unknown config {unknown}; "
                            f"known: {sorted([*self.default_config, *self.runtime_keys])}")
        super().__init__(**config)
        self.device: torch.device = resolve_device(self.config.get("device", "cpu"))
        self.precision: str = resolve_precision(self.config.get("precision", "fp32"), self.device)
        self.model: torch.nn.Module | None = None
        self.generator = torch.Generator().manual_seed(0)
        self.extra: dict[str, Any] = {}  # data statistics saved with the weights
        self.resolved: dict[str, Any] = {}  # the model config the current model was built with
        self.training_log: list[dict[str, Any]] = []
        self.training_summary: dict[str, Any] | None = None  # `training.summarize`: the record's "training"

    # ------------------------------------------------------------- subclass hooks
    def build(self, train: SceneSet | None, model_config: dict[str, Any]) -> None:
        """Make `self.model` (and fill `self.extra` from `train`; `train` is None on load)."""
        raise NotImplementedError

    def train_batches(self, batch_size: int, rng: np.random.Generator, bucket: int = 0) -> Iterator[Any]:
        """One epoch of training batches for `self.model.loss`."""
        raise NotImplementedError

    def num_train_scenes(self) -> int:
        raise NotImplementedError

    def batch_rows(self, batch: Any) -> int:
        """Real agent rows in a batch (for the rows/s figure of the log)."""
        return 0

    def validation_predict(self, obs, k: int):
        """The prediction validation scores; subclasses may pick a cheaper sampler."""
        return self.predict(obs, k)

    # ------------------------------------------------------------------- config
    def model_config(self, budget: str | None = None) -> dict[str, Any]:
        config = dict(self.default_config)
        if budget is not None:
            config.update(self.budget_settings(budget).get("model", {}))
        config.update({k: v for k, v in self.config.items() if k not in self.runtime_keys})
        return config

    def training_config(self) -> dict[str, Any]:
        """The constructor config without inference-only and runtime keys (what the checkpoint key sees)."""
        return {k: v for k, v in self.get_config().items()
                if k not in self.inference_only and k not in self.runtime_keys}

    # ------------------------------------------------------------------- device
    def to(self, device: str) -> TorchPredictor:
        """Run on another device from now on (the model, if any, moves with it)."""
        self.device = resolve_device(device)
        self.config["device"] = device
        if self.model is not None:
            self.model.to(self.device)
        return self

    def set_precision(self, precision: str) -> TorchPredictor:
        """Train and predict in another precision from now on (`fp32`, `bf16` or `auto`)."""
        self.precision = resolve_precision(precision, self.device)
        self.config["precision"] = precision
        return self

    def autocast(self) -> AbstractContextManager:
        """The context forward passes run in: bfloat16 autocast for precision bf16, else nothing."""
        return autocast(self.device, self.precision)

    def to_device(self, batch: Any) -> Any:
        """A batch (CPU tensors, as `train_batches` makes them) on this predictor's device."""
        return to_device(batch, self.device)

    def budget_settings(self, budget: str) -> dict[str, Any]:
        if budget not in self.budgets:
            raise ValueError(f"{type(self).__name__} has no budget {budget!r}; budgets: {', '.join(self.budgets)}")
        return self.budgets[budget]

    def setup(self, train: SceneSet, budget: str) -> None:
        """Build a fresh model for this budget (called by the trainer after seeding)."""
        self.resolved = self.model_config(budget)
        self.extra = {}
        self.build(train, self.resolved)
        self.require_model().to(self.device)

    def steps_per_epoch(self, batch_size: int, cap: int | None) -> int:
        steps = -(-self.num_train_scenes() // batch_size)
        return max(1, min(steps, cap) if cap else steps)

    # ---------------------------------------------------------------------- fit
    def fit(self, train: SceneSet, val: SceneSet | None = None, *, seed: int = 0, budget: str = "cpu",
            cache_key: str | None = None, checkpoint_dir: str | Path | None = None, progress: bool = True,
            use_cache: bool = True, on_epoch_end: Callable[[int, dict[str, Any]], None] | None = None,
            **overrides: Any) -> TorchPredictor:
        """Train with a named budget; `overrides` change single training settings (e.g. epochs).

        Checkpoints: `checkpoint_dir` if given, else the cache folder of `cache_key` or of the
        key computed from (name, config, budget, benchmark of `train` and its data, seed, code
        fingerprint). A finished run there is loaded instead of retrained; an unfinished one is
        resumed. Code that cannot be fingerprinted (no file, no source) trains uncached.
        """
        config = training.TrainConfig.from_budget(self.budget_settings(budget), overrides)
        payload = training.key_payload(self, budget, config, train.provenance.get("benchmark"), seed,
                                       data=train.provenance.get("sha256"))
        folder: Path | None = Path(checkpoint_dir) if checkpoint_dir is not None else None
        cacheable = use_cache and payload["code"] is not None  # unnamed code could not tell its checkpoints apart
        if folder is None and cacheable and (cache_key is not None or payload["benchmark"] is not None):
            folder = training.default_checkpoint_dir(payload, cache_key)
        self.budget = budget
        self.training_log = training.fit_predictor(
            self, train, val, config=config, budget=budget, seed=seed, checkpoint_dir=folder,
            payload=payload, progress=progress, on_epoch_end=on_epoch_end,
        )
        self.training_summary = training.summarize(self.training_log, config,
                                                   precision=self.precision)
        named = training.checkpoint_name(folder)  # which checkpoint this record's weights are (RUNS.md)
        if named:
            self.training_summary["checkpoint"] = named
        self.checkpoint_dir = folder
        self.seed(seed)
        return self

    def validate(self, val: SceneSet, seed: int = 0, batch_size: int = 64) -> dict[str, float]:
        """Pooled minADE/minFDE at K = 1 and K = max on a split, with reseeded sampling noise."""
        self.seed(seed)
        k = self.num_candidates
        ade = {1: [], k: []}
        fde = {1: [], k: []}
        for index, obs in val.batches(batch_size):
            truth = val.subset(index).future
            pred = self.validation_predict(obs, k)
            for kk in (1, k):
                ade[kk].append(metrics.min_ade(pred.trajectories, truth, pred.scores, kk))
                fde[kk].append(metrics.min_fde(pred.trajectories, truth, pred.scores, kk))
        out = {}
        for kk in (1, k):
            out[f"minADE@{kk}"] = float(np.concatenate(ade[kk]).mean())
            out[f"minFDE@{kk}"] = float(np.concatenate(fde[kk]).mean())
        return out

    # ------------------------------------------------------------- persistence
    def seed(self, seed: int) -> None:
        super().seed(seed)
        self.generator = torch.Generator().manual_seed(int(seed))

    def require_model(self) -> torch.nn.Module:
        if self.model is None:
            raise RuntimeError(f"{type(self).__name__} is not trained: call fit() or load() first")
        return self.model

    def state(self, as_numpy: bool = True) -> dict[str, Any]:
        model = self.require_model()
        weights = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
        if as_numpy:
            weights = {k: v.numpy() for k, v in weights.items()}
        return {"model_config": dict(self.resolved), "extra": dict(self.extra), "weights": weights,
                "budget": self.budget}

    def load_state(self, state: dict[str, Any]) -> None:
        """Rebuild the model from saved weights; inference-only settings of this instance win."""
        self.resolved = {k: self.default_config[k] for k in self.inference_only if k in self.default_config}
        self.resolved.update(state["model_config"])
        self.resolved.update({k: v for k, v in self.config.items() if k in self.inference_only})
        self.extra = dict(state["extra"])
        self.budget = state.get("budget", self.budget)
        self.build(None, self.resolved)
        weights = {k: torch.as_tensor(np.asarray(v)) if not isinstance(v, torch.Tensor) else v
                   for k, v in state["weights"].items()}
        self.require_model().load_state_dict(weights)
        self.model.to(self.device)
        self.model.eval()

    def save(self, path: str | Path) -> Path:
        """As `Predictor.save`, without device and precision: a saved model loads on any machine."""
        saved = {key: self.config.pop(key) for key in self.runtime_keys if key in self.config}
        try:
            return super().save(path)
        finally:
            self.config.update(saved)

    def parameter_count(self) -> int:
        return sum(p.numel() for p in self.require_model().parameters())
