"""Trajectory metrics: plain vectorised functions on arrays, and one accumulator.

Conventions (docs/protocol.md#metrics, matching the official BiFlow evaluation):
- the K-subset of an agent is its K highest-scored candidates, in descending score order
  (the first K when there are no scores);
- minADE/minFDE@K are per agent and pooled over every agent row of the split;
- JADE/JFDE@K pair the j-th ranked candidate of every agent of a scene; the per-scene
  version takes the min over j per scene, the `official` variant reproduces the reference
  code's batch-level min (sum over a batch of 512 scenes, then min over j).
All distances are in metres. Shapes: candidates [N, K, T, 2], truth [N, T, 2].
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

DEFAULT_K = (1, 3, 5, 20)
MISS_THRESHOLD = 2.0  # metres, on the final step (Argoverse convention)
COLLISION_RADIUS = 0.2  # metres between two predicted agents at the same step
OFFICIAL_BATCH = 512  # scenes per batch in the reference evaluation script
# Bin edges for continuous noise labels (metres) and for step counts (history steps of 8).
STRATA_BINS = {"loc_error": (0.0, 0.25, 0.5, 1.0, 2.0), "range": (0.0, 3.0, 6.0, 10.0, 15.0)}
DEFAULT_FLOAT_BINS = (0.0, 0.5, 1.0, 2.0, 5.0)
COUNT_BINS = (0, 1, 3, 6)


# --------------------------------------------------------------------------- selection
def rank_candidates(trajectories: np.ndarray, scores: np.ndarray | None, k: int) -> np.ndarray:
    """The top-k candidates of every agent, best first: [N, k, T, 2]."""
    total = trajectories.shape[1]
    if k > total:
        raise ValueError(f"asked for K={k} but the prediction has only {total} candidates")
    if scores is None:
        return trajectories[:, :k]
    order = np.argsort(-np.asarray(scores, dtype=np.float64), axis=1, kind="stable")[:, :k]
    return np.take_along_axis(trajectories, order[:, :, None, None], axis=1)


# ------------------------------------------------------------------------ displacement
def displacement_errors(candidates: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """L2 distance per agent, candidate and step: [N, K, T]."""
    return np.linalg.norm(candidates - truth[:, None], axis=-1)


def ade_fde(candidates: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Average and final displacement per agent and candidate: two [N, K] arrays."""
    dist = displacement_errors(candidates, truth)
    return dist.mean(axis=-1), dist[..., -1]


def min_ade(trajectories: np.ndarray, truth: np.ndarray, scores: np.ndarray | None = None,
            k: int | None = None) -> np.ndarray:
    """Per-agent minADE@K: [N]."""
    ade, _ = ade_fde(rank_candidates(trajectories, scores, k or trajectories.shape[1]), truth)
    return ade.min(axis=1)


def min_fde(trajectories: np.ndarray, truth: np.ndarray, scores: np.ndarray | None = None,
            k: int | None = None) -> np.ndarray:
    """Per-agent minFDE@K: [N]."""
    _, fde = ade_fde(rank_candidates(trajectories, scores, k or trajectories.shape[1]), truth)
    return fde.min(axis=1)


# ------------------------------------------------------------------------------- joint
def scene_means(per_row: np.ndarray, seq_start_end: np.ndarray) -> np.ndarray:
    """Mean over the agents of each scene of a per-row array [N, ...] -> [S, ...]."""
    counts = seq_start_end[:, 1] - seq_start_end[:, 0]
    sums = np.add.reduceat(per_row, seq_start_end[:, 0], axis=0) if len(counts) else per_row[:0]
    return sums / counts.reshape((-1,) + (1,) * (per_row.ndim - 1))


def joint_errors(ranked_errors: np.ndarray, seq_start_end: np.ndarray) -> np.ndarray:
    """Joint error per scene and rank position from per-agent ranked errors [N, K]: [S, K]."""
    return scene_means(ranked_errors, seq_start_end)


