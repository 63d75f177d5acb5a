"""The README's results section: a short summary of the committed records, written between
two markers by the same command that writes LEADERBOARD.md, so the README never quotes a
number no record holds (`tests/test_regression_anchors.py` checks it is current).

It shows the headline suites only: per predictor the newest EgoSim-ETH suite's AVG (the mean of
the five fold means, per seed, then mean ± std over the seeds that have every fold) with how many
folds and seeds are done, the newest EgoSim-Crowd cell (`headline`: the newest versions the
records hold), and the findings' verdict table (their evidence is in LEADERBOARD.md).
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from pathlib import Path

import pandas as pd
from egotraj_bench.leaderboard.aggregate import registry_members, suite_avg_per_seed
from egotraj_bench.leaderboard.findings import VERDICT_HEADER, findings, verdict_rows
from egotraj_bench.leaderboard.tables import (
    all_same,
    escape,
    markdown,
    plus_minus,
    seed_count,
    training_note,
)

from egotraj_bench.errors import EgoTrajError
from egotraj_bench.fileio import atomic_write_text

START = "<!-- results: written by `egotraj-bench run leaderboard/runs.toml` (or `egotraj-bench leaderboard --readme`); do not edit -->"
END = "<!-- /results -->"
SUITE = "EgoSim-ETH-v2"  # the headline suites when the records hold none (`headline`)
CROWD = "EgoSim-Crowd-v2"
ADE, FDE = "minADE@20", "minFDE@20"
MISSING = "–"


def spread(values: pd.Series, same: bool = False) -> str:
    """`1.23 ± 0.04` over seeds (± 0.00 for one seed would claim a spread: it says `(1 seed)`)."""
    return plus_minus(values.mean(), values.std(ddof=1), len(values), same=same)


def cell(per_seed: pd.DataFrame) -> str:
    """`ADE / FDE (n)` from one row per seed with the two metric columns; `(n, deterministic)`
    where every seed gave the same two numbers."""
    if per_seed.empty:
        return MISSING
    stds = (per_seed[ADE].std(ddof=1), per_seed[FDE].std(ddof=1))
    same = all_same(len(per_seed), *stds)
    return f"{spread(per_seed[ADE], same)} / {spread(per_seed[FDE], same)} {seed_count(len(per_seed), *stds)}"


def headline(long: pd.DataFrame) -> tuple[str, str]:
    """The EgoSim-ETH suite and EgoSim-Crowd benchmark the README shows: the newest versions
    with records (a leaderboard shows one version, `runfile.documents`), else SUITE and CROWD."""
    def newest(names: pd.Series, pattern: str, default: str) -> str:
        found = [name for name in names.dropna().unique() if re.fullmatch(pattern, str(name))]
        return max(found, key=lambda name: int(str(name).rsplit("-v", 1)[1])) if found else default

    if long.empty:
        return SUITE, CROWD
    return newest(long["suite"], r"EgoSim-ETH-v\d+", SUITE), newest(long["benchmark"], r"EgoSim-Crowd-v\d+", CROWD)


def suite_rows(long: pd.DataFrame) -> list[list[str]]:
    suite, crowd = headline(long)
    folds = registry_members(suite) or ()
    rows = []
    if long.empty:
        return rows
    part = long[long["benchmark"].isin([*folds, crowd])]
    for row in sorted(dict.fromkeys(part["row"]), key=lambda r: (part.loc[part["row"] == r, "order"].iloc[0], r)):
        mine = part[part["row"] == row]
        eth = mine[mine["benchmark"].isin(folds)]
        avg = suite_avg_per_seed(eth, folds, [ADE, FDE])
        seeds_per_fold = eth.groupby("benchmark")["seed"].nunique()
        low, high = (int(seeds_per_fold.min()), int(seeds_per_fold.max())) if len(seeds_per_fold) else (0, 0)
        seeds = f"{low}-{high} seeds" if low != high else "1 seed" if high == 1 else f"{high} seeds"
        done = f"{len(seeds_per_fold)}/{len(folds)}" + (f" ({seeds})" if high else "")
        crowd_cell = mine[mine["benchmark"] == crowd].groupby("seed")[[ADE, FDE]].mean()
        rows.append([str(row), cell(avg), done, cell(crowd_cell)])
    return rows


def rebase_links(text: str, written_in: str | os.PathLike, shown_in: str | os.PathLike) -> str:
    """`text`'s relative markdown links, written for a file in folder `written_in` (a leaderboard's
    status note), rewritten for a file in folder `shown_in` (the README), so they still resolve."""
    def rebase(match: re.Match) -> str:
        target = match.group(1)
        if re.match(r"[A-Za-z][A-Za-z0-9+.-]*:|#|/", target):  # a URL, an anchor of the page, an absolute path
            return match.group(0)
        path, hash_, anchor = target.partition("#")
        moved = Path(os.path.relpath(Path(written_in) / path, shown_in)).as_posix()
        return f"]({moved}{hash_}{anchor})"

    return re.sub(r"\]\(([^)\s]+)\)", rebase, text)


def results_block(long: pd.DataFrame, status: str = "", sections: Sequence[pd.DataFrame] = (),
                  board: str = "leaderboard/LEADERBOARD.md") -> str:
    """The text between the markers (markers included); `status` (how far the run file is)
    first; `sections`: the records of the run file's own entries (the ablation's claims);
    `board`: the document these records are the summary of, relative to the README."""
    suite, crowd = headline(long)
    runs = Path(board).with_name("RUNS.md").as_posix()
    lines = [START, "", *([status, ""] if status else []),
             f"minADE@20 / minFDE@20 in metres, mean ± std over seeds (number of seeds). {suite} AVG: the mean of "
             "its five fold means per seed, over the seeds that have every fold; *folds* says how far the run "
             f"is. Full tables, spread per fold, significance and figures: [{board}]({board}); the records: "
             f"[{runs}]({runs}).", ""]
    rows = suite_rows(long)
    if rows:
        lines += [markdown(["Predictor", f"{suite} AVG", "folds (seeds)", crowd], rows), ""]
        note = training_note(long[long["benchmark"].isin([*(registry_members(suite) or ()), crowd])])
        if note:
            lines += [note, ""]
    else:
        lines += [f"No records on {suite} or {crowd} yet.", ""]
    found = findings(long, sections) if not long.empty else []
    if found:
        lines += ["The paper's claims, each tested on the stand-in of the data it comes from (T2FPV-ETH → "
                  f"{suite}, EgoTraj-TBD and Table III → {crowd}), on the rows it is about, with two tests that "
                  "must both exclude 0 for a verdict: the agents+seeds bootstrap and a Welch t-test over the "
                  "per-seed suite AVGs (training runs as the unit). The sentence each claim comes from and the "
                  f"evidence behind each verdict: [{Path(board).name}, *Findings*]({board}"
                  "#findings-the-papers-claims-measured-here).", ""]
        lines += [markdown(VERDICT_HEADER, [[escape(cell) for cell in row] for row in verdict_rows(found)]), ""]
    lines.append(END)
    return "\n".join(lines)


def update(readme: str | os.PathLike, long: pd.DataFrame, status: str = "",
           sections: Sequence[pd.DataFrame] = (), board: str = "leaderboard/LEADERBOARD.md") -> Path:
    """Replace the marked section of `readme` with the current results block."""
    path = Path(readme)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise EgoTrajError(f"cannot read {path} to write its results section: {exc}") from exc
    start, end = text.find(START), text.find(END)
    if start < 0 or end < start:
        raise EgoTrajError(f"{path} has no results section: add the two lines\n{START}\n{END}\n"
                           "where the results should go, then rerun")
    return atomic_write_text(path, text[:start] + results_block(long, status, sections, board) + text[end + len(END):])
