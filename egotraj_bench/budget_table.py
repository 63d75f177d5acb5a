"""Training budgets defined outside the model modules: the schedule study's and `cpu-v2`, one flat table.

A model module's own budgets (`paper`, `cpu`, `cpu-converged`, `test`) are part of its source,
which the job key's code fingerprint hashes, so editing one re-keys its jobs. A budget defined
here is not in that source; so a job that uses one carries, in its identity, the budget's full
resolved settings and the sha256 of every row of that budget name, every family's and the CoFE
stage's (`rows_sha256`; `jobs.resolve`, `identity["budget_settings"]`): editing a row of a
budget gives that budget's jobs new keys, never a reused record, while adding a budget (or
editing another) leaves them alone. Jobs of the modules' own budgets carry no such entry and
keep their keys byte for byte.

Each row derives one budget of one model family from a budget of its module, named by the
class's `name`, with some settings changed. `install(cls)` adds a class's rows to its
`budgets` when the registry loads the class (`builtin.py` registers it as a load hook), so
`make_predictor("vrnn").fit(..., budget="study-cosine")` and `egotraj-bench run` find them.
Nothing here imports torch or a model.

The study (issue 40, experiments/schedule-study.md) compares, per family, `cpu-converged`
(constant LR halved on plateaus, early stopping) with a fixed number of the same half-epochs:

- `study-cosine`: warmup (5%) then cosine decay to a floor of 1/100 of the LR, no early
  stopping, about half the half-epochs `cpu-converged` ran in the committed records (the wall
  time target), validation on the same fixed subset, best epoch kept;
- `study-cosine-ema`: the same, validated and selected with EMA weights (decay 0.995, as the
  official BiFlow code trains);
- `study-cosine-fullval`: the same as `study-cosine`, validated on every val scene (less
  noise from the subset; the sampling noise is already fixed: `val_seed` reseeds it);
- `study-long`: `study-cosine` with 4x the half-epochs, the reference of where a family converges;
- `study-cosine-2x`: `study-cosine` with 2x the half-epochs, about cpu-converged's median (the 1x
  run stays far above cpu-converged for most families on one benchmark or both: their val curves
  still fall when the cosine reaches its floor).

`cpu-v2`, the v2 leaderboard's budget, is what the study's rule chose (experiments/schedule-study.md,
"How cpu-v2 is chosen", written before any whole-val score was read): `study-cosine-2x` for every
family (1x was more than 3% worse than 2x on the whole val split of one benchmark or both), with
each family's validation window (`val_last_frac`: the last 20% for SGNet and the flows, the last
half for AC-VRNN, every epoch for VRNN and TUTR, whose curves had a best epoch too early for a
window), and no EMA (its arm scored above the raw weights on both benchmarks for every family).
"""

from __future__ import annotations

import copy
import hashlib
import json
import sys
from dataclasses import dataclass, field
from typing import Any

FAMILIES = ("vrnn", "ac-vrnn", "sgnet", "tutr", "moflow", "biflow")
BASE = "cpu-converged"  # the module budget every row here derives from


@dataclass(frozen=True)
class BudgetRow:
    """One budget of one family: `base` (a budget of the family's module) with `changes`."""

    budget: str
    family: str  # the class's `name` (`cofe-module`: the CoFE stage of the `pre` mode)
    base: str
    changes: dict[str, Any] = field(default_factory=dict)


# Fixed schedule: no early stopping, no plateau halving, warmup then cosine to the floor.
COSINE = {"patience": None, "plateau_patience": None, "min_improvement": 0.0, "warmup_frac": 0.05,
          "warmup_start_factor": 0.01}
EMA = {"ema_decay": 0.995, "eval_ema": True}
# Half-epochs of `study-cosine` per family (those of `cpu-converged`: 75 steps for the recurrent
# models and TUTR, 60 for SGNet, 40 for the flows): about half the median `epochs_run` of the
# committed cpu-converged records on EgoSim-ETH-Hotel-v1 and EgoSim-Crowd-v1 (VRNN 18/11, AC-VRNN
# 17/9, SGNet 23/31, TUTR 19/18, MoFlow 29/16, BiFlow 30/35).
EPOCHS = {"vrnn": 10, "ac-vrnn": 10, "sgnet": 12, "tutr": 10, "moflow": 14, "biflow": 14}
# The floor: 1/100 of each family's LR (2e-3 for the VRNNs, 1e-3 for the others).
FLOOR = {"vrnn": 2e-5, "ac-vrnn": 2e-5, "sgnet": 1e-5, "tutr": 1e-5, "moflow": 1e-5, "biflow": 1e-5}
LONG = 4  # study-long: this many times the half-epochs of study-cosine
DOUBLE = 2  # study-cosine-2x
# cpu-v2's validation window per family (the study's rule; None: validate every epoch)
V2_WINDOW = {"vrnn": None, "ac-vrnn": 0.5, "sgnet": 0.2, "tutr": None, "moflow": 0.2, "biflow": 0.2}


