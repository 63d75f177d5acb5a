"""Is a gap between two predictors real? Paired bootstrap over the same test agents.

Two rows are compared on one benchmark through their per-agent errors (saved beside each
record, `records.write_per_agent`): the difference A - B per agent (seed means per agent
where a row has several seeds), its mean, and a 95% percentile bootstrap interval of that
mean that resamples the agents and, where a row has several seeds, its seeds (fixed
bootstrap seed; `fold_average_interval`). Both rows must have scored the same agents (same
test data checksum). An interval that contains 0 is a tie.
"""

from __future__ import annotations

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


def fold_average_interval(a_parts: list[np.ndarray], b_parts: list[np.ndarray], confidence: float = CONFIDENCE,
                          resamples: int = RESAMPLES, seed: int = BOOTSTRAP_SEED) -> tuple[float, float, float]:
    """(mean over folds of the mean of a - b, low, high): the paired percentile bootstrap of
    a suite AVG, where every fold weighs the same (one fold: a single benchmark).

    Each part is one fold's per-agent errors, `[agents]` for one seed or `[seeds, agents]`.
    Agents are resampled within each fold, so the interval is about the AVG the tables print,
    not a mean pooled over agents (in which Univ's 80,000 agents would outvote the other four
    folds). Where a side has several seeds, each resample also draws that side's seeds with
    replacement, per fold and side (seed 0 of two predictors is no pair), so the interval
    holds the spread between training runs as well as that of the test agents. With 3 seeds
    that part is still a little narrow (a bootstrap of n units keeps (n-1)/n of the variance).
    """
    if not a_parts or len(a_parts) != len(b_parts):
        raise CompareError(f"need the same folds on both sides, got {len(a_parts)} and {len(b_parts)}")
    folds = []
    for a, b in zip(a_parts, b_parts, strict=True):
        a, b = _seed_rows(a), _seed_rows(b)
        if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1] or a.shape[1] < 2 or not len(a) or not len(b):
            raise CompareError(f"paired errors need the same agents (>= 2) on both sides, got {a.shape} and {b.shape}")
        folds.append((a, b))
    rng = np.random.default_rng(seed)
    averages = np.zeros(resamples)
    for a, b in folds:
        agents = a.shape[1]
        chunk = max(1, 2_000_000 // agents)  # resamples drawn at once: bounded memory for big folds
        for start in range(0, resamples, chunk):
            count = min(start + chunk, resamples) - start
            if len(a) == 1 and len(b) == 1:
                diffs = np.broadcast_to(a[0] - b[0], (count, agents))
            else:  # per resample, each side's seed mean over a draw of its seeds with replacement
                weights_a = rng.multinomial(len(a), np.full(len(a), 1 / len(a)), size=count) / len(a)
                weights_b = rng.multinomial(len(b), np.full(len(b), 1 / len(b)), size=count) / len(b)
                diffs = weights_a @ a - weights_b @ b
            picked = rng.integers(0, agents, size=(count, agents))
            averages[start:start + count] += np.take_along_axis(diffs, picked, axis=1).mean(axis=1) / len(folds)
    low, high = np.quantile(averages, [(1 - confidence) / 2, (1 + confidence) / 2])
    return float(np.mean([(a.mean(axis=0) - b.mean(axis=0)).mean() for a, b in folds])), float(low), float(high)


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


def per_agent_means(rows: pd.DataFrame, metric: str) -> tuple[np.ndarray, int]:
    """Per-agent seed means of one metric over a cell's records, and how many seeds."""
    errors = per_agent_errors(rows, metric)
    return errors.mean(axis=0), len(errors)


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
