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

import numpy as np
import pandas as pd
from egotraj_bench.leaderboard.aggregate import AggregationError

CONFIDENCE = 0.95
SEED_TEST = "Welch t-test over the per-seed suite AVGs"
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


@dataclass
class SeedTest:
    """A seed-level test: training runs, not agents, as the unit (`seed_test`)."""

    estimate: float
    low: float
    high: float
    p: float
    df: float
    seeds: tuple[int, ...]  # per group: its number of seeds

    @property
    def excludes_zero(self) -> bool:
        return not self.low <= 0 <= self.high

    def text(self) -> str:
        p = "p < 0.001" if self.p < 0.001 else f"p {self.p:.3f}"
        return p


def seed_test(groups: Sequence[tuple[np.ndarray, np.ndarray]], estimate: float,
              confidence: float = CONFIDENCE) -> SeedTest | None:
    """Welch's t-test with training runs as the unit, for a statistic of the per-seed suite
    AVGs of independent groups of runs (one group: one row's seeds on one suite).

    Each group is `(values [seeds, q], gradient [q])`: its per-seed AVGs of q quantities and
    the statistic's derivative in their means. The statistic's variance is the delta method's
    sum over groups of var(values @ gradient) / seeds, its degrees of freedom Welch-Satterthwaite.
    For A - B on one metric (gradients +1 and -1) this is exactly Welch's two-sample t-test
    (`scipy.stats.ttest_ind(equal_var=False)`); for a relative gain the same test on the
    gain's linearisation. Why Welch and not an exact permutation test over the seed labels:
    with the run file's 3 + 3 seeds a permutation test has 20 relabellings, so its smallest
    two-sided p is 0.1 and it could never exclude 0 at 95%; Welch needs no equal variances
    (CoFE's runs spread differently from their base's). It assumes roughly normal per-seed
    AVGs, each a mean over thousands of agents. None when a group with spread has fewer than
    two seeds (no variance to estimate). A group whose seeds agree exactly (a deterministic
    predictor) adds no variance; when no group has any, the statistic is exact (p 0 or 1).
    """
    from scipy import stats

    variances, dfs, sizes = [], [], []
    for values, gradient in groups:
        values = np.asarray(values, dtype=np.float64)
        values = values[:, None] if values.ndim == 1 else values
        influence = values @ np.atleast_1d(np.asarray(gradient, dtype=np.float64))
        sizes.append(len(influence))
        if len(influence) >= 2 and np.ptp(influence) > 1e-12:
            variances.append(influence.var(ddof=1) / len(influence))
            dfs.append(len(influence) - 1)
        elif len(influence) < 2:
            return None
    variance = float(sum(variances))
    if variance <= 0:
        exact = 0.0 if abs(estimate) > 1e-12 else 1.0
        return SeedTest(estimate, estimate, estimate, exact, float("inf"), tuple(sizes))
    df = variance ** 2 / sum(v ** 2 / d for v, d in zip(variances, dfs, strict=True))
    se = variance ** 0.5
    half = float(stats.t.ppf((1 + confidence) / 2, df)) * se
    p = float(2 * stats.t.sf(abs(estimate) / se, df))
    return SeedTest(estimate, estimate - half, estimate + half, p, float(df), tuple(sizes))


def difference_seed_test(a: Sequence[float], b: Sequence[float]) -> SeedTest | None:
    """Welch's t-test of mean(a) - mean(b) over two rows' per-seed suite AVGs."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if not len(a) or not len(b):
        return None
    return seed_test([(a, np.ones(1)), (b, -np.ones(1))], float(a.mean() - b.mean()))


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


def _read_errors(path: str, sha256: str) -> dict[str, np.ndarray]:
    """A record's per-agent errors, read once per process (its sha256 is part of the key)."""
    from egotraj_bench.rows import read_errors

    return read_errors(path, sha256)


def per_agent_errors(rows: pd.DataFrame, metric: str) -> np.ndarray:
    """[seeds, agents]: one metric's per-agent errors of each of a cell's records (all need
    per-agent files)."""
    arrays = []
    for record in rows.to_dict("records"):
        if not record["per_agent"] or not isinstance(record["path"], str):
            raise CompareError(f"{record['row']} on {record['benchmark']} seed {record['seed']} has no per-agent "
                               "file (records from before per-agent saving: rerun the job)")
        values = _read_errors(record["path"], str(record["per_agent"].get("sha256", "")))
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


def row_type_rows(long: pd.DataFrame, found: list[Comparison]) -> list[list[str]]:
    """Per comparison with known row kinds (`rows.py`): A - B on each row type of the fold,
    with its rows, so an effect that lives on the ego rows (whose histories are clean) shows."""
    from egotraj_bench import rows

    out = []
    for c in found:
        cell_a = long[(long["row"] == c.a) & (long["benchmark"] == c.benchmark)]
        cell_b = long[(long["row"] == c.b) & (long["benchmark"] == c.benchmark)]
        first = cell_a.iloc[0]
        kinds = rows.kinds_of(first["path"], first["split"], first["data"])
        if kinds is None:
            continue
        diff = per_agent_errors(cell_a, c.metric).mean(axis=0) - per_agent_errors(cell_b, c.metric).mean(axis=0)
        if len(kinds) != len(diff):
            continue
        cells = []
        for index in range(len(rows.KINDS)):
            mask = kinds == index
            cells.append(f"{diff[mask].mean():+.3f} ({int(mask.sum())})" if mask.any() else "–")
        out.append([c.a, c.b, c.benchmark, c.metric, f"{c.diff:+.3f}", *cells])
    return out


ROW_TYPE_HEADER = ["A", "B", "Benchmark", "Metric", "All", "Ego (n)", "Non-ego complete (n)", "Incomplete (n)"]
