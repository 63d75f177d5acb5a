"""The leaderboard's tables, all built from `aggregate.aggregate` cells.

A `Grid` is one table of (minADE, minFDE) pairs, predictors as rows and benchmarks (plus a
suite AVG) as columns; markdown, LaTeX, CSV and JSON are views of the same grids. The other
tables (spread, K, joint metrics, degradation, strata, paper reference) are small functions
returning markdown.

Marks: per metric column (ADE and FDE separately) the best value is bold and the second best
marked, compared at the two decimals shown, where a column has two values. Ties rank as in
the paper's tables (competition ranking, 1-1-3): all values tied for best are bold and then
there is no second; values tied for second share its mark. Markdown has no underline syntax (`<u>` would push a suite table past 140
characters), so the second best is in italics there; the LaTeX export underlines it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import pandas as pd
from egotraj_bench.leaderboard import paper
from egotraj_bench.leaderboard.aggregate import (
    aggregate,
    bin_key,
    fold_name,
    group_name,
    strata_frame,
    suite_avg_per_seed,
    units,
)

MISSING = "–"
# the `cpu-converged` patience (predictors/training.py:converged): the window of a capped run's
# late validation gain and of a patience stop at its first chance
PATIENCE_EPOCHS = 6
EARLY_MARK = "†"  # a clean degradation cell resting on a record stopped at its first chance (`first_chance`)
BEST, SECOND = "best", "second"


# ------------------------------------------------------------------------------ grids
@dataclass
class Grid:
    """One table: `ade`/`fde`/`seeds` are frames indexed by row label, one column per
    benchmark id (and the suite id for AVG); `headers` maps column ids to shown names."""

    title: str
    suite: str | None
    ade: pd.DataFrame
    fde: pd.DataFrame
    seeds: pd.DataFrame
    headers: dict[str, str]
    groups: dict[str, str] = field(default_factory=dict)
    members: tuple[str, ...] = ()
    k: int | None = None  # the K of minADE@K / minFDE@K
    ade_std: pd.DataFrame | None = None  # std over seeds (NaN with one seed); the AVG's is over per-seed AVGs
    fde_std: pd.DataFrame | None = None


def _sorted_rows(cells: pd.DataFrame) -> list[str]:
    firsts = cells.drop_duplicates("row").set_index("row")["order"]
    return sorted(firsts.index, key=lambda row: (firsts[row], row))


def grids(long: pd.DataFrame, ade: str, fde: str) -> list[Grid]:
    """One grid per unit (suite or the suite-less benchmarks); empty rows and columns dropped."""
    out = []
    for title, suite, columns in units(long):
        part = long[long["benchmark"].isin(columns)]
        cells = aggregate(part, [ade, fde])
        chosen = cells[(cells["kind"] == "fold") | (cells["kind"] == "avg")]
        if chosen.empty:
            continue
        order = [*columns, *([suite] if suite else [])]
        rows = _sorted_rows(chosen)

        a, f, seeds = (chosen.pivot_table(index="row", columns="column", values=value, aggfunc="first",
                                          dropna=False).reindex(index=rows, columns=order)
                       for value in (ade, fde, "seeds"))
        keep_rows = [r for r in rows if a.loc[r].notna().any() or f.loc[r].notna().any()]
        keep_cols = [c for c in order if a[c].notna().any() or f[c].notna().any()]
        if not keep_rows or not keep_cols:
            continue
        folds = chosen[chosen["kind"] == "fold"]
        headers = {}
        for column in keep_cols:
            if column == suite:
                headers[column] = "AVG"
                continue
            agents = sorted({int(n) for n in folds.loc[folds["column"] == column, "agents"].dropna()})
            count = f" (n={'/'.join(str(n) for n in agents)})" if agents else ""
            headers[column] = fold_name(column, suite) + count
        groups = {row: group_name(chosen.loc[chosen["row"] == row, "predictor"].iloc[0]) for row in keep_rows}
        members = tuple(c for c in columns) if suite else ()
        a_std, f_std = (chosen.pivot_table(index="row", columns="column", values=f"{value}_std", aggfunc="first",
                                           dropna=False).reindex(index=keep_rows, columns=keep_cols)
                        for value in (ade, fde))
        if suite in keep_cols:
            for row in keep_rows:
                per_seed = suite_avg_per_seed(part[part["row"] == row], members, [ade, fde])
                if len(per_seed) > 1:
                    a_std.loc[row, suite], f_std.loc[row, suite] = per_seed[ade].std(), per_seed[fde].std()
        out.append(Grid(title, suite, a.loc[keep_rows, keep_cols], f.loc[keep_rows, keep_cols],
                        seeds.loc[keep_rows, keep_cols], headers, groups, members, _k_of(ade), a_std, f_std))
    return out


def _k_of(metric: str) -> int | None:
    """5 of `minADE@5`."""
    _, _, k = metric.rpartition("@")
    return int(k) if k.isdigit() else None


def marks(values: Sequence[float]) -> list[str]:
    """'best' / 'second' / '' per value (lower is better), on the values as shown.

    Ranked as in competition ranking (1, 1, 3): every value tied for best is bold, and when
    two or more share the best there is no second place, so the next value is unmarked; a
    unique best leaves the next distinct value (all tied there) marked second."""
    shown = [None if value is None or pd.isna(value) else round(float(value), 2) for value in values]
    present = sorted({v for v in shown if v is not None})
    if sum(v is not None for v in shown) < 2:
        return [""] * len(shown)
    best = present[0]
    second = present[1] if len(present) > 1 and shown.count(best) == 1 else None
    return [BEST if v == best else SECOND if v is not None and v == second else "" for v in shown]


def grid_marks(grid: Grid) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The marks of every ADE and FDE value, column by column."""
    def of(frame: pd.DataFrame) -> pd.DataFrame:
        return pd.DataFrame({c: marks(list(frame[c])) for c in frame.columns}, index=frame.index)

    return of(grid.ade), of(grid.fde)


