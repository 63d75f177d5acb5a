"""PNG figures beside the leaderboard, drawn from the same aggregated cells as the tables.

One visual language for every figure (`style_of`): a predictor family shares a hue (the
classical baselines share grey), a CoFE variant is dashed (`+cofe`) or dash-dotted
(`+cofe-fv`) with its own marker (and hatched as a bar), and another setting of the same
predictor (e.g. the older `(cpu)` budget) is paler with hollow markers; every legend says so.
Each figure is about 1000 px wide, panels of one figure share their x scale, a cell that
pools seeds carries its seed std (bars, bands), a noise bin with few agents is marked, and
a missing cell is written "no record", never drawn as zero.

`catalog` lists the figures a frame gives, each with its file name and alt text, without
drawing; `Figure.draw` draws one.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from egotraj_bench.leaderboard.aggregate import (
    aggregate,
    bin_key,
    fold_name,
    strata_frame,
    suite_avg_per_seed,
    suite_members,
    units,
)
from egotraj_bench.leaderboard.tables import CLEAN_SUITE, SMALL_BIN, degradation_frame, ego_suite

DPI = 90
WIDTH_IN = 11.0  # 11 in at 90 dpi: about 1000 px, readable on a page without zooming
CLASSICAL = ("cv", "interp-cv", "kalman")
FAMILY_COLORS = {"classical": "#4d4d4d", "vrnn": "#1f77b4", "ac-vrnn": "#9467bd", "sgnet": "#2ca02c",
                 "tutr": "#ff7f0e", "moflow": "#d62728", "biflow": "#8c564b"}
OTHER_COLORS = ("#e377c2", "#17becf", "#bcbd22", "#7f7f7f", "#393b79", "#637939")
CLASSICAL_SHADES = {"cv": "#1a1a1a", "interp-cv": "#6b6b6b", "kalman": "#a6a6a6"}
CLASSICAL_MARKERS = {"cv": "o", "interp-cv": "^", "kalman": "v"}
VARIANTS = {"": ("-", "o", "", 0.0), "+cofe": ("--", "s", "//", 0.3), "+cofe-fv": ((0, (5, 1.5, 1, 1.5)), "D", "xx", 0.5)}
BAR_NOTE = ("colour = predictor family; hatched // = +cofe, xx = +cofe-fv (CoFE variants); paler = another "
            "setting of that predictor")
STYLE_NOTE = ("colour = predictor family; solid = base model, dashed = +cofe (CoFE), dash-dot = +cofe-fv "
              "(CoFE from the first valid step); pale, hollow = another setting of that predictor")


# ------------------------------------------------------------------------ visual language
@dataclass(frozen=True)
class Style:
    color: str
    linestyle: object
    marker: str
    hatch: str
    filled: bool


def family_of(predictor: str) -> tuple[str, str]:
    """(family, variant): `tutr+cofe-fv` -> ("tutr", "+cofe-fv"); classical -> ("classical", "")."""
    if predictor in CLASSICAL:
        return "classical", ""
    for variant in ("+cofe-fv", "+cofe"):
        if predictor.endswith(variant):
            return predictor[: -len(variant)], variant
    return predictor, ""


def _mix(color: str, white: float) -> str:
    """`color` blended towards white by the fraction `white`."""
    from matplotlib.colors import to_hex, to_rgb

    return to_hex(tuple(c + (1 - c) * white for c in to_rgb(color)))


def style_of(rows: pd.DataFrame) -> dict[str, Style]:
    """A style per row label of a frame with `row` and `predictor` columns, one row per record
    or cell (the same style in every figure for the same records: families and settings are
    read off the frame)."""
    counts = rows["row"].value_counts()
    pairs = rows[["row", "predictor"]].drop_duplicates("row")
    others = sorted({family_of(p)[0] for p in pairs["predictor"]} - set(FAMILY_COLORS))
    colors = {**FAMILY_COLORS, **{f: OTHER_COLORS[i % len(OTHER_COLORS)] for i, f in enumerate(others)}}
    out = {}
    for row, predictor in zip(pairs["row"], pairs["predictor"], strict=True):
        family, variant = family_of(predictor)
        linestyle, marker, hatch, pale = VARIANTS[variant]
        color = colors[family]
        if family == "classical":
            color, marker = CLASSICAL_SHADES[predictor], CLASSICAL_MARKERS[predictor]
        # its main setting: the row labelled by the bare name, else the one with the most records
        siblings = sorted(pairs.loc[pairs["predictor"] == predictor, "row"], key=lambda r: (-counts[r], r))
        main = row == (predictor if predictor in siblings else siblings[0])
        out[row] = Style(_mix(color, pale if main else pale + (1 - pale) * 0.55), linestyle, marker, hatch, main)
    return out


def _line(ax, x, y, style: Style, label: str | None, band=None) -> None:
    ax.plot(x, y, color=style.color, linestyle=style.linestyle, marker=style.marker, markersize=4, linewidth=1.3,
            markerfacecolor=style.color if style.filled else "white", label=label)
    if band is not None and np.isfinite(band).any():
        low, high = np.asarray(y, float) - np.nan_to_num(band), np.asarray(y, float) + np.nan_to_num(band)
        ax.fill_between(x, low, high, color=style.color, alpha=0.12, linewidth=0)


def _legend_handles(rows: list[str], styles: dict[str, Style]):
    from matplotlib.lines import Line2D

    return [Line2D([], [], color=styles[r].color, linestyle=styles[r].linestyle, marker=styles[r].marker,
                   markersize=4, markerfacecolor=styles[r].color if styles[r].filled else "white") for r in rows]


def _bar_handles(rows: list[str], styles: dict[str, Style]):
    from matplotlib.patches import Patch

    return [Patch(facecolor=styles[r].color, hatch=styles[r].hatch, edgecolor="#333333", linewidth=0.5)
            for r in rows]


def available() -> bool:
    """Whether matplotlib is installed (the figures need it; the tables do not)."""
    import importlib.util

    try:
        return importlib.util.find_spec("matplotlib") is not None
    except (ImportError, ValueError):
        return False


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams["hatch.linewidth"] = 0.6
    return plt


def _sorted_rows(cells: pd.DataFrame) -> list[str]:
    firsts = cells.drop_duplicates("row").set_index("row")["order"]
    return sorted(firsts.index, key=lambda row: (firsts[row], row))


def _save(fig, path: Path) -> Path:
    """Write a figure as a 256-colour PNG (a third of the bytes of a full-colour one; the repo
    keeps them)."""
    import io

    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    buffer = io.BytesIO()
    fig.savefig(buffer, dpi=DPI, bbox_inches="tight", format="png")
    _pyplot().close(fig)
    buffer.seek(0)
    Image.open(buffer).convert("RGB").quantize(256, method=Image.Quantize.MEDIANCUT).save(path, optimize=True)
    return path


def _grid(plt, panels: int, ncols: int, height: float, sharex: bool = False):
    nrows = math.ceil(panels / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(WIDTH_IN, height * nrows + 1.0), squeeze=False, sharex=sharex)
    return fig, [ax for line in axes for ax in line]


def avg_spread(long: pd.DataFrame, suite: str, values: list[str]) -> pd.DataFrame:
    """Per row of a suite: the std over seeds of its AVG (each seed's mean of fold means, seeds
    with every fold only); NaN where fewer than two seeds have every fold."""
    folds = list(suite_members(suite, sorted(set(long.loc[long["suite"] == suite, "benchmark"]))))
    out = {}
    for row, part in long[long["suite"] == suite].groupby("row"):
        per_seed = suite_avg_per_seed(part, folds, [v for v in values if v in part.columns])
        out[row] = per_seed.std(ddof=1) if len(per_seed) > 1 else pd.Series(math.nan, index=per_seed.columns)
    return pd.DataFrame(out).T.reindex(columns=values)


def _file_part(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name)


@dataclass
class Figure:
    """One figure of the leaderboard: its key, the document section it goes with (bars, by_k,
    degradation, strata), file name, alt text, and how to draw it."""

    key: str
    section: str
    filename: str
    alt: str
    draw_to: Callable[[Path], Path]

    def draw(self, folder: Path) -> Path:
        return self.draw_to(Path(folder) / self.filename)


# ------------------------------------------------------------------------------- bars
def _bar_panels(long: pd.DataFrame, metric: str) -> list[tuple[str, str | None, list[str], pd.DataFrame]]:
    """(name, suite, columns, cells) per figure: every suite, and each benchmark without one."""
    out = []
    for _, suite, columns in units(long):
        part = long[long["benchmark"].isin(columns)]
        cells = aggregate(part, [metric])
        cells = cells[cells["kind"].isin(["fold", "avg"])]
        if not cells[metric].notna().any():
            continue
        if suite:
            out.append((suite, suite, [*columns, suite], cells))
        else:
            out += [(c, None, [c], cells[cells["column"] == c]) for c in columns
                    if cells.loc[cells["column"] == c, metric].notna().any()]
    return out


def _draw_bars(long: pd.DataFrame, name: str, suite: str | None, columns: list[str], cells: pd.DataFrame,
               metric: str, path: Path) -> Path:
    plt = _pyplot()
    rows = _sorted_rows(cells[cells[metric].notna()])
    styles = style_of(long)  # the whole frame: a row looks the same in every figure
    spread = avg_spread(long, suite, [metric]) if suite else None
    ncols = 3 if len(columns) > 1 else 1
    fig, axes = _grid(plt, len(columns), ncols, 0.16 * len(rows) + 0.9, sharex=True)
    if ncols == 1:
        fig.set_size_inches(WIDTH_IN * 0.62, 0.16 * len(rows) + 1.9)
    top = 0.0
    y = np.arange(len(rows))
    needs = len(suite_members(suite, columns[:-1])) if suite else 0  # the suite's folds, not those drawn
    for ax, column in zip(axes, columns, strict=False):
        chosen = cells[cells["column"] == column].set_index("row").reindex(rows)
        means = chosen[metric].to_numpy(float)
        if column == suite:
            errors = spread[metric].reindex(rows).to_numpy(float)
        else:
            errors = np.where(chosen["seeds"].fillna(0) > 1, chosen[f"{metric}_std"], np.nan)
        if np.isfinite(means).any():  # a column no row has a record in yet (a suite's AVG) sets no scale
            top = max(top, float(np.nanmax(means + np.nan_to_num(errors))))
        for i, row in enumerate(rows):
            if np.isnan(means[i]):
                why = "no record"
                if column == suite:
                    have = long[(long["row"] == row) & (long["suite"] == suite)]["benchmark"].nunique()
                    why = f"no AVG: {have}/{needs} folds" if have else "no record"
                ax.text(0.01, i, why, transform=ax.get_yaxis_transform(), va="center", fontsize=7,
                        color="#888888", style="italic")
                continue
            style = styles[row]
            ax.barh(i, means[i], height=0.75, color=style.color, hatch=style.hatch, edgecolor="#333333",
                    linewidth=0.4)
            if np.isfinite(errors[i]):
                ax.errorbar(means[i], i, xerr=errors[i], color="black", capsize=2, linewidth=0.8)
        ax.set_title("AVG (mean of folds)" if column == suite else fold_name(column, suite), fontsize=9)
        ax.set_yticks(y, rows if ax in axes[::ncols] else [""] * len(rows), fontsize=7)
        ax.set_ylim(len(rows) - 0.5, -0.5)
        ax.tick_params(axis="x", labelsize=7, labelbottom=True)
        ax.set_xlabel(f"{metric} (m)", fontsize=8)
        ax.grid(axis="x", alpha=0.3)
    for ax in axes[len(columns):]:
        ax.set_visible(False)
    axes[0].set_xlim(0, top * 1.05)
    fig.suptitle(f"{name}: {metric} per {'fold' if suite else 'benchmark'}, lower is better; error bars: seed "
                 f"std where a cell pools seeds\n{BAR_NOTE}", fontsize=9)
    fig.tight_layout()
    fig.legend(_bar_handles(rows, styles), rows, fontsize=7, ncol=6, loc="upper center", bbox_to_anchor=(0.5, 0.0),
               frameon=False)
    return _save(fig, path)


def bar_figures(long: pd.DataFrame, metric: str = "minADE@20") -> list[Figure]:
    out = []
    for name, suite, columns, cells in _bar_panels(long, metric):
        count = cells.loc[cells[metric].notna(), "row"].nunique()
        where = (f"each of the {len(columns) - 1} folds of {suite} and its AVG (mean of fold means), one panel "
                 "each on a shared scale" if suite else f"{name}")
        alt = (f"Horizontal bars of {metric} in metres for {count} predictor rows on {where}; error bars are the "
               "seed std of cells with several seeds; colour is the predictor family, hatching a CoFE variant; "
               "a row without a record says 'no record'.")
        out.append(Figure(f"bars_{name}", "bars", f"bars_{_file_part(name)}.png", alt,
                          lambda path, a=(name, suite, columns, cells): _draw_bars(long, *a, metric, path)))
    return out



# ------------------------------------------------------------------------ degradation
def _draw_degradation(long: pd.DataFrame, frame: pd.DataFrame, path: Path) -> Path:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(WIDTH_IN * 0.7, 5.4))
    markers = dict(zip(sorted(frame["fold"].unique()), "osD^v<>", strict=False))
    styles = style_of(long)
    spread = _fold_spread(long, "minADE@20")
    for row in sorted(frame["row"].unique(), key=lambda r: (frame.loc[frame["row"] == r, "order"].iloc[0], r)):
        part = frame[frame["row"] == row]
        for _, point in part.iterrows():
            for axis, suite in (("x", CLEAN_SUITE), ("y", ego_suite(long))):  # seed std, where a cell pools seeds
                std = spread.get((row, suite, point["fold"]))
                if std is not None and np.isfinite(std) and std > 0:
                    ax.errorbar(point["clean"], point["ego"], **{f"{axis}err": std}, color=styles[row].color,
                                linewidth=0.8, capsize=2, zorder=1)
            ax.scatter(point["clean"], point["ego"], color=styles[row].color, marker=markers[point["fold"]], s=40,
                       edgecolors="black", linewidths=0.4,
                       label=row if point["fold"] == part["fold"].iloc[0] else None)
    right, top = float(frame["clean"].max()) * 1.15, float(frame["ego"].max()) * 1.08
    for ratio, style in ((1, "-"), (3, "--"), (10, ":")):
        ax.plot([0, right], [0, ratio * right], color="grey", linestyle=style, linewidth=1,
                label=f"ego-view = {ratio}× clean")
    for fold, marker in markers.items():
        ax.scatter([], [], color="white", edgecolors="black", marker=marker, label=f"fold {fold}")
    ax.set_xlim(0, right)
    ax.set_ylim(0, top)
    ax.set_xlabel("clean ETH-UCY minADE@20 (m)")
    ax.set_ylabel("ego-view EgoSim-ETH minADE@20 (m)")
    ax.set_title("Clean -> ego-view, same fold name (the test agents differ); colour = predictor family;\n"
                 "error bars: seed std where a cell pools seeds", fontsize=10)
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.02, 0.5))
    ax.grid(alpha=0.3)
    return _save(fig, path)


def _fold_spread(long: pd.DataFrame, metric: str) -> dict[tuple[str, str, str], float]:
    """(row, suite, fold name) -> seed std of the fold cell, for cells with several seeds."""
    cells = aggregate(long[long["suite"].notna()], [metric])
    cells = cells[(cells["kind"] == "fold") & (cells["seeds"] > 1)]
    return {(row, suite, fold_name(column, suite)): float(std) for row, suite, column, std
            in zip(cells["row"], cells["suite"], cells["column"], cells[f"{metric}_std"], strict=True)}


def degradation_figures(long: pd.DataFrame) -> list[Figure]:
    frame = degradation_frame(long)
    if frame.empty:
        return []
    alt = (f"Scatter of clean ETH-UCY minADE@20 (x) against ego-view EgoSim-ETH minADE@20 (y), one point per "
           f"predictor and fold ({frame['row'].nunique()} predictors, marker = fold, colour = predictor family), "
           "with the lines ego-view = 1x, 3x and 10x clean.")
    return [Figure("degradation", "degradation", "degradation.png", alt, lambda path: _draw_degradation(long, frame, path))]



# --------------------------------------------------------------------------------- K
def _k_panels(long: pd.DataFrame, k_list: tuple[int, ...]) -> list[tuple[str, pd.DataFrame, pd.DataFrame]]:
    """(title, cells, seed std per row and K) per unit: the suite AVG, or each lone benchmark."""
    values = [f"minADE@{k}" for k in k_list]
    panels = []
    for title, suite, columns in units(long):
        cells = aggregate(long[long["benchmark"].isin(columns)], values)
        for column in [suite] if suite else columns:
            chosen = cells[(cells["column"] == column) & cells["kind"].isin(["fold", "avg"])]
            chosen = chosen[chosen[values].notna().sum(axis=1) >= 2]
            if chosen.empty:
                continue
            if column == suite:
                spread = avg_spread(long, suite, values)
            else:
                spread = chosen.set_index("row")[[f"{v}_std" for v in values]].set_axis(values, axis=1)
                spread = spread.where(chosen.set_index("row")["seeds"] > 1)
            panels.append((f"{title} AVG" if column == suite else column, chosen, spread))
    return panels


def _draw_by_k(long: pd.DataFrame, panels, k_list: tuple[int, ...], path: Path) -> Path:
    plt = _pyplot()
    values = [f"minADE@{k}" for k in k_list]
    styles = style_of(long)
    fig, axes = _grid(plt, len(panels), 3, 3.0, sharex=True)
    rows = _sorted_rows(pd.concat([c for _, c, _ in panels]))
    for ax, (title, chosen, spread) in zip(axes, panels, strict=False):
        for row in _sorted_rows(chosen):
            line = chosen[chosen["row"] == row].iloc[0]
            band = spread.reindex([row])[values].to_numpy(float)[0] if row in spread.index else None
            _line(ax, k_list, [line[v] for v in values], styles[row], None, band)
        ax.set_xscale("log")
        ax.set_xticks(k_list, [str(k) for k in k_list])
        ax.minorticks_off()
        ax.tick_params(labelsize=7, labelbottom=True)
        ax.set_xlabel("K (candidates, chosen by score)", fontsize=8)
        ax.set_ylabel("minADE@K (m)", fontsize=8)
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3)
    for ax in axes[len(panels):]:
        ax.set_visible(False)
    fig.suptitle(f"minADE vs K, lower is better; bands: seed std where a cell pools seeds\n{STYLE_NOTE}",
                 fontsize=9)
    fig.tight_layout()
    fig.legend(_legend_handles(rows, styles), rows, fontsize=7, ncol=6, loc="upper center",
               bbox_to_anchor=(0.5, 0.0), frameon=False)
    return _save(fig, path)


def by_k_figures(long: pd.DataFrame, k_list: tuple[int, ...] = (1, 3, 5, 20)) -> list[Figure]:
    panels = _k_panels(long, k_list)
    if not panels:
        return []
    rows = len({r for _, c, _ in panels for r in c["row"]})
    alt = (f"minADE@K against K = {', '.join(map(str, k_list))} (log scale), one line per predictor row "
           f"({rows} rows) in {len(panels)} panels: {', '.join(t for t, _, _ in panels)}; shaded bands are the "
           "seed std; colour is the predictor family, dashed lines the CoFE variants.")
    return [Figure("by_k", "by_k", "by_k.png", alt, lambda path: _draw_by_k(long, panels, k_list, path))]



# ----------------------------------------------------------------------------- strata
def _strata_units(long: pd.DataFrame, k: int) -> list[tuple[str, pd.DataFrame]]:
    """(unit name, cells with factor, bin, agents, mean and seed std) per suite (agents of its
    folds pooled, seed std of the pooled value) and per lone benchmark."""
    strata = strata_frame(long, k)
    if strata.empty:
        return []
    metric = f"minADE@{k}"
    out = []
    for title, suite, columns in units(strata):
        part = strata[strata["benchmark"].isin(columns)]
        cells = aggregate(part, [metric], keys=["stratum"])
        for column in [suite] if suite else columns:
            kind = "pooled" if column == suite else "fold"
            chosen = cells[(cells["column"] == column) & (cells["kind"] == kind) & cells[metric].notna()].copy()
            if chosen.empty:
                continue
            if column == suite:  # the pooled value of each seed alone, then its std over seeds
                per_seed = []
                for seed in sorted(part["seed"].unique()):
                    one = aggregate(part[part["seed"] == seed], [metric], keys=["stratum"])
                    one = one[(one["column"] == suite) & (one["kind"] == "pooled")]
                    per_seed.append(one.set_index(["row", "stratum"])[metric].rename(seed))
                spread = pd.concat(per_seed, axis=1).std(axis=1, ddof=1, skipna=True)
                counted = pd.concat(per_seed, axis=1).notna().sum(axis=1)
                spread = spread.where(counted > 1)
                chosen["spread"] = [spread.get((r, s), math.nan) for r, s in zip(chosen["row"], chosen["stratum"],
                                                                                 strict=True)]
            else:
                chosen["spread"] = chosen[f"{metric}_std"].where(chosen["seeds"] > 1)
            chosen["factor"] = [s.partition("=")[0] for s in chosen["stratum"]]
            chosen["bin"] = [s.partition("=")[2] for s in chosen["stratum"]]
            out.append((f"{title} (pooled)" if column == suite else column, chosen))
    return out


def _draw_strata(long: pd.DataFrame, name: str, cells: pd.DataFrame, k: int, path: Path) -> Path:
    plt = _pyplot()
    metric = f"minADE@{k}"
    styles = style_of(long)
    factors = sorted(cells["factor"].unique())
    rows = _sorted_rows(cells)
    fig, axes = _grid(plt, len(factors) + 1, 3, 2.9)
    for ax, factor in zip(axes, factors, strict=False):
        part = cells[cells["factor"] == factor]
        bins = sorted(part["bin"].unique(), key=bin_key)
        x = np.arange(len(bins))
        counts = part.groupby("bin")["agents"].max().reindex(bins)
        for i, n in enumerate(counts):
            if pd.notna(n) and n < SMALL_BIN:
                ax.axvspan(i - 0.5, i + 0.5, color="#f2dede", zorder=0)
        for row in [r for r in rows if r in set(part["row"])]:
            line = part[part["row"] == row].set_index("bin").reindex(bins)
            _line(ax, x, line[metric].to_numpy(float), styles[row], None, line["spread"].to_numpy(float))
        labels = [f"{b}\nn={int(n)}" + (" (few)" if n < SMALL_BIN else "") if pd.notna(n) else b
                  for b, n in zip(bins, counts, strict=True)]
        ax.set_xticks(x, labels, fontsize=6.5)
        for tick, n in zip(ax.get_xticklabels(), counts, strict=True):
            if pd.notna(n) and n < SMALL_BIN:
                tick.set_color("#a94442")
        ax.set_xlim(-0.5, len(bins) - 0.5)
        ax.set_title(factor, fontsize=9)
        ax.tick_params(axis="y", labelsize=7)
        ax.set_ylabel(f"{metric} (m)", fontsize=8)
        ax.grid(axis="y", alpha=0.3)
    legend_ax = axes[len(factors)]
    legend_ax.axis("off")
    from matplotlib.patches import Patch

    handles = [*_legend_handles(rows, styles), Patch(color="#f2dede")]
    legend_ax.legend(handles, [*rows, f"bin with < {SMALL_BIN} agents (few)"], fontsize=6.5, ncol=2, loc="center",
                     frameon=False)
    for ax in axes[len(factors) + 1:]:
        ax.set_visible(False)
    fig.suptitle(f"{name}: {metric} by noise bin (n = agents in the bin), lower is better; bands: seed std\n"
                 f"{STYLE_NOTE}", fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def strata_figures(long: pd.DataFrame, k: int = 20) -> list[Figure]:
    out = []
    for name, cells in _strata_units(long, k):
        unit = name.removesuffix(" (pooled)")
        factors = sorted(cells["factor"].unique())
        small = int((cells.groupby("stratum")["agents"].max() < SMALL_BIN).sum())
        alt = (f"minADE@{k} per noise bin on {name}, one panel per noise factor ({', '.join(factors)}), one line "
               f"per predictor row ({cells['row'].nunique()} rows), bins in numeric order labelled with their "
               f"agents; {small} bin(s) with fewer than {SMALL_BIN} agents are shaded and marked 'few'; bands are "
               "the seed std.")
        out.append(Figure(f"strata_{unit}", "strata", f"strata_{_file_part(unit)}.png", alt,
                          lambda path, c=cells, n=name: _draw_strata(long, n, c, k, path)))
    return out



# ------------------------------------------------------------------------------ all
# The file names `catalog` draws to, so a render can remove the figures it no longer draws
# (a board whose records moved to its history keeps no picture of them).
FILE_PATTERNS = ("bars_*.png", "by_k.png", "degradation.png", "strata_*.png")


def catalog(long: pd.DataFrame) -> list[Figure]:
    """Every figure the frame gives, in document order, none drawn yet."""
    if long.empty:
        return []
    return [*bar_figures(long), *by_k_figures(long), *degradation_figures(long), *strata_figures(long)]
