"""The leaderboard document: records -> one long frame -> cells -> tables, figures, RUNS.md.

Records are read through `egotraj_bench.records`; `egotraj_bench.leaderboard.aggregate` says what a cell
is (seeds pooled, settings never blended, duplicates refused, suite AVG only when complete);
`egotraj_bench.leaderboard.tables`, `figures` and `export` are views of those cells.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
from egotraj_bench.leaderboard import export, figures, findings, paper, significance, tables
from egotraj_bench.leaderboard.aggregate import Results, aggregate, long_frame, older_code

from egotraj_bench.fileio import atomic_write_text
from egotraj_bench.records import load_records, records_to_frame

DEFAULT_TITLE = "EgoTraj-Bench leaderboard"
RUNS_FILE = "RUNS.md"
INTRO = (
    "Metrics are in metres; lower is better. minADE@K / minFDE@K are pooled over agent rows (every "
    "evaluated agent counts once); where a predictor outputs more than K candidates the K it scores "
    "highest are used (never chosen by the ground truth). Best per metric column **bold**, second best "
    "*italic* (the LaTeX export underlines it). Column headers give the test agents (n). "
    "Which records each number rests on: [RUNS.md](RUNS.md)."
)
EGOSIM_NOTE = (
    "EgoSim benchmarks are simulated ego-view observations of ETH-UCY scenes: their numbers are not "
    "comparable to the paper's real T2FPV-ETH / EgoTraj-TBD ones (reference rows below)."
)


def load_results(results_dir: str | os.PathLike) -> pd.DataFrame:
    """Every record under a results folder as a frame (`records_to_frame`), records in attrs."""
    records = load_records(results_dir)
    frame = records_to_frame(records)
    frame.attrs["records"] = records
    return frame


def _long(results: Results | pd.DataFrame) -> pd.DataFrame:
    if isinstance(results, pd.DataFrame) and "row" in results.columns and "setting" in results.columns:
        return results
    if isinstance(results, (str, os.PathLike)):
        return long_frame(results)
    return long_frame(results)


def _only(long: pd.DataFrame, predictors: Sequence[str] | None) -> pd.DataFrame:
    if predictors is None:
        return long
    if isinstance(predictors, str):
        raise TypeError("predictors should be a list of names, not one string")
    return long[long["predictor"].isin(list(predictors)) | long["row"].isin(list(predictors))]


# ------------------------------------------------------------------------------ tables
def main_table(results: Results, k: int = 20, predictors: Sequence[str] | None = None) -> str:
    """One table per suite (and one for the suite-less benchmarks): predictors as rows, folds
    and the suite AVG as columns, `minADE@k/minFDE@k`."""
    long = _only(_long(results), predictors)
    if long.empty:
        return "No results."
    parts = []
    for grid in tables.grids(long, f"minADE@{k}", f"minFDE@{k}"):
        notes = tables.grid_notes(grid, long)
        parts.append(f"### {grid.title}\n\n{tables.grid_markdown(grid)}" + ("\n\n" + "\n".join(notes) if notes else ""))
        if grid.suite:
            pooled = tables.pooled_table(long, grid.suite, f"minADE@{k}", f"minFDE@{k}")
            if pooled:
                parts.append(pooled)
    return "\n\n".join(parts) if parts else "No results."


def k_table(results: Results, k_list: Sequence[int] = (1, 3, 5, 20)) -> str:
    return tables.k_tables(_long(results), k_list)


def strata_table(results: Results, k: int = 20) -> str:
    return tables.strata_tables(_long(results), k)


def export_main(results: Results, fmt: str, k: int = 20) -> str:
    """The main tables as md, csv, latex or json."""
    if fmt not in export.FORMATS:
        raise ValueError(f"unknown format {fmt!r}; formats are {', '.join(export.FORMATS)}")
    long = _long(results)
    if fmt == "md":
        return main_table(long, k) + "\n"
    grids = tables.grids(long, f"minADE@{k}", f"minFDE@{k}")
    return {"csv": export.to_csv, "latex": export.to_latex, "json": export.to_json}[fmt](grids)


# ---------------------------------------------------------------------------- sections
def _significance(long: pd.DataFrame) -> str:
    found, lacking = significance.main_pairs(long)
    lines = [
        "Paired difference of per-agent minADE@20 on the same test agents (A − B; seed means per agent "
        f"where there are several), with a {significance.CONFIDENCE:.0%} percentile bootstrap interval that "
        f"resamples the agents and, where a row has several seeds, its seeds ({significance.RESAMPLES} "
        "resamples, fixed seed); an interval containing 0 is a tie. "
        "`egotraj-bench compare A B -b BENCH` gives any other pair."]
    if found:
        lines.append(tables.markdown(significance.COMPARISON_HEADER, significance.comparison_rows(found)))
        by_type = significance.row_type_rows(long, found)
        if by_type:
            lines += ["The same differences by row type (mean of A − B over the fold's rows of each type, their "
                      "number in brackets): *ego* rows are the observers' own, clean, fully valid histories; "
                      "*non-ego complete* rows are seen through the camera with every step valid; *incomplete* rows "
                      "have at least one invalid step, the only rows CoFE changes (`leaderboard/rows.py`).",
                      tables.markdown(significance.ROW_TYPE_HEADER, by_type)]
    if lacking:
        lines.append("Pairs without per-agent files, so no test yet: their records were written before "
                     "per-agent errors were saved, and the learned predictors need hours of training to rerun.\n\n"
                     + "\n".join(f"- {item}" for item in lacking))
    return "\n\n".join(lines)


def _paper(long: pd.DataFrame) -> str:
    parts = [f"**Reference rows, {paper.REFERENCE_NOTE}.** From {paper.SOURCE_RESULTS}; the paper's folds "
             "are T2FPV-ETH, its AVG the mean over them.", tables.paper_table(),
             f"From {paper.SOURCE_ABLATION} ({paper.ABLATION_LEGEND}); {paper.REFERENCE_NOTE}:",
             tables.ablation_table()]
    agreement = tables.rank_agreement(long)
    if agreement is None:
        parts.append("Rank agreement: fewer than three predictors have both a full EgoSim-ETH AVG here and a "
                     "T2FPV-ETH AVG in the paper.")
    else:
        order = lambda values: " < ".join(sorted(values, key=values.get))  # noqa: E731
        parts.append(
            f"Rank agreement of our EgoSim-ETH AVG with the paper's T2FPV-ETH AVG (minADE@20) over the "
            f"{agreement['n']} predictors both have: Kendall tau = {agreement['tau']:.2f} (p = {agreement['p']:.2f}).\n"
            f"Ours: {order(agreement['ours'])}.\nPaper: {order(agreement['paper'])}.")
    return "\n\n".join(parts)


@dataclass
class Section:
    """A section of its own (a run file entry with its own results folder, e.g. the ablation):
    a title, a paragraph, and its records as rows x K with the spread over seeds, in the
    order of its predictors."""

    title: str
    intro: str
    long: pd.DataFrame
    k_list: tuple[int, ...]
    predictors: tuple[str, ...] = ()

    def markdown(self, main: pd.DataFrame | None = None) -> str:
        """`main`: the main records, for the best classical predictor at K = 1 beside these rows."""
        table = tables.k_spread_table(self.long, self.k_list, self.predictors) if not self.long.empty else ""
        return "\n\n".join([f"## {self.title}", self.intro, table or "No records yet.", *self.context(main),
                              *self.steps()])

    def context(self, main: pd.DataFrame | None) -> list[str]:
        """Per benchmark, the K = 1 note of `tables.k1_note` with the main records' classical rows."""
        if main is None or self.long.empty or 1 not in self.k_list:
            return []
        notes = []
        for bench in sorted(self.long["benchmark"].unique()):
            classical = main[(main["benchmark"] == bench) & main["predictor"].isin(tables.CLASSICAL)]
            if classical.empty:
                continue
            both = pd.concat([classical, self.long[self.long["benchmark"] == bench]])
            cells = aggregate(both, ["minADE@1"])
            cells = cells[cells["kind"] == "fold"]
            note = tables.k1_note(cells, list(cells["row"]))
            if note:
                notes.append(f"{bench}, {note.removesuffix('.')} (its classical rows: the main records).")
        return notes

    def steps(self) -> list[str]:
        """Each row against the one above it on the same test agents: does that step help?"""
        if self.long.empty or len(self.predictors) < 2:
            return []
        found, lacking = significance.step_pairs(self.long, self.predictors, self.k_list)
        parts = []
        if found:
            ks = sorted({int(c.metric.split("@")[1]) for c in found})
            parts += ["Each row against the one above it (A − B: paired per-agent minADE on the same test agents, "
                      "95% bootstrap interval over agents and seeds, as in *Significance*; below 0: the step helps; "
                      f"at K = {', '.join(map(str, ks))}, the K the per-agent files keep):",
                      tables.markdown(significance.COMPARISON_HEADER, significance.comparison_rows(found))]
        if lacking:
            parts.append("Not paired: " + "; ".join(lacking) + ".")
        return parts


