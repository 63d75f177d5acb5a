"""The shared trainer of every learned (torch) predictor: one loop, one checkpoint format.

A predictor plugs in through `egotraj_bench.predictors.torch_base.TorchPredictor`: its model exposes
`loss(batch) -> (loss tensor, dict of floats)`, the predictor yields training batches and
implements `predict`. The loop is the official BiFlow recipe (docs/predictors.md#the-shared-trainer): AdamW, a
linear warmup from 1% of the LR followed by cosine annealing (stepped every iteration),
global gradient-norm clipping, an optional EMA, validation every epoch with checkpoint
selection on val minADE@20 (computed with `egotraj_bench.metrics`).

Runs are resumable: after every epoch `last.pt` holds model, optimizer, schedule, EMA and
every RNG state (torch, numpy, python), written atomically, so a killed run continues from
its last finished epoch and reaches the same weights as an uninterrupted one. The log is
kept as `log.csv` and `log.json` beside it. Trained runs are cached under
`settings.cache_root() / "checkpoints"`, keyed by (predictor name, config, budget and its
settings, benchmark id and data, seed, code fingerprint), so `evaluate` reuses them, and
never across an edit of the model's code.
"""

from __future__ import annotations

import csv
import hashlib
import io
import itertools
import json
import math
import os
import random
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from tqdm.auto import tqdm

from egotraj_bench import settings
from egotraj_bench.data.scenes import SceneSet
from egotraj_bench.errors import CheckpointError
from egotraj_bench.fileio import atomic_write_bytes

if TYPE_CHECKING:
    from egotraj_bench.predictors.torch_base import TorchPredictor

CHECKPOINT_FORMAT = 2  # bump when the checkpoint layout or training semantics change
LAST = "last.pt"
BEST = "best.pt"
META = "meta.json"
LOCK = "train.lock"  # held while one process trains (or loads) the folder's run


# ------------------------------------------------------------------------- settings
@dataclass
class TrainConfig:
    """Training settings of one budget; every field is recorded in the checkpoint key."""

    epochs: int = 150
    batch_size: int = 32  # scenes per step
    lr: float = 1e-4
    weight_decay: float = 0.01
    warmup_frac: float = 0.05
    warmup_start_factor: float = 0.01  # official: LR factor max(0.01, step / warmup)
    min_lr: float = 1e-6
    clip_norm: float | None = 1.0
    ema_decay: float | None = 0.995  # official: kept and saved, never evaluated
    eval_ema: bool = False  # validate (and select) with the EMA weights instead of the raw ones
    max_steps_per_epoch: int | None = None  # cap for short schedules
    bucket: int = 0  # sort scenes by size within pools of this many batches (less padding)
    val_batch_size: int = 32
    val_max_scenes: int | None = None  # validate on a fixed random subset of this many scenes
    val_seed: int = 0  # validation noise is reseeded every epoch, so selection is reproducible
    # Validate only the last `val_last_frac` of a fixed schedule's epochs (None: every epoch).
    # Validation draws from no stream training uses, so the weights trained are the same; only
    # the kept epoch can differ, where the best validated one fell before the window.
    val_last_frac: float | None = None
    select_metric: str = "minADE@20"
    num_threads: int | None = None  # torch.set_num_threads; None keeps torch's default
    # Early stopping (`converged` budgets): stop after `patience` validated epochs without a
    # relative improvement of `min_improvement` over the reference; after `plateau_patience`
    # such epochs the LR is multiplied by `plateau_factor`. `epochs` is then only the cap.
    patience: int | None = None
    min_improvement: float = 0.0
    plateau_patience: int | None = None
    plateau_factor: float = 0.5

    @classmethod
    def from_budget(cls, budget: dict[str, Any], overrides: dict[str, Any] | None = None) -> TrainConfig:
        """The training part of a budget (its `model` entry is the predictor's business)."""
        values = {k: v for k, v in budget.items() if k != "model"}
        values.update(overrides or {})
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown training settings {unknown}; known: {sorted(known)}")
        return cls(**values)

    def __post_init__(self) -> None:
        if self.val_last_frac is not None:
            if not 0.0 < self.val_last_frac <= 1.0:
                raise ValueError(f"val_last_frac must be in (0, 1], got {self.val_last_frac}")
            if self.patience:
                raise ValueError("val_last_frac needs a fixed schedule: early stopping (patience) "
                                 "decides on every epoch's validation")

    def first_validated_epoch(self) -> int:
        """The first epoch validated: 1, or the start of the last `val_last_frac` of them."""
        if self.val_last_frac is None:
            return 1
        return max(1, self.epochs - math.ceil(self.val_last_frac * self.epochs) + 1)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def make_optimizer(model: torch.nn.Module, config: TrainConfig) -> torch.optim.AdamW:
    """AdamW over the model's parameters, multi-tensor (`foreach`): bit-identical to the
    per-parameter loop that is torch's CPU default, and measured 1.8x faster per step on the
    `cpu` budget's MoFlow (172 tensors; the loop was 8% of a job's wall time)."""
    return torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay, foreach=True)


