"""The official BiFlow/MoFlow data transform, and padding of scenes into model batches.

Per agent row (docs/predictors.md#flow-transform): the origin is the NOISY last observed position o_7 (even when
that step is invalid); one rotation per row, from the noisy displacement o_6 - o_7, turns
that vector onto +x (so the walking direction points along -x). The past features are
[abs, rel, vel] per step: absolute positions rotated about the WORLD origin (not
translated, as the official loader does), positions relative to o_7, and forward
differences of rel (last step 0). Targets are min-max normalised to [-1, 1] with single
global scalars computed on the training split (same section); the stats travel with the
checkpoint. `to_world` undoes translation and rotation so predictions leave a model in
world metres.

Only numpy is used here; `FlowBatch` holds numpy arrays and `as_tensors` turns them into
torch tensors inside the model modules (the core package must import without torch).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from egotraj_bench.data.scenes import OBS_LEN, PRED_LEN, Observation, SceneSet

ROTATE_FRAME = 6  # the official rotate_time_frame: reference vector o_6 - o_7
HISTORY_TARGETS = ("noisy", "clean")


# ------------------------------------------------------------------------- geometry
def rotation_angles(history: np.ndarray, frame: int = ROTATE_FRAME) -> np.ndarray:
    """Angle [N] of the vector o_frame - o_7 (official formula, incl. its +1e-5 and quadrant fix)."""
    ref = history[:, frame] - history[:, OBS_LEN - 1]
    theta = np.arctan(ref[:, 1] / (ref[:, 0] + 1e-5))
    return np.where(ref[:, 0] < 0, theta + np.pi, theta)


def rotation_matrices(theta: np.ndarray) -> np.ndarray:
    """R [N, 2, 2] rotating by -theta: R @ (cos theta, sin theta) = (1, 0)."""
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], -2)


def rotate(points: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """Apply one R per row: points [N, ..., 2], rot [N, 2, 2]."""
    flat = points.reshape(points.shape[0], -1, 2)
    out = np.einsum("nij,ntj->nti", rot, flat)
    return out.reshape(points.shape)


def to_world(local: np.ndarray, origin: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """Local (rotated, origin-relative) points [N, ..., 2] back to world metres."""
    flat = local.reshape(local.shape[0], -1, 2)
    world = np.einsum("nji,ntj->nti", rot, flat) + origin[:, None, :]
    return world.reshape(local.shape)


def velocities(rel: np.ndarray) -> np.ndarray:
    """Forward differences along time with the last step set to zero (official construction)."""
    vel = np.zeros_like(rel)
    vel[:, :-1] = rel[:, 1:] - rel[:, :-1]
    return vel


def past_features(positions: np.ndarray, origin: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """[abs, rel, vel] per step, [N, 8, 6]: abs rotated about the world origin, rel about `origin`."""
    absolute = rotate(positions, rot)
    rel = rotate(positions - origin[:, None, :], rot)
    return np.concatenate([absolute, rel, velocities(rel)], axis=-1)


@dataclass(frozen=True, eq=False)
class RowFeatures:
    """Per-row model inputs (and targets when the truth is known), all float32."""

    origin: np.ndarray  # [N, 2] noisy o_7, world metres
    rot: np.ndarray  # [N, 2, 2]
    past: np.ndarray  # [N, 8, 6] noisy [abs, rel, vel], metres, rotated
    valid: np.ndarray  # [N, 8] 1.0 where observed
    future: np.ndarray | None = None  # [N, 12, 2] clean future relative to o_7, rotated
    clean_past: np.ndarray | None = None  # [N, 8, 6] clean [abs, rel, vel] (rel to the clean g_7)

    @property
    def num_rows(self) -> int:
        return int(self.origin.shape[0])


def row_features(history: np.ndarray, valid: np.ndarray, future: np.ndarray | None = None,
                 clean_past: np.ndarray | None = None) -> RowFeatures:
    """The official per-row transform of noisy histories [N, 8, 2] (and optional truth)."""
    history = np.asarray(history, dtype=np.float64)
    origin = history[:, OBS_LEN - 1].copy()
    rot = rotation_matrices(rotation_angles(history))
    fut = None
    if future is not None:
        fut = rotate(np.asarray(future, dtype=np.float64) - origin[:, None, :], rot).astype(np.float32)
    clean = None
    if clean_past is not None:
        clean_past = np.asarray(clean_past, dtype=np.float64)
        clean = past_features(clean_past, clean_past[:, OBS_LEN - 1], rot).astype(np.float32)
    return RowFeatures(
        origin=origin.astype(np.float32),
        rot=rot.astype(np.float32),
        past=past_features(history, origin, rot).astype(np.float32),
        valid=np.asarray(valid, dtype=np.float32),
        future=fut,
        clean_past=clean,
    )


def scene_features(scenes: SceneSet) -> RowFeatures:
    return row_features(scenes.history, scenes.valid, scenes.future, scenes.past)


def observation_features(obs: Observation) -> RowFeatures:
    return row_features(obs.history, obs.valid)


# -------------------------------------------------------------------- normalisation
@dataclass(frozen=True)
class NormStats:
    """Global scalar min/max of the training split (official: one pair per tensor)."""

    fut_min: float
    fut_max: float
    past_min: float
    past_max: float
    past_gt_min: float
    past_gt_max: float

    def to_dict(self) -> dict[str, float]:
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> NormStats:
        return cls(**{f.name: float(values[f.name]) for f in fields(cls)})

    def pair(self, which: str) -> tuple[float, float]:
        """(min, max) of `fut`, `past` (noisy 6-channel) or `past_gt` (clean 6-channel)."""
        return getattr(self, f"{which}_min"), getattr(self, f"{which}_max")

    def scale(self, which: str) -> float:
        """Metres per normalised unit: (max - min) / 2."""
        low, high = self.pair(which)
        return (high - low) / 2.0


def compute_stats(features: RowFeatures) -> NormStats:
    """Stats from training-split features (needs the truth)."""
    if features.future is None or features.clean_past is None:
        raise ValueError("normalisation stats need the future and the clean past (a training split)")
    return NormStats(
        float(features.future.min()), float(features.future.max()),
        float(features.past.min()), float(features.past.max()),
        float(features.clean_past.min()), float(features.clean_past.max()),
    )


def normalize(x: np.ndarray, low: float, high: float) -> np.ndarray:
    return 2.0 * (x - low) / (high - low) - 1.0


def denormalize(x: Any, low: float, high: float) -> Any:
    """Works on numpy arrays and torch tensors alike."""
    return (x + 1.0) * (high - low) / 2.0 + low


# -------------------------------------------------------------------------- batches
@dataclass(frozen=True, eq=False)
class FlowBatch:
    """Padded scenes [B, A, ...] with an agent mask; numpy until `as_tensors`.

    `rows` [B, A] holds the source row of every slot (-1 for padding), so outputs can be
    put back in row order. Targets are normalised; `hist_target` is the history stream's
    target (noisy or clean rotated absolute past).
    """

    past: Any  # [B, A, 8, 6] metres (encoder input)
    valid: Any  # [B, A, 8]
    agent_mask: Any  # [B, A] bool
    rows: np.ndarray  # [B, A] int64
    future: Any = None  # [B, A, 24] normalised
    hist_target: Any = None  # [B, A, 16] normalised

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.rows.shape[0]), int(self.rows.shape[1])

    @property
    def num_real_agents(self) -> int:
        return int((self.rows >= 0).sum())

    def scenes(self, start: int, stop: int) -> FlowBatch:
        """The sub-batch of scenes [start, stop) (views, no copies)."""
        def part(x: Any) -> Any:
            return None if x is None else x[start:stop]

        return FlowBatch(part(self.past), part(self.valid), part(self.agent_mask), self.rows[start:stop],
                         part(self.future), part(self.hist_target))

    def as_tensors(self) -> FlowBatch:
        import torch

        def conv(x: Any) -> Any:
            if x is None or not isinstance(x, np.ndarray):
                return x
            return torch.from_numpy(np.ascontiguousarray(x))

        return FlowBatch(conv(self.past), conv(self.valid), conv(self.agent_mask), self.rows,
                         conv(self.future), conv(self.hist_target))


def scene_slots(seq_start_end: np.ndarray, scenes: np.ndarray, width: int | None = None) -> np.ndarray:
    """Row index [B, A] of each (scene, agent) slot, -1 where padded."""
    starts = seq_start_end[scenes, 0]
    counts = seq_start_end[scenes, 1] - starts
    width = int(counts.max(initial=1)) if width is None else int(width)
    slot = np.arange(width)[None, :]
    return np.where(slot < counts[:, None], starts[:, None] + slot, -1).astype(np.int64)


def capped_slots(seq_start_end: np.ndarray, scenes: np.ndarray, cap: int, rng: np.random.Generator) -> np.ndarray:
    """Like `scene_slots`, but a scene with more than `cap` agents keeps a random subset of
    `cap` of them (in row order): a cheaper training view of big scenes."""
    starts = seq_start_end[scenes, 0]
    counts = seq_start_end[scenes, 1] - starts
    width = int(min(counts.max(initial=1), cap))
    rows = np.full((len(scenes), width), -1, dtype=np.int64)
    for i, (start, count) in enumerate(zip(starts, counts, strict=True)):
        chosen = np.arange(count) if count <= cap else np.sort(rng.choice(count, cap, replace=False))
        rows[i, :len(chosen)] = start + chosen
    return rows


def gather(values: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """values[rows] with zeros where rows == -1."""
    out = values[np.maximum(rows, 0)]
    out[rows < 0] = 0
    return out


def make_batch(features: RowFeatures, rows: np.ndarray, stats: NormStats | None,
               history_target: str = "noisy") -> FlowBatch:
    """Pad the chosen rows [B, A] into a FlowBatch; targets only when the truth is known."""
    future = hist = None
    if stats is not None and features.future is not None:
        fut = gather(features.future, rows).reshape(rows.shape + (PRED_LEN * 2,))
        future = normalize(fut, *stats.pair("fut")).astype(np.float32)
        if history_target == "noisy":
            target = normalize(gather(features.past[..., :2], rows), *stats.pair("past"))
        elif history_target == "clean":
            target = normalize(gather(features.clean_past[..., :2], rows), *stats.pair("past_gt"))
        else:
            raise ValueError(f"history_target must be one of {HISTORY_TARGETS}, got {history_target!r}")
        hist = target.reshape(rows.shape + (OBS_LEN * 2,)).astype(np.float32)
        future[rows < 0] = 0
        hist[rows < 0] = 0
    return FlowBatch(
        past=gather(features.past, rows),
        valid=gather(features.valid, rows),
        agent_mask=rows >= 0,
        rows=rows,
        future=future,
        hist_target=hist,
    )


def scene_batches(seq_start_end: np.ndarray, batch_size: int, rng: np.random.Generator | None = None,
                  bucket: int = 0) -> Iterator[np.ndarray]:
    """Scene index batches; shuffled with `rng`. With `bucket` > 0 scenes are sorted by size
    inside pools of `bucket` batches, so a batch pads less (the loss is unchanged)."""
    order = np.arange(len(seq_start_end))
    if rng is not None:
        order = rng.permutation(order)
    if bucket > 0:
        counts = seq_start_end[:, 1] - seq_start_end[:, 0]
        pool = batch_size * bucket
        pieces = []
        for start in range(0, len(order), pool):
            chunk = order[start:start + pool]
            pieces.append(chunk[np.argsort(counts[chunk], kind="stable")])
        order = np.concatenate(pieces) if pieces else order
        batches = [order[i:i + batch_size] for i in range(0, len(order), batch_size)]
        if rng is not None:
            batches = [batches[i] for i in rng.permutation(len(batches))]
        yield from batches
        return
    for start in range(0, len(order), batch_size):
        yield order[start:start + batch_size]


def size_sorted_batches(seq_start_end: np.ndarray, max_scenes: int, max_rows: int | None = None) -> list[np.ndarray]:
    """Deterministic inference batches of scenes of similar size: at most `max_scenes` scenes
    and (when given) at most `max_rows` padded agent slots each, so one big scene does not
    pad a whole batch to its size."""
    counts = seq_start_end[:, 1] - seq_start_end[:, 0]
    order = np.argsort(counts, kind="stable")
    batches: list[np.ndarray] = []
    current: list[int] = []
    for scene in order:
        width = int(counts[scene])  # ascending order: the new scene is the widest
        if current and (len(current) >= max_scenes or (max_rows and (len(current) + 1) * width > max_rows)):
            batches.append(np.asarray(current, dtype=np.int64))
            current = []
        current.append(int(scene))
    if current:
        batches.append(np.asarray(current, dtype=np.int64))
    return batches