def render(results: Results, title: str = DEFAULT_TITLE, pictures: dict[str, Path] | None = None,
           sections: Sequence[Section] = (), status: str = "") -> str:
    """The whole leaderboard document (markdown); `pictures` maps section to a PNG to link;
    `sections` come after the main results, before the paper's reference rows; `status` (how far
    a run file is, `runfile.progress_note`) comes first, so a partial table says it is one."""
    long = _long(results)
    pictures = pictures or {}
    parts = [f"# {title}", INTRO, *[note for note in [status, older_code_note(long, short=True)] if note]]
    if long.empty:
        return "\n\n".join([*parts, "No results."]) + "\n"
    if long["benchmark"].str.startswith("EgoSim").any():
        parts.append(EGOSIM_NOTE)
        versions = sorted({b.rsplit("-", 1)[-1] for b in long["benchmark"] if b.startswith("EgoSim")}, reverse=True)
        if len(versions) > 1:
            parts.append(f"EgoSim versions here: {', '.join(versions)}, newest first. Each version is other "
                         "simulated data (its own records, budgets and seeds): compare rows within one version only.")

    def picture(key: str, alt: str) -> None:
        for name, path in pictures.items():
            if name.startswith(key):
                parts.append(f"![{alt}]({path.name})")

    parts += ["## Main tables (minADE@20 / minFDE@20)", main_table(long)]
    picture("bars", "minADE@20 per fold")
    spread = tables.spread_table(long, "minADE@20", "minFDE@20")
    parts += ["## Seeds and spread", spread or
              f"Every cell rests on one seed (seeds present: {', '.join(str(s) for s in sorted(long['seed'].unique()))}); "
              "no spread to show yet."]
    parts += ["## Significance", _significance(long)]
    claims = findings.findings_table(long, [section.long for section in sections])
    if claims:
        parts += ["## Findings: the paper's claims, measured here", FINDINGS_INTRO, claims]
    ks = tables.k_tables(long)
    if ks:
        parts += ["## minADE / minFDE by K", "Suite tables use the suite AVG (rows with every fold); rows "
                  "with fewer than two K values are left out.", ks]
        picture("by_k", "minADE vs K")
    joint = tables.joint_tables(long)
    if joint:
        parts += ["## Joint metrics, misses and collisions (K=20)",
                  "JADE/JFDE@20: per scene, the best rank position over all agents together (m); MR@20: agents "
                  "whose 20 candidates all end over 2 m away; collisions: agents whose top candidate comes "
                  "within 0.2 m of another agent's at one step. Suite tables: AVG of the folds.", joint]
    degradation = tables.degradation_table(long)
    if degradation:
        parts += ["## Clean -> ego-view degradation (minADE@20)",
                  f"ETH-UCY fold (clean history) → {tables.ego_suite(long)} fold of the same name (simulated ego-view "
                  "history), with the ratio. **The agents differ** (n clean → n ego-view in the header): "
                  "EgoSim-ETH scores the agents seen by its simulated observer.", degradation]
        picture("degradation", "clean vs ego-view")
    strata = tables.strata_tables(long)
    if strata:
        parts += ["## Noise strata (minADE@20 / minFDE@20)",
                  "Agents binned by the noise of their observed history (bins in numeric order; Agents = "
                  "agents in the bin).", strata]
        picture("strata", "error by noise stratum")
    parts += [section.markdown(long) for section in sections]
    parts += ["## Paper reference (not reproduced here)", _paper(long)]
    return "\n\n".join(parts) + "\n"


