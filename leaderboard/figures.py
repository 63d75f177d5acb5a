"""Small PNG figures beside the leaderboard, drawn from the same aggregated cells as the tables.

Each function returns the path it wrote, or None when there is nothing to draw.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from egotraj_bench.leaderboard.aggregate import (
    aggregate,
    bin_key,
    fold_name,
    strata_frame,
    units,
)
from egotraj_bench.leaderboard.tables import degradation_frame

DPI = 90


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

    return plt


def _sorted_rows(cells: pd.DataFrame) -> list[str]:
    firsts = cells.drop_duplicates("row").set_index("row")["order"]
    return sorted(firsts.index, key=lambda row: (firsts[row], row))


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI, bbox_inches="tight")
    _pyplot().close(fig)
    return path


def fold_bars(long: pd.DataFrame, suite: str, path: Path, metric: str = "minADE@20") -> Path | None:
    """One panel per fold (and AVG): a horizontal bar per predictor row, seed std as error bar."""
    part = long[long["suite"] == suite]
    cells = aggregate(part, [metric])
    cells = cells[cells["kind"].isin(["fold", "avg"]) & cells[metric].notna()]
    if cells.empty:
        return None
    plt = _pyplot()
    columns = [c for c in [*(u[2] for u in units(part) if u[1] == suite)][0] if c in set(cells["column"])]
    if suite in set(cells["column"]):
        columns.append(suite)
    rows = _sorted_rows(cells)
    fig, axes = plt.subplots(1, len(columns), figsize=(2.1 * len(columns) + 1.6, 0.28 * len(rows) + 1.4),
                             sharey=True, squeeze=False)
    for ax, column in zip(axes[0], columns, strict=True):
        chosen = cells[cells["column"] == column].set_index("row").reindex(rows)
        y = np.arange(len(rows))
        spread = chosen[f"{metric}_std"]
        ax.barh(y, chosen[metric], xerr=spread.fillna(0) if spread.notna().any() else None, color="#4c72b0",
                ecolor="black", capsize=2, height=0.7)
        ax.set_title("AVG (mean of folds)" if column == suite else fold_name(column, suite), fontsize=9)
        ax.set_xlabel(f"{metric} (m)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(axis="x", alpha=0.3)
        ax.invert_yaxis() if column == columns[0] else None
    axes[0][0].set_yticks(np.arange(len(rows)), rows)
    fig.suptitle(f"{suite}: {metric} per fold, lower is better (error bars: seed std where n > 1)",
                 fontsize=10)
    return _save(fig, path)


def degradation(long: pd.DataFrame, path: Path) -> Path | None:
    """Clean ETH-UCY vs ego-view EgoSim-ETH minADE@20 per predictor and fold (agents differ)."""
    frame = degradation_frame(long)
    if frame.empty:
        return None
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 5.2))
    markers = dict(zip(sorted(frame["fold"].unique()), "osD^v<>", strict=False))
    colors = plt.get_cmap("tab20")
    for index, row in enumerate(sorted(frame["row"].unique(), key=lambda r: frame.loc[frame["row"] == r, "order"].iloc[0])):
        part = frame[frame["row"] == row]
        for _, point in part.iterrows():
            ax.scatter(point["clean"], point["ego"], color=colors(index % 20), marker=markers[point["fold"]], s=40,
                       label=row if point["fold"] == part["fold"].iloc[0] else None)
    right, top = float(frame["clean"].max()) * 1.15, float(frame["ego"].max()) * 1.08
    for ratio, style in ((1, "-"), (3, "--"), (10, ":")):
        ax.plot([0, right], [0, ratio * right], color="grey", linestyle=style, linewidth=1,
                label=f"ego-view = {ratio}× clean")
    for fold, marker in markers.items():
        ax.scatter([], [], color="black", marker=marker, label=f"fold {fold}")
    ax.set_xlim(0, right)
    ax.set_ylim(0, top)
    ax.set_xlabel("clean ETH-UCY minADE@20 (m)")
    ax.set_ylabel("ego-view EgoSim-ETH minADE@20 (m)")
    ax.set_title("Clean -> ego-view, same fold name (the test agents differ)", fontsize=10)
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.02, 0.5))
    ax.grid(alpha=0.3)
    return _save(fig, path)


def by_k(long: pd.DataFrame, path: Path, k_list: tuple[int, ...] = (1, 3, 5, 20)) -> Path | None:
    """minADE vs K per predictor row: one panel per unit (suite AVG, or a lone benchmark)."""
    values = [f"minADE@{k}" for k in k_list]
    panels = []
    for title, suite, columns in units(long):
        cells = aggregate(long[long["benchmark"].isin(columns)], values)
        for column in [suite] if suite else columns:
            chosen = cells[(cells["column"] == column) & cells["kind"].isin(["fold", "avg"])]
            chosen = chosen[chosen[values].notna().sum(axis=1) >= 2]
            if not chosen.empty:
                panels.append((f"{title} AVG" if column == suite else column, chosen))
    if not panels:
        return None
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels) + 1.5, 4.2), squeeze=False)
    rows = sorted({r for _, c in panels for r in c["row"]},
                  key=lambda r: (next(tuple(c.loc[c["row"] == r, "order"].iloc[0]) for _, c in panels
                                      if r in set(c["row"])), r))  # ties by name: the same colours every run
    colors = plt.get_cmap("tab20")
    styles = {row: (colors(i % 20), "-" if i < 10 else "--") for i, row in enumerate(rows)}
    for ax, (title, chosen) in zip(axes[0], panels, strict=True):
        for row in _sorted_rows(chosen):
            line = chosen[chosen["row"] == row].iloc[0]
            color, style = styles[row]
            ax.plot(k_list, [line[v] for v in values], marker="o", markersize=3, color=color, linestyle=style,
                    label=row)
        ax.set_xscale("log")
        ax.set_xticks(k_list, [str(k) for k in k_list])
        ax.set_xlabel("K (candidates, chosen by score)")
        ax.set_ylabel("minADE@K (m)")
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
    handles, labels = [], []
    for ax in axes[0]:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            if label not in labels:
                handles.append(handle)
                labels.append(label)
    fig.legend(handles, labels, fontsize=7, loc="center left", bbox_to_anchor=(1.0, 0.5))
    fig.suptitle("minADE vs K, lower is better", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def by_stratum(long: pd.DataFrame, path: Path, k: int = 20) -> Path | None:
    """minADE@k per noise bin (numeric order) and predictor: one panel per (unit, factor);
    a suite pools the agents of its folds, as in the strata table."""
    strata = strata_frame(long, k)
    if strata.empty:
        return None
    metric = f"minADE@{k}"
    chosen = []
    for title, suite, columns in units(strata):
        cells = aggregate(strata[strata["benchmark"].isin(columns)], [metric], keys=["stratum"])
        for column in [suite] if suite else columns:
            part = cells[(cells["column"] == column) & cells["kind"].isin(["fold", "pooled"]) & cells[metric].notna()]
            chosen.append(part.assign(unit=f"{title} (pooled)" if column == suite else column))
    cells = pd.concat(chosen, ignore_index=True)
    if cells.empty:
        return None
    cells["factor"] = [s.partition("=")[0] for s in cells["stratum"]]
    cells["bin"] = [s.partition("=")[2] for s in cells["stratum"]]
    unit_names = list(dict.fromkeys(cells["unit"]))
    factors = sorted(cells["factor"].unique())
    plt = _pyplot()
    fig, axes = plt.subplots(len(unit_names), len(factors), figsize=(2.9 * len(factors), 2.6 * len(unit_names) + 0.8),
                             squeeze=False)
    rows = _sorted_rows(cells)
    colors = plt.get_cmap("tab10")
    for r, unit in enumerate(unit_names):
        for c, factor in enumerate(factors):
            ax = axes[r][c]
            part = cells[(cells["unit"] == unit) & (cells["factor"] == factor)]
            if part.empty:
                ax.set_visible(False)
                continue
            bins = sorted(part["bin"].unique(), key=bin_key)
            present = [row for row in rows if row in set(part["row"])]
            width = 0.8 / max(1, len(present))
            for i, row in enumerate(present):
                values = part[part["row"] == row].set_index("bin").reindex(bins)[metric]
                ax.bar(np.arange(len(bins)) + (i - (len(present) - 1) / 2) * width, values, width,
                       color=colors(rows.index(row) % 10), label=row)
            counts = part.groupby("bin")["agents"].max().reindex(bins)
            ax.set_xticks(np.arange(len(bins)), [f"{b}\nn={int(n)}" if pd.notna(n) else b
                                                 for b, n in zip(bins, counts, strict=True)], fontsize=6)
            ax.set_title(f"{unit}: {factor}", fontsize=8)
            ax.tick_params(axis="y", labelsize=7)
            if c == 0:
                ax.set_ylabel(f"{metric} (m)", fontsize=8)
            ax.grid(axis="y", alpha=0.3)
    handles = [plt.Rectangle((0, 0), 1, 1, color=colors(i % 10)) for i in range(len(rows))]
    fig.legend(handles, rows, fontsize=8, loc="upper center", ncol=min(8, len(rows)), bbox_to_anchor=(0.5, 1.02))
    fig.suptitle(f"{metric} by noise stratum, lower is better (n = agents in the bin)", fontsize=10, y=1.06)
    fig.tight_layout()
    return _save(fig, path)
