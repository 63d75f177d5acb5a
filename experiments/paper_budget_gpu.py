"""BiFlow at the `paper` budget (150 epochs, batch 32, LR 1e-4, EMA) on one fold, on a GPU.

    python experiments/paper_budget_gpu.py                       # EgoSim-ETH-Hotel-v1, cuda, seed 0
    python experiments/paper_budget_gpu.py --dry-run             # what would run (also without CUDA)
    python experiments/paper_budget_gpu.py --device cpu --epochs 1   # smoke run on a CPU (< 1 min)

It trains through the shared trainer (resumable, cached checkpoints: a rerun after a kill
continues from the last epoch), then evaluates with `run_job` and writes the record into
`--results-dir` (default `leaderboard/results`) exactly like `egotraj-bench evaluate
-p biflow --budget paper --device cuda`, so the leaderboard picks it up. It prints the
time of training (per epoch and total), of validation and of the evaluation.

`--epochs N` shortens the schedule. On a CPU (`--device cpu`) it also shrinks the model and
the steps to the `test` budget's, so the smoke run proves the whole path in seconds; such a
run is filed under its own budget name (`paper-smoke`) and, unless `--results-dir` is given,
into a temporary folder, never into the committed leaderboard. Without CUDA, `--device cuda`
stops at once with one `error:` line.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PREDICTOR = "biflow"
BENCHMARK = "EgoSim-ETH-Hotel-v1"  # a fold of the leaderboard suite: the row sits beside the `cpu-converged` ones
SMOKE_BUDGET = "paper-smoke"


def parse(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default="cuda", choices=("cuda", "cpu", "auto"))
    p.add_argument("-b", "--benchmark", default=BENCHMARK)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--epochs", type=int, default=None, help="shorten the paper schedule (smoke runs)")
    p.add_argument("--results-dir", type=Path, default=None,
                   help="where the record goes (default: leaderboard/results; a temporary folder for smoke runs)")
    p.add_argument("--dry-run", action="store_true", help="print the job, its key and its record path; run nothing")
    p.add_argument("--force", action="store_true", help="evaluate again and replace an existing record")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p.parse_args(argv)


def smoke_budget(epochs: int) -> dict:
    """The paper schedule cut to `epochs` epochs of the `test` budget's size (a CPU smoke run)."""
    from egotraj_bench.predictors.flow_common import FLOW_BUDGETS

    test = FLOW_BUDGETS["test"]
    return {**FLOW_BUDGETS["paper"], "epochs": epochs, "max_steps_per_epoch": test["max_steps_per_epoch"],
            "val_max_scenes": test["val_max_scenes"], "model": dict(test["model"])}


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    import torch
    from egotraj_bench.predictors.biflow import BiFlow
    from egotraj_bench.predictors.torch_base import DeviceError, resolve_device

    from egotraj_bench import benchmarks
    from egotraj_bench.evaluate import run_job, save_record
    from egotraj_bench.jobs import Job, resolve
    from egotraj_bench.registry import make_predictor

    try:
        device = resolve_device(args.device)
    except DeviceError as exc:
        if not args.dry_run:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        device = None  # a dry run only names the job (the device is in no key): it can be planned anywhere
    budget, overrides = "paper", {}
    smoke = device is not None and device.type == "cpu"
    if smoke:  # a CPU cannot run the paper budget in reasonable time: prove the path only
        budget = SMOKE_BUDGET
        BiFlow.budgets = {**BiFlow.budgets, SMOKE_BUDGET: smoke_budget(args.epochs or 1)}
    elif args.epochs is not None:
        overrides["epochs"] = args.epochs
    results = args.results_dir or (Path(tempfile.mkdtemp(prefix="paper-smoke-")) if smoke
                                   else REPO / "leaderboard" / "results")
    job = resolve(Job(PREDICTOR, args.benchmark, seed=args.seed, budget=budget,
                      predictor_config={"device": args.device} if device is not None else {}))
    path = job.record_path(results)
    name = ("CUDA not available here" if device is None else
            torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu")
    print(f"{PREDICTOR} on {args.benchmark}, budget {budget}{' ' + str(overrides) if overrides else ''}, "
          f"seed {args.seed}, device {device or args.device} ({name}), torch {torch.__version__}")
    print(f"job {job.key}\nrecord {path}")
    if args.dry_run:
        return 0
    if path.exists() and not args.force:  # like `evaluate`: a record is never silently redone or replaced
        print(f"skipped: the record exists (same job key; --force evaluates again and replaces it): {path}")
        return 0

    bench = benchmarks.get(args.benchmark)
    train, val = bench.load("train"), bench.load("val")
    model = make_predictor(PREDICTOR, device=args.device)
    started = time.perf_counter()
    model.fit(train, val, seed=args.seed, budget=budget, progress=not args.quiet, **overrides)
    if device.type == "cuda":
        torch.cuda.synchronize()
    fit_s = time.perf_counter() - started
    log = model.training_log
    train_s = sum(row.get("train_time_s", 0.0) for row in log)
    val_s = sum(row.get("val_time_s", 0.0) for row in log)
    best = min(log, key=lambda row: row.get("val_minADE@20", float("inf"))) if log else {}
    print(f"train: {len(log)} epochs, {train_s:.1f} s training ({train_s / max(len(log), 1):.2f} s/epoch), "
          f"{val_s:.1f} s validation, {fit_s:.1f} s in fit (a cached run loads in seconds); "
          f"best val minADE@20 {best.get('val_minADE@20', float('nan')):.3f} at epoch {best.get('epoch')}")

    if overrides:  # a shortened schedule is not the `paper` budget: no record is filed under its name
        print("shortened schedule (--epochs on a GPU): timings only, no record written")
        return 0
    started = time.perf_counter()
    record = run_job(job)  # loads the cached checkpoint just trained, predicts the test split
    eval_s = time.perf_counter() - started
    save_record(record, path, overwrite=args.force)
    metrics = record["metrics"]
    print(f"evaluate: {eval_s:.1f} s ({record['num_scenes']} scenes, {record['num_agents']} agents) on "
          f"{record['provenance']['device']}; minADE@20 {metrics['minADE@20']:.3f}, minFDE@20 {metrics['minFDE@20']:.3f}")
    print(f"record written to {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