class WarmupCosine:
    """LR at an iteration: linear warmup from `start_factor * lr`, then cosine to `min_lr`."""

    def __init__(self, lr: float, total_steps: int, warmup_frac: float = 0.05,
                 start_factor: float = 0.01, min_lr: float = 1e-6):
        self.base = lr
        self.total = max(1, int(total_steps))
        self.warmup = max(1, int(warmup_frac * self.total))
        self.start_factor = start_factor
        self.min_lr = min_lr

    def __call__(self, step: int) -> float:
        if step < self.warmup:
            return self.base * max(self.start_factor, step / self.warmup)
        progress = min(1.0, (step - self.warmup) / max(1, self.total - self.warmup))
        return self.min_lr + (self.base - self.min_lr) * 0.5 * (1.0 + math.cos(math.pi * progress))


@dataclass
class Plateau:
    """Where early stopping stands after some epochs: replayed from the log, so a resumed run
    takes the same decisions as an uninterrupted one (no extra checkpoint state)."""

    reference: float = math.inf   # the metric of the last epoch that counted as an improvement
    bad_epochs: int = 0           # validated epochs since then
    since_reduction: int = 0      # bad epochs since the last LR reduction
    lr_scale: float = 1.0

    @classmethod
    def replay(cls, log: list[dict[str, Any]], config: TrainConfig) -> Plateau:
        state = cls()
        for row in log:
            state.update(row.get(f"val_{config.select_metric}"), config)
        return state

    def update(self, metric: float | None, config: TrainConfig) -> None:
        if metric is None or not math.isfinite(metric):
            return  # no validation: nothing to decide on
        if metric < self.reference * (1.0 - config.min_improvement) or not math.isfinite(self.reference):
            self.reference, self.bad_epochs, self.since_reduction = float(metric), 0, 0
            return
        self.bad_epochs += 1
        self.since_reduction += 1
        if config.plateau_patience and self.since_reduction >= config.plateau_patience:
            self.lr_scale *= config.plateau_factor
            self.since_reduction = 0

    def should_stop(self, config: TrainConfig) -> bool:
        return bool(config.patience) and self.bad_epochs >= int(config.patience)


