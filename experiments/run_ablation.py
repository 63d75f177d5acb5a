"""BiFlow's ablation (the paper's table III) and its history target, with the `cpu` budget.

    python experiments/run_ablation.py --data-dir <data>/eth_ucy \
        [--benchmark EgoSim-ETH-Hotel-v0] [--threads 1] [--table-only]

Each variant is BiFlow with one switch changed, registered here under its own name so its
records and checkpoints stay apart: `biflow-no-social` (no cross-agent attention in the
encoder), `biflow-no-anchor` (no EgoAnchor / FiLM), `biflow-unshared` (a second encoder for
the history stream), `biflow-clean-target` (the history stream reconstructs the clean past,
as the paper says, instead of the noisy observation, as the released code does). Records go
to this folder; finished jobs are skipped on a rerun.
"""

from __future__ import annotations

import argparse
from pathlib import Path

RESULTS = Path(__file__).resolve().parents[1] / "leaderboard" / "ablation"
VARIANTS = {
    "biflow": {},
    "biflow-no-social": {"social_interaction": False},
    "biflow-no-anchor": {"ego_anchor": False},
    "biflow-unshared": {"shared_encoder": False},
    "biflow-clean-target": {"history_target": "clean"},
}
COLUMNS = ["minADE@1", "minADE@5", "minADE@20", "minFDE@1", "minFDE@5", "minFDE@20", "elapsed_s"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data-dir", required=True, help="folder holding the ETH-UCY splits/")
    parser.add_argument("--benchmark", default="EgoSim-ETH-Hotel-v0")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--table-only", action="store_true", help="print the markdown table of existing records")
    args = parser.parse_args()

    import torch

    if args.threads:
        torch.set_num_threads(args.threads)
    import egotraj_bench as eb
    from egotraj_bench.registry import predictor_registry

    for name, switches in VARIANTS.items():
        if switches:
            predictor_registry.register(name, "egotraj_bench.predictors.biflow:BiFlow", kwargs=switches, replace=True,
                                        summary=f"BiFlow ablation: {switches}")
    options = {"data_dir": args.data_dir}
    if not args.table_only:
        for name in VARIANTS:  # one at a time, so each record is written as soon as it exists
            eb.evaluate(args.benchmark, ["cv", name], results_dir=RESULTS, budget="cpu", benchmark_options=options)
    frame = eb.evaluate(args.benchmark, ["cv", *VARIANTS], results_dir=RESULTS, budget="cpu",
                        benchmark_options=options, progress=False)
    print(frame[["predictor", *COLUMNS]].to_markdown(index=False, floatfmt=".3f"))


if __name__ == "__main__":
    main()
