"""Is a gap between two predictors real? Paired bootstrap over the same test agents.

Two rows are compared on one benchmark through their per-agent errors (saved beside each
record, `records.write_per_agent`): the difference A - B per agent (seed means per agent
where a row has several seeds), its mean, and a 95% percentile bootstrap interval of that
mean (`scipy.stats.bootstrap`, resampling agents, fixed seed). Both rows must have scored
the same agents (same test data checksum). An interval that contains 0 is a tie.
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


def paired_interval(a: np.ndarray, b: np.ndarray, confidence: float = CONFIDENCE,
                    resamples: int = RESAMPLES, seed: int = BOOTSTRAP_SEED) -> tuple[float, float, float]:
    """(mean of a - b, low, high): paired percentile bootstrap over agents."""
    from scipy.stats import bootstrap

    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 1 or len(a) < 2:
        raise CompareError(f"paired errors need two 1-d arrays of one length >= 2, got {a.shape} and {b.shape}")
    result = bootstrap((a, b), lambda x, y, axis=-1: np.mean(x - y, axis=axis), paired=True, vectorized=True,
                       n_resamples=resamples, confidence_level=confidence, method="percentile",
                       random_state=np.random.default_rng(seed), batch=200)
    interval = result.confidence_interval
    return float(np.mean(a - b)), float(interval.low), float(interval.high)


def fold_average_interval(a_parts: list[np.ndarray], b_parts: list[np.ndarray], confidence: float = CONFIDENCE,
                          resamples: int = RESAMPLES, seed: int = BOOTSTRAP_SEED) -> tuple[float, float, float]:
    """(mean over folds of the mean of a - b, low, high): the paired percentile bootstrap of
    a suite AVG, where every fold weighs the same. Agents are resampled within each fold, so
    the interval is about the AVG the tables print, not a mean pooled over agents (in which
    Univ's 80,000 agents would outvote the other four folds)."""
    if not a_parts or len(a_parts) != len(b_parts):
        raise CompareError(f"need the same folds on both sides, got {len(a_parts)} and {len(b_parts)}")
    diffs = []
    for a, b in zip(a_parts, b_parts, strict=True):
        a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
        if a.shape != b.shape or a.ndim != 1 or len(a) < 2:
            raise CompareError(f"paired errors need two 1-d arrays of one length >= 2, got {a.shape} and {b.shape}")
        diffs.append(a - b)
    rng = np.random.default_rng(seed)
    averages = np.zeros(resamples)
    for d in diffs:
        chunk = max(1, 2_000_000 // len(d))  # resamples drawn at once: bounded memory for big folds
        for start in range(0, resamples, chunk):
            stop = min(start + chunk, resamples)
            averages[start:stop] += d[rng.integers(0, len(d), size=(stop - start, len(d)))].mean(axis=1) / len(diffs)
    low, high = np.quantile(averages, [(1 - confidence) / 2, (1 + confidence) / 2])
    return float(np.mean([d.mean() for d in diffs])), float(low), float(high)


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


def per_agent_means(rows: pd.DataFrame, metric: str) -> tuple[np.ndarray, int]:
    """Per-agent seed means of one metric over a cell's records (all need per-agent files)."""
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
    return np.mean(arrays, axis=0), len(arrays)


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
            values_a, seeds_a = per_agent_means(cell_a, name)
            values_b, seeds_b = per_agent_means(cell_b, name)
            if values_a.shape != values_b.shape:
                raise CompareError(f"{a} and {b} on {bench}: {len(values_a)} and {len(values_b)} agents")
            diff, low, high = paired_interval(values_a, values_b)
            out.append(Comparison(str(cell_a["row"].iloc[0]), str(cell_b["row"].iloc[0]), bench, name,
                                  len(values_a), seeds_a, seeds_b, float(values_a.mean()), float(values_b.mean()),
                                  diff, low, high))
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
