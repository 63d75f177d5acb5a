"""The paper's claims (`paper.CLAIMS`), each tested on the stand-in of the data it comes from.

A claim from T2FPV-ETH is tested on EgoSim-ETH (the newest version with learned records), one
from EgoTraj-TBD or Table III on EgoSim-Crowd, one the paper makes for both on both. Each
suite's test gives a verdict; the claim's verdict is theirs when they agree and **mixed** when
they do not (each suite's evidence is listed).

A paired suite test has two parts, and **confirmed** needs both to exclude 0 at 95% in the
paper's direction (**refuted**: both the other way; anything else **not significant**):

- the agents+seeds bootstrap (`significance.fold_average_interval`): the AVG over folds the
  tables print, each fold weighing the same, its agents and the seeds of cells with several
  resampled within the fold, on the rows the claim is about (`paper.Claim.rows`);
- a seed-level test with training runs as the unit (`significance.seed_test`, Welch's t on the
  per-seed suite AVGs: why Welch is said there). With 3 runs per side a bootstrap keeps only
  2/3 of the seed variance, so a verdict the bootstrap makes and the seed test does not is
  "decided by the seed count" and says so.

A claim about a magnitude ("by over 11%") is confirmed when both intervals exclude 0 and our
estimate reaches the paper's figure, refuted when both intervals lie below it. The degradation
and TBD-lower claims compare different agents, so they have the seed test only, per (predictor,
fold): worse when the seeds' interval lies above the other value, a tie otherwise (counted).
A claim about noise correction is tested on the rows that carry what it corrects (`rows.py`);
the evidence says when a fold's effect on all rows sits on rows the method cannot change.

Nothing is tuned to move a verdict: the claims, rows and thresholds are fixed here and in
`paper.py`, in code.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from egotraj_bench.leaderboard import paper
from egotraj_bench.leaderboard.aggregate import (
    fold_name,
    registry_members,
    suite_avg_per_seed,
)
from egotraj_bench.leaderboard.significance import (
    CONFIDENCE,
    CompareError,
    SeedTest,
    difference_seed_test,
    fold_average,
    fold_average_interval,
    per_agent_errors,
    resampled_averages,
    seed_test,
)

from egotraj_bench import rows

CLEAN_SUITE = "ETH-UCY-v0"
CLASSICAL = ("cv", "interp-cv", "kalman")
# The paper's data -> our stand-ins for it, newest first (the first with learned records is used).
STAND_INS = {paper.T2FPV: ("EgoSim-ETH-v2", "EgoSim-ETH-v1", "EgoSim-ETH-v0"),
             paper.TBD: ("EgoSim-Crowd-v2", "EgoSim-Crowd-v1", "EgoSim-Crowd-v0")}
PRIOR = tuple(name for name in paper.TABLE_II if name != "biflow")  # the paper's baselines (Table II)
SHARE = 0.5  # a fold's all-rows effect "sits on" rows a method cannot change when they carry more than this
ABLATION_STEPS = (  # Table III: (claim key, our row before, our row after)
    ("ablation-si", "moflow", "biflow-si"),
    ("ablation-ea", "biflow-si", "biflow-si-ea"),
    ("ablation-se", "biflow-si-ea", "biflow"),
)
VERDICTS = ("confirmed", "refuted", "not significant", "not measured", "mixed")


@dataclass
class SuiteTest:
    """One suite's test of a claim: the table's cells and the evidence under it."""

    suite: str
    rows: str
    bootstrap: str
    seeds: str
    verdict: str
    evidence: str


@dataclass
class Finding:
    claim: paper.Claim
    tests: list[SuiteTest] = field(default_factory=list)

    @property
    def verdict(self) -> str:
        """The suites' verdict where they agree, mixed where the measured ones disagree; a claim
        with a suite not measured is not measured (it is confirmed only where every suite is)."""
        measured = {t.verdict for t in self.tests if t.verdict != "not measured"}
        if len(measured) > 1:
            return "mixed"
        if not measured or len(measured) < len({t.verdict for t in self.tests}):
            return "not measured"
        return measured.pop()

    @property
    def suites(self) -> list[str]:
        return [t.suite for t in self.tests]


# ------------------------------------------------------------------------- the data
@dataclass
class Suite:
    """A stand-in: its name and folds, and the records on it (row metrics derived)."""

    name: str
    folds: tuple[str, ...]
    long: pd.DataFrame

    def cell(self, predictor: str, fold: str) -> pd.DataFrame:
        return one_row(self.long[self.long["benchmark"] == fold], predictor)

    def per_seed(self, predictor: str, columns: Sequence[str]) -> pd.DataFrame:
        """Per seed with every fold: the suite AVG of each column (one row per training run)."""
        cells = pd.concat([self.cell(predictor, fold) for fold in self.folds])
        present = [c for c in columns if c in cells.columns]
        if cells.empty or len(present) < len(columns) or cells[list(columns)].isna().any().any():
            return pd.DataFrame(columns=list(columns))
        return suite_avg_per_seed(cells, self.folds, list(columns))

    def has(self, predictor: str) -> bool:
        return all(not self.cell(predictor, fold).empty for fold in self.folds)


def one_row(long: pd.DataFrame, predictor: str, budgets: set[str] | None = None) -> pd.DataFrame:
    """The records of one predictor; with several settings, the one with most records, among
    those with one of `budgets` where it has any (the clean side of a comparison takes the
    ego-view side's budget, not an older schedule that has more records part-way through a run)."""
    found = long[long["predictor"] == predictor]
    if budgets is not None and found["budget"].fillna("").isin(budgets).any():
        found = found[found["budget"].fillna("").isin(budgets)]
    if found["row"].nunique() > 1:
        label = found["row"].value_counts().index[0]
        found = found[found["row"] == label]
    return found


def stand_in(long: pd.DataFrame, source: str) -> Suite | None:
    """The newest stand-in of `source` with learned records."""
    for name in STAND_INS[source]:
        folds = registry_members(name) or (name,)
        part = long[long["benchmark"].isin(folds)]
        if (~part["predictor"].isin(CLASSICAL)).any():
            return Suite(name, tuple(folds), part)
    return None


def suites_of(long: pd.DataFrame, claim: paper.Claim) -> list[Suite | str]:
    """The stand-ins a claim is tested on (a stand-in without records: its name)."""
    sources = [paper.T2FPV, paper.TBD] if claim.source == paper.BOTH else [claim.source]
    return [stand_in(long, source) or STAND_INS[source][0] for source in sources]


def column(metric: str, selection: str = "all") -> str:
    """`incomplete/minADE@20`: the record metric of a row selection."""
    return rows.SELECTIONS[selection][0] + metric


# ------------------------------------------------------------------ paired evidence
@dataclass
class Pair:
    """A - B on a suite AVG over a row selection: both tests and what they rest on."""

    a: str
    b: str
    metric: str
    selection: str
    value_a: float
    value_b: float
    diff: float
    low: float | None  # bootstrap, None without per-agent files or row kinds
    high: float | None
    agents: int
    seeds: str
    seed: SeedTest | None
    folds: list[str]
    breakdown: list[str]  # per fold, the all-rows effect by row type (where row kinds are known)
    carried: list[str]  # folds whose all-rows effect sits on rows outside the selection

    def bootstrap_text(self) -> str:
        """The table's cell, in the tables' precision (the evidence has three decimals)."""
        if self.low is None:
            return "no per-agent files"
        return f"{self.diff:+.2f} [{self.low:+.2f}, {self.high:+.2f}]"

    def seed_text(self) -> str:
        return "1 seed" if self.seed is None else self.seed.text()

    def verdict(self, expected_negative: bool = True) -> str:
        return two_tests(self.low, self.high, self.seed, expected_negative)

    def evidence(self) -> str:
        where = rows.SELECTION_TITLES[self.selection]
        text = (f"{self.a} {self.value_a:.3f} vs {self.b} {self.value_b:.3f} ({self.metric}, {where} rows); "
                f"{self.a} − {self.b} ")
        if self.low is None:
            text += f"{self.diff:+.3f} m (no paired bootstrap: {self.seeds})"
        else:
            text += (f"{self.diff:+.3f} [{self.low:+.3f}, {self.high:+.3f}] m (bootstrap over {self.agents} agents, "
                     f"{self.seeds})")
        text += "; " + seed_evidence(self.seed)
        if self.low is not None and (self.low > 0 or self.high < 0) and (self.seed is None or not self.seed.excludes_zero):
            text += "; the bootstrap excludes 0 and the seed test does not: decided by the seed count"
        if self.breakdown and self.selection != "all":
            text += "; per fold, all rows (ego / non-ego complete / incomplete): " + ", ".join(self.breakdown)
        if self.carried:
            text += "; " + "; ".join(self.carried)
        return text


def seed_evidence(test: SeedTest | None) -> str:
    if test is None:
        return "no seed test (a side with one seed)"
    if not np.isfinite(test.df):
        return f"seed test: every run alike, exact {test.estimate:+.3f}"
    return (f"Welch over per-seed AVGs ({'+'.join(map(str, test.seeds))} seeds) {test.estimate:+.3f} "
            f"[{test.low:+.3f}, {test.high:+.3f}], {test.text()}")


def two_tests(low: float | None, high: float | None, seed: SeedTest | None, expected_negative: bool = True) -> str:
    """Confirmed when the bootstrap and the seed test both exclude 0 the paper's way."""
    if low is None or seed is None:
        return "not significant"
    boot = "neg" if high < 0 else "pos" if low > 0 else "zero"
    runs = "neg" if seed.high < 0 else "pos" if seed.low > 0 else "zero"
    if boot != runs or boot == "zero":
        return "not significant"
    return "confirmed" if (boot == "neg") == expected_negative else "refuted"


def seeds_text(*sides: list[np.ndarray]) -> str:
    """`3/3 seeds`, `1-3/1 seeds`: per side, the seeds per fold it rests on."""
    spans = [(min(len(p) for p in parts), max(len(p) for p in parts)) for parts in sides]
    text = "/".join(str(low) if low == high else f"{low}-{high}" for low, high in spans)
    return f"{text} seed{'s' if max(high for _, high in spans) > 1 else ''}"


def fold_errors(suite: Suite, predictors: Sequence[str], metric: str
                ) -> tuple[list[list[np.ndarray]], list[np.ndarray | None]] | None:
    """Per predictor and fold its per-agent errors [seeds, agents], and per fold the row kinds
    (None where unknown); None when a cell or per-agent file is missing or the agents differ."""
    parts: list[list[np.ndarray]] = [[] for _ in predictors]
    kinds: list[np.ndarray | None] = []
    for fold in suite.folds:
        cells = [suite.cell(name, fold) for name in predictors]
        if any(c.empty for c in cells) or len({frozenset(c["data"]) for c in cells}) > 1:
            return None
        try:
            errors = [per_agent_errors(c, metric) for c in cells]
        except CompareError:
            return None
        if len({e.shape[1] for e in errors}) > 1:
            return None
        for mine, e in zip(parts, errors, strict=True):
            mine.append(e)
        first = cells[0].iloc[0]
        found = rows.kinds_of(first["path"], first["split"], first["data"])
        kinds.append(found if found is not None and len(found) == errors[0].shape[1] else None)
    return parts, kinds


def _breakdown(suite: Suite, a_parts: list[np.ndarray], b_parts: list[np.ndarray], kinds: list[np.ndarray | None],
               selection: str, total: float) -> tuple[list[str], list[str]]:
    """Per fold: A - B on all rows and per row type; and where the all-rows effect sits on rows
    outside `selection` (rows the method cannot change), with the fold's share of the AVG effect."""
    shown, carried = [], []
    chosen = rows.SELECTIONS[selection][1]
    for fold, a, b, kind in zip(suite.folds, a_parts, b_parts, kinds, strict=True):
        if kind is None:
            continue
        diff = a.mean(axis=0) - b.mean(axis=0)
        effect = float(diff.mean())
        parts = []
        outside = 0.0
        for index, name in enumerate(rows.KINDS):
            mask = kind == index
            parts.append(f"{diff[mask].mean():+.3f} (n={int(mask.sum())})" if mask.any() else "–")
            if name not in chosen and mask.any():
                outside += float(diff[mask].sum()) / len(diff)
        label = fold_name(fold, suite.name)
        shown.append(f"{label} {effect:+.3f} = {' / '.join(parts)}")
        if selection != "all" and abs(effect) >= 0.005 and outside / effect > SHARE:
            share = effect / len(suite.folds) / total if abs(total) > 1e-9 else float("nan")
            carried.append(f"on {label} {outside / effect:.0%} of the all-rows effect sits on rows the method cannot "
                           f"change ({' and '.join(rows.KIND_TITLES[k] for k in rows.KINDS if k not in chosen)}), and "
                           f"{label} carries {share:.0%} of the all-rows AVG effect")
    return shown, carried


_INTERVALS: dict[tuple, tuple[float, float, float]] = {}


def pair(suite: Suite, a: str, b: str, metric: str = "minADE@20", selection: str = "all") -> Pair | None:
    """A - B on the suite AVG of `metric` over `selection`'s rows, or None without both rows."""
    if not (suite.has(a) and suite.has(b)):
        return None
    name = column(metric, selection)
    per_a, per_b = suite.per_seed(a, [name]), suite.per_seed(b, [name])
    found = fold_errors(suite, [a, b], metric)
    test = difference_seed_test(per_a[name], per_b[name]) if len(per_a) and len(per_b) else None
    value_a = float(per_a[name].mean()) if len(per_a) else float("nan")
    value_b = float(per_b[name].mean()) if len(per_b) else float("nan")
    if found is None or (selection != "all" and any(k is None for k in found[1])):
        reason = "no per-agent files" if found is None else "no row kinds"
        return Pair(a, b, metric, selection, value_a, value_b, value_a - value_b, None, None, 0, reason, test,
                    list(suite.folds), [], [])
    (a_parts, b_parts), kinds = found
    selected = [(pa[:, rows.masks(k)[selection]], pb[:, rows.masks(k)[selection]]) if k is not None else (pa, pb)
                for pa, pb, k in zip(a_parts, b_parts, kinds, strict=True)]
    key = (tuple(sorted(pd.concat([suite.cell(name, f) for name in (a, b) for f in suite.folds])["path"])),
           a, b, metric, selection)
    if key not in _INTERVALS:  # one claim's pair is often another's: draw it once
        _INTERVALS[key] = fold_average_interval([s[0] for s in selected], [s[1] for s in selected])
    diff, low, high = _INTERVALS[key]
    total = fold_average(a_parts) - fold_average(b_parts)
    shown, carried = _breakdown(suite, a_parts, b_parts, kinds, selection, total)
    return Pair(a, b, metric, selection, fold_average([s[0] for s in selected]), fold_average([s[1] for s in selected]),
                diff, low, high, sum(s[0].shape[1] for s in selected), seeds_text(a_parts, b_parts), test,
                list(suite.folds), shown, carried)


def paired_test(suite: Suite, claim: paper.Claim, a: str, b: str, expected_negative: bool = True,
                metric: str = "minADE@20", note: str = "") -> SuiteTest:
    found = pair(suite, a, b, metric, claim.rows)
    where = rows.SELECTION_TITLES[claim.rows]
    if found is None:
        return SuiteTest(suite.name, where, "–", "–", "not measured", f"no full {suite.name} records of {a} and {b}")
    return SuiteTest(suite.name, where, found.bootstrap_text(), found.seed_text(), found.verdict(expected_negative),
                     found.evidence() + note)


# -------------------------------------------------------------- relative gains
def relative_gain(suite: Suite, better: str, base: str, metric: str) -> tuple[float, float, float, SeedTest | None] | None:
    """1 - AVG(better) / AVG(base) on all rows: the estimate, its bootstrap interval (agents and
    seeds drawn per fold) and the seed test on the gain's linearisation."""
    found = fold_errors(suite, [better, base], metric)
    per_b, per_m = suite.per_seed(better, [metric])[metric], suite.per_seed(base, [metric])[metric]
    if found is None or not len(per_b) or not len(per_m):
        return None
    (b_parts, m_parts), _ = found
    draws = resampled_averages([{"b": b, "m": m} for b, m in zip(b_parts, m_parts, strict=True)])
    gains = 1 - draws["b"] / draws["m"]
    low, high = np.quantile(gains, [(1 - CONFIDENCE) / 2, (1 + CONFIDENCE) / 2])
    big_b, big_m = fold_average(b_parts), fold_average(m_parts)
    estimate = 1 - big_b / big_m
    test = seed_test([(per_b.to_numpy(), np.array([-1 / big_m])), (per_m.to_numpy(), np.array([big_b / big_m ** 2]))],
                     estimate)
    return estimate, float(low), float(high), test


def magnitude_verdict(estimate: float, low: float, high: float, seed: SeedTest | None, margin: float) -> str:
    """Direction and size: confirmed when both intervals exclude 0 and the estimate reaches the
    paper's margin; refuted when both exclude 0 the other way or both lie below the margin."""
    if seed is None:
        return "not significant"
    if (low > 0 and seed.low > 0) and estimate >= margin:
        return "confirmed"
    if (high < 0 and seed.high < 0) or (high < margin and seed.high < margin):
        return "refuted"
    return "not significant"


def both_metrics(verdicts: Sequence[str]) -> str:
    """A claim on minADE and minFDE: refuted when one is, confirmed when both are."""
    return "refuted" if "refuted" in verdicts else "confirmed" if set(verdicts) == {"confirmed"} else \
        "not significant"


def p_cells(texts) -> str:
    """`p 0.016/0.038` for the table (one p per metric); a seed count that gives no p is said once."""
    texts = list(texts)
    if len(set(texts)) == 1 and not texts[0].startswith("p "):
        return texts[0]  # "1 seed", not "p 1 seed/1 seed"
    return "p " + "/".join(t.removeprefix("p ").replace("< 0.001", "<.001") for t in texts)


def percent(value: float) -> str:
    return f"{value * 100:+.1f}%"


def interval_percent(estimate: float, low: float, high: float) -> str:
    return f"{estimate * 100:+.1f}% [{low * 100:+.1f}, {high * 100:+.1f}]"


# --------------------------------------------------------------- K = 1 in context
def best_classical(suite: Suite, metric: str = "minADE@1") -> tuple[str, float] | None:
    """The classical predictor with the lowest suite AVG of `metric`."""
    values = {}
    for name in CLASSICAL:
        per_seed = suite.per_seed(name, [metric])
        if len(per_seed):
            values[name] = float(per_seed[metric].mean())
    return min(values.items(), key=lambda item: item[1]) if values else None


def k1_context(suite: Suite, learned: Sequence[str], learned_suite: Suite | None = None) -> str:
    """Whether the learned rows beat the best classical predictor at K = 1 (paired where they
    share the agents: `learned_suite` may hold the learned rows, e.g. the ablation's folder)."""
    best = best_classical(suite)
    if best is None:
        return ""
    name, value = best
    other = learned_suite or suite
    parts = []
    for row in learned:
        if not other.has(row):
            continue
        merged = Suite(suite.name, suite.folds, pd.concat([suite.long[suite.long["predictor"] == name],
                                                           other.long[other.long["predictor"] == row]]))
        found = pair(merged, row, name, "minADE@1")
        if found is None:
            continue
        verdict = found.verdict()
        parts.append(f"{row} {found.value_a:.2f} ({'beats it' if verdict == 'confirmed' else 'does not beat it'}: "
                     f"{found.bootstrap_text()}, {found.seed_text()})")
    return f"; K = 1 in context: best classical {name} {value:.2f}" + (f", {'; '.join(parts)}" if parts else "")


# ------------------------------------------------------------------- the claims
def _ranked(suite: Suite, candidates: Sequence[str], metric: str = "minADE@20") -> list[tuple[str, float]]:
    """The candidates with a full AVG, lowest first."""
    values = []
    for name in candidates:
        per_seed = suite.per_seed(name, [metric])
        if len(per_seed):
            values.append((name, float(per_seed[metric].mean())))
    return sorted(values, key=lambda item: item[1])


def best_of(claim: paper.Claim, suite: Suite, winner: str, field_: Sequence[str], what: str) -> SuiteTest:
    """`winner` ranks first of `field_` on the suite AVG and its gap to the runner-up holds."""
    ranked = _ranked(suite, [*dict.fromkeys([winner, *field_])])
    names = [name for name, _ in ranked]
    if winner not in names or len(names) < 2:
        return SuiteTest(suite.name, "all", "–", "–", "not measured", f"{winner} has no full AVG, or no rival has one")
    rank = names.index(winner) + 1
    rival = names[1] if rank == 1 else names[0]
    found = pair(suite, winner, rival)
    text = f"{winner} ranks {rank} of {len(names)} {what} ({', '.join(f'{n} {v:.3f}' for n, v in ranked[:4])}"
    text += ", ...)" if len(ranked) > 4 else ")"
    if found is None:
        return SuiteTest(suite.name, "all", "–", "–", "not significant", text)
    return SuiteTest(suite.name, "all", found.bootstrap_text(), found.seed_text(), found.verdict(),
                     f"{text}; against {'the runner-up' if rank == 1 else 'the best'}: {found.evidence()}")


def degradation_test(long: pd.DataFrame, claim: paper.Claim, suite: Suite) -> SuiteTest:
    """Per predictor with records of one budget on both sides: each fold and the AVG, worse when
    the ego-view seeds' interval lies above the clean value (Welch where both sides have
    several seeds, the one-sample t against a single clean run), a tie otherwise."""
    clean_part = long[long["suite"] == CLEAN_SUITE]
    verdicts: dict[str, str] = {}
    folds_worse, fold_ties, fold_better, other_budget = 0, [], [], []
    for predictor in sorted(set(clean_part["predictor"]) & set(suite.long["predictor"])):
        ego_rows = one_row(suite.long, predictor)
        budgets = set(ego_rows["budget"].fillna(""))
        clean_rows = one_row(clean_part, predictor, budgets)
        if set(clean_rows["budget"].fillna("")) != budgets:
            other_budget.append(predictor)
            continue
        for fold in suite.folds:
            name = fold_name(fold, suite.name)
            twin = clean_rows[[fold_name(b, CLEAN_SUITE) == name for b in clean_rows["benchmark"]]]
            mine = ego_rows[ego_rows["benchmark"] == fold]
            if twin.empty or mine.empty:
                continue
            side = _worse(mine.groupby("seed")["minADE@20"].mean(), twin.groupby("seed")["minADE@20"].mean())
            if side == "worse":
                folds_worse += 1
            else:
                (fold_ties if side == "tie" else fold_better).append(f"{predictor} {name}")
        clean_folds = registry_members(CLEAN_SUITE) or ()
        ego_avg = suite.per_seed(predictor, ["minADE@20"])["minADE@20"]
        clean_avg = suite_avg_per_seed(clean_rows, clean_folds, ["minADE@20"])["minADE@20"]
        if len(ego_avg) and len(clean_avg):
            verdicts[predictor] = f"{_worse(ego_avg, clean_avg)} x{ego_avg.mean() / clean_avg.mean():.2f}"
    if not verdicts:
        return SuiteTest(suite.name, "all", "n/a", "–", "not measured", f"no predictor has full records of one "
                         f"budget on both {CLEAN_SUITE} and {suite.name}")
    worse = [p for p, v in verdicts.items() if v.startswith("worse")]
    better = [p for p, v in verdicts.items() if v.startswith("better")]
    verdict = "confirmed" if len(worse) == len(verdicts) else "refuted" if better else "not significant"
    cases = folds_worse + len(fold_ties) + len(fold_better)
    text = (f"minADE@20, {suite.name} AVG vs {CLEAN_SUITE} AVG per predictor (ratio): "
            + ", ".join(f"{p} {v}" for p, v in verdicts.items())
            + f"; per fold {folds_worse} of {cases} worse, {len(fold_ties)} tie{'s' if len(fold_ties) != 1 else ''}"
            + (f" ({', '.join(fold_ties)})" if fold_ties else "")
            + (f", {len(fold_better)} better ({', '.join(fold_better)})" if fold_better else "")
            + ". Worse: the ego-view seeds' 95% t-interval above the clean value; different agents per side, so "
              "no paired bootstrap"
            + (f"; not compared (trained with another budget on one side): {', '.join(other_budget)}"
               if other_budget else ""))
    return SuiteTest(suite.name, "all", "n/a (other agents)", f"{len(worse)}/{len(verdicts)} worse", verdict, text)


def _worse(ego: pd.Series, clean: pd.Series) -> str:
    """`worse` when the ego-view seeds' interval lies above the clean value, `better` below,
    `tie` otherwise (one ego-view run with spread unknown is a tie)."""
    if len(clean) >= 2:
        test = difference_seed_test(ego, clean)
    else:
        test = seed_test([(ego.to_numpy(), np.ones(1))], float(ego.mean() - clean.mean())) if len(ego) else None
    if test is None:
        return "tie"
    return "worse" if test.low > 0 else "better" if test.high < 0 else "tie"


def tbd_lower_test(long: pd.DataFrame, claim: paper.Claim, eth: Suite, crowd: Suite) -> SuiteTest:
    """Every predictor with full records on both: its EgoSim-Crowd cell below its EgoSim-ETH AVG
    (Welch over the seeds of each; different agents, so no paired bootstrap)."""
    results = {}
    for predictor in [p for p in paper.TABLE_II if eth.has(p) and crowd.has(p)]:
        a, b = crowd.per_seed(predictor, ["minADE@20"])["minADE@20"], eth.per_seed(predictor, ["minADE@20"])["minADE@20"]
        test = difference_seed_test(a, b) if len(a) and len(b) else None
        side = "tie" if test is None else "lower" if test.high < 0 else "higher" if test.low > 0 else "tie"
        results[predictor] = (side, float(a.mean()), float(b.mean()))
    if not results:
        return SuiteTest(f"{crowd.name} vs {eth.name}", "all", "n/a", "–", "not measured", "no method on both")
    lower = [p for p, r in results.items() if r[0] == "lower"]
    higher = [p for p, r in results.items() if r[0] == "higher"]
    ties = [p for p, r in results.items() if r[0] == "tie"]
    verdict = "confirmed" if len(lower) == len(results) else "refuted" if higher else "not significant"
    text = (f"minADE@20, {crowd.name} vs {eth.name} AVG (Welch over seeds): "
            + ", ".join(f"{p} {c:.2f} vs {e:.2f} {side}" for p, (side, c, e) in results.items())
            + f"; {len(lower)} lower, {len(ties)} tie{'s' if len(ties) != 1 else ''}, {len(higher)} higher. The "
              "paper credits its lower history error; EgoSim-Crowd's scenes and noise are their own")
    return SuiteTest(f"{crowd.name} vs {eth.name}", "all", "n/a (other agents)", f"{len(lower)}/{len(results)} lower",
                     verdict, text)


def small_k_test(claim: paper.Claim, suite: Suite) -> SuiteTest:
    """BiFlow's relative gain over MoFlow at K = 1 minus that at K = 20 (> 0: largest at small K)."""
    columns = ["minADE@1", "minADE@20"]
    if not (suite.has("biflow") and suite.has("moflow")):
        return SuiteTest(suite.name, "all", "–", "–", "not measured", "no full records of BiFlow and MoFlow")
    per_b, per_m = suite.per_seed("biflow", columns), suite.per_seed("moflow", columns)
    gains = {k: 1 - per_b[f"minADE@{k}"].mean() / per_m[f"minADE@{k}"].mean() for k in (1, 20)}
    at_1, at_20 = fold_errors(suite, ["moflow", "biflow"], "minADE@1"), fold_errors(suite, ["moflow", "biflow"], "minADE@20")
    text = f"BiFlow's gain over MoFlow (minADE AVG): {percent(gains[1])} at K = 1, {percent(gains[20])} at K = 20"
    context = k1_context(suite, ["biflow", "moflow"])
    if at_1 is None or at_20 is None:
        return SuiteTest(suite.name, "all", "no per-agent files", "–", "not significant", text + context)
    (m1, b1), _ = at_1
    (m20, b20), _ = at_20
    diff, low, high = gain_difference(m1, b1, m20, b20)
    big = {name: fold_average(parts) for name, parts in (("m1", m1), ("b1", b1), ("m20", m20), ("b20", b20))}
    test = seed_test([(per_b[columns].to_numpy(), np.array([-1 / big["m1"], 1 / big["m20"]])),
                      (per_m[columns].to_numpy(), np.array([big["b1"] / big["m1"] ** 2, -big["b20"] / big["m20"] ** 2]))],
                     diff)
    verdict = two_tests(low, high, test, expected_negative=False)
    text += (f"; gain at K = 1 minus gain at K = 20: {interval_percent(diff, low, high)} points (bootstrap, "
             f"{seeds_text(b1, m1)}); seed test on its linearisation {interval_percent(test.estimate, test.low, test.high)}"
             f", {test.text()}" if test else "")
    if gains[1] < gains[20] and verdict == "refuted":
        text += "; the gain is largest at K = 20 here, the opposite of the claim"
    k1 = 1 - big["b1"] / big["m1"]
    text += f"; at K = 1 the paper's ~{paper.SMALL_K_GAIN:.0f}% against our {percent(k1)}"
    return SuiteTest(suite.name, "all", interval_percent(diff, low, high), test.text() if test else "1 seed", verdict,
                     text + context)


def _gain_gap(m1, b1, m20, b20):
    """BiFlow's relative gain over MoFlow at K = 1 minus that at K = 20 (arrays or floats)."""
    return (m1 - b1) / m1 - (m20 - b20) / m20


def gain_difference(m1: list[np.ndarray], b1: list[np.ndarray], m20: list[np.ndarray], b20: list[np.ndarray]
                    ) -> tuple[float, float, float]:
    """Relative gain of B over M on the suite AVG at K = 1 minus that at K = 20, with a paired
    95% bootstrap interval: per fold, one draw of agents for all four (the same agents), one
    draw of seeds per predictor (its K = 1 and K = 20 errors are the same training runs)."""
    folds = [{"m1": a, "b1": b, "m20": c, "b20": d} for a, b, c, d in zip(m1, b1, m20, b20, strict=True)]
    replicates = resampled_averages(folds, groups={"m1": "m", "m20": "m", "b1": "b", "b20": "b"})
    gaps = _gain_gap(*(replicates[name] for name in ("m1", "b1", "m20", "b20")))
    low, high = np.quantile(gaps, [(1 - CONFIDENCE) / 2, (1 + CONFIDENCE) / 2])
    return float(_gain_gap(*(fold_average(x) for x in (m1, b1, m20, b20)))), float(low), float(high)


def margin_test(claim: paper.Claim, suite: Suite, margins: dict[str, float]) -> SuiteTest:
    """BiFlow's relative gain over MoFlow (the prior SOTA) against the paper's margins."""
    parts, verdicts, cells = [], [], []
    for metric, margin in margins.items():
        found = relative_gain(suite, "biflow", "moflow", metric)
        if found is None:
            return SuiteTest(suite.name, "all", "–", "–", "not measured", "no full per-agent records of both")
        estimate, low, high, test = found
        verdicts.append(magnitude_verdict(estimate, low, high, test, margin / 100))
        cells.append((interval_percent(estimate, low, high), test.text() if test else "1 seed"))
        parts.append(f"{metric} gain {interval_percent(estimate, low, high)} (bootstrap); seed test "
                     + (interval_percent(test.estimate, test.low, test.high) + f", {test.text()}" if test else "none")
                     + f"; the paper: over {margin:.0f}%")
    return SuiteTest(suite.name, "all", " / ".join(c[0].split(" [")[0] for c in cells), p_cells(c[1] for c in cells),
                     both_metrics(verdicts), "; ".join(parts))


def headline_test(claim: paper.Claim, suites: list[Suite]) -> SuiteTest:
    """BiFlow's relative gain over the best baseline of each suite (by that metric's AVG),
    averaged over the suites, against "over 10% / 13%"."""
    parts, verdicts, cells = [], [], []
    for metric, margin in (("minADE@20", paper.HEADLINE_ADE), ("minFDE@20", paper.HEADLINE_FDE)):
        estimates, replicates, groups, shown = [], [], [], []
        for suite in suites:
            ranked = _ranked(suite, PRIOR, metric)
            if not ranked:
                return SuiteTest(" + ".join(s.name for s in suites), "all", "–", "–", "not measured", "no baseline AVG")
            base = ranked[0][0]
            found = fold_errors(suite, ["biflow", base], metric)
            per_b, per_m = suite.per_seed("biflow", [metric])[metric], suite.per_seed(base, [metric])[metric]
            if found is None or not len(per_b):
                return SuiteTest(" + ".join(s.name for s in suites), "all", "–", "–", "not measured",
                                 f"no full per-agent records of BiFlow and {base} on {suite.name}")
            (b_parts, m_parts), _ = found
            draws = resampled_averages([{"b": b, "m": m} for b, m in zip(b_parts, m_parts, strict=True)])
            replicates.append(1 - draws["b"] / draws["m"])
            big_b, big_m = fold_average(b_parts), fold_average(m_parts)
            estimates.append(1 - big_b / big_m)
            scale = 1 / len(suites)
            groups += [(per_b.to_numpy(), np.array([-scale / big_m])), (per_m.to_numpy(), np.array([scale * big_b / big_m ** 2]))]
            shown.append(f"{suite.name} {percent(estimates[-1])} over {base}")
        estimate = float(np.mean(estimates))
        low, high = np.quantile(np.mean(replicates, axis=0), [(1 - CONFIDENCE) / 2, (1 + CONFIDENCE) / 2])
        test = seed_test(groups, estimate)
        verdicts.append(magnitude_verdict(estimate, float(low), float(high), test, margin / 100))
        cells.append((percent(estimate), test.text() if test else "1 seed"))
        parts.append(f"{metric}: {', '.join(shown)}; mean {interval_percent(estimate, float(low), float(high))} "
                     f"(bootstrap); seed test "
                     + (interval_percent(test.estimate, test.low, test.high) + f", {test.text()}" if test else "none")
                     + f"; the paper: over {margin:.0f}%")
    return SuiteTest(" + ".join(s.name for s in suites), "all", " / ".join(c[0] for c in cells),
                     p_cells(c[1] for c in cells), both_metrics(verdicts), "; ".join(parts))


def all_of(suite: Suite, claim: paper.Claim, winner: str, rivals: Sequence[str]) -> SuiteTest:
    """`winner` beats each rival: confirmed when every pair is, refuted when one is refuted."""
    found = [(rival, pair(suite, winner, rival)) for rival in rivals]
    found = [(rival, p) for rival, p in found if p is not None]
    if not found:
        return SuiteTest(suite.name, "all", "–", "–", "not measured", f"no full records of {winner} and its rivals")
    verdicts = [p.verdict() for _, p in found]
    verdict = "confirmed" if all(v == "confirmed" for v in verdicts) else "refuted" if "refuted" in verdicts \
        else "not significant"
    worst = max(found, key=lambda item: item[1].diff)[1]  # the closest rival decides
    return SuiteTest(suite.name, "all", worst.bootstrap_text(), worst.seed_text(), verdict,
                     " | ".join(f"vs {rival}: {p.evidence()}" for rival, p in found))


def ranking_test(suite: Suite, column_name: str) -> SuiteTest:
    """Kendall tau between our suite AVG and the paper's column over the methods both have."""
    from scipy.stats import kendalltau

    index = paper.COLUMNS.index(column_name)
    theirs = {name: row[index][0] for name, row in paper.TABLE_II.items()}
    ours = dict(_ranked(suite, list(theirs)))
    common = [name for name in theirs if name in ours]
    if len(common) < 3:
        return SuiteTest(suite.name, "all", "n/a", "–", "not measured", "fewer than three methods in both")
    tau, p = kendalltau([ours[n] for n in common], [theirs[n] for n in common])
    mine, paper_order = sorted(common, key=ours.get), sorted(common, key=theirs.get)
    worst = max(common, key=lambda n: abs(mine.index(n) - paper_order.index(n)))
    p_text = "p < 0.001" if p < 0.001 else f"p {p:.3f}"
    verdict = "confirmed" if tau > 0 and p < 0.05 else "refuted" if tau < 0 and p < 0.05 else "not significant"
    return SuiteTest(suite.name, "all", "n/a", f"tau {tau:.2f}", verdict,
                     f"Kendall tau {tau:.2f} ({p_text}) over {len(common)} methods against Table II's "
                     f"{'T2FPV-ETH AVG' if column_name == 'AVG' else column_name} column; largest disagreement: "
                     f"{worst}, rank {mine.index(worst) + 1} here vs {paper_order.index(worst) + 1} in the paper")


def ablation_tests(claim: paper.Claim, before: str, after: str, sections: Sequence[pd.DataFrame],
                   main: Suite | None) -> SuiteTest | None:
    """A Table III step on the first frame that holds all four ablation rows, at K = 1."""
    needed = {name for _, b, a in ABLATION_STEPS for name in (b, a)}
    for frame in sections:
        suite = stand_in(frame, paper.TBD)
        if suite is None or not all(suite.has(name) for name in needed):
            continue
        found = pair(suite, after, before, "minADE@1")
        context = k1_context(main, [after], suite) if main is not None else ""
        return SuiteTest(suite.name, "all", found.bootstrap_text(), found.seed_text(), found.verdict(),
                         found.evidence() + context)
    return None


# ------------------------------------------------------------------------ run them
def findings(long: pd.DataFrame, sections: Sequence[pd.DataFrame] = ()) -> list[Finding]:
    """Every claim of `paper.CLAIMS` on its stand-ins; the ablation's from the first frame that
    holds its rows (`long`, then `sections`: a run file's entries with a folder of their own).
    Empty without learned records on any stand-in."""
    long = rows.with_row_metrics(long)
    sections = [long, *(rows.with_row_metrics(s) for s in sections)]
    eth, crowd = stand_in(long, paper.T2FPV), stand_in(long, paper.TBD)
    out: list[Finding] = []
    if eth is None and crowd is None:
        return out + [f for f in _ablation(sections, None) if f.tests]
    tests: dict[str, Callable[[paper.Claim, Suite], SuiteTest]] = {
        "tutr-vs-recurrent": lambda c, s: all_of(s, c, "tutr", ["sgnet", "ac-vrnn", "vrnn"]),
        "moflow-strongest": lambda c, s: best_of(c, s, "moflow", PRIOR, "prior methods"),
        "biflow-best": lambda c, s: best_of(c, s, "biflow", sorted(set(s.long["predictor"])), "methods"),
        "biflow-margin": lambda c, s: margin_test(c, s, {"minADE@20": paper.MARGIN_ADE,
                                                         "minFDE@20": paper.MARGIN_FDE}),
        "joint-denoising": lambda c, s: paired_test(s, c, "biflow", "moflow"),
        "small-k": small_k_test,
        "cofe-vrnn": lambda c, s: paired_test(s, c, "vrnn+cofe", "vrnn"),
        "cofe-ac-vrnn": lambda c, s: paired_test(s, c, "ac-vrnn+cofe", "ac-vrnn"),
        "cofe-tutr": lambda c, s: paired_test(s, c, "tutr+cofe", "tutr"),
        "cofe-sgnet": lambda c, s: paired_test(s, c, "sgnet+cofe", "sgnet"),
        "cofe-sgnet-tbd": lambda c, s: paired_test(s, c, "sgnet+cofe", "sgnet", expected_negative=False),
        "cofe-flow": lambda c, s: paired_test(s, c, "moflow+cofe", "moflow", expected_negative=False),
        "ranking": lambda c, s: ranking_test(s, "AVG" if s.name in STAND_INS[paper.T2FPV] else "EgoTraj-TBD"),
    }
    for claim in paper.CLAIMS:
        found = Finding(claim)
        if claim.key == "degradation":
            found.tests = [degradation_test(long, claim, eth)] if eth else []
        elif claim.key == "headline":
            found.tests = [headline_test(claim, [s for s in (eth, crowd) if s])] if eth and crowd else []
        elif claim.key == "tbd-lower":
            found.tests = [tbd_lower_test(long, claim, eth, crowd)] if eth and crowd else []
        elif claim.key in tests:
            found.tests = [tests[claim.key](claim, s) if isinstance(s, Suite) else
                           SuiteTest(s, rows.SELECTION_TITLES[claim.rows], "–", "–", "not measured", f"no records on {s}")
                           for s in suites_of(long, claim)]
        else:
            continue
        out.append(found)
    return out + [f for f in _ablation(sections, crowd) if f.tests]


def _ablation(sections: Sequence[pd.DataFrame], main: Suite | None) -> list[Finding]:
    out = []
    for key, before, after in ABLATION_STEPS:
        claim = paper.claim(key)
        test = ablation_tests(claim, before, after, sections, main)
        out.append(Finding(claim, [test] if test else []))
    return out


# ------------------------------------------------------------------------ rendering
SOURCE_SHORT = {paper.T2FPV: "T2FPV", paper.TBD: "TBD", paper.BOTH: "both"}


def _short(suite: str) -> str:
    """`ETH-v1`, `Crowd-v1`, `ETH + Crowd` (the table's width; the evidence names them in full)."""
    return re.sub(r"-(v\d+) \+ Crowd-\1", " + Crowd", re.sub(r"-(v\d+) vs ETH-\1", " vs ETH",
                                                            suite.replace("EgoSim-", "")))


def verdict_rows(found: list[Finding]) -> list[list[str]]:
    """The verdict table: one line per claim, and under a claim tested on two suites one line
    per suite (its own verdict in plain text, the claim's in bold on the claim's line)."""
    out = []
    for number, finding in enumerate(found, 1):
        claim = finding.claim
        if len(finding.tests) == 1:
            t = finding.tests[0]
            out.append([str(number), claim.statement, SOURCE_SHORT[claim.source], _short(t.suite), t.rows, t.bootstrap,
                        t.seeds,
                        f"**{finding.verdict}**"])
            continue
        out.append([str(number), claim.statement, SOURCE_SHORT[claim.source],
                    _short(" + ".join(finding.suites)) or "–",
                    rows.SELECTION_TITLES[claim.rows], "", "", f"**{finding.verdict}**"])
        for letter, t in zip("abcdefgh", finding.tests, strict=False):
            out.append([f"{number}{letter}", "", "", _short(t.suite), t.rows, t.bootstrap, t.seeds, t.verdict])
    return out


VERDICT_HEADER = ["#", "Claim", "Source", "Suite(s)", "Rows", "Bootstrap", "Seed test", "Verdict"]


def evidence_list(found: list[Finding]) -> str:
    """Numbered as the table: the paper's sentence and numbers, then each suite's evidence."""
    lines = []
    for number, finding in enumerate(found, 1):
        claim = finding.claim
        lines.append(f"{number}. **{claim.statement}** ({finding.verdict}). *\"{claim.sentence}\"* Paper: "
                     f"{claim.numbers}.")
        for letter, t in zip("abcdefgh", finding.tests, strict=False):
            tag = f"{number}{letter}" if len(finding.tests) > 1 else str(number)
            lines.append(f"    - {tag}, {t.suite} ({t.verdict}): {t.evidence}.")
    return "\n".join(lines)


def findings_table(long: pd.DataFrame, sections: Sequence[pd.DataFrame] = ()) -> str:
    from egotraj_bench.leaderboard.tables import escape, markdown

    found = findings(long, sections)
    if not found:
        return ""
    table = markdown(VERDICT_HEADER, [[escape(cell) for cell in row] for row in verdict_rows(found)])
    return table + "\n\nEvidence, numbered as the table:\n\n" + evidence_list(found)
