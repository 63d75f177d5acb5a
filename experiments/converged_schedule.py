"""The `cpu-converged` stopping rule, varied: why it waits 6 validated epochs, not 3.

Each variant is a shipped predictor with only its `cpu-converged` budget changed, built
from the first version of the rule (patience 3, LR halved after 2, at most 128 val scenes)
and registered under its own name so its records and checkpoints stay apart. Notes and
results: experiments/converged-schedule.md; records: leaderboard/studies/converged-schedule/.

    egotraj-bench evaluate --import experiments/converged_schedule.py \\
        -p vrnn-p6-v300 ac-vrnn-p6-v300 -b EgoSim-ETH-ETH-v1 --seeds 0 1 2 \\
        --budget cpu-converged --stratify --results-dir leaderboard/studies/converged-schedule
"""

from __future__ import annotations

from typing import Any

from egotraj_bench.predictors.ac_vrnn import ACVRNN
from egotraj_bench.predictors.biflow import BiFlow
from egotraj_bench.predictors.moflow import MoFlow
from egotraj_bench.predictors.sgnet import SGNet
from egotraj_bench.predictors.training import converged
from egotraj_bench.predictors.tutr import TUTR
from egotraj_bench.predictors.vrnn import VRNN

from egotraj_bench.registry import register_predictor

FIRST_RULE: dict[str, Any] = {"patience": 3, "plateau_patience": 2, "val_scenes": 128}
NOW = {"patience": 6, "plateau_patience": 3, "val_scenes": 300}  # the shipped rule

VARIANTS: dict[str, tuple[tuple[type, ...], dict[str, Any], dict[str, Any]]] = {
    # suffix: (predictors, changes to the `cpu` budget, changes to the first rule)
    "lr5e-4": ((VRNN, ACVRNN), {"lr": 5e-4}, {}),
    "p6": ((VRNN, ACVRNN), {}, {"patience": 6, "plateau_patience": 3}),
    "p6-v300": ((VRNN, ACVRNN), {}, NOW),
    "p6-pp2-v300": ((VRNN, ACVRNN), {}, {**NOW, "plateau_patience": 2}),
}
# For these `p6` is the shipped rule (NOW: up to 300 val scenes, 128 for MoFlow, whose `cpu`
# budget caps it), unlike the VRNN family's `p6` above; the names are the committed records'.
OTHERS_SUFFIX = "p6"
OTHERS = (MoFlow, TUTR, SGNet)
# The shipped rule with the epoch cap doubled: the flows reach the cap of 40 in about a third
# of their leaderboard records; do they stop by patience when allowed to go on, and how much
# do they gain? (Warm-up is a share of all epochs, so it doubles too, as it would in the budget.)
CAP_SUFFIX = "p6-cap80"
CAPPED = (MoFlow, BiFlow)


def register(base: type, suffix: str, cpu: dict[str, Any], rule: dict[str, Any]) -> None:
    name = f"{base.name}-{suffix}"
    budgets = base.budgets
    schedule = converged({**budgets["cpu"], **cpu}, **{**FIRST_RULE, **rule})
    cls = type(name.replace("-", "_"), (base,), {"name": name, "budgets": {**budgets, "cpu-converged": schedule}})
    register_predictor(name)(cls)


for _suffix, (_bases, _cpu, _rule) in VARIANTS.items():
    for _base in _bases:
        register(_base, _suffix, _cpu, _rule)
for _base in OTHERS:
    register(_base, OTHERS_SUFFIX, {}, NOW)
for _base in CAPPED:
    register(_base, CAP_SUFFIX, {}, {**NOW, "epochs": 80})
