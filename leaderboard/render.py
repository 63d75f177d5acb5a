"""The leaderboard document: records -> one long frame -> cells -> tables, figures, RUNS.md.

Records are read through `egotraj_bench.records`; `egotraj_bench.leaderboard.aggregate` says what a cell
is (seeds pooled, settings never blended, duplicates refused, suite AVG only when complete);
`egotraj_bench.leaderboard.tables`, `figures` and `export` are views of those cells.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
from egotraj_bench.leaderboard import export, figures, findings, paper, significance, tables
from egotraj_bench.leaderboard.aggregate import Results, aggregate, long_frame, older_code

from egotraj_bench.errors import EgoTrajError
from egotraj_bench.fileio import atomic_write_text
from egotraj_bench.records import load_records, records_to_frame

DEFAULT_TITLE = "EgoTraj-Bench leaderboard"
RUNS_FILE = "RUNS.md"
INTRO = (
    "Metrics are in metres; lower is better. minADE@K / minFDE@K are pooled over agent rows (every "
    "evaluated agent counts once); where a predictor outputs more than K candidates the K it scores "
    "highest are used (never chosen by the ground truth). Best per metric column **bold**, second best "
    "*italic* (the LaTeX export underlines it); values tied for best are all bold, and then none is "
    "second. Column headers give the test agents (n). "
    "Which records each number rests on: [RUNS.md](RUNS.md)."
)
GLOSSARY = Path(__file__).resolve().parents[1] / "docs" / "glossary.md"  # in a checkout of the repo
GLOSSARY_LINK = "../docs/glossary.md"  # from leaderboard/, where the committed document lives


def glossary_note(link: str | None) -> str:
    return (f"Terms (`cpu-converged`, `+cofe-fv`, setting, AVG, pooled, deterministic, ...): [glossary]({link})."
            if link else "")


def glossary_link(target: Path) -> str | None:
    """The glossary relative to a document written at `target`; None outside a checkout."""
    if not GLOSSARY.is_file():
        return None
    return Path(os.path.relpath(GLOSSARY, target.resolve().parent)).as_posix()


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
def main_table(results: Results, k: int = 20, predictors: Sequence[str] | None = None,
               k_in_headings: bool = False) -> str:
    """One table per suite (and one for the suite-less benchmarks): predictors as rows, folds
    and the suite AVG as columns, `minADE@k/minFDE@k`. `k_in_headings` names the metric in
    each table's heading (a table read on its own: exports, the CLI); the leaderboard
    document names it once in its section heading."""
    long = _only(_long(results), predictors)
    if long.empty:
        return "No results."
    parts = []
    for grid in tables.grids(long, f"minADE@{k}", f"minFDE@{k}"):
        notes = tables.grid_notes(grid, long)
        title = f"{grid.title} (minADE@{k} / minFDE@{k}, m)" if k_in_headings else grid.title
        parts.append(f"### {title}\n\n{tables.grid_markdown(grid)}" + ("\n\n" + "\n".join(notes) if notes else ""))
        if grid.suite:
            pooled = tables.pooled_table(long, grid.suite, f"minADE@{k}", f"minFDE@{k}")
            if pooled:
                parts.append(pooled)
    return "\n\n".join(parts) if parts else "No results."


def k_table(results: Results, k_list: Sequence[int] = (1, 3, 5, 20)) -> str:
    return tables.k_tables(_long(results), k_list)


def strata_table(results: Results, k: int = 20) -> str:
    return tables.strata_tables(_long(results), k)


class ExportError(EgoTrajError, ValueError):
    """An export of a K no record was evaluated at."""


def evaluated_ks(long: pd.DataFrame) -> list[int]:
    """The K values with at least one minADE@K number, ascending."""
    ks = {int(name.rpartition("@")[2]) for name in long.columns
          if name.startswith("minADE@") and name.rpartition("@")[2].isdigit() and long[name].notna().any()}
    return sorted(ks)


def export_main(results: Results, fmt: str, k: int = 20) -> str:
    """The main tables as md, csv, latex or json."""
    if fmt not in export.FORMATS:
        raise ValueError(f"unknown format {fmt!r}; formats are {', '.join(export.FORMATS)}")
    long = _long(results)
    evaluated = evaluated_ks(long)
    if long.empty:
        raise ExportError("no result records to export; run `egotraj-bench evaluate` first")
    if k not in evaluated:
        raise ExportError(f"no record has minADE@{k}: the records here have K = "
                          f"{', '.join(map(str, evaluated)) or 'none'}; pick one with --k, or evaluate "
                          f"with `--k {k}`")
    if fmt == "md":
        return main_table(long, k, k_in_headings=True) + "\n"
    grids = tables.grids(long, f"minADE@{k}", f"minFDE@{k}")
    return {"csv": export.to_csv, "latex": export.to_latex, "json": export.to_json}[fmt](grids)


# ---------------------------------------------------------------------------- sections
def _significance(long: pd.DataFrame) -> str:
    found, lacking = significance.main_pairs(long)
    own, own_lacking = significance.own_pairs(long)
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
                      "have at least one invalid step, the only rows CoFE changes (`egotraj_bench/rows.py`).",
                      tables.markdown(significance.ROW_TYPE_HEADER, by_type)]
    if lacking:
        lines.append("Pairs without per-agent files, so no test yet: their records were written before "
                     "per-agent errors were saved, and the learned predictors need hours of training to rerun.\n\n"
                     + "\n".join(f"- {item}" for item in lacking))
    if own:
        lines.append("Predictors that are not built in, each against the best other row on each benchmark "
                     "(lowest minADE@20 on the same test data):")
        lines.append(tables.markdown(significance.COMPARISON_HEADER, significance.comparison_rows(own)))
    if own_lacking:
        lines.append("Not compared: " + "; ".join(own_lacking) + ".")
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


def render(results: Results, title: str = DEFAULT_TITLE, pictures: Sequence[figures.Figure] = (),
           sections: Sequence[Section] = (), status: str = "", say: Callable[[str], None] | None = None,
           glossary: str | None = GLOSSARY_LINK, extra: Sequence[str] = ()) -> str:
    """The whole leaderboard document (markdown); `pictures` are the figures to link, each under
    its section, with its alt text (`figures.catalog`);
    `sections` come after the main results, before the paper's reference rows; `status` (how far
    a run file is, `runfile.progress_note`) comes first, so a partial table says it is one;
    `extra`: finished markdown sections after the own sections (the robustness curves);
    `glossary` is the link to docs/glossary.md (None: no link). `say` is told each long step
    (the bootstraps take most of the time)."""
    say = say or (lambda message: None)
    long = _long(results)
    parts = [f"# {title}", INTRO + (" " + glossary_note(glossary) if glossary else ""),
             *[note for note in [status, older_code_note(long, short=True)] if note]]
    if long.empty:  # the own sections and extra ones may have records of their own (a new run's first)
        return "\n\n".join([*parts, "No results.", *[section.markdown(None) for section in sections], *extra]) + "\n"
    if long["benchmark"].str.startswith("EgoSim").any():
        parts.append(EGOSIM_NOTE)
        versions = sorted({b.rsplit("-", 1)[-1] for b in long["benchmark"] if b.startswith("EgoSim")}, reverse=True)
        if len(versions) > 1:
            parts.append(f"EgoSim versions here: {', '.join(versions)}, newest first. Each version is other "
                         "simulated data (its own records, budgets and seeds): compare rows within one version only.")

    def picture(section: str) -> None:
        parts.extend(f"![{figure.alt}]({figure.filename})" for figure in pictures if figure.section == section)

    parts += ["## Main tables (minADE@20 / minFDE@20)", main_table(long)]
    picture("bars")
    spread = tables.spread_table(long, "minADE@20", "minFDE@20")
    parts += ["## Seeds and spread", spread or
              f"Every cell rests on one seed (seeds present: {', '.join(str(s) for s in sorted(long['seed'].unique()))}); "
              "no spread to show yet."]
    say("significance: paired bootstraps of the main pairs")
    parts += ["## Significance", _significance(long)]
    say("findings: the paper's claims against the records")
    claims = findings.findings_table(long, [section.long for section in sections])
    if claims:
        parts += ["## Findings: the paper's claims, measured here", FINDINGS_INTRO, claims]
    ks = tables.k_tables(long)
    if ks:
        parts += ["## minADE / minFDE by K", "Suite tables use the suite AVG (rows with every fold); rows "
                  "with fewer than two K values are left out.", ks]
        picture("by_k")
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
        picture("degradation")
    strata = tables.strata_tables(long)
    if strata:
        parts += ["## Noise strata (minADE@20 / minFDE@20)",
                  "Agents binned by the noise of their observed history, one table per noise factor (bins in "
                  f"numeric order; n = agents in the bin, *few* under {tables.SMALL_BIN}: a mean over a handful "
                  "of agents).", strata]
        picture("strata")
    if sections:
        say(f"{len(sections)} section(s) of their own: " + ", ".join(section.title for section in sections))
    parts += [section.markdown(long) for section in sections]
    parts += list(extra)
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


def runs(results: Results, sections: Sequence[Section] = (), glossary: str | None = GLOSSARY_LINK) -> str:
    long = _long(results)
    text = (f"# Runs behind the leaderboard\n\n{glossary_note(glossary) + ' ' if glossary else ''}"
            f"One row per record ({len(long)}): key = job key prefix "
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
    shown = pd.concat([long, *(section.long for section in sections if not section.long.empty)], ignore_index=True)
    checkpoints = tables.checkpoints_table(shown.drop_duplicates("job_key"))
    if checkpoints:
        text += ("\n## Checkpoints\n\nThe trained weights each learned record scored: a folder under "
                 "`$EGOTRAJ_BENCH_CACHE/checkpoints/` of the machine that ran it, kept outside git for the sweeps "
                 "and rescorings that reuse it (records of one training job name the same folder; a rerun on "
                 "another machine trains it again, or reuses a copy of it).\n\n" + checkpoints + "\n")
    return text


def _undrawn_figures(folder: Path, drawn: set[str]) -> list[Path]:
    """The figures of the catalogue's file names in `folder` that this render did not draw."""
    return sorted({path for pattern in figures.FILE_PATTERNS for path in folder.glob(pattern)
                   if path.name not in drawn})


