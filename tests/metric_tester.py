"""A shared metric test, after torchmetrics' `MetricTester`: every key of
`MetricAccumulator.compute()` against a plain-Python reference loop written here, and
batch-split invariance (one `update` or several give the same numbers).

The reference is deliberately naive (loops, `math.hypot`, no numpy reductions) and written
from the protocol, not from `egotraj_bench.metrics`. A key without a reference fails
`check_against_reference`: a new metric needs a reference loop in `REFERENCES` below.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import pytest

from egotraj_bench.metrics import MetricAccumulator

MISS_METRES = 2.0
COLLISION_METRES = 0.2
OFFICIAL_SCENES_PER_BATCH = 512


@dataclass
class Split:
    """One split's predictions and truth: what `MetricAccumulator.update` takes."""

    trajectories: np.ndarray  # [N, K, 12, 2]
    scores: np.ndarray | None  # [N, K]
    future: np.ndarray  # [N, 12, 2]
    seq_start_end: np.ndarray  # [S, 2]
    is_ego: np.ndarray  # [N]
    history: np.ndarray  # [N, 8, 2]
    past: np.ndarray  # [N, 8, 2]
    valid: np.ndarray  # [N, 8]
    predicted_history: np.ndarray | None = None

    def scenes(self, first: int, last: int) -> Split:
        """Scenes first..last-1 with their rows, seq_start_end made local."""
        lo, hi = int(self.seq_start_end[first, 0]), int(self.seq_start_end[last - 1, 1])

        def rows(a):
            return None if a is None else a[lo:hi]

        return Split(rows(self.trajectories), rows(self.scores), rows(self.future),
                     self.seq_start_end[first:last] - lo, rows(self.is_ego), rows(self.history), rows(self.past),
                     rows(self.valid), rows(self.predicted_history))

    def update(self, accumulator: MetricAccumulator) -> None:
        accumulator.update(self.trajectories, self.scores, self.future, self.seq_start_end, is_ego=self.is_ego,
                           history=self.history, past=self.past, valid=self.valid,
                           predicted_history=self.predicted_history)


# ------------------------------------------------------------------ reference loops
def _dist(a, b) -> float:
    return math.hypot(float(a[0]) - float(b[0]), float(a[1]) - float(b[1]))


def _mean(values: list[float]) -> float:
    return sum(values) / len(values) if values else float("nan")


def _ranked(split: Split, row: int) -> list[int]:
    """Candidate indices of a row, best first (stable for ties, like a stable sort)."""
    count = split.trajectories.shape[1]
    if split.scores is None:
        return list(range(count))
    return sorted(range(count), key=lambda j: -float(split.scores[row, j]))


def _ade(split: Split, row: int, j: int) -> float:
    steps = split.future.shape[1]
    return sum(_dist(split.trajectories[row, j, t], split.future[row, t]) for t in range(steps)) / steps


def _fde(split: Split, row: int, j: int) -> float:
    return _dist(split.trajectories[row, j, -1], split.future[row, -1])


def _errors(split: Split, kind: str, k: int) -> list[list[float]]:
    """Per row, the ADE (or FDE) of its k best-ranked candidates, in rank order."""
    error = _ade if kind == "ADE" else _fde
    return [[error(split, row, j) for j in _ranked(split, row)[:k]] for row in range(len(split.future))]


def _scene_rows(split: Split) -> list[range]:
    return [range(int(lo), int(hi)) for lo, hi in split.seq_start_end]


def min_error(kind: str, k: int, rows: str = "all") -> Callable[[Split], float]:
    def reference(split: Split) -> float:
        errors = _errors(split, kind, k)
        keep = [r for r in range(len(errors)) if rows == "all" or (rows == "nonego" and not split.is_ego[r])
                or (rows == "incomplete" and not all(split.valid[r]))]
        return _mean([min(errors[r]) for r in keep])
    return reference


def scene_min_error(kind: str, k: int) -> Callable[[Split], float]:
    def reference(split: Split) -> float:
        errors = _errors(split, kind, k)
        return _mean([_mean([min(errors[r]) for r in scene]) for scene in _scene_rows(split)])
    return reference


def _joint(split: Split, kind: str, k: int) -> list[list[float]]:
    """Per scene, per rank position j: the mean over its agents of their j-th ranked error."""
    errors = _errors(split, kind, k)
    return [[_mean([errors[r][j] for r in scene]) for j in range(k)] for scene in _scene_rows(split)]


def joint_error(kind: str, k: int) -> Callable[[Split], float]:
    def reference(split: Split) -> float:
        return _mean([min(scene) for scene in _joint(split, kind, k)])
    return reference


def official_joint_error(kind: str, k: int) -> Callable[[Split], float]:
    """The reference code: per batch of 512 scenes, sum over scenes, min over j; / scenes."""
    def reference(split: Split) -> float:
        joint = _joint(split, kind, k)
        total = 0.0
        for start in range(0, len(joint), OFFICIAL_SCENES_PER_BATCH):
            batch = joint[start:start + OFFICIAL_SCENES_PER_BATCH]
            total += min(sum(scene[j] for scene in batch) for j in range(k))
        return total / len(joint) if joint else float("nan")
    return reference


def miss_rate(k: int) -> Callable[[Split], float]:
    def reference(split: Split) -> float:
        return _mean([1.0 if min(row) > MISS_METRES else 0.0 for row in _errors(split, "FDE", k)])
    return reference