def jade(trajectories: np.ndarray, truth: np.ndarray, seq_start_end: np.ndarray,
         scores: np.ndarray | None = None, k: int | None = None) -> np.ndarray:
    """Per-scene JADE@K (min over rank positions of the scene-mean ADE): [S]."""
    ade, _ = ade_fde(rank_candidates(trajectories, scores, k or trajectories.shape[1]), truth)
    return joint_errors(ade, seq_start_end).min(axis=1)


def jfde(trajectories: np.ndarray, truth: np.ndarray, seq_start_end: np.ndarray,
         scores: np.ndarray | None = None, k: int | None = None) -> np.ndarray:
    """Per-scene JFDE@K: [S]."""
    _, fde = ade_fde(rank_candidates(trajectories, scores, k or trajectories.shape[1]), truth)
    return joint_errors(fde, seq_start_end).min(axis=1)


def official_joint(joint: np.ndarray, batch_size: int = OFFICIAL_BATCH) -> float:
    """The reference code's JADE: (1/S) sum over batches of min_j sum_{b in batch} joint[b, j].

    A quirk kept for comparability: it depends on batch size and scene order.
    """
    num_scenes = joint.shape[0]
    if num_scenes == 0:
        return float("nan")
    total = sum(joint[i : i + batch_size].sum(axis=0).min() for i in range(0, num_scenes, batch_size))
    return float(total / num_scenes)


# ----------------------------------------------------------------------------- extras
def miss(trajectories: np.ndarray, truth: np.ndarray, scores: np.ndarray | None = None,
         k: int | None = None, threshold: float = MISS_THRESHOLD) -> np.ndarray:
    """Per agent: True when every one of the K candidates ends farther than `threshold`."""
    return min_fde(trajectories, truth, scores, k) > threshold


def collisions(paths: np.ndarray, seq_start_end: np.ndarray, radius: float = COLLISION_RADIUS) -> np.ndarray:
    """Per agent [N]: True when its path [N, T, 2] comes within `radius` of another agent of
    its scene at the same step (predicted-predicted, the Trajnet++ Col-I idea)."""
    hit = np.zeros(paths.shape[0], dtype=bool)
    counts = seq_start_end[:, 1] - seq_start_end[:, 0]
    for size in np.unique(counts[counts > 1]):
        starts = seq_start_end[counts == size, 0]
        rows = starts[:, None] + np.arange(size)[None, :]  # [S_size, size]
        group = paths[rows]  # [S_size, size, T, 2]
        gap = np.linalg.norm(group[:, :, None] - group[:, None, :], axis=-1)  # [S, a, a, T]
        gap[:, np.arange(size), np.arange(size)] = np.inf
        hit[rows] = (gap < radius).any(axis=(2, 3))
    return hit


def history_error(history: np.ndarray, past: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """Mean L2 between an estimated and the clean past per row [N]; over valid steps only when
    `valid` is given (NaN for a row without a valid step)."""
    dist = np.linalg.norm(history - past, axis=-1)
    if valid is None:
        return dist.mean(axis=1)
    count = valid.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, (dist * valid).sum(axis=1) / np.maximum(count, 1), np.nan)