FINDINGS_INTRO = (
    "Each quantitative claim of the paper's results (`leaderboard/paper.py`, with the sentence it comes from) "
    "tested on the stand-in of its data: T2FPV-ETH → EgoSim-ETH, EgoTraj-TBD and Table III → EgoSim-Crowd, "
    "both → both (`leaderboard/findings.py`). *Rows*: the test rows the claim is about (a claim about "
    "correcting noise is tested on the rows that carry it: *incomplete*, rows with an invalid history step, for "
    "CoFE; *non-ego* for BiFlow's history stream). *Bootstrap*: the paired difference of the suite AVG (each "
    "fold weighing the same) with its 95% interval, agents and seeds resampled within each fold. *Seed test*: "
    f"{significance.SEED_TEST} (training runs as the unit; Welch because an exact permutation test over 3 + 3 "
    "seed labels cannot go below p = 0.1). **confirmed** / **refuted**: both exclude 0, the paper's way or the "
    "other; **not significant**: either contains 0 (\"decided by the seed count\" where only the bootstrap "
    "excludes it); **mixed**: the suites disagree; a claim about a size (\"over 11%\") is refuted when both "
    "intervals lie below it. Our benchmarks are simulated ego-view versions of the paper's scenes: a verdict is "
    "about this stand-in, at our CPU budgets, not about the real data."
)


