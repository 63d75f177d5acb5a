"""Train and evaluate the recurrent baselines (with and without CoFE) and print their table.

    python experiments/run_baselines.py --data-dir <data>/eth_ucy \
        --benchmark ETH-UCY-Hotel-v0 --names vrnn,sgnet --threads 1

Result records go to `leaderboard/results/` (`<benchmark>/<predictor>/test-seed0-<key>.json`, or under
`--results-dir`); finished jobs are skipped on a rerun. `+cofe` names wrap a model with CoFE
(end-to-end), `+cofe-fv` with CoFE anchored at the first valid history step.
`--table-only --markdown` prints the README's table from the records.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parents[1] / "leaderboard" / "results"
TARGETS = {
    "vrnn": "egotraj_bench.predictors.vrnn:VRNN",
    "ac-vrnn": "egotraj_bench.predictors.ac_vrnn:ACVRNN",
    "sgnet": "egotraj_bench.predictors.sgnet:SGNet",
    "tutr": "egotraj_bench.predictors.tutr:TUTR",
}
COLUMNS = ["minADE@1", "minADE@3", "minADE@5", "minADE@20", "minFDE@1", "minFDE@3", "minFDE@5", "minFDE@20",
           "history_error", "pred_history_error"]


def parameter_counts(budget: str) -> dict[str, int]:
    """Parameters of each model at a budget's widths (TUTR with the Hotel fold's 90 modes)."""
    import numpy as np
    from egotraj_bench.predictors.cofe import CoFENet

    from egotraj_bench.registry import make_predictor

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
    parser.add_argument("--results-dir", type=Path, default=RESULTS)
    parser.add_argument("--table-only", action="store_true", help="print the table of existing records")
    parser.add_argument("--markdown", action="store_true", help="print the table as markdown")
    args = parser.parse_args()

    import torch

    if args.threads:
        torch.set_num_threads(args.threads)
    import egotraj_bench as eb

    for budget in ("paper", args.budget):
        print(f"parameters at the {budget} widths:", parameter_counts(budget), flush=True)
    names = [n for n in args.names.split(",") if n]
    options = {"data_dir": args.data_dir}
    started = time.perf_counter()
    if args.table_only:
        frame = eb.evaluate(args.benchmark, names, results_dir=args.results_dir, budget=args.budget,
                            benchmark_options=options, progress=False)
    else:
        for name in names:  # one at a time, so each record is written as soon as it exists
            t = time.perf_counter()
            eb.evaluate(args.benchmark, [name], results_dir=args.results_dir, budget=args.budget,
                        benchmark_options=options, progress=True)
            print(f"{name}: {time.perf_counter() - t:.0f} s", flush=True)
        frame = eb.evaluate(args.benchmark, names, results_dir=args.results_dir, budget=args.budget,
                            benchmark_options=options, progress=False)
    shown = [c for c in ["predictor", *COLUMNS, "elapsed_s"] if c in frame.columns]
    if args.markdown:
        table = frame[shown].astype(object).where(frame[shown].notna(), None)
        print(table.to_markdown(index=False, floatfmt=".3f", missingval=""))
    else:
        print(frame[shown].to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    print(f"total {time.perf_counter() - started:.0f} s")


if __name__ == "__main__":
    main()
