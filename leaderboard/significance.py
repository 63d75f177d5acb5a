"""Is a gap between two predictors real? Paired bootstrap over the same test agents.

Two rows are compared on one benchmark through their per-agent errors (saved beside each
record, `records.write_per_agent`): the difference A - B per agent (seed means per agent
where a row has several seeds), its mean, and a 95% percentile bootstrap interval of that
mean that resamples the agents and, where a row has several seeds, its seeds (fixed
bootstrap seed; `fold_average_interval`). Both rows must have scored the same agents (same
test data checksum). An interval that contains 0 is a tie.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from egotraj_bench.leaderboard.aggregate import AggregationError

from egotraj_bench.records import read_per_agent

CONFIDENCE = 0.95
RESAMPLES = 2000
BOOTSTRAP_SEED = 0
# Pairs the leaderboard tests where both have per-agent files: the paper's claims, then
# the classical predictors against each other (they always have files).
MAIN_PAIRS = (
    ("biflow", "moflow"),
    *((f"{base}+cofe", base) for base in ("vrnn", "ac-vrnn", "sgnet", "tutr", "moflow", "biflow")),
    ("kalman", "cv"), ("interp-cv", "cv"),
)


class CompareError(AggregationError):
    """Two rows that cannot be compared (no per-agent files, other agents, unknown name)."""


@dataclass
class Comparison:
    a: str
    b: str
    benchmark: str
    metric: str
    agents: int
    seeds_a: int
    seeds_b: int
    mean_a: float
    mean_b: float
    diff: float
    low: float
    high: float

    @property
    def verdict(self) -> str:
        if self.low <= 0 <= self.high:
            return "tie"
        return f"{self.a} lower" if self.diff < 0 else f"{self.b} lower"


def _seed_rows(part: np.ndarray) -> np.ndarray:
    """Per-agent errors as [seeds, agents] float64 (a 1-d array is one seed)."""
    part = np.asarray(part, dtype=np.float64)
    return part[None] if part.ndim == 1 else part


def resampled_averages(folds: list[dict[str, np.ndarray]], groups: dict[str, str] | None = None,
                       resamples: int = RESAMPLES, seed: int = BOOTSTRAP_SEED) -> dict[str, np.ndarray]:
    """Bootstrap replicates [resamples] of each named array's suite AVG: the mean over folds
    of its mean over the fold's agents (and seeds), every fold weighing the same.

    `folds[i][name]` holds per-agent errors `[seeds, agents]` (or `[agents]`, one seed); in
    one fold every array scores the same agents in the same order. Each resample draws the
    agents of each fold with replacement once, for every array (a paired test), and, for an
    array with several seeds, its seeds with replacement, once per fold for all arrays of
    one `groups` label (one predictor scored at two K is one set of training runs); other
    labels draw apart (seed 0 of two predictors is no pair). With 3 seeds the seed part is
    a little narrow: a bootstrap of n units keeps (n-1)/n of their variance.
    """
    groups = groups or {}
    names = list(folds[0]) if folds else []
    rng = np.random.default_rng(seed)
    out = {name: np.zeros(resamples) for name in names}
    for fold in folds:
        arrays = {name: _seed_rows(fold[name]) for name in names}
        agents = {a.shape[1] for a in arrays.values()}
        if len(agents) != 1 or min(agents) < 2 or any(a.ndim != 2 or not len(a) for a in arrays.values()):
            raise CompareError("paired errors need the same agents (>= 2) in every array of a fold, got "
                               + ", ".join(f"{name} {a.shape}" for name, a in arrays.items()))
        for label in set(groups.values()):
            if len({len(a) for name, a in arrays.items() if groups.get(name) == label}) > 1:
                raise CompareError(f"the arrays of group {label!r} share one seed draw but hold different seed counts")
        count_agents = agents.pop()
        chunk = max(1, 2_000_000 // count_agents)  # resamples drawn at once: bounded memory for big folds
        for start in range(0, resamples, chunk):
            count = min(start + chunk, resamples) - start
            weights: dict[str, np.ndarray] = {}  # per group label: this chunk's seed draw
            for name, array in arrays.items():
                label = groups.get(name, name)
                if len(array) > 1 and label not in weights:
                    draws = rng.multinomial(len(array), np.full(len(array), 1 / len(array)), size=count)
                    weights[label] = draws / len(array)
            picked = rng.integers(0, count_agents, size=(count, count_agents))
            for name, array in arrays.items():
                rows = np.broadcast_to(array[0], (count, count_agents)) if len(array) == 1 else \
                    weights[groups.get(name, name)] @ array
                out[name][start:start + count] += np.take_along_axis(rows, picked, axis=1).mean(axis=1) / len(folds)
    return out


def fold_average(parts: list[np.ndarray]) -> float:
    """The suite AVG of per-agent errors: mean over folds of the mean over seeds and agents."""
    return float(np.mean([_seed_rows(p).mean() for p in parts]))


def fold_average_interval(a_parts: list[np.ndarray], b_parts: list[np.ndarray], confidence: float = CONFIDENCE,
                          resamples: int = RESAMPLES, seed: int = BOOTSTRAP_SEED) -> tuple[float, float, float]:
    """(AVG of a - AVG of b, low, high): the paired percentile bootstrap of a suite AVG gap,
    every fold weighing the same (one fold: a single benchmark); `resampled_averages` says
    what is drawn. Each part is one fold's per-agent errors, `[agents]` or `[seeds, agents]`.
    Per fold, not pooled: in a mean pooled over agents Univ's 80,000 agents would outvote the
    other four folds."""
    if not a_parts or len(a_parts) != len(b_parts):
        raise CompareError(f"need the same folds on both sides, got {len(a_parts)} and {len(b_parts)}")
    folds = [{"a": a, "b": b} for a, b in zip(a_parts, b_parts, strict=True)]
    replicates = resampled_averages(folds, resamples=resamples, seed=seed)
    low, high = np.quantile(replicates["a"] - replicates["b"], [(1 - confidence) / 2, (1 + confidence) / 2])
    return fold_average(a_parts) - fold_average(b_parts), float(low), float(high)


def _rows_of(long: pd.DataFrame, name: str) -> pd.DataFrame:
    """Records of one row label, or of a predictor name with one row."""
    hit = long[long["row"] == name]
    if hit.empty:
        hit = long[long["predictor"] == name]
        labels = sorted(hit["row"].unique())
        if len(labels) > 1:
            raise CompareError(f"{name} has several settings ({', '.join(labels)}); name one of them")
    if hit.empty:
        raise CompareError(f"no records of {name!r} (rows: {', '.join(sorted(long['row'].unique()))})")
    return hit


def per_agent_errors(rows: pd.DataFrame, metric: str) -> np.ndarray:
    """[seeds, agents]: one metric's per-agent errors of each of a cell's records (all need
    per-agent files)."""
    arrays = []
    for record in rows.to_dict("records"):
        if not record["per_agent"] or not isinstance(record["path"], str):
            raise CompareError(f"{record['row']} on {record['benchmark']} seed {record['seed']} has no per-agent "
                               "file (records from before per-agent saving: rerun the job)")
        values = read_per_agent({"per_agent": record["per_agent"]}, Path(record["path"]))
        if metric not in values:
            raise CompareError(f"{record['path']}: no per-agent {metric} (has {', '.join(sorted(values))})")
        arrays.append(values[metric])
    if len({len(a) for a in arrays}) > 1:
        raise CompareError(f"{rows['row'].iloc[0]}: seeds scored different numbers of agents")
    return np.stack(arrays)


def compare(long: pd.DataFrame, a: str, b: str, benchmark: str | None = None, k: int = 20,
            metrics: tuple[str, ...] = ("minADE", "minFDE")) -> list[Comparison]:
    """A vs B on one benchmark (or on every benchmark both have), per metric."""
    rows_a, rows_b = _rows_of(long, a), _rows_of(long, b)
    shared = sorted(set(rows_a["benchmark"]) & set(rows_b["benchmark"]))
    if benchmark is not None:
        if benchmark not in shared:
            raise CompareError(f"{a} and {b} do not both have records on {benchmark} "
                               f"(both have: {', '.join(shared) or 'none'})")
        shared = [benchmark]
    if not shared:
        raise CompareError(f"{a} and {b} share no benchmark")
    out = []
    for bench in shared:
        cell_a, cell_b = rows_a[rows_a["benchmark"] == bench], rows_b[rows_b["benchmark"] == bench]
        data = set(cell_a["data"]) | set(cell_b["data"])
        if len(data) > 1 or "" in data:
            raise CompareError(f"{a} and {b} on {bench} scored different test data (checksums "
                               f"{', '.join(sorted(d[:8] or '?' for d in data))}); a paired test needs the same agents")
        for metric in metrics:
            name = f"{metric}@{k}"
            errors_a, errors_b = per_agent_errors(cell_a, name), per_agent_errors(cell_b, name)
            if errors_a.shape[1] != errors_b.shape[1]:
                raise CompareError(f"{a} and {b} on {bench}: {errors_a.shape[1]} and {errors_b.shape[1]} agents")
            diff, low, high = fold_average_interval([errors_a], [errors_b])
            out.append(Comparison(str(cell_a["row"].iloc[0]), str(cell_b["row"].iloc[0]), bench, name,
                                  errors_a.shape[1], len(errors_a), len(errors_b), float(errors_a.mean()),
                                  float(errors_b.mean()), diff, low, high))
    return out


def comparison_rows(found: list[Comparison]) -> list[list[str]]:
    return [[c.a, c.b, c.benchmark, c.metric, str(c.agents), f"{c.seeds_a}/{c.seeds_b}",
             f"{c.diff:+.3f} [{c.low:+.3f}, {c.high:+.3f}]", c.verdict] for c in found]


COMPARISON_HEADER = ["A", "B", "Benchmark", "Metric", "Agents", "Seeds", "A − B [95% CI] (m)", "Verdict"]


def step_pairs(long: pd.DataFrame, predictors: Sequence[str], k_list: Sequence[int]
               ) -> tuple[list[Comparison], list[str]]:
    """Each predictor against the one before it (an ablation's steps, in its order), per
    benchmark and K, on minADE at the K every record's per-agent file holds; and the steps
    that could not be paired, with why."""
    found: list[Comparison] = []
    lacking: list[str] = []
    present = [name for name in predictors if (long["predictor"] == name).any()]
    held = [set(entry["keys"]) if isinstance(entry, dict) and entry else set() for entry in long["per_agent"]]
    paired_k = [k for k in k_list if all(f"minADE@{k}" in keys for keys in held)]
    for before, after in zip(present[:-1], present[1:], strict=True):
        for bench in sorted(long["benchmark"].unique()):
            try:
                for k in paired_k:
                    found.extend(compare(long, after, before, bench, k, ("minADE",)))
            except CompareError as error:
                lacking.append(f"{after} vs {before} on {bench}: {error}")
    return found, lacking


def main_pairs(long: pd.DataFrame, k: int = 20) -> tuple[list[Comparison], list[str]]:
    """The MAIN_PAIRS wherever both have per-agent files; and the pairs that lack them."""
    found: list[Comparison] = []
    lacking: list[str] = []
    for a, b in MAIN_PAIRS:
        cells_a, cells_b = long[long["predictor"] == a], long[long["predictor"] == b]
        shared = sorted(set(cells_a["benchmark"]) & set(cells_b["benchmark"]))
        if not shared:
            continue
        missing = []
        for bench in shared:
            both = pd.concat([cells_a[cells_a["benchmark"] == bench], cells_b[cells_b["benchmark"] == bench]])
            if not all(isinstance(e, dict) and e for e in both["per_agent"]) or \
                    not all(isinstance(path, str) for path in both["path"]):
                missing.append(bench)
                continue
            if both["row"].nunique() != 2:
                continue
            found.extend(compare(long, both["row"].iloc[0], both["row"].iloc[-1], bench, k, ("minADE",)))
        if missing:
            lacking.append(f"{a} vs {b} ({len(missing)} benchmark{'s' if len(missing) > 1 else ''}: "
                           f"{', '.join(missing)})")
    return found, lacking


def is_builtin(predictor: str) -> bool:
    """Whether a predictor is one of the package's own models (or a variant of one); a name
    registered by the user, by a plugin, or not registered here (a scored predictions file) is not."""
    from egotraj_bench.registry import predictor_registry

    if predictor not in predictor_registry.ids():
        return False
    target = predictor_registry.spec(predictor).target
    module = target.partition(":")[0] if isinstance(target, str) else getattr(target, "__module__", "")
    return module == "egotraj_bench.predictors" or module.startswith("egotraj_bench.predictors.")


def own_pairs(long: pd.DataFrame, k: int = 20) -> tuple[list[Comparison], list[str]]:
    """Each row of a predictor that is not built in (yours) against the best other row on
    each benchmark it was scored on (lowest minADE@k among rows on the same test data); and
    the pairs that could not be tested, with why."""
    found: list[Comparison] = []
    lacking: list[str] = []
    metric = f"minADE@{k}"
    if long.empty or metric not in long.columns:
        return found, lacking
    own_rows = [row for row in dict.fromkeys(long["row"])
                if not is_builtin(str(long.loc[long["row"] == row, "predictor"].iloc[0]))]
    for row in own_rows:
        mine = long[long["row"] == row]
        for bench in sorted(mine["benchmark"].unique()):
            others = long[(long["benchmark"] == bench) & (long["row"] != row)
                          & long["data"].isin(set(mine.loc[mine["benchmark"] == bench, "data"]))]
            means = others.groupby("row")[metric].mean().dropna()
            if means.empty:
                lacking.append(f"{row} on {bench}: no other predictor scored the same test data")
                continue
            best = str(means.idxmin())
            try:
                found.extend(compare(long, row, best, bench, k, ("minADE",)))
            except CompareError as error:
                lacking.append(f"{row} vs {best} on {bench}: {error}")
    return found, lacking