# ------------------------------------------------------------------------- accumulator
class MetricAccumulator:
    """Collects per-row and per-scene values batch by batch; `compute` pools them.

    Batches must arrive in scene order for the `official` JADE variant to match the
    reference code. `merge` concatenates two accumulators (e.g. from parallel workers).
    """

    def __init__(self, k_list: Sequence[int] = DEFAULT_K):
        self.k_list = tuple(sorted(set(int(k) for k in k_list)))
        self.rows: dict[str, list[np.ndarray]] = {}
        self.scenes: dict[str, list[np.ndarray]] = {}

    def _add(self, store: dict[str, list[np.ndarray]], key: str, value: np.ndarray) -> None:
        store.setdefault(key, []).append(np.asarray(value))

    def update(
        self,
        trajectories: np.ndarray,
        scores: np.ndarray | None,
        future: np.ndarray,
        seq_start_end: np.ndarray,
        *,
        is_ego: np.ndarray,
        history: np.ndarray,
        past: np.ndarray,
        valid: np.ndarray,
        predicted_history: np.ndarray | None = None,
    ) -> None:
        """Add one batch of scenes (rows of these scenes only; seq_start_end local to them)."""
        offset = self.num_scenes
        ranked = rank_candidates(trajectories, scores, max(self.k_list))
        ade, fde = ade_fde(ranked, future)
        for k in self.k_list:
            self._add(self.rows, f"minADE@{k}", ade[:, :k].min(axis=1))
            self._add(self.rows, f"minFDE@{k}", fde[:, :k].min(axis=1))
            self._add(self.scenes, f"jointADE@{k}", joint_errors(ade[:, :k], seq_start_end))
            self._add(self.scenes, f"jointFDE@{k}", joint_errors(fde[:, :k], seq_start_end))
        k_max = max(self.k_list)
        self._add(self.rows, f"MR@{k_max}", (fde.min(axis=1) > MISS_THRESHOLD).astype(float))
        self._add(self.rows, "collision", collisions(ranked[:, 0], seq_start_end).astype(float))
        self._add(self.rows, "history_error", history_error(history, past))
        self._add(self.rows, "history_error_valid", history_error(history, past, valid))
        if predicted_history is not None:
            self._add(self.rows, "pred_history_error", history_error(predicted_history, past))
        self._add(self.rows, "is_ego", np.asarray(is_ego, dtype=bool))
        # rows with an invalid history step: the rows CoFE changes (it replaces invalid steps only)
        self._add(self.rows, "incomplete", ~np.asarray(valid, dtype=bool).reshape(len(future), -1).all(axis=1))
        counts = seq_start_end[:, 1] - seq_start_end[:, 0]
        self._add(self.rows, "scene", offset + np.repeat(np.arange(len(counts)), counts))

    def merge(self, other: MetricAccumulator) -> MetricAccumulator:
        if other.k_list != self.k_list:
            raise ValueError("cannot merge accumulators with different K lists")
        offset = self.num_scenes
        for key, values in other.rows.items():
            if key == "scene":
                values = [v + offset for v in values]
            self.rows.setdefault(key, []).extend(values)
        for key, values in other.scenes.items():
            self.scenes.setdefault(key, []).extend(values)
        return self

    @property
    def num_scenes(self) -> int:
        key = f"jointADE@{self.k_list[0]}"
        return int(sum(len(v) for v in self.scenes.get(key, [])))

    def row_values(self) -> dict[str, np.ndarray]:
        return {key: np.concatenate(values) for key, values in self.rows.items()}

    def compute(self) -> dict[str, float]:
        """Every metric of the split as plain floats (NaN where undefined)."""
        rows = self.row_values()
        if not rows:
            return {}
        scenes = {key: np.concatenate(values) for key, values in self.scenes.items()}
        out: dict[str, float] = {}
        ego = rows["is_ego"]
        incomplete = rows.get("incomplete", np.zeros(len(ego), bool))
        for k in self.k_list:
            for name in ("ADE", "FDE"):
                per_row = rows[f"min{name}@{k}"]
                out[f"min{name}@{k}"] = _mean(per_row)
                joint = scenes[f"joint{name}@{k}"]
                out[f"J{name}@{k}"] = _mean(joint.min(axis=1))
                out[f"J{name}_official@{k}"] = official_joint(joint)
                out[f"nonego/min{name}@{k}"] = _mean(per_row[~ego])
                out[f"incomplete/min{name}@{k}"] = _mean(per_row[incomplete])
                out[f"scene/min{name}@{k}"] = _mean(_group_mean(per_row, rows["scene"]))
        out[f"MR@{max(self.k_list)}"] = _mean(rows[f"MR@{max(self.k_list)}"])
        out["collision_rate"] = _mean(rows["collision"])
        out["history_error"] = _mean(rows["history_error"])
        out["history_error_valid"] = _nanmean(rows["history_error_valid"])
        out["nonego/history_error"] = _mean(rows["history_error"][~ego])
        if "pred_history_error" in rows and len(rows["pred_history_error"]) == len(ego):
            out["pred_history_error"] = _mean(rows["pred_history_error"])
        return out

    def compute_strata(self, labels: Mapping[str, np.ndarray], k: int | None = None) -> dict[str, dict[str, float]]:
        """Pooled minADE/minFDE@k per value of each row label: {"name=value": {...}}. Rows whose
        float label is NaN (unknown) are left out of that label's strata."""
        rows = self.row_values()
        k = k or max(self.k_list)
        out: dict[str, dict[str, float]] = {}
        for name, values in labels.items():
            values = np.asarray(values)
            if values.shape[0] != len(rows["is_ego"]):
                raise ValueError(f"stratum {name!r} has {values.shape[0]} rows, the split has {len(rows['is_ego'])}")
            # a row without a label (NaN/inf) is in no stratum: searchsorted would put NaN in the top bin
            labelled = np.isfinite(values) if values.dtype.kind == "f" else np.ones(len(values), dtype=bool)
            values = bin_labels(name, values)
            for value in np.unique(values[labelled]):
                chosen = (values == value) & labelled
                out[f"{name}={value}"] = {
                    f"minADE@{k}": _mean(rows[f"minADE@{k}"][chosen]),
                    f"minFDE@{k}": _mean(rows[f"minFDE@{k}"][chosen]),
                    "num_agents": int(chosen.sum()),
                }
        return out