def older_code_note(long: pd.DataFrame, short: bool = False) -> str:
    """What `long_frame` left out: seeds made by older code than the newest of their setting."""
    older = older_code(long)
    if not older:
        return ""
    if short:
        return (f"{len(older)} record(s) made by older code than the newest record of their setting are left out "
                "of every table (listed in [RUNS.md](RUNS.md)): seeds of two code revisions are never pooled.")
    listed = "; ".join(f"{o['predictor']} on {o['benchmark']} seed {o['seed']} (key {o['job_key'][:10]})"
                       for o in sorted(older, key=lambda o: (o["benchmark"], o["predictor"], o["seed"])))
    return (f"Left out of every table: {len(older)} record(s) made by older code of their predictor than the "
            "newest record of the same setting, so that no cell pools seeds of two code revisions (rerunning the "
            f"run file replaces them and moves them to superseded/): {listed}.")


def runs(results: Results, sections: Sequence[Section] = ()) -> str:
    long = _long(results)
    text = (f"# Runs behind the leaderboard\n\nOne row per record ({len(long)}): key = job key prefix "
            "(the record file name ends with it), revision = git commit (+: with uncommitted changes), data = checksum prefix of the "
            "test files, agents = whether per-agent errors are saved (for `compare`); the budget and the key tell "
            "two settings of one predictor apart.\n\n"
            + "".join(f"{note}\n\n" for note in [older_code_note(long), tables.training_note(long, capped=True)]
                      if note)
            + tables.runs_table(long) + "\n")
    for section in sections:
        if not section.long.empty:
            note = older_code_note(section.long)
            text += f"\n## {section.title}\n\n" + (f"{note}\n\n" if note else "") + tables.runs_table(section.long) + "\n"
    return text


def write(results: Results, path: str | os.PathLike, pictures: bool = True, sections: Sequence[Section] = (),
          status: str = "") -> Path:
    """Write the document to `path`, `RUNS.md` and the PNGs beside it (each atomically); `status`
    as `render` takes it."""
    target = Path(path)
    long = _long(results)
    drawn: dict[str, Path] = {}
    if pictures and not long.empty:
        folder = target.parent
        for suite in [s for s in dict.fromkeys(long["suite"].dropna())]:
            made = figures.fold_bars(long, suite, folder / f"bars_{suite}.png")
            if made:
                drawn[f"bars_{suite}"] = made
        for key, draw in (("by_k", figures.by_k), ("degradation", figures.degradation),
                          ("strata", figures.by_stratum)):
            made = draw(long, folder / f"{key}.png")
            if made:
                drawn[key] = made
    atomic_write_text(target.parent / RUNS_FILE, runs(long, sections))
    return atomic_write_text(target, render(long, pictures=drawn, sections=sections, status=status))
