"""Train and evaluate the recurrent baselines (with and without CoFE) and print their table.

    python leaderboard/results/baselines/run_baselines.py --data-dir ../shared/data/eth_ucy \
        --benchmark ETH-UCY-Hotel-v0 --names vrnn,sgnet --threads 1

Result records go to this folder (`<benchmark>/<predictor>/test-seed0.json`); finished jobs
are skipped on a rerun. The classes are registered here for the run, under the names the
package will use; `+cofe` names wrap them with CoFE (end-to-end), `+cofe-fv` with CoFE
anchored at the first valid history step.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
TARGETS = {
    "vrnn": "predictors.vrnn:VRNN",
    "ac-vrnn": "predictors.ac_vrnn:ACVRNN",
    "sgnet": "predictors.sgnet:SGNet",
    "tutr": "predictors.tutr:TUTR",
}
COLUMNS = ["minADE@1", "minADE@3", "minADE@5", "minADE@20", "minFDE@1", "minFDE@3", "minFDE@5", "minFDE@20",
           "history_error", "pred_history_error"]


def register() -> None:
    from egotraj_bench.registry import predictor_registry

    for name, target in TARGETS.items():
        predictor_registry.register(name, target, replace=True)
    for name in TARGETS:
        predictor_registry.register(f"{name}+cofe", "predictors.cofe:CoFE", kwargs={"base": name, "mode": "e2e"},
                                    replace=True)
        # CoFE anchored at the first valid step instead of the first (maybe extrapolated) point
        predictor_registry.register(f"{name}+cofe-fv", "predictors.cofe:CoFE",
                                    kwargs={"base": name, "mode": "e2e", "anchor": "first_valid"}, replace=True)


def parameter_counts(budget: str) -> dict[str, int]:
    """Parameters of each model at a budget's widths (TUTR with the Hotel fold's 90 modes)."""
    import numpy as np

    from egotraj_bench.registry import make_predictor
    from predictors.cofe import CoFENet

    out = {}
    for name in TARGETS:
        model = make_predictor(name)
        if name == "tutr":
            model.extra["modes"] = np.zeros((90, 12, 2), np.float32)
        model.build(None, model.model_config(budget))
        out[name] = model.parameter_count()
    out["cofe"] = sum(p.numel() for p in CoFENet().parameters())
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data-dir", required=True, help="folder holding the ETH-UCY splits/")
    parser.add_argument("--benchmark", default="ETH-UCY-Hotel-v0")
    parser.add_argument("--names", default="cv,vrnn,ac-vrnn,sgnet,tutr,vrnn+cofe,ac-vrnn+cofe,sgnet+cofe,tutr+cofe")
    parser.add_argument("--budget", default="cpu")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--table-only", action="store_true", help="print the table of existing records")
    args = parser.parse_args()

    import torch

    if args.threads:
        torch.set_num_threads(args.threads)
    import egotraj_bench as eb

    register()
    if args.benchmark not in eb.list_benchmarks() and args.benchmark.startswith("EgoSim-"):
        from egotraj_bench.egosim.benchmarks import register_all  # not yet in the package registry

        register_all()
    for budget in ("paper", args.budget):
        print(f"parameters at the {budget} widths:", parameter_counts(budget), flush=True)
    names = [n for n in args.names.split(",") if n]
    options = {"data_dir": args.data_dir}
    started = time.perf_counter()
    if args.table_only:
        frame = eb.evaluate(args.benchmark, names, results_dir=HERE, budget=args.budget,
                            benchmark_options=options, progress=False)
    else:
        for name in names:  # one at a time, so each record is written as soon as it exists
            t = time.perf_counter()
            eb.evaluate(args.benchmark, [name], results_dir=HERE, budget=args.budget,
                        benchmark_options=options, progress=True)
            print(f"{name}: {time.perf_counter() - t:.0f} s", flush=True)
        frame = eb.evaluate(args.benchmark, names, results_dir=HERE, budget=args.budget,
                            benchmark_options=options, progress=False)
    shown = [c for c in ["predictor", *COLUMNS, "elapsed_s"] if c in frame.columns]
    print(frame[shown].to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    print(f"total {time.perf_counter() - started:.0f} s")


if __name__ == "__main__":
    main()