def _rows() -> tuple[BudgetRow, ...]:
    rows: list[BudgetRow] = []
    for family in FAMILIES:
        cosine = {**COSINE, "epochs": EPOCHS[family], "min_lr": FLOOR[family]}
        rows += [
            BudgetRow("study-cosine", family, BASE, cosine),
            BudgetRow("study-cosine-ema", family, BASE, {**cosine, **EMA}),
            BudgetRow("study-cosine-fullval", family, BASE, {**cosine, "val_max_scenes": None}),
            BudgetRow("study-long", family, BASE, {**cosine, "epochs": LONG * EPOCHS[family]}),
            BudgetRow("study-cosine-2x", family, BASE, {**cosine, "epochs": DOUBLE * EPOCHS[family]}),
            BudgetRow("cpu-v2", family, BASE, {**cosine, "epochs": DOUBLE * EPOCHS[family],
                                               **({"val_last_frac": V2_WINDOW[family]} if V2_WINDOW[family] else {})}),
        ]
    # CoFE's `pre` mode (MoFlow/BiFlow + CoFE) trains its CoFE stage with the same budget name;
    # it keeps the stage of today's cpu-converged (only the base model's schedule is studied).
    rows += [BudgetRow(budget, "cofe-module", BASE) for budget in dict.fromkeys(row.budget for row in rows)]
    return tuple(rows)


BUDGETS: tuple[BudgetRow, ...] = _rows()
NAMES: tuple[str, ...] = tuple(dict.fromkeys(row.budget for row in BUDGETS))


class BudgetTableError(ValueError):
    """A row that cannot be installed (unknown base, or a clash with a module's own budget)."""


def rows_sha256(budget: str) -> str:
    """sha256 of every row of one budget name (family, base and changes, in table order): part
    of the identity of that budget's jobs, so an edit of any of its rows re-keys them, the CoFE
    stage's included (a wrapper's own `budgets` do not show its stage's settings)."""
    rows = [{"family": r.family, "base": r.base, "changes": r.changes} for r in BUDGETS if r.budget == budget]
    return hashlib.sha256(_canonical(rows).encode()).hexdigest()


def settings_of(row: BudgetRow, budgets: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """A row's full settings: its base budget with its changes (the `model` entry is the base's)."""
    if row.base not in budgets:
        raise BudgetTableError(f"budget {row.budget!r} of {row.family!r} derives from {row.base!r}, "
                               f"which {row.family} does not define (its budgets: {', '.join(budgets)})")
    return {**copy.deepcopy(budgets[row.base]), **copy.deepcopy(row.changes)}


def install(target: Any) -> None:
    """Add the table's rows of a loaded class, and of the other classes of its module (CoFE's
    `CoFEModule`), to their `budgets` (matched on the class's `name`); idempotent. MoFlow and
    BiFlow share one `budgets` dict, so their rows must agree (they do)."""
    module = sys.modules.get(getattr(target, "__module__", "") or "")
    classes = [target, *(value for value in vars(module).values() if isinstance(value, type))] if module else [target]
    for cls in dict.fromkeys(classes):
        _install_class(cls)


def _install_class(cls: Any) -> None:
    budgets = getattr(cls, "budgets", None)
    family = getattr(cls, "name", None)
    if not isinstance(budgets, dict) or family is None:
        return
    for row in BUDGETS:
        if row.family != family:
            continue
        settings = settings_of(row, budgets)
        present = budgets.get(row.budget)
        if present is not None and _canonical(present) != _canonical(settings):
            raise BudgetTableError(f"{family} already has a budget {row.budget!r} with other settings; "
                                   f"rename the row of egotraj_bench/budget_table.py or the module's budget")
        budgets[row.budget] = settings


def identities(predictor: Any) -> dict[str, dict[str, Any]]:
    """For every budget of this table that `predictor` has: what enters its jobs' identity
    (the budget's settings as the predictor resolves them, and the sha256 of the budget's rows)."""
    budgets = getattr(predictor, "budgets", None)
    if not isinstance(budgets, dict):
        return {}
    return {name: {"settings": json.loads(_canonical(budgets[name])), "rows_sha256": rows_sha256(name)}
            for name in NAMES if name in budgets}


def describe(budget: str) -> str:
    """One line per family: what the budget changes against its base."""
    rows = [row for row in BUDGETS if row.budget == budget and row.changes]
    return "\n".join(f"  {row.family}: {row.base} with " + ", ".join(f"{k}={v}" for k, v in row.changes.items())
                     for row in rows)


def _canonical(settings: Any) -> str:
    return json.dumps(settings, sort_keys=True, default=str)
