"""The leaderboard as a static web site: one self-contained folder (HTML, one small CSS and
plain-JS file, the figures), no network at view time, opened from `file://` or any server.

- `index.html`: the main tables (one per suite, one for the suite-less benchmarks), every
  column sortable, filterable by benchmark and predictor family, each cell `mean ± std`
  with its seed count and a link to the records it rests on; the figures; the Findings
  section of the leaderboard document, as it is (whatever `findings.py` writes).
- `records.html`: per cell, its records with their provenance (config, budget, data
  checksums, git revision, code hash) and the training curve as an inline SVG.
- `report.html`: the whole markdown leaderboard (LEADERBOARD.md) and RUNS.md as HTML.

The numbers come from the same `aggregate` cells as the markdown tables. The site is built
output, never committed: `egotraj-bench site --out DIR`, the run file's render (its
`site` default) and CI build it from the records (docs/site.md).
"""

from __future__ import annotations

import hashlib
import html
import json
import os
import re
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pandas as pd
from egotraj_bench.leaderboard import figures, tables
from egotraj_bench.leaderboard.aggregate import suite_avg_per_seed, suite_members

from egotraj_bench.fileio import atomic_write_text
from egotraj_bench.records import RecordError

ADE, FDE = "minADE@20", "minFDE@20"
TEMPLATES = Path(__file__).with_name("site_templates")
STATIC = ("site.css", "site.js")
FIGURES_DIR = "figures"


# ------------------------------------------------------------------------------ cells
def cell_id(unit: str, row: str, column: str) -> str:
    return "c-" + hashlib.sha256(f"{unit}\0{row}\0{column}".encode()).hexdigest()[:12]


def record_id(job_key: str) -> str:
    return f"r-{job_key}"


def _seeds_text(n: int, same: bool) -> str:
    return "no seed" if n == 0 else f"{n} seed{'s' if n > 1 else ''}" + (", deterministic" if same else "")


def _cell(unit: str, row: str, column: str, means: tuple[float, float], stds: tuple[float, float], n: int,
          keys: list[str]) -> dict[str, Any]:
    ade, fde = means
    same = tables.all_same(n, *stds)
    ade_text, fde_text = tables.plus_minus(ade, stds[0], n, same=same), tables.plus_minus(fde, stds[1], n, same=same)
    return {"id": cell_id(unit, row, column), "value": ade, "fde": fde, "ade_text": ade_text, "fde_text": fde_text,
            "text": f"{ade_text} / {fde_text}",
            "seeds": _seeds_text(n, same), "records": keys}


def board_tables(long: pd.DataFrame) -> list[dict[str, Any]]:
    """The main tables as plain data: per unit its columns and rows, each cell with mean, std,
    seeds and the job keys of its records (an AVG cell: every fold's records of the seeds
    that have every fold)."""
    out = []
    styles = figures.style_of(long)  # the figures' colours: one visual language
    for grid in tables.grids(long, ADE, FDE):
        unit = grid.title
        part = long[long["row"].isin(grid.ade.index)]
        ade_marks, _ = tables.grid_marks(grid)
        rows = []
        for row in grid.ade.index:
            mine = part[part["row"] == row]
            predictor = str(mine["predictor"].iloc[0])
            cells = []
            for column in grid.ade.columns:
                if pd.isna(grid.ade.loc[row, column]):
                    cells.append(None)
                    continue
                if column == grid.suite:
                    folds = list(suite_members(grid.suite, list(grid.members)))
                    per_seed = suite_avg_per_seed(mine, folds, [ADE, FDE])
                    used = mine[mine["benchmark"].isin(folds) & mine["seed"].isin(per_seed.index)]
                    n = len(per_seed)
                    stds = (per_seed[ADE].std(ddof=1), per_seed[FDE].std(ddof=1)) if n > 1 else (0.0, 0.0)
                    means = (float(per_seed[ADE].mean()), float(per_seed[FDE].mean()))
                else:
                    used = mine[mine["benchmark"] == column]
                    n = int(used["seed"].nunique())
                    stds = (used[ADE].std(ddof=1), used[FDE].std(ddof=1)) if n > 1 else (0.0, 0.0)
                    means = (float(used[ADE].mean()), float(used[FDE].mean()))
                keys = [str(k) for k in used.sort_values(["benchmark", "seed"])["job_key"]]
                cells.append({**_cell(unit, row, column, means, stds, n, keys), "mark": ade_marks.loc[row, column]})
            rows.append({"label": row, "predictor": predictor, "family": figures.family_of(predictor)[0],
                         "color": styles[row].color, "cells": cells})
        columns = [{"id": c, "name": grid.headers[c], "avg": c == grid.suite} for c in grid.ade.columns]
        out.append({"title": unit, "suite": grid.suite, "columns": columns, "rows": rows,
                    "notes": tables.grid_notes(grid, long)})
    return out