def collision_rate(split: Split) -> float:
    """Share of agents whose best-ranked path comes within 0.2 m of another agent's, same scene and step."""
    best = [_ranked(split, row)[0] for row in range(len(split.future))]
    hits = []
    for scene in _scene_rows(split):
        for a in scene:
            hit = any(_dist(split.trajectories[a, best[a], t], split.trajectories[b, best[b], t]) < COLLISION_METRES
                      for b in scene if b != a for t in range(split.trajectories.shape[2]))
            hits.append(1.0 if hit else 0.0)
    return _mean(hits)


def _history_errors(estimate: np.ndarray, split: Split, valid_only: bool) -> list[float]:
    """Per row, the mean distance to the clean past (over valid steps only: rows without one are left out)."""
    out = []
    for row in range(len(split.past)):
        steps = [t for t in range(split.past.shape[1]) if not valid_only or split.valid[row, t]]
        if steps:
            out.append(_mean([_dist(estimate[row, t], split.past[row, t]) for t in steps]))
    return out


def history_error(split: Split) -> float:
    return _mean(_history_errors(split.history, split, False))


def history_error_valid(split: Split) -> float:
    return _mean(_history_errors(split.history, split, True))


def nonego_history_error(split: Split) -> float:
    errors = _history_errors(split.history, split, False)
    return _mean([e for row, e in enumerate(errors) if not split.is_ego[row]])


def pred_history_error(split: Split) -> float:
    return _mean(_history_errors(split.predicted_history, split, False))


def references(k_list: Sequence[int], with_predicted_history: bool) -> dict[str, Callable[[Split], float]]:
    """The reference of every metric key `compute()` should return."""
    out: dict[str, Callable[[Split], float]] = {}
    for k in k_list:
        for kind in ("ADE", "FDE"):
            out[f"min{kind}@{k}"] = min_error(kind, k)
            out[f"J{kind}@{k}"] = joint_error(kind, k)
            out[f"J{kind}_official@{k}"] = official_joint_error(kind, k)
            out[f"nonego/min{kind}@{k}"] = min_error(kind, k, rows="nonego")
            out[f"incomplete/min{kind}@{k}"] = min_error(kind, k, rows="incomplete")
            out[f"scene/min{kind}@{k}"] = scene_min_error(kind, k)
    out[f"MR@{max(k_list)}"] = miss_rate(max(k_list))
    out["collision_rate"] = collision_rate
    out["history_error"] = history_error
    out["history_error_valid"] = history_error_valid
    out["nonego/history_error"] = nonego_history_error
    if with_predicted_history:
        out["pred_history_error"] = pred_history_error
    return out


# ------------------------------------------------------------------------ the checks
def random_split(seed: int, num_scenes: int = 7, k: int = 6, scores: bool = True, tied_scores: bool = False,
                 predicted_history: bool = False) -> Split:
    """Scenes of 1-4 agents, ego rows, invalid steps (one row with none valid), near-collisions, misses."""
    rng = np.random.default_rng(seed)
    counts = rng.integers(1, 5, size=num_scenes)
    n = int(counts.sum())
    ends = np.cumsum(counts)
    sse = np.stack([ends - counts, ends], axis=1).astype(np.int64)
    future = rng.normal(size=(n, 12, 2)) * 2
    trajectories = future[:, None] + rng.normal(size=(n, k, 12, 2)) * rng.uniform(0.2, 3.0, size=(n, 1, 1, 1))
    for lo, hi in sse:  # the second agent of a scene walks beside the first, about 0.2 m away
        if hi - lo > 1:
            trajectories[lo + 1] = trajectories[lo] + rng.normal(size=(k, 12, 2)) * rng.uniform(0.02, 0.15)
    score = rng.normal(size=(n, k)) if scores else None
    if tied_scores and score is not None:
        score = np.round(score)  # many ties: the stable order decides
    past = rng.normal(size=(n, 8, 2))
    valid = rng.random((n, 8)) > 0.3
    valid[0] = False
    is_ego = np.zeros(n, bool)
    is_ego[ends - 1] = rng.random(num_scenes) > 0.4
    return Split(trajectories, score, future, sse, is_ego, past + rng.normal(size=past.shape) * 0.3, past, valid,
                 past + rng.normal(size=past.shape) * 0.1 if predicted_history else None)


def check_against_reference(split: Split, k_list: Sequence[int]) -> None:
    """Every key of `compute()` equals its reference; a key without one fails."""
    accumulator = MetricAccumulator(k_list)
    split.update(accumulator)
    computed = accumulator.compute()
    expected = references(accumulator.k_list, split.predicted_history is not None)
    missing = sorted(set(computed) - set(expected))
    assert not missing, f"metrics without a reference loop in tests/metric_tester.py: {missing}"
    assert sorted(expected) == sorted(computed), "a reference has no metric"
    for key, reference in expected.items():
        assert computed[key] == pytest.approx(reference(split), rel=1e-9, abs=1e-12, nan_ok=True), key


def check_batch_split_invariance(split: Split, k_list: Sequence[int], cuts: Sequence[int]) -> None:
    """Updating with the whole split or with its scenes cut at `cuts` gives the same numbers."""
    whole = MetricAccumulator(k_list)
    split.update(whole)
    parts = MetricAccumulator(k_list)
    bounds = [0, *cuts, len(split.seq_start_end)]
    for first, last in zip(bounds[:-1], bounds[1:], strict=True):
        split.scenes(first, last).update(parts)
    expected, got = whole.compute(), parts.compute()
    assert sorted(got) == sorted(expected)
    for key, value in expected.items():
        assert got[key] == pytest.approx(value, rel=1e-12, nan_ok=True), key
