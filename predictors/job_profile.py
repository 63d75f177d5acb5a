"""`egotraj-bench perf --profile-job PREDICTOR BENCHMARK`: where one real training job's wall time goes.

One job as `evaluate` runs it (load the splits, train with the shared trainer, predict and
score the test split), in a fresh temporary checkpoint folder, with timers installed at run
time around the functions it calls, so no fingerprinted module is edited and the numbers are
measured, not estimated:

- data loading: `Benchmark.load` of train, val and test;
- model setup: `TorchPredictor.setup` (the model is built; TUTR's k-means runs here);
- batching: each `next()` of `train_batches` (batch assembly, padding) and `to_device`;
- forward+loss: `model.loss(batch)`;
- backward: `Tensor.backward`;
- optimizer: `zero_grad`, `clip_grad_norm_`, `AdamW.step` and the EMA update;
- validation: `TorchPredictor.validate` (every epoch);
- checkpoints: the trainer's `last.pt` / `best.pt` / log / meta writes and the final load;
- test prediction: `predict` on the test split batches and the metrics;
- other: the rest of the wall time (the trainer's own bookkeeping, LR setting, `loss.float()`,
  swapping EMA weights in and out, Python).

A timer counts only when no other timer is running (validation's `predict` is validation),
so the categories never overlap and add up to the wall time with "other".
"""

from __future__ import annotations

import contextlib
import os
import platform
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any
from unittest import mock

import torch
from egotraj_bench.predictors import training
from egotraj_bench.predictors.torch_base import TorchPredictor, cpu_has_fast_bf16

from egotraj_bench.errors import EgoTrajError

CATEGORIES = ("data loading", "model setup", "batching", "forward+loss", "backward", "optimizer", "validation",
              "checkpoints", "test prediction", "other")


class Timers:
    """Seconds per category; nested sections count for the outermost one only."""

    def __init__(self) -> None:
        self.seconds = dict.fromkeys(CATEGORIES, 0.0)
        self.calls = dict.fromkeys(CATEGORIES, 0)
        self.depth = 0

    @contextlib.contextmanager
    def section(self, category: str) -> Iterator[None]:
        if self.depth:
            yield
            return
        self.depth += 1
        started = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[category] += time.perf_counter() - started
            self.calls[category] += 1
            self.depth -= 1

    def wrap(self, category: str, fn: Callable) -> Callable:
        def timed(*args: Any, **kwargs: Any) -> Any:
            with self.section(category):
                return fn(*args, **kwargs)

        timed.__wrapped__ = fn  # type: ignore[attr-defined]
        return timed

    def iterate(self, category: str, items: Iterator[Any]) -> Iterator[Any]:
        """`items`, each `next()` timed."""
        items = iter(items)
        while True:
            with self.section(category):
                try:
                    item = next(items)
                except StopIteration:
                    return
            yield item


class Patches(contextlib.ExitStack):
    """Attributes replaced for the profile (`mock.patch.object`), put back on `restore` (also on an error)."""

    def set(self, owner: Any, name: str, value: Any) -> None:
        self.enter_context(mock.patch.object(owner, name, value))

    def restore(self) -> None:
        self.close()


def instrument(predictor: TorchPredictor, timers: Timers, patches: Patches) -> None:
    """Time one predictor's hooks that the trainer calls (its setup wraps the model it builds)."""
    setup, validate, batches, to_device = predictor.setup, predictor.validate, predictor.train_batches, \
        predictor.to_device

    def timed_setup(*args: Any, **kwargs: Any) -> None:
        with timers.section("model setup"):
            setup(*args, **kwargs)
        model = predictor.model
        if model is not None and "loss" not in vars(model):
            patches.set(model, "loss", timers.wrap("forward+loss", model.loss))

    patches.set(predictor, "setup", timed_setup)
    patches.set(predictor, "validate", timers.wrap("validation", validate))
    patches.set(predictor, "train_batches", lambda *a, **k: timers.iterate("batching", batches(*a, **k)))
    patches.set(predictor, "to_device", timers.wrap("batching", to_device))


