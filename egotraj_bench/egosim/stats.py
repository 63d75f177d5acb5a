"""Summary statistics of the noise in a split, comparable with table I of the paper.

- FPV noisy rate: the share of invalid history steps (valid = 0).
- History error: mean L2 distance (m) between the noisy and the clean past, over every
  history step and over the valid steps only; and the mean *squared* distance (m^2), the
  other reading of the paper's "History MSE" (T2FPV computes a mean distance, see
  `egosim.paper`).
- Identity-switch share and the share of rows carrying each noise label (a row is
  'occluded' / 'out_of_view' when at least one of its history steps is).

Each is reported twice: over `all` rows (the ego rows included, as the paper's pooled
numbers are) and over `non_ego` rows (the agents actually seen through the camera).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from egotraj_bench.data.scenes import SceneSet

LOC_ERROR_THRESHOLD = 0.5  # m: a row counts as 'badly localised' above this mean error


def noise_statistics(scenes: SceneSet) -> dict[str, Any]:
    """`{"scenes": S, "all": {...}, "non_ego": {...}}` (see the module docstring)."""
    ego = np.asarray(scenes.is_ego, dtype=bool)
    return {
        "scenes": scenes.num_scenes,
        "all": _group(scenes, np.ones(scenes.num_agents, dtype=bool)),
        "non_ego": _group(scenes, ~ego),
    }


def _group(scenes: SceneSet, rows: np.ndarray) -> dict[str, Any]:
    valid = scenes.valid[rows]
    error = np.linalg.norm(scenes.history[rows].astype(np.float64) - scenes.past[rows], axis=-1)
    out: dict[str, Any] = {
        "rows": int(rows.sum()),
        "noisy_rate": _mean(~valid),
        "history_error": _mean(error),
        "history_error_valid": _mean(error[valid]),
        "history_squared_error": _mean(error**2),
    }
    strata = scenes.strata
    if "id_switch" in strata:
        out["id_switch_share"] = _mean(np.asarray(strata["id_switch"])[rows].astype(bool))
    labels: dict[str, float] = {}
    for name in ("occluded", "out_of_view"):
        if name in strata:
            labels[name] = _mean(np.asarray(strata[name])[rows] > 0)
    if "id_switch" in strata:
        labels["id_switch"] = out["id_switch_share"]
    if "loc_error" in strata:
        labels[f"loc_error>{LOC_ERROR_THRESHOLD:g}m"] = _mean(np.asarray(strata["loc_error"])[rows] > LOC_ERROR_THRESHOLD)
    labels["any_invalid_step"] = _mean((~valid).any(axis=1)) if valid.size else float("nan")
    out["label_share"] = labels
    if "range" in strata:
        out["mean_range"] = _mean(np.asarray(strata["range"], dtype=np.float64)[rows])
    return out


def _mean(values: np.ndarray) -> float:
    values = np.asarray(values, dtype=np.float64)
    return float(values.mean()) if values.size else float("nan")


def format_statistics(stats: dict[str, Any], title: str = "") -> str:
    """A plain-text table: one line per quantity, a column each for all and non-ego rows."""
    lines = [title] if title else []
    lines.append(f"scenes: {stats['scenes']}")
    lines.append(f"{'':28s} {'all rows':>10s} {'non-ego':>10s}")
    every, seen = stats["all"], stats["non_ego"]

    def row(label: str, a: Any, b: Any, fmt: str = "{:10.3f}") -> None:
        cells = [fmt.format(v) if isinstance(v, float) else f"{v:>10}" for v in (a, b)]
        lines.append(f"{label:28s} {cells[0]} {cells[1]}")

    row("rows", every["rows"], seen["rows"])
    row("FPV noisy rate", every["noisy_rate"], seen["noisy_rate"])
    row("history error (m)", every["history_error"], seen["history_error"])
    row("history error, valid (m)", every["history_error_valid"], seen["history_error_valid"])
    row("history sq. error (m^2)", every["history_squared_error"], seen["history_squared_error"])
    if "mean_range" in every:
        row("mean range (m)", every["mean_range"], seen["mean_range"])
    for name in every["label_share"]:
        row(f"share {name}", every["label_share"][name], seen["label_share"][name])
    return "\n".join(lines)