def row_kinds(is_ego: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Per row: 0 ego (an observer's own, clean history), 1 non-ego with every history step
    valid, 2 incomplete (at least one invalid step: the rows CoFE changes, even an observer's)."""
    is_ego = np.asarray(is_ego, dtype=bool)
    valid = np.asarray(valid, dtype=bool).reshape(len(is_ego), -1)
    kinds = np.where(is_ego, 0, 1).astype(np.uint8)
    kinds[~valid.all(axis=1)] = 2
    return kinds


def bin_labels(name: str, values: np.ndarray) -> np.ndarray:
    """Row labels as strings: yes/no for flags, count bins for integers ("0", "1-2", "3-5",
    "6+"), metre bins for floats ("0.25-0.5m", "2m+"; edges in STRATA_BINS)."""
    if values.dtype.kind == "b":
        return np.where(values, "yes", "no")
    if values.dtype.kind in "iu":
        return _binned(values, COUNT_BINS, lambda lo, hi: str(lo) if hi == lo + 1 else f"{lo}-{hi - 1}", "{}+")
    if values.dtype.kind == "f":
        edges = STRATA_BINS.get(name, DEFAULT_FLOAT_BINS)
        return _binned(values, edges, lambda lo, hi: f"{lo:g}-{hi:g}m", "{:g}m+")
    return values.astype(str)


def _binned(values: np.ndarray, edges, inner, last: str) -> np.ndarray:
    names = [inner(lo, hi) for lo, hi in zip(edges[:-1], edges[1:], strict=True)] + [last.format(edges[-1])]
    index = np.clip(np.searchsorted(np.asarray(edges), values, side="right") - 1, 0, len(edges) - 1)
    return np.asarray(names, dtype=object)[index].astype(str)


def _mean(values: np.ndarray) -> float:
    return float(np.mean(values)) if len(values) else float("nan")


def _nanmean(values: np.ndarray) -> float:
    finite = values[np.isfinite(values)]
    return float(finite.mean()) if len(finite) else float("nan")


def _group_mean(values: np.ndarray, groups: np.ndarray) -> np.ndarray:
    sums = np.bincount(groups, weights=values)
    counts = np.bincount(groups)
    return sums[counts > 0] / counts[counts > 0]
