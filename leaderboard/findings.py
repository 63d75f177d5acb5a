"""The paper's claims, each stated once and checked against our records.

Each finding says what the paper claims, what we measured, and a verdict:

- **confirmed**: our evidence goes the paper's way and, where a paired test applies, its 95%
  bootstrap interval excludes 0 (`significance.fold_average_interval`: the AVG over folds the
  tables print, each fold weighing the same, agents and the seeds of cells with several
  resampled within their fold, so the spread between training runs counts as well);
- **refuted**: the interval excludes 0 the other way;
- **not significant**: the interval contains 0, or no paired test is possible (records
  without per-agent errors). The degradation claim compares different agents (clean and
  ego-view test sets differ), so it has no paired test: it is confirmed when every measured
  (predictor, fold) is worse with ego-view histories, refuted when none is;
- **not measured**: the records it needs are not there yet (the text says which).

Nothing is tuned to move a verdict: the claims and thresholds are fixed here, in code.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from egotraj_bench.leaderboard import paper
from egotraj_bench.leaderboard.aggregate import aggregate, fold_name, suite_avg_per_seed
from egotraj_bench.leaderboard.significance import (
    CONFIDENCE,
    CompareError,
    fold_average,
    fold_average_interval,
    per_agent_errors,
    resampled_averages,
)
from egotraj_bench.leaderboard.tables import PATIENCE_EPOCHS, first_chance_cells, plus_minus

CLEAN_SUITE = "ETH-UCY-v0"
CROWD = ("EgoSim-Crowd-v1", "EgoSim-Crowd-v0")
END_TO_END = ("vrnn", "ac-vrnn", "sgnet", "tutr")
CLASSICAL = ("cv", "interp-cv", "kalman")


@dataclass
class Finding:
    claim: str
    paper: str
    ours: str
    verdict: str


# ------------------------------------------------------------------------- helpers
def _one_row(long: pd.DataFrame, predictor: str, budgets: set[str] | None = None) -> pd.DataFrame:
    """The records of one predictor; with several settings, the one with most records, among
    those with one of `budgets` where it has any (the clean side of a comparison takes the
    ego-view side's budget, not an older schedule that has more records part-way through a run)."""
    rows = long[long["predictor"] == predictor]
    if budgets is not None and rows["budget"].fillna("").isin(budgets).any():
        rows = rows[rows["budget"].fillna("").isin(budgets)]
    if rows["row"].nunique() > 1:
        label = rows["row"].value_counts().index[0]
        rows = rows[rows["row"] == label]
    return rows


def _avg_text(long: pd.DataFrame, suite: str, predictor: str, metric: str, avg: float) -> str:
    """`0.899 ± 0.012 (3)`: the AVG the tables print, with its spread over the seeds that have
    every fold (their number in brackets; no ± for one)."""
    rows = _one_row(long[long["suite"] == suite], predictor)
    per_seed = suite_avg_per_seed(rows, _folds(long, suite), [metric])[metric]
    if per_seed.empty:
        return f"{avg:.3f}"
    return f"{plus_minus(avg, per_seed.std(ddof=1), len(per_seed), digits=3)} ({len(per_seed)})"


def _suite_avg(long: pd.DataFrame, suite: str, predictor: str, metric: str) -> float | None:
    rows = _one_row(long[long["suite"] == suite], predictor)
    if rows.empty:
        return None
    cells = aggregate(rows, [metric])
    avg = cells[(cells["kind"] == "avg")][metric].dropna()
    return float(avg.iloc[0]) if len(avg) else None


def seeds_text(*sides: list[np.ndarray]) -> str:
    """`3/3 seeds`, `1-3/1 seeds`, `1/1 seed`: per side, the seeds per fold it rests on."""
    spans = [(min(len(p) for p in parts), max(len(p) for p in parts)) for parts in sides]
    text = "/".join(str(low) if low == high else f"{low}-{high}" for low, high in spans)
    return f"{text} seed{'s' if max(high for _, high in spans) > 1 else ''}"


def resampled_text(*sides: list[np.ndarray]) -> str:
    several = max(len(p) for parts in sides for p in parts) > 1
    return "seeds and agents resampled" if several else "agents resampled, one training run per side"


@dataclass
class PairedAverage:
    """A - B on a suite AVG with its interval, and what it rests on."""

    diff: float
    low: float
    high: float
    agents: int
    seeds: str  # seeds_text
    resampled: str  # resampled_text


def paired_fold_errors(long: pd.DataFrame, predictors: list[str], benchmarks: list[str], metric: str
                       ) -> list[list[np.ndarray]] | None:
    """Per predictor, per fold: its per-agent errors [seeds, agents], where all of them scored
    the same test data; None when a cell, a per-agent file or that match is missing."""
    parts: list[list[np.ndarray]] = [[] for _ in predictors]
    for bench in benchmarks:
        cells = [_one_row(long[long["benchmark"] == bench], name) for name in predictors]
        if any(cell.empty for cell in cells) or len({frozenset(cell["data"]) for cell in cells}) > 1:
            return None
        try:
            errors = [per_agent_errors(cell, metric) for cell in cells]
        except CompareError:
            return None
        if len({e.shape[1] for e in errors}) > 1:
            return None
        for mine, e in zip(parts, errors, strict=True):
            mine.append(e)
    return parts if benchmarks else None


def fold_average_pair(long: pd.DataFrame, a: str, b: str, benchmarks: list[str], metric: str
                      ) -> PairedAverage | None:
    """Paired A - B averaged over the given folds as the suite AVG is (each fold weighs the
    same; agents, and the seeds of cells with several, resampled within their fold), or None
    when a cell is missing or has no per-agent file."""
    found = paired_fold_errors(long, [a, b], benchmarks, metric)
    if found is None:
        return None
    parts_a, parts_b = found
    diff, low, high = fold_average_interval(parts_a, parts_b)
    return PairedAverage(diff, low, high, sum(p.shape[1] for p in parts_a), seeds_text(parts_a, parts_b),
                         resampled_text(parts_a, parts_b))


def _verdict(low: float, high: float, expected_negative: bool = True) -> str:
    if low <= 0 <= high:
        return "not significant"
    return "confirmed" if (high < 0) == expected_negative else "refuted"


def _tested(claim: str, paper_text: str, text: str, pair: PairedAverage | None,
            what: str = "paired") -> Finding:
    """A finding decided by a paired interval, or not significant when there is none."""
    if pair is None:
        return Finding(claim, paper_text, text + "; no per-agent files for a paired test", "not significant")
    return Finding(claim, paper_text, f"{text}; {what}, fold average over {pair.agents} agents and {pair.seeds} "
                                      f"({pair.resampled}) {pair.diff:+.3f} [{pair.low:+.3f}, {pair.high:+.3f}] m",
                   _verdict(pair.low, pair.high))


def _folds(long: pd.DataFrame, suite: str) -> list[str]:
    from egotraj_bench.leaderboard.aggregate import suite_members

    return list(suite_members(suite, sorted(long.loc[long["suite"] == suite, "benchmark"].unique())))


def _scope(counted: set[str], present: set[str], what: str) -> str:
    """The claim's note on how many of the suite's predictors its verdict rests on; empty
    when it rests on all of them."""
    return f"; {len(counted)} of {len(present)} {what}" if len(counted) < len(present) else ""


# ------------------------------------------------------------------------- the claims
def degradation(long: pd.DataFrame, suite: str) -> Finding:
    opening = f"Ego-view noise degrades every predictor (clean ETH-UCY fold -> {suite} fold of the same scene"
    paper = "all methods worse on T2FPV-ETH than on clean ETH-UCY"
    ratios: dict[str, list[float]] = {}
    other_budget: list[str] = []
    early: list[str] = []  # clean records kept from their first patience window: a ratio too low
    clean_part, ego_part = long[long["suite"] == CLEAN_SUITE], long[long["suite"] == suite]
    for predictor in sorted(set(clean_part["predictor"]) & set(ego_part["predictor"])):
        ego_rows = _one_row(ego_part, predictor)
        budgets = set(ego_rows["budget"].fillna(""))
        clean_rows = _one_row(clean_part, predictor, budgets)
        if set(clean_rows["budget"].fillna("")) != budgets:
            other_budget.append(predictor)  # a longer schedule on one side would pass for noise
            continue
        clean = aggregate(clean_rows, ["minADE@20"])
        ego = aggregate(ego_rows, ["minADE@20"])
        clean = clean[clean["kind"] == "fold"].assign(fold=lambda f: [fold_name(c, s) for c, s in
                                                                      zip(f["column"], f["suite"], strict=True)])
        ego = ego[ego["kind"] == "fold"].assign(fold=lambda f: [fold_name(c, s) for c, s in
                                                                zip(f["column"], f["suite"], strict=True)])
        both = clean.merge(ego, on="fold", suffixes=("_clean", "_ego"))
        if len(both):
            ratios[predictor] = list(both["minADE@20_ego"] / both["minADE@20_clean"])
            folds = {fold for _, fold in first_chance_cells(clean_rows)}
            early += [f"{predictor} {fold}" for fold in both["fold"] if fold in folds]
    skipped = (f"; not compared, trained with another budget on one side: {', '.join(other_budget)}"
               if other_budget else "")
    if not ratios:
        return Finding(opening + ")", paper, "no predictor has records "
                       f"of one budget on both {CLEAN_SUITE} and {suite}{skipped}", "not measured")
    worse = {p: sum(r > 1 for r in values) for p, values in ratios.items()}
    cases = sum(len(v) for v in ratios.values())
    degraded = sum(worse.values())
    text = "; ".join(f"{p} x{np.mean(v):.2f} ({worse[p]}/{len(v)} folds worse)" for p, v in ratios.items())
    verdict = "confirmed" if degraded == cases else "refuted" if degraded == 0 else "not significant"
    # the verdict speaks for the predictors compared, and says how many
    scope = _scope(set(ratios), set(ego_part["predictor"]), "predictors compared")
    kept_early = (f"; the clean record kept one of its first {PATIENCE_EPOCHS} epochs, so the ratio may be low: "
                  f"{', '.join(early)}" if early else "")
    return Finding(opening + scope + ")", paper,
                   f"minADE@20 ratio ego-view / clean, mean over folds: {text}. Different agents per side, so no "
                   f"paired test{kept_early}{skipped}", verdict)


def cofe_helps(long: pd.DataFrame, suite: str) -> list[Finding]:
    out = []
    folds = _folds(long, suite)
    for base in END_TO_END:
        claim = f"CoFE helps {base} (end-to-end baseline): {base}+cofe < {base}, {suite} minADE@20"
        avg_base, avg_cofe = _suite_avg(long, suite, base, "minADE@20"), _suite_avg(long, suite, f"{base}+cofe",
                                                                                 "minADE@20")
        theirs = paper.t2fpv_avg_ade()
        paper_text = (f"T2FPV-ETH AVG {theirs[f'{base}+cofe']:.2f} vs {theirs[base]:.2f}"
                      if f"{base}+cofe" in theirs and base in theirs else "helps")
        if avg_base is None or avg_cofe is None:
            out.append(Finding(claim, paper_text, f"no full {suite} AVG of both", "not measured"))
            continue
        pair = fold_average_pair(long, f"{base}+cofe", base, folds, "minADE@20")
        text = (f"AVG {_avg_text(long, suite, f'{base}+cofe', 'minADE@20', avg_cofe)} vs "
                f"{_avg_text(long, suite, base, 'minADE@20', avg_base)} ({(avg_cofe / avg_base - 1) * 100:+.1f}%)")
        out.append(_tested(claim, paper_text, text, pair))
    return out


def biflow_vs_moflow(long: pd.DataFrame, suite: str) -> list[Finding]:
    out = []
    folds = _folds(long, suite)
    avg_b, avg_m = _suite_avg(long, suite, "biflow", "minADE@20"), _suite_avg(long, suite, "moflow", "minADE@20")
    claim = f"BiFlow beats MoFlow on average ({suite} AVG minADE@20)"
    paper_text = "T2FPV-ETH AVG 0.60 vs 0.67 (-10%)"
    if avg_b is None or avg_m is None:
        out.append(Finding(claim, paper_text, f"no full {suite} AVG of both", "not measured"))
    else:
        pair = fold_average_pair(long, "biflow", "moflow", folds, "minADE@20")
        text = (f"AVG {_avg_text(long, suite, 'biflow', 'minADE@20', avg_b)} vs "
                f"{_avg_text(long, suite, 'moflow', 'minADE@20', avg_m)} ({(avg_b / avg_m - 1) * 100:+.1f}%)")
        out.append(_tested(claim, paper_text, text, pair))
    # best on average among every row with a full AVG; a paired test against the runner-up
    cells = aggregate(long[long["suite"] == suite], ["minADE@20"])
    avg = cells[(cells["kind"] == "avg")].dropna(subset=["minADE@20"]).sort_values("minADE@20")
    scope = _scope(set(avg["predictor"]), set(long.loc[long["suite"] == suite, "predictor"]),
                   "methods with a full AVG")
    claim = f"BiFlow is the best method on average ({suite} AVG minADE@20{scope})"
    paper_text = "best of all methods on T2FPV-ETH AVG"
    if avg.empty or "biflow" not in set(avg["predictor"]) or len(avg) < 2:
        out.append(Finding(claim, paper_text, "BiFlow has no full AVG, or nothing to rank it against", "not measured"))
        return out
    order = list(avg["predictor"])
    rank = order.index("biflow") + 1
    rival = order[1] if rank == 1 else order[0]
    rival_value = float(avg["minADE@20"].iloc[1 if rank == 1 else 0])
    biflow_value = float(avg.loc[avg["predictor"] == "biflow", "minADE@20"].iloc[0])
    text = (f"BiFlow ranks {rank} of {len(avg)} with {_avg_text(long, suite, 'biflow', 'minADE@20', biflow_value)}; "
            + ("runner-up" if rank == 1 else "best")
            + f": {rival} {_avg_text(long, suite, rival, 'minADE@20', rival_value)}")
    out.append(_tested(claim, paper_text, text, fold_average_pair(long, "biflow", rival, folds, "minADE@20"),
                       what=f"BiFlow - {rival}"))
    return out


def _gain_gap(m1: Any, b1: Any, m20: Any, b20: Any) -> Any:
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


def small_k_gain(long: pd.DataFrame, suite: str) -> Finding:
    claim = f"BiFlow's gain over MoFlow is largest at small K ({suite} AVG, K = 1 vs K = 20)"
    paper_text = "17% at K = 1 on EgoTraj-TBD (Table III: 0.84 vs 0.70); 10% at K = 20 on T2FPV-ETH AVG"
    gains = {}
    for k in (1, 20):
        b, m = _suite_avg(long, suite, "biflow", f"minADE@{k}"), _suite_avg(long, suite, "moflow", f"minADE@{k}")
        if b is None or m is None:
            return Finding(claim, paper_text, f"no full {suite} AVG of both at K = {k}", "not measured")
        gains[k] = (m - b) / m
    text = f"AVG gain {gains[1] * 100:+.1f}% at K = 1, {gains[20] * 100:+.1f}% at K = 20"
    folds = _folds(long, suite)
    at_1, at_20 = (paired_fold_errors(long, ["moflow", "biflow"], folds, f"minADE@{k}") for k in (1, 20))
    if at_1 is None or at_20 is None:
        return Finding(claim, paper_text, text + "; no per-agent files for a paired test", "not significant")
    (m1, b1), (m20, b20) = at_1, at_20
    diff, low, high = gain_difference(m1, b1, m20, b20)
    agents = sum(x.shape[1] for x in m1)
    return Finding(claim, paper_text, f"{text}; fold-average gain difference (K=1 - K=20) {diff * 100:+.1f} "
                   f"[{low * 100:+.1f}, {high * 100:+.1f}] points over {agents} agents and {seeds_text(b1, m1)} "
                   f"({resampled_text(b1, m1)})", _verdict(low, high, expected_negative=False))


def crowd(long: pd.DataFrame) -> Finding:
    claim = "BiFlow beats MoFlow on the EgoTraj-TBD stand-in (EgoSim-Crowd, minADE@20)"
    paper_text = "EgoTraj-TBD 0.19 vs 0.21"
    for bench in CROWD:
        part = long[long["benchmark"] == bench]
        if {"biflow", "moflow"} <= set(part["predictor"]):
            b = float(_one_row(part, "biflow")["minADE@20"].mean())
            m = float(_one_row(part, "moflow")["minADE@20"].mean())
            text = f"{bench}: {b:.3f} vs {m:.3f} ({(b / m - 1) * 100:+.1f}%)"
            return _tested(claim, paper_text, text, fold_average_pair(long, "biflow", "moflow", [bench], "minADE@20"))
    return Finding(claim, paper_text, "no BiFlow and MoFlow records on EgoSim-Crowd", "not measured")


# Table III's steps, each adding one component to the model above it: (component, our row
# before, our row after, the paper's rows). Our rows are the `ablation` entry of runs.toml.
ABLATION_STEPS = (
    ("social interaction", "moflow", "biflow-si", "MoFlow", "BiFlow (SI)"),
    ("EgoAnchor", "biflow-si", "biflow-si-ea", "BiFlow (SI)", "BiFlow (SI + EA)"),
    ("the shared encoder", "biflow-si-ea", "biflow", "BiFlow (SI + EA)", "BiFlow (SI + EA + SE)"),
)


def ablation(long: pd.DataFrame) -> list[Finding]:
    """Table III: each component BiFlow adds lowers minADE@1 on the EgoTraj-TBD stand-in. K = 1
    is the one K that the paper's table and our per-agent files both have (they keep 1 and 20)."""
    rows = {name for step in ABLATION_STEPS for name in step[1:3]}
    for bench in CROWD:
        part = long[long["benchmark"] == bench]
        if not rows <= set(part["predictor"]):
            continue
        out = []
        for component, before, after, paper_before, paper_after in ABLATION_STEPS:
            claim = f"Adding {component} helps (Table III: {after} < {before}, {bench} minADE@1)"
            theirs_after, theirs_before = paper.ABLATION[paper_after][0][0], paper.ABLATION[paper_before][0][0]
            paper_text = (f"EgoTraj-TBD minADE@1 {theirs_after:.2f} vs {theirs_before:.2f} "
                          f"({(theirs_after / theirs_before - 1) * 100:+.0f}%)")
            ours_after = float(_one_row(part, after)["minADE@1"].mean())
            ours_before = float(_one_row(part, before)["minADE@1"].mean())
            text = f"{bench}: {ours_after:.3f} vs {ours_before:.3f} ({(ours_after / ours_before - 1) * 100:+.1f}%)"
            out.append(_tested(claim, paper_text, text, fold_average_pair(long, after, before, [bench], "minADE@1")))
        return out
    return []


def ranking(long: pd.DataFrame, suite: str) -> Finding:
    """Not a claim of the paper but the test of our stand-in: do methods rank as on T2FPV-ETH?"""
    from egotraj_bench.leaderboard.tables import rank_agreement

    claim = f"Methods rank on {suite} as on T2FPV-ETH (AVG minADE@20, Kendall tau)"
    agreement = rank_agreement(long, suite=suite)
    if agreement is None:
        return Finding(claim, "Table II order", "fewer than three methods with a full AVG in both", "not measured")
    ours = sorted(agreement["ours"], key=agreement["ours"].get)
    theirs = sorted(agreement["paper"], key=agreement["paper"].get)
    moves = {name: ours.index(name) - theirs.index(name) for name in ours}
    worst = max(moves, key=lambda name: abs(moves[name]))
    p = "p < 0.001" if agreement["p"] < 0.001 else f"p {agreement['p']:.3f}"  # never "p 0.000"
    text = (f"tau {agreement['tau']:.2f} ({p}) over {agreement['n']} methods; largest "
            f"disagreement: {worst}, rank {ours.index(worst) + 1} here vs {theirs.index(worst) + 1} in the paper")
    verdict = "confirmed" if agreement["tau"] > 0 and agreement["p"] < 0.05 else \
        "refuted" if agreement["tau"] < 0 and agreement["p"] < 0.05 else "not significant"
    return Finding(claim, "Table II order", text, verdict)


def findings(long: pd.DataFrame, sections: Sequence[pd.DataFrame] = ()) -> list[Finding]:
    """Every claim on each ego-view suite with learned records, the newest (the leaderboard
    run's) first, so the earlier suite's evidence stays visible while the run fills the new one;
    then the ablation's, from the first frame that holds its rows (`long`, then `sections`: the
    records of a run file's entries with a folder of their own)."""
    from egotraj_bench.leaderboard.tables import EGO_SUITES

    out: list[Finding] = []
    for suite in EGO_SUITES:
        if not (long["suite"].eq(suite) & ~long["predictor"].isin(CLASSICAL)).any():
            continue
        out += [degradation(long, suite), *cofe_helps(long, suite), *biflow_vs_moflow(long, suite),
                small_k_gain(long, suite), ranking(long, suite)]
    out = [*out, crowd(long)] if out else []
    return out + next((found for found in map(ablation, (long, *sections)) if found), [])


def findings_table(long: pd.DataFrame, sections: Sequence[pd.DataFrame] = ()) -> str:
    from egotraj_bench.leaderboard.tables import escape, markdown

    found = findings(long, sections)
    if not found:
        return ""
    rows = [[escape(f.claim), escape(f.paper), escape(f.ours), f"**{f.verdict}**"] for f in found]
    return markdown(["Claim", "Paper", "Ours", "Verdict"], rows)