def install(timers: Timers, patches: Patches, checkpoint_root: Path) -> None:
    """Timers around the trainer's collaborators, torch's backward and clipping, and every
    predictor `fit_predictor` trains (CoFE's stage and its base included)."""
    fit_predictor, make_optimizer = training.fit_predictor, training.make_optimizer

    def timed_fit(predictor: TorchPredictor, *args: Any, **kwargs: Any) -> Any:
        instrument(predictor, timers, patches)
        return fit_predictor(predictor, *args, **kwargs)

    def timed_optimizer(*args: Any, **kwargs: Any) -> torch.optim.Optimizer:
        optimizer = make_optimizer(*args, **kwargs)
        patches.set(optimizer, "step", timers.wrap("optimizer", optimizer.step))
        patches.set(optimizer, "zero_grad", timers.wrap("optimizer", optimizer.zero_grad))
        return optimizer

    patches.set(training, "fit_predictor", timed_fit)
    patches.set(training, "make_optimizer", timed_optimizer)
    patches.set(training, "checkpoint_root", lambda: checkpoint_root)
    for name in ("atomic_torch_save", "write_log", "atomic_write_bytes", "load_checkpoint"):
        patches.set(training, name, timers.wrap("checkpoints", getattr(training, name)))
    patches.set(training.EMA, "update", timers.wrap("optimizer", training.EMA.update))
    patches.set(torch.Tensor, "backward", timers.wrap("backward", torch.Tensor.backward))
    patches.set(torch.nn.utils, "clip_grad_norm_", timers.wrap("optimizer", torch.nn.utils.clip_grad_norm_))


def machine() -> dict[str, Any]:
    """The CPU, whether it multiplies bfloat16 natively, torch's threads and the load."""
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as handle:
            model = next((line.split(":", 1)[1].strip() for line in handle if line.startswith("model name")), model)
    except OSError:
        pass
    return {"cpu": model, "cores": os.cpu_count(), "threads": torch.get_num_threads(),
            "native_bf16": cpu_has_fast_bf16(), "torch": torch.__version__}


def profile_job(predictor_name: str, benchmark_id: str, *, budget: str = "cpu-converged", seed: int = 0,
                overrides: dict[str, Any] | None = None, batch_size: int = 256) -> dict[str, Any]:
    """Run one training job and return its time split (seconds per category, the wall time,
    the training log's own figures, the machine and the load before and after)."""
    from egotraj_bench import benchmarks
    from egotraj_bench.metrics import DEFAULT_K, MetricAccumulator
    from egotraj_bench.predictor import check_prediction
    from egotraj_bench.registry import make_predictor

    predictor = make_predictor(predictor_name)
    if not isinstance(predictor, TorchPredictor):
        raise EgoTrajError(f"--profile-job profiles a training job; {predictor_name!r} learns nothing "
                           "(give a learned predictor, e.g. tutr or moflow)")
    predictor.budget_settings(budget)  # an unknown budget: one line, before any work
    bench = benchmarks.get(benchmark_id)
    overrides = dict(overrides or {})
    timers, patches = Timers(), Patches()
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="egotraj-profile-") as folder:
        install(timers, patches, Path(folder))
        started = time.perf_counter()
        try:
            with timers.section("data loading"):
                train, val, test = (bench.load(split) for split in ("train", "val", "test"))
            predictor.fit(train, val, seed=seed, budget=budget, progress=False, **overrides)
            predictor.seed(seed)
            accumulator = MetricAccumulator(DEFAULT_K)
            with timers.section("test prediction"):
                for index, obs in test.batches(batch_size):
                    truth = test.subset(index)
                    prediction = check_prediction(predictor.predict(obs, max(DEFAULT_K)), obs, max(DEFAULT_K),
                                                  predictor_name)
                    accumulator.update(prediction.trajectories, prediction.scores, truth.future, truth.seq_start_end,
                                       is_ego=truth.is_ego, history=truth.history, past=truth.past,
                                       valid=truth.valid, predicted_history=prediction.history)
                scores = accumulator.compute()
            wall = time.perf_counter() - started
        finally:
            patches.restore()
    seconds = dict(timers.seconds)
    seconds["other"] = max(0.0, wall - sum(v for k, v in seconds.items() if k != "other"))
    log = predictor.training_log
    summary = predictor.training_summary or {}
    train_s = sum(row.get("train_time_s", 0.0) for row in log)
    rows = sum(row.get("train_rows", 0) for row in log)
    return {"predictor": predictor_name, "benchmark": benchmark_id, "budget": budget, "seed": seed,
            "overrides": overrides, "wall_s": wall, "seconds": seconds, "calls": dict(timers.calls),
            "epochs": summary.get("epochs_run"), "steps": summary.get("steps"), "train_rows": rows,
            "log_train_s": train_s, "log_val_s": sum(row.get("val_time_s", 0.0) for row in log),
            "rows_per_s": rows / train_s if train_s else None,
            "test_minade20": _metric(scores, "minADE@20"), "machine": machine(),
            "load_before": list(load_before), "load_after": list(os.getloadavg())}