# ---------------------------------------------------------------------------- records
def curve_svg(curve: Sequence[float] | None, best_epoch: int | None = None, width: int = 220,
              height: int = 60) -> str:
    """Validation minADE@20 per epoch as a small inline SVG line (the best epoch dotted), ''
    without a curve."""
    values = [float(v) for v in curve or [] if isinstance(v, (int, float)) and v == v]
    if len(values) < 2:
        return ""
    low, high = min(values), max(values)
    span = high - low or 1.0
    pad = 4
    xs = [pad + i * (width - 2 * pad) / (len(values) - 1) for i in range(len(values))]
    ys = [pad + (high - v) * (height - 2 * pad) / span for v in values]
    points = " ".join(f"{x:.1f},{y:.1f}" for x, y in zip(xs, ys, strict=True))
    best = ""
    if best_epoch is not None and 1 <= int(best_epoch) <= len(values):
        i = int(best_epoch) - 1
        best = f'<circle cx="{xs[i]:.1f}" cy="{ys[i]:.1f}" r="3" class="best"><title>best epoch {best_epoch}</title></circle>'
    label = f"validation minADE@20 per epoch, {len(values)} epochs, {high:.3f} to {low:.3f}"
    return (f'<svg class="curve" width="{width}" height="{height}" viewBox="0 0 {width} {height}" role="img" '
            f'aria-label="{html.escape(label)}"><title>{html.escape(label)}</title>'
            f'<polyline points="{points}" fill="none" stroke="currentColor" stroke-width="1.5"/>{best}</svg>')


def _short(value: Any, limit: int = 16) -> str:
    return str(value)[:limit] if value else tables.MISSING


def record_card(record: dict[str, Any], results_dir: Path | None) -> dict[str, Any]:
    """What the records page shows of one record: identity, provenance, metrics, training."""
    job = record.get("job") or {}
    provenance = record.get("provenance") or {}
    training = record.get("training") or {}
    data = job.get("data_sha256") or {}
    checksums = []
    for split, files in sorted(data.items()):
        if isinstance(files, dict):
            checksums += [(f"{split}/{name}", sha) for name, sha in sorted(files.items())]
        else:
            checksums.append((split, files))
    path = record.get("_path")
    if path and results_dir is not None:
        try:
            path = os.path.relpath(path, results_dir)
        except ValueError:
            pass
    metrics = record.get("metrics") or {}
    ks = sorted({int(name.split("@")[1]) for name in metrics if name.startswith("minADE@")})
    return {
        "id": record_id(str(record.get("job_key"))), "job_key": record.get("job_key"),
        "predictor": record.get("predictor"), "benchmark": record.get("benchmark"), "seed": record.get("seed"),
        "facts": [("budget", record.get("budget") or "none (not trained)"), ("split", record.get("split")),
                  ("agents", record.get("num_agents")), ("created", record.get("created")),
                  ("elapsed", f"{record['elapsed_s']:.1f} s" if isinstance(record.get("elapsed_s"), (int, float))
                   else tables.MISSING),
                  ("git revision", provenance.get("git_revision") or tables.MISSING),
                  ("code sha256", _short(job.get("code_sha256"))),
                  ("package", job.get("package_version") or tables.MISSING),
                  ("record file", path or tables.MISSING)],
        "config": json.dumps(job.get("config") or {}, sort_keys=True),
        "benchmark_options": json.dumps(job.get("benchmark_options") or {}, sort_keys=True),
        "checksums": [(name, _short(sha)) for name, sha in checksums],
        "metrics": [(f"K={k}", f"{metrics.get(f'minADE@{k}', float('nan')):.3f} / "
                               f"{metrics.get(f'minFDE@{k}', float('nan')):.3f}") for k in ks],
        "training": [(key, training.get(key)) for key in ("epochs_run", "best_epoch", "epoch_cap", "stopped_early",
                                                           "seconds", "train_rows") if key in training],
        "curve": curve_svg(training.get("val_curve"), training.get("best_epoch")),
    }