def converged(budget: dict[str, Any], *, epochs: int = 40, patience: int = 6, plateau_patience: int = 3,
              min_improvement: float = 0.005, val_scenes: int = 300) -> dict[str, Any]:
    """A `cpu` budget trained until validation stops improving, instead of for a fixed
    number of epochs: warmup, then a constant LR halved on plateaus; `epochs` becomes a cap.
    Its epochs are half as long as the `cpu` budget's, so the plateau is seen sooner and
    little is trained past it (the cap, 40 half epochs, is 20 `cpu` epochs: 2.5x the longest
    `cpu` schedule). Patience 6 (3 `cpu` epochs), because validation at a constant LR is
    noisy: patience 3 stopped MoFlow and TUTR 30% and 19% short of where they went on
    (experiments/converged-schedule.md)."""
    steps = budget.get("max_steps_per_epoch")
    return {**budget, "epochs": epochs, "patience": patience, "plateau_patience": plateau_patience,
            "plateau_factor": 0.5, "min_improvement": min_improvement, "min_lr": budget.get("lr", 1e-3),
            "max_steps_per_epoch": max(1, steps // 2) if steps else None,
            "val_max_scenes": min(budget.get("val_max_scenes") or val_scenes, val_scenes)}


def summarize(log: list[dict[str, Any]], config: TrainConfig, precision: str = "fp32") -> dict[str, Any]:
    """The `training` entry of a learned record: how long it trained and why it stopped."""
    metric = f"val_{config.select_metric}"
    best = [row for row in log if row.get("best")]
    stopped_early = bool(config.patience) and len(log) < config.epochs and \
        Plateau.replay(log, config).should_stop(config)
    rows = [row.get("train_rows") for row in log]
    return {
        "epochs_run": len(log),
        "epoch_cap": config.epochs,
        "best_epoch": int(best[-1]["epoch"]) if best else None,
        "steps": int(sum(row.get("steps", 0) for row in log)),
        "train_rows": int(sum(rows)) if rows and all(r is not None for r in rows) else None,
        "seconds": round(sum(row.get("train_time_s", 0.0) + row.get("val_time_s", 0.0) for row in log), 3),
        "precision": precision,
        "stopped_early": stopped_early,
        "select_metric": config.select_metric,
        "val_curve": [None if row.get(metric) is None else round(float(row[metric]), 5) for row in log],
    }


class EMA:
    """Exponential moving average of a model's floating-point state."""

    def __init__(self, model: torch.nn.Module, decay: float):
        self.decay = decay
        self.shadow = {k: v.detach().clone() for k, v in model.state_dict().items()}

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        for key, value in model.state_dict().items():
            if value.is_floating_point():
                self.shadow[key].mul_(self.decay).add_(value, alpha=1.0 - self.decay)
            else:
                self.shadow[key].copy_(value)

    def state_dict(self) -> dict[str, torch.Tensor]:
        return self.shadow

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        """Load a saved shadow onto the device of the current one (checkpoints load on the CPU)."""
        self.shadow = {k: v.to(self.shadow[k].device).clone() if k in self.shadow else v.clone()
                       for k, v in state.items()}


# ------------------------------------------------------------------------- seeding
def seed_everything(seed: int) -> np.random.Generator:
    """Seed torch, numpy and python; return the generator the trainer shuffles with."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)
    return np.random.default_rng(seed)


def rng_state(data_rng: np.random.Generator) -> dict[str, Any]:
    """Every RNG a training step draws from; CUDA's only once a run used it (so CPU runs'
    checkpoints are those of a torch without CUDA)."""
    state = {"torch": torch.get_rng_state(), "python": random.getstate(),
             "numpy": data_rng.bit_generator.state}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_rng_state(state: dict[str, Any], data_rng: np.random.Generator) -> None:
    torch.set_rng_state(state["torch"])
    random.setstate(state["python"])
    data_rng.bit_generator.state = state["numpy"]
    if state.get("cuda") is not None and torch.cuda.is_available():
        cuda = list(state["cuda"])[:torch.cuda.device_count()]
        torch.cuda.set_rng_state_all(cuda)  # a run resumed on another device continues all the same


# ---------------------------------------------------------------------- file helpers
def atomic_torch_save(obj: Any, path: Path) -> None:
    """Save a checkpoint that `torch.load(weights_only=True)` reads back (see `to_checkpoint`)."""
    buffer = io.BytesIO()
    torch.save(to_checkpoint(obj), buffer)
    atomic_write_bytes(path, buffer.getvalue())


_NDARRAY = "__ndarray__"  # a numpy array stored as its raw bytes in a uint8 tensor


def to_checkpoint(obj: Any, where: str = "checkpoint") -> Any:
    """What `weights_only=True` can load: tensors, plain values, dicts, lists, tuples.

    Numpy arrays and scalars (data statistics, numpy weights of a wrapped predictor) become
    `{"__ndarray__": uint8 tensor, "dtype", "shape", "scalar"}`; anything else is refused
    here, at save time, instead of failing at load time.
    """
    if isinstance(obj, np.ndarray | np.generic):
        array = np.asarray(obj) if isinstance(obj, np.generic) else np.ascontiguousarray(obj)  # keeps 0-d
        if array.dtype.hasobject:
            raise TypeError(f"cannot checkpoint {where}: an array of Python objects")
        data = torch.frombuffer(bytearray(array.tobytes()), dtype=torch.uint8) if array.nbytes else \
            torch.zeros(0, dtype=torch.uint8)
        return {_NDARRAY: data, "dtype": array.dtype.str, "shape": list(array.shape),
                "scalar": isinstance(obj, np.generic)}
    if obj is None or isinstance(obj, bool | int | float | str | torch.Tensor):
        return obj
    if isinstance(obj, dict):
        return {key: to_checkpoint(value, f"{where}[{key!r}]") for key, value in obj.items()}
    if isinstance(obj, list | tuple):
        items = [to_checkpoint(value, f"{where}[{i}]") for i, value in enumerate(obj)]
        return tuple(items) if isinstance(obj, tuple) else items
    raise TypeError(f"cannot checkpoint {where}: {type(obj).__name__} is not a tensor, array or plain value")


def from_checkpoint(obj: Any) -> Any:
    """The inverse of `to_checkpoint` (numpy arrays come back as writable numpy arrays)."""
    if isinstance(obj, dict):
        if _NDARRAY in obj:
            raw = obj[_NDARRAY].numpy().tobytes()
            array = np.frombuffer(raw, dtype=np.dtype(obj["dtype"])).reshape(obj["shape"]).copy()
            return array[()] if obj.get("scalar") else array
        return {key: from_checkpoint(value) for key, value in obj.items()}
    if isinstance(obj, list):
        return [from_checkpoint(value) for value in obj]
    if isinstance(obj, tuple):
        return tuple(from_checkpoint(value) for value in obj)
    return obj


def load_checkpoint(path: Path) -> dict[str, Any]:
    """Read a checkpoint with `weights_only=True` (nothing but tensors and plain values is
    unpickled); a missing, truncated, corrupt or foreign file raises CheckpointError naming it."""
    try:
        with warnings.catch_warnings():  # torch's remarks on a foreign file would only add noise
            warnings.simplefilter("ignore", UserWarning)
            obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises RuntimeError, UnpicklingError, EOFError, OSError, ...
        raise CheckpointError(f"{path}: not a readable training checkpoint ({type(exc).__name__}: "
                              f"{str(exc).splitlines()[0] if str(exc) else 'no detail'}). "
                              "Delete it to train again") from exc
    if not isinstance(obj, dict):
        raise CheckpointError(f"{path}: not a training checkpoint (holds a {type(obj).__name__}, not a dict). "
                              "Delete it to train again")
    try:
        return from_checkpoint(obj)
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise CheckpointError(f"{path}: not a training checkpoint ({type(exc).__name__}: {exc}). "
                              "Delete it to train again") from exc


def write_log(rows: list[dict[str, Any]], folder: Path) -> None:
    """The training log as JSON (exact) and CSV (for a spreadsheet)."""
    atomic_write_bytes(folder / "log.json", json.dumps(rows, indent=1).encode())
    columns: list[str] = []
    for row in rows:
        columns.extend(c for c in row if c not in columns)
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=columns)
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_bytes(folder / "log.csv", text.getvalue().encode())


# ---------------------------------------------------------------------- cache keys
def key_payload(predictor: TorchPredictor, budget: str, config: TrainConfig, benchmark: str | None,
                seed: int, data: Any = None) -> dict[str, Any]:
    """Everything that changes the trained weights (not inference-only settings such as the sampler):
    the training data's checksums, so changed data never reuses an old checkpoint, and the
    predictor's code fingerprint (the one in its job key), so edited model code never loads the
    weights the old code trained under a new record's key."""
    from egotraj_bench.jobs import PlanError, code_fingerprint

    try:
        code: str | None = code_fingerprint(predictor)
    except PlanError:  # code without a file or source (see `code_identity`): never cached, see TorchPredictor.fit
        code = None
    model = {k: v for k, v in predictor.model_config(budget).items() if k not in predictor.inference_only}
    payload = {"predictor": predictor.name, "class": type(predictor).__qualname__,
               "config": predictor.training_config(), "budget": budget, "train": config.to_dict(),
               "model": model, "benchmark": benchmark, "seed": int(seed), "data": data, "format": CHECKPOINT_FORMAT,
               "code": code}
    precision = getattr(predictor, "precision", "fp32")
    if precision != "fp32":  # the resolved precision; absent for fp32, so fp32 keys are those of before
        payload["precision"] = precision
    return payload