def write(results: Results, path: str | os.PathLike, pictures: bool = True, sections: Sequence[Section] = (),
          status: str = "", progress: bool = True, extra: Sequence[str] = ()) -> Path:
    """Write the document to `path`, `RUNS.md` and the PNGs beside it (each atomically); `status`
    as `render` takes it. The figures need matplotlib; without it they are left out with one
    line on stderr. `progress`: each step on stderr (minutes for a full leaderboard)."""
    started = time.perf_counter()

    def say(message: str) -> None:
        if progress:
            print(f"leaderboard: {message} ({time.perf_counter() - started:.0f} s)", file=sys.stderr, flush=True)

    target = Path(path)
    long = _long(results)
    drawn: list[figures.Figure] = []
    if pictures and not long.empty and not figures.available():
        print("leaderboard: figures left out: matplotlib is not installed (pip install matplotlib)", file=sys.stderr)
        pictures = False
    if pictures and not long.empty:
        say(f"drawing figures beside {target.name}")
        drawn = [figure for figure in figures.catalog(long) if figure.draw(target.parent)]
    if pictures:
        for stale in _undrawn_figures(target.parent, {figure.filename for figure in drawn}):
            say(f"removing {stale.name}: no record of this document draws it now")
            stale.unlink()
    link = glossary_link(target)
    say(f"{RUNS_FILE}: {len(long)} record(s)")
    atomic_write_text(target.parent / RUNS_FILE, runs(long, sections, glossary=link))
    say(f"tables of {target.name}")
    written = atomic_write_text(target, render(long, pictures=drawn, sections=sections, status=status, say=say,
                                               glossary=link, extra=extra))
    say(f"{target} written")
    return written