# ------------------------------------------------------------------------------ build
def _markdown_html(text: str) -> str:
    import markdown

    return markdown.markdown(text, extensions=["tables", "sane_lists"], output_format="html")


def document_section(document: str, prefix: str) -> str:
    """The `## prefix...` section of a markdown document (heading included), '' when absent."""
    parts = ("\n" + document).split("\n## ")
    for part in parts[1:]:
        if part.startswith(prefix):
            return "## " + part.rstrip() + "\n"
    return ""


def _environment():
    import jinja2

    return jinja2.Environment(loader=jinja2.FileSystemLoader(TEMPLATES), autoescape=True,
                              undefined=jinja2.StrictUndefined, keep_trailing_newline=True)


def build(long: pd.DataFrame, out: str | os.PathLike, document: str, runs_document: str = "",
          records: Sequence[dict[str, Any]] | None = None, pictures: Sequence[figures.Figure] | None = None,
          figures_from: str | os.PathLike | None = None, results_dir: str | os.PathLike | None = None,
          title: str = "EgoTraj-Bench leaderboard", glossary: str | os.PathLike | None = None) -> Path:
    """Write the site into `out` (created; files of an earlier build replaced) and return its
    index.html. `document` is the markdown leaderboard (`render.render`), `runs_document`
    RUNS.md; `records` the full records (`aggregate.read_folder`; default: read from
    `long`'s paths); `pictures` the figures (default `figures.catalog(long)`), copied from
    `figures_from` where it holds them (the folder `render.write` drew them in), else drawn;
    `glossary` the markdown glossary for glossary.html (default: the checkout's docs/glossary.md)."""
    from egotraj_bench.leaderboard.aggregate import as_records
    from egotraj_bench.leaderboard.render import GLOSSARY

    target = Path(out)
    target.mkdir(parents=True, exist_ok=True)
    by_key = {str(r.get("job_key")): r for r in (records if records is not None else as_records(long))}
    boards = board_tables(long)
    shown = _figures(long, target, pictures, figures_from)
    cells = _record_cells(boards, by_key, Path(results_dir).resolve() if results_dir else None)
    families = list(dict.fromkeys(row["family"] for board in boards for row in board["rows"]))
    findings = document_section(document, "Findings")
    robustness = document_section(document, "Robustness")
    glossary_path = Path(glossary) if glossary else GLOSSARY
    glossary_text = glossary_path.read_text(encoding="utf-8") if glossary_path.is_file() else ""
    # the repo's other pages are not in the site: their links become their text
    glossary_text = re.sub(r"\[([^]]+)\]\((?!https?:)[^)\s]+\.md(#[^)]*)?\)", r"\1", glossary_text)
    env = _environment()
    env.globals["glossary"] = bool(glossary_text)
    context = {"title": title, "boards": boards, "families": families, "pictures": shown,
               "findings": _markdown_html(_local_links(findings, [])) if findings else "",
               "robustness": _markdown_html(_local_links(robustness, [])) if robustness else "",
               "records_total": len(long), "style_note": figures.STYLE_NOTE}
    pages = {"index.html": env.get_template("index.html").render(**context),
             "records.html": env.get_template("records.html").render(title=title, cells=cells),
             "report.html": env.get_template("report.html").render(
                 title=title, document=_markdown_html(_local_links(document, [p["file"] for p in shown])),
                 runs=_markdown_html(_local_links(runs_document, [])) if runs_document else "")}
    if glossary_text:
        pages["glossary.html"] = env.get_template("report.html").render(
            title=title, document=_markdown_html(glossary_text), runs="")
    for name in STATIC:
        shutil.copyfile(TEMPLATES / name, target / name)
    for name, text in pages.items():
        atomic_write_text(target / name, text)
    return target / "index.html"