def _metric(scores: dict[str, Any], name: str) -> float | None:
    value = scores.get(name)
    if isinstance(value, dict):
        value = value.get("mean", value.get("value"))
    return float(value) if isinstance(value, (int, float)) else None


def text(result: dict[str, Any]) -> str:
    """The split as a readable table, with the machine line."""
    m = result["machine"]
    load = f"load {' '.join(f'{v:.2f}' for v in result['load_before'])} before, " \
           f"{' '.join(f'{v:.2f}' for v in result['load_after'])} after"
    changed = ", ".join(f"{k}={v}" for k, v in result["overrides"].items())
    lines = [f"{result['predictor']} on {result['benchmark']}, budget {result['budget']}"
             f"{f' ({changed})' if changed else ''}, seed {result['seed']}: {result['epochs']} epoch(s), "
             f"{result['steps']} steps, {result['train_rows']} training rows, wall {result['wall_s']:.1f} s",
             f"machine: {m['cpu']}, {m['cores']} cores, torch {m['torch']} with {m['threads']} thread(s), "
             f"native bf16: {'yes' if m['native_bf16'] else 'no (bf16 matmuls are emulated)'}; {load}",
             "", f"{'part':<16} {'seconds':>9} {'share':>7} {'calls':>7}"]
    for category in CATEGORIES:
        seconds = result["seconds"][category]
        calls = "" if category == "other" else str(result["calls"][category])
        lines.append(f"{category:<16} {seconds:>9.2f} {seconds / result['wall_s']:>7.1%} {calls:>7}")
    lines.append(f"{'wall':<16} {result['wall_s']:>9.2f} {1:>7.1%}")
    rate = result["rows_per_s"]
    lines.append(f"training rows/s {'-' if rate is None else f'{rate:.1f}'} (the trainer's log: "
                 f"{result['log_train_s']:.1f} s training, {result['log_val_s']:.1f} s validation); "
                 f"test minADE@20 {result['test_minade20'] if result['test_minade20'] is None else round(result['test_minade20'], 4)}")
    return "\n".join(lines)


def main(args: Any) -> int:
    """`egotraj-bench perf --profile-job PREDICTOR BENCHMARK` (see `egotraj_bench.cli`)."""
    import json

    overrides = {k: v for k, v in (("epochs", args.epochs), ("max_steps_per_epoch", args.max_steps)) if v is not None}
    if args.threads:
        torch.set_num_threads(int(args.threads))
    name, benchmark = args.profile_job
    result = profile_job(name, benchmark, budget=args.budget, seed=args.seed, overrides=overrides)
    print(json.dumps(result, indent=1) if args.json else text(result))
    return 0