def number(value: float, digits: int = 2) -> str:
    return MISSING if value is None or pd.isna(value) else f"{value:.{digits}f}"


def md_pair(ade: float, fde: float, ade_mark: str, fde_mark: str) -> str:
    """`0.53/0.82`, with marks merged when both halves share one (keeps cells narrow)."""
    if pd.isna(ade) and pd.isna(fde):
        return MISSING
    wrap = {BEST: "**", SECOND: "*", "": ""}
    a, f = number(ade), number(fde)
    if ade_mark == fde_mark:
        return f"{wrap[ade_mark]}{a}/{f}{wrap[ade_mark]}"
    return f"{wrap[ade_mark]}{a}{wrap[ade_mark]}/{wrap[fde_mark]}{f}{wrap[fde_mark]}"


def escape(text: object) -> str:
    return str(text).replace("|", "\\|")


def markdown(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    frame = pd.DataFrame([list(r) for r in rows], columns=list(range(len(header))))
    return frame.to_markdown(index=False, headers=[escape(h) for h in header], disable_numparse=True)


def grid_markdown(grid: Grid) -> str:
    ade_marks, fde_marks = grid_marks(grid)
    rows = []
    for row in grid.ade.index:
        cells = [md_pair(grid.ade.loc[row, c], grid.fde.loc[row, c], ade_marks.loc[row, c], fde_marks.loc[row, c])
                 for c in grid.ade.columns]
        rows.append([escape(row), *cells])
    return markdown(["Predictor", *(grid.headers[c] for c in grid.ade.columns)], rows)


def grid_notes(grid: Grid, long: pd.DataFrame) -> list[str]:
    notes = []
    if grid.suite:
        folds = ", ".join(fold_name(m, grid.suite) for m in grid.members)
        notes.append(f"AVG: the mean of the {len(grid.members)} fold means ({folds}) of each seed that has every "
                     "fold, averaged over those seeds, shown only for rows with every fold; the agent-pooled mean "
                     "is in the next table.")
    if (grid.seeds.fillna(0) > 1).any().any():
        notes.append("Cells with several seeds show the mean; the spread is under *Seeds and spread*.")
    shown = long[long["row"].isin(grid.ade.index) & long["benchmark"].isin(grid.ade.columns)]
    budgets = sorted({str(b) for b in shown["budget"].dropna()})
    if budgets:
        meanings = "; ".join(f"{b} = {BUDGET_MEANINGS[b]}" for b in budgets if b in BUDGET_MEANINGS)
        notes.append(f"Learned predictors: {'/'.join(budgets)} training budget"
                     + (f" ({meanings})" if meanings else "") + " unless the row says otherwise; "
                     "`egotraj-bench budgets` lists every budget's settings.")
    return notes


# What each committed budget is, for the table notes (their settings: `egotraj-bench budgets`).
BUDGET_MEANINGS = {
    "paper": "the published schedule",
    "cpu": "a short schedule for 2 CPU cores",
    "cpu-converged": "trained until validation stops improving (patience)",
    "cpu-v2": "a fixed-length cosine schedule without early stopping, chosen by the schedule study "
              "in experiments/schedule-study.md",
}


def pooled_table(long: pd.DataFrame, suite: str, ade: str, fde: str) -> str:
    """Per row with a full suite: AVG of the fold means next to the agent-pooled mean."""
    cells = aggregate(long[long["suite"] == suite], [ade, fde])
    avg = cells[cells["kind"] == "avg"].set_index("row")
    pooled = cells[cells["kind"] == "pooled"].set_index("row")
    rows = []
    for row in _sorted_rows(avg.reset_index()):
        if pd.isna(avg.loc[row, ade]):
            continue
        rows.append([escape(row), f"{number(avg.loc[row, ade])}/{number(avg.loc[row, fde])}",
                     f"{number(pooled.loc[row, ade])}/{number(pooled.loc[row, fde])}",
                     str(int(pooled.loc[row, "agents"])) if pd.notna(pooled.loc[row, "agents"]) else MISSING])
    if not rows:
        return ""
    return markdown(["Predictor", "AVG (mean of folds)", "AVG (pooled over agents)", "Agents"], rows)


# ----------------------------------------------------------------------------- spread
def spread_table(long: pd.DataFrame, ade: str, fde: str) -> str:
    """`mean ± std (n)` of every cell with more than one seed; '' when there is none."""
    cells = aggregate(long, [ade, fde])
    cells = cells[(cells["kind"] == "fold") & (cells["seeds"] > 1)]
    if cells.empty:
        return ""
    rows = []
    for record in cells.sort_values(["order", "row", "column"]).to_dict("records"):
        same = all_same(int(record["seeds"]), record[f"{ade}_std"], record[f"{fde}_std"])
        rows.append([escape(record["row"]), record["column"],
                     spread(record[ade], record[f"{ade}_std"], record[f"{ade}_n"], same),
                     spread(record[fde], record[f"{fde}_std"], record[f"{fde}_n"], same)])
    return markdown(["Predictor", "Benchmark", ade, fde], rows)


def deterministic(std: float, n: int) -> bool:
    """Several seeds, one result: the predictor ignores its seed (cv, kalman), so ± 0.00 would
    read as a measured spread (or a bug); the tables say `deterministic` instead."""
    return n > 1 and pd.notna(std) and abs(float(std)) < 1e-12


def plus_minus(mean: float, std: float, n: int, digits: int = 2, same: bool = False) -> str:
    """`1.10 ± 0.14` over n > 1 seeds; one seed has no spread to claim, nor seeds that all
    gave one result (`same`: every value of the cell, `seed_count` says so): `1.10`."""
    return f"{mean:.{digits}f} ± {std:.{digits}f}" if n > 1 and not same else f"{mean:.{digits}f}"


def all_same(n: int, *stds: float) -> bool:
    """Every value of a cell gave one result on every seed: a deterministic row."""
    return n > 1 and bool(stds) and all(deterministic(std, n) for std in stds)


def seed_count(n: int, *stds: float) -> str:
    """`(3)`, or `(3, deterministic)` where every value's seeds gave one result."""
    return f"({int(n)}, deterministic)" if all_same(n, *stds) else f"({int(n)})"


def spread(mean: float, std: float, n: int, same: bool = False) -> str:
    if pd.isna(mean):
        return MISSING
    count = f"({int(n)}, deterministic)" if same else f"({int(n)})"
    return f"{plus_minus(mean, std, n, same=same)} {count}"


# ---------------------------------------------------------------------------------- K
def k_tables(long: pd.DataFrame, k_list: Sequence[int] = (1, 3, 5, 20)) -> str:
    """Per unit: rows x K of minADE/minFDE (suite AVG for suites); only rows with two or more
    K values and only K values someone has."""
    parts = []
    for title, suite, columns in units(long):
        part = long[long["benchmark"].isin(columns)]
        values = [f"min{m}@{k}" for k in k_list for m in ("ADE", "FDE")]
        for column in ([suite] if suite else columns):
            cells = aggregate(part, values)
            cells = cells[(cells["column"] == column) & cells["kind"].isin(["fold", "avg"])].set_index("row")
            ks = [k for k in k_list if cells[f"minADE@{k}"].notna().any()]
            rows_kept = [r for r in _sorted_rows(cells.reset_index())
                         if sum(pd.notna(cells.loc[r, f"minADE@{k}"]) for k in ks) >= 2]
            if len(ks) < 2 or not rows_kept:
                continue
            by_k = {k: (marks([cells.loc[r, f"minADE@{k}"] for r in rows_kept]),
                        marks([cells.loc[r, f"minFDE@{k}"] for r in rows_kept])) for k in ks}
            rows = [[escape(r), *(md_pair(cells.loc[r, f"minADE@{k}"], cells.loc[r, f"minFDE@{k}"],
                                          by_k[k][0][i], by_k[k][1][i]) for k in ks)]
                    for i, r in enumerate(rows_kept)]
            name = f"{title} AVG" if column == suite else column
            note = k1_note(cells.reset_index(), rows_kept) if 1 in ks else ""
            parts.append(f"### {name}\n\n" + markdown(["Predictor", *(f"K={k}" for k in ks)], rows)
                         + (f"\n\n{note}" if note else ""))
    return "\n\n".join(parts)


def k1_note(cells: pd.DataFrame, rows_kept: Sequence[str]) -> str:
    """K = 1 in context: the best classical predictor at K = 1 and the learned rows below it
    (one candidate each: a learned model's edge at K = 20 can be its spread, not its first guess)."""
    cells = cells[cells["row"].isin(rows_kept)].dropna(subset=["minADE@1"])
    classical = cells[cells["predictor"].isin(CLASSICAL)].sort_values("minADE@1")
    learned = cells[~cells["predictor"].isin(CLASSICAL)]
    if classical.empty or learned.empty:
        return ""
    best = classical.iloc[0]
    below = learned[learned["minADE@1"] < best["minADE@1"]].sort_values("minADE@1")
    beaten = (f"{len(below)} of {len(learned)} learned rows are below it: "
              + ", ".join(f"{escape(r)} {v:.2f}" for r, v in zip(below["row"], below["minADE@1"], strict=True))
              if len(below) else f"none of the {len(learned)} learned rows is below it")
    return f"K = 1 in context: the best classical predictor is {escape(best['row'])} ({best['minADE@1']:.2f}); {beaten}."


def k_spread_table(long: pd.DataFrame, k_list: Sequence[int], predictors: Sequence[str] = ()) -> str:
    """Per benchmark: rows x K, `ADE ± std / FDE ± std (seeds)` (a run file's own entries,
    e.g. the ablation, whose point is the spread between small differences). Rows follow
    `predictors` where given (the ablation's steps in the paper's order), else the registry's."""
    parts = []
    values = [f"min{m}@{k}" for k in k_list for m in ("ADE", "FDE")]
    for bench in sorted(long["benchmark"].unique()):
        cells = aggregate(long[long["benchmark"] == bench], values)
        cells = cells[cells["kind"] == "fold"]
        ks = [k for k in k_list if cells[f"minADE@{k}"].notna().any()]
        if cells.empty or not ks:
            continue
        rows = []
        if predictors:
            cells = cells.assign(order=cells["predictor"].map({name: i for i, name in enumerate(predictors)}))
        for record in cells.sort_values(["order", "row"]).to_dict("records"):
            pairs = []
            for k in ks:
                ade, fde = f"minADE@{k}", f"minFDE@{k}"
                if pd.isna(record[ade]):
                    pairs.append(MISSING)
                    continue
                n = int(record[f"{ade}_n"])
                same = all_same(n, record[f"{ade}_std"], record[f"{fde}_std"])
                pairs.append(f"{plus_minus(record[ade], record[f'{ade}_std'], n, same=same)} / "
                             f"{plus_minus(record[fde], record[f'{fde}_std'], n, same=same)} "
                             f"{seed_count(n, record[f'{ade}_std'], record[f'{fde}_std'])}")
            rows.append([escape(record["row"]), *pairs])
        parts.append(f"### {bench}\n\n" + markdown(["Predictor", *(f"K={k}" for k in ks)], rows))
    return "\n\n".join(parts)


# ------------------------------------------------------------------------------ joint
JOINT = (("JADE@20", "JADE@20", 2), ("JFDE@20", "JFDE@20", 2), ("MR@20", "MR@20 (%)", 1),
         ("collision_rate", "Collisions (%)", 1))


def joint_tables(long: pd.DataFrame) -> str:
    """Per unit: JADE/JFDE@20 (m), miss rate and collision rate (% of agents); suite AVG."""
    parts = []
    for title, suite, columns in units(long):
        cells = aggregate(long[long["benchmark"].isin(columns)], [m for m, _, _ in JOINT])
        for column in ([suite] if suite else columns):
            chosen = cells[(cells["column"] == column) & cells["kind"].isin(["fold", "avg"])].set_index("row")
            rows_kept = [r for r in _sorted_rows(chosen.reset_index()) if pd.notna(chosen.loc[r, "JADE@20"])]
            if not rows_kept:
                continue
            rows = []
            for r in rows_kept:
                texts = []
                for metric, _, digits in JOINT:
                    value = chosen.loc[r, metric]
                    value = value * 100 if digits == 1 and pd.notna(value) else value
                    texts.append(number(value, digits))
                rows.append([escape(r), *texts])
            name = f"{title} AVG" if column == suite else column
            parts.append(f"### {name}\n\n" + markdown(["Predictor", *(h for _, h, _ in JOINT)], rows))
    return "\n\n".join(parts)


# ------------------------------------------------------------------------ degradation
CLEAN_SUITE, EGO_SUITE = "ETH-UCY-v0", "EgoSim-ETH-v0"
EGO_SUITES = ("EgoSim-ETH-v2", "EgoSim-ETH-v1", EGO_SUITE)  # newest first
CLASSICAL = ("cv", "interp-cv", "kalman")


def ego_suite(long: pd.DataFrame) -> str:
    """The ego-view suite the cross-suite sections use: the newest one with learned records."""
    for suite in EGO_SUITES:
        if (long["suite"].eq(suite) & ~long["predictor"].isin(CLASSICAL)).any():
            return suite
    return EGO_SUITE


def degradation_frame(long: pd.DataFrame, ade: str = "minADE@20", suite: str | None = None) -> pd.DataFrame:
    """Per row and fold name: clean (ETH-UCY) and ego-view (EgoSim-ETH, `ego_suite`) seed means and
    agents, and whether a clean record of the cell stopped at its first chance (`first_chance`)."""
    suite = suite or ego_suite(long)
    part = long[long["suite"].isin([CLEAN_SUITE, suite])].copy()
    cells = aggregate(part, [ade])
    cells = cells[cells["kind"] == "fold"].copy()
    cells["fold"] = [fold_name(c, s) for c, s in zip(cells["column"], cells["suite"], strict=True)]
    clean = cells[cells["suite"] == CLEAN_SUITE].set_index(["row", "fold"])
    ego = cells[cells["suite"] == suite].set_index(["row", "fold"])
    both = clean.index.intersection(ego.index)
    frame = pd.DataFrame({
        "clean": clean.loc[both, ade], "ego": ego.loc[both, ade],
        "clean_agents": clean.loc[both, "agents"], "ego_agents": ego.loc[both, "agents"],
        "order": clean.loc[both, "order"],
    }).reset_index()
    early_cells = first_chance_cells(part[part["suite"] == CLEAN_SUITE])
    frame["clean_first_chance"] = [(row, fold) in early_cells for row, fold in zip(frame["row"], frame["fold"], strict=True)]
    return frame


def degradation_table(long: pd.DataFrame) -> str:
    frame = degradation_frame(long)
    if frame.empty:
        return ""
    folds = [f for f in ("ETH", "Hotel", "Univ", "Zara1", "Zara2") if f in set(frame["fold"])]
    folds += sorted(set(frame["fold"]) - set(folds))
    rows = []
    for row in sorted(frame["row"].unique(), key=lambda r: (frame.loc[frame["row"] == r, "order"].iloc[0], r)):
        texts = []
        for fold in folds:
            hit = frame[(frame["row"] == row) & (frame["fold"] == fold)]
            if not len(hit):
                texts.append(MISSING)
                continue
            clean, ego, early = hit["clean"].iloc[0], hit["ego"].iloc[0], bool(hit["clean_first_chance"].iloc[0])
            texts.append(f"{clean:.2f}{EARLY_MARK if early else ''} → {ego:.2f} ×{ego / clean:.1f}")
        rows.append([escape(row), *texts])
    first = {fold: frame[frame["fold"] == fold].iloc[0] for fold in folds}
    counts = ", ".join(f"{fold} {int(first[fold]['clean_agents'])} → {int(first[fold]['ego_agents'])}" for fold in folds)
    note = (f" {EARLY_MARK}: the clean record kept one of its first {PATIENCE_EPOCHS} epochs (stopped at the first "
            "chance patience gave, RUNS.md), so its error may be high and the ratio low."
            if frame["clean_first_chance"].any() else "")
    return markdown(["Predictor", *folds], rows) + f"\n\nTest agents, clean → ego-view: {counts}.{note}"


# ----------------------------------------------------------------------------- strata
SMALL_BIN = 50  # a bin with fewer agents is marked `few` (its mean rests on a handful of agents)


def strata_tables(long: pd.DataFrame, k: int = 20) -> str:
    """Per unit with strata, one table per noise factor: predictor rows x bins (numeric order,
    agents in the header, `few` under SMALL_BIN agents), minADE/minFDE@k; a suite pools the
    agents of its folds (rows with every fold only). Rows, not bins, grow with the
    leaderboard, so a table stays within 140 characters."""
    strata = strata_frame(long, k)
    if strata.empty:
        return ""
    ade, fde = f"minADE@{k}", f"minFDE@{k}"
    parts = []
    for title, suite, columns in units(strata):
        cells = aggregate(strata[strata["benchmark"].isin(columns)], [ade, fde], keys=["stratum"])
        for column in [suite] if suite else columns:
            chosen = cells[(cells["column"] == column) & cells["kind"].isin(["fold", "pooled"])]
            chosen = chosen[chosen[ade].notna() | (chosen["agents"] == 0)]
            if chosen[ade].notna().sum() == 0:
                continue
            rows_order = [r for r in _sorted_rows(chosen) if chosen.loc[chosen["row"] == r, ade].notna().any()]
            a = chosen.pivot_table(index="row", columns="stratum", values=ade, aggfunc="first", dropna=False)
            f = chosen.pivot_table(index="row", columns="stratum", values=fde, aggfunc="first", dropna=False)
            agents = chosen.groupby("stratum")["agents"].max()
            name = f"{title} (agents of its {len(columns)} folds pooled)" if column == suite else column
            tables_here = [f"### {name}"]
            for factor in sorted({s.partition("=")[0] for s in chosen["stratum"]}):
                bins = sorted((s for s in chosen["stratum"].unique() if s.partition("=")[0] == factor),
                              key=lambda s: bin_key(s.partition("=")[2]))
                fa, ff = a.reindex(index=rows_order, columns=bins), f.reindex(index=rows_order, columns=bins)
                am = {b: marks(list(fa[b])) for b in bins}
                fm = {b: marks(list(ff[b])) for b in bins}
                rows = [[escape(r), *(md_pair(fa.loc[r, b], ff.loc[r, b], am[b][i], fm[b][i]) for b in bins)]
                        for i, r in enumerate(rows_order)]
                header = []
                for b in bins:
                    count = agents.get(b)
                    n = "" if count is None or pd.isna(count) else f" (n={int(count)}{', few' if count < SMALL_BIN else ''})"
                    header.append(b.partition("=")[2] + n)
                tables_here.append(f"**{factor}**\n\n" + markdown(["Predictor", *header], rows))
            parts.append("\n\n".join(tables_here))
    return "\n\n".join(parts)


# ------------------------------------------------------------------------------ paper
def paper_table() -> str:
    """Table II as rows (marks recomputed the same way as ours)."""
    models = list(paper.TABLE_II)
    columns = list(paper.COLUMNS)
    ade = {c: marks([paper.TABLE_II[m][i][0] for m in models]) for i, c in enumerate(columns)}
    fde = {c: marks([paper.TABLE_II[m][i][1] for m in models]) for i, c in enumerate(columns)}
    rows = [[m, *(md_pair(*paper.TABLE_II[m][i], ade[c][j], fde[c][j]) for i, c in enumerate(columns))]
            for j, m in enumerate(models)]
    header = [f"{c} (T2FPV)" if c not in ("AVG", "EgoTraj-TBD") else ("T2FPV AVG" if c == "AVG" else c)
              for c in columns]
    return markdown(["Model (paper)", *header], rows)


def ablation_table() -> str:
    rows = [[name, *(f"{a:.2f}/{f:.2f}" for a, f in values)] for name, values in paper.ABLATION.items()]
    return markdown(["Model (paper)", *(f"K={k}" for k in paper.ABLATION_K)], rows)


def rank_agreement(long: pd.DataFrame, ade: str = "minADE@20", suite: str | None = None) -> dict | None:
    """Kendall tau between our EgoSim-ETH AVG (`ego_suite`) and the paper's T2FPV-ETH AVG
    (minADE@20) over the predictors both have; a predictor with several settings in the suite
    is matched by its row label only (`biflow` never stands for `biflow (paper)`)."""
    from scipy.stats import kendalltau

    suite = suite or ego_suite(long)
    cells = aggregate(long[long["suite"] == suite], [ade])
    avg = cells[(cells["kind"] == "avg") & cells[ade].notna()]
    rows_per_predictor = avg["predictor"].value_counts()
    ours = {row: value for row, value in zip(avg["row"], avg[ade], strict=True)}
    ours.update({p: value for p, value in zip(avg["predictor"], avg[ade], strict=True) if rows_per_predictor[p] == 1})
    theirs = paper.t2fpv_avg_ade()
    common = [name for name in theirs if name in ours]
    if len(common) < 3:
        return None
    tau, p = kendalltau([ours[n] for n in common], [theirs[n] for n in common])
    return {"tau": float(tau), "p": float(p), "n": len(common), "predictors": common,
            "ours": {n: ours[n] for n in common}, "paper": {n: theirs[n] for n in common}}


# ------------------------------------------------------------------------------- runs


def training_note(long: pd.DataFrame, capped: bool = False) -> str:
    """How the learned records' training ended: by patience (validation stopped improving)
    or by the epoch cap; with `capped`, which records reached the cap and how much they were
    still improving there, and which stopped at the first chance patience gave (where the cap or
    the rule, not the model, may set the number). Records of a fixed-length budget (cpu-v2) are
    told apart: they never stop early (`fixed_length_note`). Empty without training summaries
    (older records have none)."""
    summarised = long[long["stopped_early"].notna()] if "stopped_early" in long else long.iloc[:0]
    if summarised.empty:
        return ""
    fixed = summarised["fixed_length"].eq(True) if "fixed_length" in summarised else \
        pd.Series(False, index=summarised.index)
    note = fixed_length_note(summarised[fixed])
    if not fixed.all():
        stopping = stopping_note(summarised[~fixed], capped)
        note = f"{note} Of the others, {stopping[len('Training: '):]}" if note else stopping
    return note


def fixed_length_note(summarised: pd.DataFrame) -> str:
    """A fixed-length budget (cpu-v2) never stops early: how long its records trained and where
    their kept (best validated) epoch lies, the last one meaning the curve was still falling."""
    if summarised.empty:
        return ""
    epochs = pd.to_numeric(summarised["epochs_run"], errors="coerce")
    kept = pd.to_numeric(summarised["best_epoch"], errors="coerce")
    span = f"{int(epochs.min())}" if epochs.min() == epochs.max() else f"{int(epochs.min())}-{int(epochs.max())}"
    last = int((kept == epochs).sum())
    return (f"Training: {len(summarised)} learned records trained their budget's fixed length ({span} epochs, no "
            f"early stopping) and kept their best validated epoch: the last one in {last} of them, and "
            f"{int(epochs.sub(kept).le(PATIENCE_EPOCHS - 1).sum())} kept one of their last {PATIENCE_EPOCHS} epochs.")


def stopping_note(summarised: pd.DataFrame, capped: bool) -> str:
    """`training_note` for budgets that stop by patience."""
    early = int(summarised["stopped_early"].astype(bool).sum())
    epochs = pd.to_numeric(summarised["epochs_run"], errors="coerce")
    share = f"{early} of {len(summarised)} ({100 * early / len(summarised):.0f}%; the others reached the epoch cap)"
    note = (f"Training: {share if early < len(summarised) else f'all {early}'} learned records with a training "
            f"summary stopped by patience (validation minADE@20 stopped improving), after "
            f"{int(epochs.min())}-{int(epochs.max())} epochs (median {epochs.median():g}).")
    at_cap = summarised[~summarised["stopped_early"].astype(bool)]
    if capped and not at_cap.empty:
        listed = []
        for r in at_cap.sort_values(["predictor", "benchmark", "seed"]).to_dict("records"):
            gain = late_gain(r.get("val_curve"))
            listed.append(f"{escape(r['predictor'])} on {r['benchmark']} seed {r['seed']}"
                          + ("" if gain is None else f" ({100 * gain:.1f}%)"))
        note += (f" Reached the cap, with how much lower the best validation minADE@20 was after its last "
                 f"{PATIENCE_EPOCHS} epochs than before them: " + ", ".join(listed) + ".")
    first = first_chance(summarised)
    if capped and not first.empty:
        listed = [f"{escape(r['predictor'])} on {r['benchmark']} seed {r['seed']} (epoch {int(r['best_epoch'])} "
                  f"of {int(r['epochs_run'])})"
                  for r in first.sort_values(["predictor", "benchmark", "seed"]).to_dict("records")]
        note += (f" Stopped at the first chance patience gave, keeping one of the first {PATIENCE_EPOCHS} epochs "
                 "(an early validation minimum that the later, noisier epochs did not beat: the number may be "
                 "the stopping rule's more than the model's): " + ", ".join(listed) + ".")
    elif not first.empty:
        note += (f" {len(first)} of them stopped at the first chance patience gave, keeping one of their first "
                 f"{PATIENCE_EPOCHS} epochs (listed in RUNS.md).")
    return note


def first_chance(long: pd.DataFrame) -> pd.DataFrame:
    """The learned records stopped at the first chance patience gave: they kept one of their
    first `PATIENCE_EPOCHS` epochs, an early validation minimum the later epochs did not beat."""
    if "stopped_early" not in long or "best_epoch" not in long:
        return long.iloc[:0]
    kept = pd.to_numeric(long["best_epoch"], errors="coerce")
    return long[long["stopped_early"].eq(True) & (kept <= PATIENCE_EPOCHS)]


def first_chance_cells(long: pd.DataFrame) -> set[tuple[str, str]]:
    """(row, fold name) of every cell with a `first_chance` record: the clean side of a
    degradation comparison that may be undertrained."""
    early = first_chance(long)
    return {(row, fold_name(b, s)) for row, b, s in zip(early["row"], early["benchmark"], early["suite"], strict=True)}


def late_gain(curve: object) -> float | None:
    """Relative fall of the best validation value over a run's last `PATIENCE_EPOCHS` epochs
    (0 when they brought nothing); None for a curve too short or missing."""
    values = [float(v) for v in curve if isinstance(v, (int, float)) and math.isfinite(v)] \
        if isinstance(curve, (list, tuple)) else []
    if len(values) <= PATIENCE_EPOCHS:
        return None
    before = min(values[:-PATIENCE_EPOCHS])
    return (before - min(values)) / before if before > 0 else None


def checkpoints_table(long: pd.DataFrame) -> str:
    """Which trained weights each learned record scored: its key and the checkpoint folder under
    the cache's `checkpoints/` ("" when no record names one: records older than the field)."""
    named = long[long["checkpoint"].map(lambda c: isinstance(c, str))] if "checkpoint" in long else long.iloc[:0]
    if named.empty:
        return ""
    ordered = named.sort_values(["benchmark", "order", "row", "seed"], kind="stable") if "order" in named else named
    rows = [[escape(r["predictor"]), str(r["seed"]), str(r["job_key"])[:10], f"`{r['checkpoint']}`"]
            for r in ordered.to_dict("records")]
    return markdown(["Predictor", "Seed", "Key", "Checkpoint"], rows)


def runs_table(long: pd.DataFrame) -> str:
    """One short row per record: what ran, with which code and data, when and how long."""
    rows = []
    ordered = long.sort_values(["benchmark", "order", "row", "seed"], kind="stable")
    for r in ordered.to_dict("records"):
        revision = r["revision"] if isinstance(r["revision"], str) else ""
        short = revision[:7] + ("+" if revision.endswith("+dirty") else "") if revision else MISSING
        elapsed = r["elapsed_s"]
        budget = r["budget"] if isinstance(r["budget"], str) else MISSING
        rows.append([escape(r["predictor"]), r["benchmark"], str(r["seed"]), budget,  # settings: budget and key
                     str(r["job_key"])[:10], short, str(r["created"] or "")[:10] or MISSING,
                     MISSING if elapsed is None or (isinstance(elapsed, float) and math.isnan(elapsed))
                     else f"{elapsed:.0f} s" if elapsed >= 1 else f"{elapsed:.2f} s",
                     (r["data"] or MISSING)[:8], "yes" if r["per_agent"] else "no"])
    return markdown(["Predictor", "Benchmark", "Seed", "Budget", "Key", "Revision", "Date", "Elapsed",
                     "Data", "Agents"], rows)