def _figures(long: pd.DataFrame, target: Path, pictures: Sequence[figures.Figure] | None,
             figures_from: str | os.PathLike | None) -> list[dict[str, str]]:
    """Copy (or draw) the figures into the site's figures folder, leaving none of an older build."""
    folder = target / FIGURES_DIR
    folder.mkdir(parents=True, exist_ok=True)
    chosen = figures.catalog(long) if pictures is None else list(pictures)
    for stale in set(folder.glob("*.png")) - {folder / figure.filename for figure in chosen}:
        stale.unlink()
    shown = []
    for figure in chosen:
        source = Path(figures_from) / figure.filename if figures_from else None
        if source is not None and source.is_file():
            shutil.copyfile(source, folder / figure.filename)
        else:
            figure.draw(folder)
        shown.append({"file": f"{FIGURES_DIR}/{figure.filename}", "alt": figure.alt, "section": figure.section})
    return shown


def _record_cells(boards: list[dict[str, Any]], by_key: dict[str, dict[str, Any]],
                  results_root: Path | None) -> list[dict[str, Any]]:
    """The records page's sections: per cell its record cards (an AVG cell: links to its fold records)."""
    cells = []
    for board in boards:
        for row in board["rows"]:
            for column, cell in zip(board["columns"], row["cells"], strict=True):
                if cell is None:
                    continue
                cards = [record_card(by_key[k], results_root) for k in cell["records"] if k in by_key]
                cells.append({"id": cell["id"], "unit": board["title"], "row": row["label"], "column": column,
                              "text": cell["text"], "seeds": cell["seeds"], "cards": [] if column["avg"] else cards,
                              "links": [(c["id"], f"{c['benchmark']} seed {c['seed']}") for c in cards]
                              if column["avg"] else []})
    return cells


def _local_links(document: str, files: Sequence[str]) -> str:
    """The document's links point into the site: pictures to its figures folder, RUNS.md and
    the glossary to their pages."""
    for file in files:
        document = document.replace(f"]({Path(file).name})", f"]({file})")
    document = re.sub(r"\]\(([^)\s]*/)?glossary\.md(#[^)]*)?\)", "](glossary.html)", document)
    return document.replace("](RUNS.md)", "](report.html#runs)")


def build_from_folder(results_dir: str | os.PathLike, out: str | os.PathLike, sections: Sequence = (),
                      status: str = "") -> Path:
    """The site of any results folder (a user's own too): render the document, draw the
    figures, write the site."""
    from egotraj_bench.leaderboard.aggregate import long_frame, read_folder
    from egotraj_bench.leaderboard.render import GLOSSARY, GLOSSARY_LINK, render, runs

    records = read_folder(results_dir)
    if not records:
        raise RecordError(f"no result records under {results_dir}; run `egotraj-bench evaluate` first")
    long = long_frame(records)
    pictures = figures.catalog(long)
    link = GLOSSARY_LINK if GLOSSARY.is_file() else None  # the site's glossary.html, where there is one
    document = render(long, pictures=pictures, sections=sections, status=status, glossary=link)
    return build(long, out, document, runs(long, sections, glossary=link), records=records, pictures=pictures,
                 results_dir=results_dir)
