"""The VRNN family's `cpu-converged` schedule, varied: why `vrnn` / `ac-vrnn` wait longer.

Each variant is the predictor with only its `cpu-converged` budget changed, under its own
name so its records and checkpoints stay apart. Notes and results: experiments/vrnn-schedule.md;
records: leaderboard/studies/vrnn-schedule/.

    egotraj-bench evaluate --import experiments/vrnn_schedule.py \\
        -p vrnn-p6-v300 ac-vrnn-p6-v300 -b EgoSim-ETH-ETH-v1 --seeds 0 1 2 \\
        --budget cpu-converged --stratify --results-dir leaderboard/studies/vrnn-schedule

The variants start from the shared rule (`training.converged` with its defaults), which is
what both predictors used before this study.
"""

from __future__ import annotations

from typing import Any

from egotraj_bench.predictors.ac_vrnn import ACVRNN, AVRNN_BUDGETS
from egotraj_bench.predictors.training import converged
from egotraj_bench.predictors.vrnn import VRNN, VRNN_BUDGETS

from egotraj_bench.registry import register_predictor

VARIANTS: dict[str, tuple[dict[str, Any], dict[str, Any]]] = {
    # suffix: (changes to the `cpu` budget, changes to the stopping rule)
    "lr5e-4": ({"lr": 5e-4}, {}),
    "p6": ({}, {"patience": 6, "plateau_patience": 3}),
    "p6-v300": ({}, {"patience": 6, "plateau_patience": 3, "val_scenes": 300}),  # what ships now
    "p6-pp2-v300": ({}, {"patience": 6, "plateau_patience": 2, "val_scenes": 300}),
}

for base, budgets in ((VRNN, VRNN_BUDGETS), (ACVRNN, AVRNN_BUDGETS)):
    for suffix, (cpu, rule) in VARIANTS.items():
        name = f"{base.name}-{suffix}"
        schedule = converged({**budgets["cpu"], **cpu}, **rule)
        cls = type(name.replace("-", "_"), (base,), {"name": name, "budgets": {**budgets, "cpu-converged": schedule}})
        register_predictor(name)(cls)