def cache_key(payload: dict[str, Any]) -> str:
    digest = hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()[:12]
    return f"{payload['benchmark']}/{payload['budget']}-seed{payload['seed']}-{digest}"


def checkpoint_root() -> Path:
    return settings.cache_root() / "checkpoints"


def default_checkpoint_dir(payload: dict[str, Any], key: str | None = None) -> Path:
    return checkpoint_root() / payload["predictor"].replace("/", "_") / (key or cache_key(payload))


def checkpoint_name(folder: Path | None) -> str | None:
    """A checkpoint folder as a record names it: its path under the cache's `checkpoints/`
    (the same on every machine), or None for a folder outside it (an explicit `checkpoint_dir`)."""
    if folder is None:
        return None
    try:
        return Path(folder).resolve().relative_to(checkpoint_root().resolve()).as_posix()
    except ValueError:
        return None


# --------------------------------------------------------------------------- the loop
def fit_predictor(
    predictor: TorchPredictor,
    train: SceneSet,
    val: SceneSet | None,
    *,
    config: TrainConfig,
    budget: str,
    seed: int,
    checkpoint_dir: Path | None,
    payload: dict[str, Any],
    progress: bool = True,
    on_epoch_end: Callable[[int, dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """Train (or resume, or load a finished run) and leave the best weights in the predictor.

    One process at a time per checkpoint folder (`training_lock`): two workers that need the
    same fit (a sweep level and its base, started together) train it once; the second waits,
    then loads the finished run."""
    if checkpoint_dir is None:
        return _fit(predictor, train, val, config=config, budget=budget, seed=seed, checkpoint_dir=None,
                    payload=payload, progress=progress, on_epoch_end=on_epoch_end)
    with training_lock(Path(checkpoint_dir), progress):
        return _fit(predictor, train, val, config=config, budget=budget, seed=seed, checkpoint_dir=checkpoint_dir,
                    payload=payload, progress=progress, on_epoch_end=on_epoch_end)


@contextmanager
def training_lock(folder: Path, progress: bool = False) -> Iterator[None]:
    """An exclusive lock on `folder/train.lock` (POSIX `flock`; released when the process dies,
    so a killed run never leaves the folder locked). Where `fcntl` is missing it does nothing."""
    try:
        import fcntl
    except ImportError:  # not POSIX: no lock, as before
        yield
        return
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / LOCK, "a") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            if progress:
                tqdm.write(f"waiting for another process training this checkpoint ({folder})")
            fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def _fit(
    predictor: TorchPredictor,
    train: SceneSet,
    val: SceneSet | None,
    *,
    config: TrainConfig,
    budget: str,
    seed: int,
    checkpoint_dir: Path | None,
    payload: dict[str, Any],
    progress: bool,
    on_epoch_end: Callable[[int, dict[str, Any]], None] | None,
) -> list[dict[str, Any]]:
    """`fit_predictor` with its folder locked."""
    if config.num_threads:
        torch.set_num_threads(int(config.num_threads))
    last = None
    if checkpoint_dir is not None:
        checkpoint_dir = Path(checkpoint_dir)
        done = _finished_run(checkpoint_dir, payload)
        if done is not None:
            predictor.load_state(done["state"])
            return done["log"]
        last = _resume_point(checkpoint_dir, payload)

    data_rng = seed_everything(seed)
    predictor.setup(train, budget)
    model = predictor.model
    steps_per_epoch = predictor.steps_per_epoch(config.batch_size, config.max_steps_per_epoch)
    total_steps = config.epochs * steps_per_epoch
    optimizer = make_optimizer(model, config)
    schedule = WarmupCosine(config.lr, total_steps, config.warmup_frac, config.warmup_start_factor, config.min_lr)
    ema = EMA(model, config.ema_decay) if config.ema_decay else None
    val_set = _validation_subset(val, config)
    log: list[dict[str, Any]] = []
    best = {"metric": math.inf, "epoch": 0}
    start_epoch, step = 1, 0

    if last is not None:
        model.load_state_dict(last["model"])
        optimizer.load_state_dict(last["optimizer"])
        if ema is not None and last.get("ema") is not None:
            ema.load_state_dict(last["ema"])
        restore_rng_state(last["rng"], data_rng)
        start_epoch, step = last["epoch"] + 1, last["step"]
        log, best = last["log"], last["best"]
        if best["epoch"] == last["epoch"] and _best_epoch(checkpoint_dir) != best["epoch"]:
            _save_best(predictor, best["epoch"], best["metric"], checkpoint_dir)
    elif checkpoint_dir is not None:
        checkpoint_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(checkpoint_dir / META, json.dumps(
            {"payload": payload, "complete": False}, indent=2, sort_keys=True, default=str).encode())

    plateau = Plateau.replay(log, config)
    bar = tqdm(total=total_steps, initial=step, desc=f"train {predictor.name}", unit="step",
               disable=not progress, dynamic_ncols=True)
    try:
        for epoch in range(start_epoch, config.epochs + 1):
            if plateau.should_stop(config):
                break  # also after a resume: the decision is replayed from the log
            row = _train_epoch(predictor, optimizer, schedule, ema, config, data_rng, steps_per_epoch, step, bar,
                               lr_scale=plateau.lr_scale)
            step += row["steps"]
            row = {"epoch": epoch, **row}
            validated = val_set is not None and epoch >= config.first_validated_epoch()
            if validated:
                started = time.perf_counter()
                with _weights(model, ema if config.eval_ema else None):
                    scores = predictor.validate(val_set, seed=config.val_seed, batch_size=config.val_batch_size)
                row.update({f"val_{k}": v for k, v in scores.items()})
                row["val_time_s"] = round(time.perf_counter() - started, 3)
            metric = row.get(f"val_{config.select_metric}", -float(epoch))  # no val: keep the last
            # an epoch before the validation window is never kept over a validated one
            row["best"] = bool(metric < best["metric"]) and (validated or val_set is None)
            plateau.update(row.get(f"val_{config.select_metric}"), config)
            if row["best"]:
                best = {"metric": float(metric), "epoch": epoch}
                if checkpoint_dir is None:
                    with _weights(model, ema if config.eval_ema else None):  # the weights that were validated
                        best["weights"] = {k: v.detach().clone() for k, v in model.state_dict().items()}
            log.append(row)
            bar.set_postfix(loss=f"{row['loss']:.3f}", val=f"{row.get(f'val_{config.select_metric}', float('nan')):.3f}",
                            best=f"{best['metric']:.3f}@{best['epoch']}")
            if checkpoint_dir is not None:
                # last.pt first: a kill between the two writes is repaired from it on resume
                atomic_torch_save({
                    "epoch": epoch, "step": step, "model": model.state_dict(), "optimizer": optimizer.state_dict(),
                    "ema": ema.state_dict() if ema is not None else None, "rng": rng_state(data_rng),
                    "log": log, "best": {k: v for k, v in best.items() if k != "weights"},
                    "payload": _plain(payload),
                }, checkpoint_dir / LAST)
                if row["best"]:
                    with _weights(model, ema if config.eval_ema else None):
                        _save_best(predictor, epoch, float(metric), checkpoint_dir)
                write_log(log, checkpoint_dir)
            if on_epoch_end is not None:
                on_epoch_end(epoch, row)
    finally:
        bar.close()

    if checkpoint_dir is not None:
        final = load_checkpoint(checkpoint_dir / BEST)
        predictor.load_state(final["state"])
        atomic_write_bytes(checkpoint_dir / META, json.dumps(
            {"payload": payload, "complete": True, "best_epoch": best["epoch"], "best_metric": best["metric"]},
            indent=2, sort_keys=True, default=str).encode())
    elif "weights" in best:
        model.load_state_dict(best["weights"])
    model.eval()
    return log


def _save_best(predictor: TorchPredictor, epoch: int, metric: float, folder: Path) -> None:
    atomic_torch_save({"epoch": epoch, "metric": metric, "state": predictor.state(as_numpy=False)}, folder / BEST)


def _best_epoch(folder: Path) -> int | None:
    if not (folder / BEST).is_file():
        return None
    return int(load_checkpoint(folder / BEST)["epoch"])


def _train_epoch(predictor: TorchPredictor, optimizer: torch.optim.Optimizer, schedule: WarmupCosine,
                 ema: EMA | None, config: TrainConfig, data_rng: np.random.Generator, steps: int,
                 step: int, bar: tqdm, lr_scale: float = 1.0) -> dict[str, Any]:
    model = predictor.model
    model.train()
    totals: dict[str, float] = {}
    rows = 0
    count = 0
    started = time.perf_counter()
    for batch in itertools.islice(predictor.train_batches(config.batch_size, data_rng, config.bucket), steps):
        batch = predictor.to_device(batch)
        lr = schedule(step + count) * lr_scale
        for group in optimizer.param_groups:
            group["lr"] = lr
        with predictor.autocast():  # bf16: autocast forward; float32 weights, optimizer and loss
            loss, parts = model.loss(batch)
        loss = loss.float()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if config.clip_norm:
            torch.nn.utils.clip_grad_norm_(model.parameters(), config.clip_norm)
        optimizer.step()
        if ema is not None:
            ema.update(model)
        count += 1
        rows += predictor.batch_rows(batch)
        totals["loss"] = totals.get("loss", 0.0) + float(loss.detach())
        for key, value in parts.items():
            totals[key] = totals.get(key, 0.0) + float(value)
        bar.update(1)
        bar.set_postfix(loss=f"{float(loss.detach()):.3f}", lr=f"{lr:.1e}")
    elapsed = time.perf_counter() - started
    model.eval()
    row: dict[str, Any] = {"steps": count, "lr": schedule(step + max(count - 1, 0)) * lr_scale, "train_rows": rows}
    row.update({k: v / max(count, 1) for k, v in totals.items()})
    row["train_time_s"] = round(elapsed, 3)
    row["train_rows_per_s"] = round(rows / max(elapsed, 1e-9), 2)
    return row


class _weights:
    """Context manager: evaluate with EMA weights when given, restore the raw ones after."""

    def __init__(self, model: torch.nn.Module, ema: EMA | None):
        self.model, self.ema, self.saved = model, ema, None

    def __enter__(self) -> None:
        if self.ema is not None:
            self.saved = {k: v.detach().clone() for k, v in self.model.state_dict().items()}
            self.model.load_state_dict(self.ema.state_dict())

    def __exit__(self, *exc: Any) -> None:
        if self.saved is not None:
            self.model.load_state_dict(self.saved)


def _validation_subset(val: SceneSet | None, config: TrainConfig) -> SceneSet | None:
    if val is None or val.num_scenes == 0:
        return None
    if config.val_max_scenes is None or val.num_scenes <= config.val_max_scenes:
        return val
    chosen = np.sort(np.random.default_rng(config.val_seed).choice(val.num_scenes, config.val_max_scenes,
                                                                   replace=False))
    return val.subset(chosen)


def _finished_run(folder: Path, payload: dict[str, Any]) -> dict[str, Any] | None:
    """A finished run's best state and log, or None (not finished, or its files were corrupt)."""
    if not (folder / BEST).is_file():
        return None
    meta = _read_json(folder / META)
    if not isinstance(meta, dict) or not meta.get("complete"):
        return None
    _check_payload(meta["payload"], payload, folder)
    best = _cached_checkpoint(folder, BEST)
    if best is None:
        return None
    log = _read_json(folder / "log.json") if (folder / "log.json").is_file() else []
    if not isinstance(log, list):  # the log is also kept in last.pt
        last = _cached_checkpoint(folder, LAST) if (folder / LAST).is_file() else {"log": []}
        if last is None:
            return None
        log = last["log"]
    return {"state": best["state"], "log": log}


def _resume_point(folder: Path, payload: dict[str, Any]) -> dict[str, Any] | None:
    """`last.pt` of an unfinished run, or None (no run yet, or its files were corrupt)."""
    if not (folder / LAST).is_file():
        return None
    last = _cached_checkpoint(folder, LAST)
    if last is None or ((folder / BEST).is_file() and _cached_checkpoint(folder, BEST) is None):
        return None
    _check_payload(last["payload"], payload, folder)
    return last


def _cached_checkpoint(folder: Path, name: str) -> dict[str, Any] | None:
    """A checkpoint of a cached run, or None when it cannot be read: then one warning names
    it and the run's checkpoints are deleted, so the run trains again from the start and the
    corrupt file is never used."""
    try:
        return load_checkpoint(folder / name)
    except CheckpointError as exc:
        warnings.warn(f"ignoring a corrupt cached checkpoint: {exc}; training this run again from the start",
                      stacklevel=3)
        for stale in (LAST, BEST):
            (folder / stale).unlink(missing_ok=True)
        return None


def _read_json(path: Path) -> Any:
    """A JSON file of a run folder, or None (with a warning naming it) when it cannot be read."""
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        warnings.warn(f"ignoring an unreadable cached file {path} ({exc})", stacklevel=3)
        return None


def _plain(payload: dict[str, Any]) -> dict[str, Any]:
    """The payload as plain JSON values (what `weights_only` loads and `_check_payload` compares)."""
    return json.loads(json.dumps(payload, sort_keys=True, default=str))


def _check_payload(stored: dict[str, Any], wanted: dict[str, Any], folder: Path) -> None:
    a = json.loads(json.dumps(stored, sort_keys=True, default=str))
    b = json.loads(json.dumps(wanted, sort_keys=True, default=str))
    if a != b:
        differing = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
        raise ValueError(f"{folder} holds a run with different settings ({', '.join(differing)}); "
                         "use another checkpoint_dir or delete it")


# ------------------------------------------------------------------------ entry point
def train(
    predictor: str | TorchPredictor,
    benchmark_id: str,
    *,
    budget: str = "cpu",
    seed: int = 0,
    benchmark_options: dict[str, Any] | None = None,
    out_dir: str | os.PathLike | None = None,
    progress: bool = True,
) -> tuple[TorchPredictor, list[dict[str, Any]]]:
    """Train a predictor (registry name or instance) on a benchmark's train split, selecting on val.

    Checkpoints go to `out_dir`, or to the shared cache (then `evaluate` reuses them).
    Returns the trained predictor (best weights) and the per-epoch log.
    """
    from egotraj_bench import benchmarks
    from egotraj_bench.registry import make_predictor

    if isinstance(predictor, str):
        predictor = make_predictor(predictor)
    if not getattr(predictor, "learned", False):
        raise ValueError(f"{predictor.name!r} learns nothing; only learned predictors can be trained")
    bench = benchmarks.get(benchmark_id, **(benchmark_options or {}))
    train_set, val_set = bench.load("train"), bench.load("val")
    predictor.fit(train_set, val_set, seed=seed, budget=budget, checkpoint_dir=out_dir, progress=progress)
    return predictor, list(predictor.training_log)
