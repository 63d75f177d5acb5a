"""Speed of MoFlow and BiFlow at the paper configuration (a script, not a unit test).

    python tests/perf/flow_speed.py [--threads N] [--agents A] [--repeats R]

Prints, for random-initialised paper-size models (speed does not depend on the weights):
per-module parameter counts; 10-step Euler sampling at batch 1 and 64 scenes (scenes/s,
agent rows/s, achieved GFLOP/s counted with FlopCounterMode); the official-style sampler
(both streams, encoder re-run every step) measured in the same run as the baseline;
training agent rows/s (forward + backward + AdamW, batch 32 scenes); the GFLOP/s of a large
float32 matmul measured in the same run; and a short torch.profiler table of where the
sampling time goes. Timings are the best of `--repeats` runs. On a shared machine try `--threads 1`:
with other jobs on the cores, extra OpenMP threads mostly wait on each other.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable

import egotraj_bench.predictors.flow_common as flow_common
import numpy as np
import torch
from egotraj_bench.predictors import transform
from egotraj_bench.predictors.biflow import BiFlow
from egotraj_bench.predictors.flow_common import time_grid
from egotraj_bench.predictors.moflow import MoFlow
from torch.utils.flop_counter import FlopCounterMode

# Measurements behind choices in predictors/flow_layers.py and flow_common.py (2-core CPU):
# - SAMPLE_CHUNK_TOKENS = 1280 (decoder tokens per sampling pass): at the paper width and
#   batch 64, BiFlow measured +19% rows/s over one pass on one busy core, +4% on 2 idle cores
#   (the sampling rows "ours" and "ours, one pass (no scene chunks)" below).
# - `flow_layers.dropout` (16 random bits per element) is about twice as fast as `F.dropout`.
# - `TransformerLayer` feeds SDPA contiguous [N, L, d] tokens: 5-D or permuted inputs are
#   about 4x slower in its fused CPU kernel.
OFFICIAL_SAMPLING_ROWS_PER_S = 41.0  # estimate of the released code on 2 cores (docs/predictors.md#sizes-and-speed)
OFFICIAL_TRAINING_ROWS_PER_S = 56.0
STATS = {"fut_min": -5.0, "fut_max": 5.0, "past_min": -10.0, "past_max": 10.0, "past_gt_min": -10.0,
         "past_gt_max": 10.0}


def paper_model(cls: type) -> torch.nn.Module:
    predictor = cls(max_agents=16)
    predictor.resolved = predictor.model_config("paper")
    predictor.extra = {"stats": dict(STATS), "max_agents": 16}
    predictor.build(None, predictor.resolved)
    return predictor.model.eval()


def batch_of(scenes: int, agents: int, seed: int = 0) -> transform.FlowBatch:
    rng = np.random.default_rng(seed)
    rows = np.arange(scenes * agents, dtype=np.int64).reshape(scenes, agents)
    return transform.FlowBatch(
        past=rng.normal(size=(scenes, agents, 8, 6)).astype(np.float32),
        valid=np.ones((scenes, agents, 8), np.float32), agent_mask=np.ones((scenes, agents), bool), rows=rows,
        future=(0.3 * rng.normal(size=(scenes, agents, 24))).astype(np.float32),
        hist_target=(0.3 * rng.normal(size=(scenes, agents, 16))).astype(np.float32),
    ).as_tensors()


def best_time(fn: Callable[[], object], repeats: int) -> float:
    fn()  # warm-up
    best = float("inf")
    for _ in range(repeats):
        started = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - started)
    return best


def flops_of(fn: Callable[[], object]) -> float:
    with FlopCounterMode(display=False) as counter:
        fn()
    return float(counter.get_total_flops())


def matmul_gflops(repeats: int, size: int = 2048, warmup_s: float = 2.0) -> float:
    """Best rate of a large float32 matmul, after `warmup_s` of matmuls (cold cores clock lower)."""
    a, b = torch.randn(size, size), torch.randn(size, size)
    started = time.perf_counter()
    while time.perf_counter() - started < warmup_s:
        a @ b
    seconds = best_time(lambda: a @ b, max(repeats, 5))
    return 2 * size**3 / seconds / 1e9


def parameter_table(name: str, model: torch.nn.Module) -> None:
    total = sum(p.numel() for p in model.parameters())
    print(f"\n{name}: {total:,} parameters")
    for child, module in model.named_children():
        print(f"  {child:<18} {sum(p.numel() for p in module.parameters()):>10,}")


def samplers(model: torch.nn.Module, batch: transform.FlowBatch, steps: int) -> dict[str, Callable[[], object]]:
    grid = time_grid("euler", steps)
    b, a = batch.shape
    y = torch.randn(b, 1, a, 24)
    out = {"ours (future only, encoder cached)": lambda: model.sample_future(batch, grid, y)}
    if b > model.scene_chunk(batch):
        out["ours, one pass (no scene chunks)"] = lambda: one_pass(model, batch, grid, y)
    if hasattr(model, "sample_both"):
        x = torch.randn(b, 1, a, 16)

        def official() -> object:  # both streams, the encoder recomputed at every step
            for t in grid[:-1]:
                ctx = model.context(batch, history=True)
                tt = torch.full((b,), t)
                model.future(ctx, y, tt)
                model.history(ctx, x, tt)
        out["official-style (both streams, encoder per step)"] = official
    else:
        out["official-style (encoder per step)"] = lambda: model.sample_future(batch, grid, y, recompute_context=True)
    return out


def one_pass(model: torch.nn.Module, batch: transform.FlowBatch, grid: list[float], y: torch.Tensor) -> object:
    """Our sampler without splitting the batch into scene chunks (what chunking buys)."""
    saved = flow_common.SAMPLE_CHUNK_TOKENS
    flow_common.SAMPLE_CHUNK_TOKENS = 1 << 30
    try:
        return model.sample_future(batch, grid, y)
    finally:
        flow_common.SAMPLE_CHUNK_TOKENS = saved


def training_step(model: torch.nn.Module, batch: transform.FlowBatch) -> Callable[[], None]:
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-4)

    def step() -> None:
        loss, _ = model.loss(batch)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        optimizer.step()

    return step


def report(cls: type, args: argparse.Namespace, matmul: float) -> dict[str, float]:
    """Parameters, sampling and training speed of one model; returns the headline figures."""
    headline = {}
    model = paper_model(cls)
    parameter_table(cls.__name__, model)
    print(f"  sampling ({args.steps}-step Euler):")
    with torch.inference_mode():
        for scenes in (1, 64):
            batch = batch_of(scenes, args.agents)
            for label, fn in samplers(model, batch, args.steps).items():
                flops = flops_of(fn)
                seconds = best_time(fn, args.repeats if scenes > 1 else 3 * args.repeats)
                rows = scenes * args.agents
                print(f"    batch {scenes:>2} {label:<48} {scenes / seconds:8.1f} scenes/s "
                      f"{rows / seconds:8.1f} rows/s {flops / seconds / 1e9:6.1f} GFLOP/s "
                      f"({flops / rows / 1e9:.3f} GFLOP/row; {flops / seconds / 1e9 / matmul:4.0%} of matmul, "
                      f"{rows / seconds / OFFICIAL_SAMPLING_ROWS_PER_S:.1f}x official)")
                if scenes == 64 and label.startswith("ours ("):
                    headline.update(sampling_rows=rows / seconds, sampling_gflops=flops / seconds / 1e9)
    model.train()
    step = training_step(model, batch_of(32, args.agents))
    flops = flops_of(step)
    seconds = best_time(step, args.repeats)
    rows = 32 * args.agents
    print(f"  training (batch 32 scenes, dropout 0.1): {rows / seconds:.1f} rows/s, "
          f"{flops / seconds / 1e9:.1f} GFLOP/s ({flops / rows / 1e9:.3f} GFLOP/row; "
          f"{rows / seconds / OFFICIAL_TRAINING_ROWS_PER_S:.1f}x official)")
    headline["training_rows"] = rows / seconds
    return headline


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--agents", type=int, default=8, help="agents per scene (EgoTraj-TBD averages ~8-13)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--steps", type=int, default=10)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {args.threads} thread(s), {args.agents} agents per scene, "
          f"{args.steps}-step Euler, K = 20, float32, no GPU")
    mm_before = matmul_gflops(args.repeats)
    print(f"large float32 matmul (2048^3): {mm_before:.1f} GFLOP/s")

    headlines = {cls.__name__: report(cls, args, mm_before) for cls in (BiFlow, MoFlow)}

    mm_after = matmul_gflops(args.repeats)
    matmul = max(mm_before, mm_after)
    print(f"\nlarge float32 matmul again: {mm_after:.1f} GFLOP/s (before: {mm_before:.1f})")
    print(f"official reference (spec estimate): sampling ~{OFFICIAL_SAMPLING_ROWS_PER_S:.0f} rows/s, "
          f"training ~{OFFICIAL_TRAINING_ROWS_PER_S:.0f} rows/s")
    print(f"\ntargets (10-step sampling at batch 64 >= 50% of the matmul rate, here the better of the two, "
          f"{matmul:.0f} GFLOP/s, and >= 3x official; training >= 2x official):")
    for name, h in headlines.items():
        print(f"  {name:<7} sampling {h['sampling_gflops']:6.1f} GFLOP/s = {h['sampling_gflops'] / matmul:4.0%} of matmul, "
              f"{h['sampling_rows'] / OFFICIAL_SAMPLING_ROWS_PER_S:.1f}x official; "
              f"training {h['training_rows'] / OFFICIAL_TRAINING_ROWS_PER_S:.1f}x official")

    print("\nwhere BiFlow's 10-step sampling time goes (batch 64):")
    model = paper_model(BiFlow)
    batch = batch_of(64, args.agents)
    grid = time_grid("euler", args.steps)
    noise = torch.randn(64, 1, args.agents, 24)
    with torch.inference_mode():
        model.sample_future(batch, grid, noise)
        with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
            model.sample_future(batch, grid, noise)
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=10))


if __name__ == "__main__":
    main()
