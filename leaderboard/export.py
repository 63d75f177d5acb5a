"""The main tables as CSV, LaTeX (the paper's style) or JSON, from the same grids as the markdown.

CSV and JSON are tidy: one row per (table, predictor row, column) with the K, the seed-mean
numbers at full precision, their std over seeds and standard error (std / sqrt(seeds); empty
with one seed; for a suite AVG, over the per-seed AVGs) and the seed count, so a script can
re-check every cell. LaTeX is one booktabs
`tabular` per table, `\\textbf` for the best and `\\underline` for the second best per metric
column (a tie for best leaves no second: `tables.marks`), a `\\midrule` between predictor groups.
"""

from __future__ import annotations

import json
import math

import pandas as pd
from egotraj_bench.leaderboard.tables import BEST, SECOND, Grid, grid_marks, number

FORMATS = ("md", "csv", "latex", "json")
TIDY_COLUMNS = ["table", "row", "group", "column", "header", "K", "minADE", "minADE_std", "minADE_stderr",
                "minFDE", "minFDE_std", "minFDE_stderr", "seeds"]


def _spread(std: pd.DataFrame | None, row: str, column: str, seeds: int | None) -> tuple[float, float]:
    """(std, standard error) of one cell; NaN where it rests on one seed."""
    value = math.nan if std is None else float(std.loc[row, column])
    if pd.isna(value) or not seeds or seeds < 2:
        return math.nan, math.nan
    return value, value / math.sqrt(seeds)


def tidy(grids: list[Grid]) -> pd.DataFrame:
    rows = []
    for grid in grids:
        for row in grid.ade.index:
            for column in grid.ade.columns:
                ade, fde = grid.ade.loc[row, column], grid.fde.loc[row, column]
                if pd.isna(ade) and pd.isna(fde):
                    continue
                seeds = grid.seeds.loc[row, column]
                seeds = None if pd.isna(seeds) else int(seeds)
                rows.append([grid.title, row, grid.groups.get(row, ""), column, grid.headers[column], grid.k,
                             ade, *_spread(grid.ade_std, row, column, seeds),
                             fde, *_spread(grid.fde_std, row, column, seeds), seeds])
    return pd.DataFrame(rows, columns=TIDY_COLUMNS)


def to_csv(grids: list[Grid]) -> str:
    return tidy(grids).to_csv(index=False)


def to_json(grids: list[Grid]) -> str:
    records = json.loads(tidy(grids).to_json(orient="records"))
    return json.dumps(records, indent=1) + "\n"


def _tex_escape(text: str) -> str:
    for old, new in (("\\", r"\textbackslash{}"), ("&", r"\&"), ("%", r"\%"), ("_", r"\_"), ("#", r"\#"),
                     ("–", "--"), ("→", r"$\rightarrow$")):
        text = text.replace(old, new)
    return text


def _tex_value(value: float, mark: str) -> str:
    text = number(value)
    if text == "–":
        return "--"
    if mark == BEST:
        return "\\textbf{" + text + "}"
    return "\\underline{" + text + "}" if mark == SECOND else text


def grid_latex(grid: Grid) -> str:
    ade_marks, fde_marks = grid_marks(grid)
    cells = pd.DataFrame(index=grid.ade.index, columns=grid.ade.columns, dtype=object)
    for row in grid.ade.index:
        for column in grid.ade.columns:
            ade, fde = grid.ade.loc[row, column], grid.fde.loc[row, column]
            cells.loc[row, column] = "--" if pd.isna(ade) and pd.isna(fde) else (
                f"{_tex_value(ade, ade_marks.loc[row, column])}/{_tex_value(fde, fde_marks.loc[row, column])}")
    cells.index = [_tex_escape(str(r)) for r in cells.index]
    cells.columns = [_tex_escape(grid.headers[c]) for c in grid.ade.columns]
    body = cells.to_latex(escape=False, column_format="l" + "c" * len(cells.columns), index=True,
                          index_names=False)
    lines = body.splitlines()
    header = lines.index(r"\toprule") + 1
    lines[header] = "Predictor" + lines[header]
    out, previous = [], None
    rows = list(grid.ade.index)
    row_lines = [i for i, line in enumerate(lines) if line.endswith(r"\\") and i > lines.index(r"\midrule")]
    for i, line in enumerate(lines):
        if i in row_lines:
            group = grid.groups.get(rows[row_lines.index(i)], "")
            if previous is not None and group != previous:
                out.append(r"\midrule")
            previous = group
        out.append(line)
    k = "K" if grid.k is None else grid.k
    caption = (f"% {grid.title}: minADE@{k}/minFDE@{k} (m); best \\textbf{{bold}}, second \\underline{{underlined}}"
               + ("; AVG = mean of the fold means" if grid.suite else ""))
    return caption + "\n" + "\n".join(out)


def to_latex(grids: list[Grid]) -> str:
    return "\n\n".join(grid_latex(grid) for grid in grids) + "\n"


def parse_latex_cells(text: str) -> list[list[str]]:
    """Rows of cells of LaTeX tabulars, marks removed (for checks of an export)."""
    rows = []
    for line in text.splitlines():
        line = line.strip()
        if not line.endswith(r"\\") or line.startswith("\\") and not line.startswith(r"\textbf"):
            continue
        cells = [c.strip() for c in line[:-2].split("&")]
        cleaned = []
        for cell in cells:
            for macro in (r"\textbf{", r"\underline{"):
                while macro in cell:
                    start = cell.index(macro)
                    end = cell.index("}", start)
                    cell = cell[:start] + cell[start + len(macro):end] + cell[end + 1:]
            cleaned.append(cell)
        rows.append(cleaned)
    return rows
