"""Scene data: the arrays of one split, their scene index, and views that hide the future.

A `SceneSet` keeps the L2 layout (one row per agent-in-scene, scenes as row ranges), so
reading and writing files is lossless. Predictors get an `Observation`, which carries no
future and no clean past: what a predictor may see at test time is visible in its type.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

OBS_LEN = 8
PRED_LEN = 12
SEQ_LEN = OBS_LEN + PRED_LEN
SPLITS = ("train", "val", "test")  # the splits every benchmark has
NUM_COLUMNS = 7
# Columns of the last axis of `all_obs` / `all_pred` (docs/protocol.md#columns).
COL_X, COL_Y, COL_YAW, COL_IMG_X, COL_IMG_Y, COL_VALID, COL_ID = range(NUM_COLUMNS)


class _SceneIndex:
    """Scene counts from `seq_start_end` (rows of a scene are contiguous), shared by both views."""

    seq_start_end: np.ndarray

    @property
    def num_scenes(self) -> int:
        return int(self.seq_start_end.shape[0])

    @property
    def num_peds(self) -> np.ndarray:
        return self.seq_start_end[:, 1] - self.seq_start_end[:, 0]

    @property
    def max_agents(self) -> int:
        return int(self.num_peds.max(initial=0))

    @property
    def scene_of_row(self) -> np.ndarray:
        """[N] position (0..S-1) of each row's scene."""
        return np.repeat(np.arange(self.num_scenes), self.num_peds)


@dataclass(frozen=True, eq=False)
class Observation(_SceneIndex):
    """What a predictor sees: noisy histories, validity, the ego flag and the scene index.

    Rows are agents, scenes are row ranges `seq_start_end[s, 0]:seq_start_end[s, 1]`.
    `scene_ids` are the indices of these scenes in their `SceneSet` (for error messages).
    """

    history: np.ndarray  # [N, 8, 2] float32, metres, world frame; invalid steps already filled
    valid: np.ndarray  # [N, 8] bool
    is_ego: np.ndarray  # [N] bool
    seq_start_end: np.ndarray  # [S, 2] int64
    scene_ids: np.ndarray  # [S] int64

    @property
    def num_agents(self) -> int:
        return int(self.history.shape[0])

    def padded(self, max_agents: int | None = None) -> PaddedScenes:
        """Scenes as dense `[S, A, ...]` arrays with an agent mask (for batched models)."""
        return pad_scenes(self.history, self.valid, self.is_ego, self.seq_start_end, max_agents)


@dataclass(frozen=True, eq=False)
class PaddedScenes:
    """Dense scene batch: `[S, A, ...]` arrays, zero where `agent_mask` is False."""

    history: np.ndarray  # [S, A, 8, 2]
    valid: np.ndarray  # [S, A, 8] bool
    is_ego: np.ndarray  # [S, A] bool
    agent_mask: np.ndarray  # [S, A] bool

    def unpad(self, array: np.ndarray) -> np.ndarray:
        """Flatten a `[S, A, ...]` array back to `[N, ...]` rows, dropping padding."""
        return array[self.agent_mask]


def pad_scenes(
    history: np.ndarray,
    valid: np.ndarray,
    is_ego: np.ndarray,
    seq_start_end: np.ndarray,
    max_agents: int | None = None,
) -> PaddedScenes:
    counts = seq_start_end[:, 1] - seq_start_end[:, 0]
    width = int(counts.max(initial=0)) if max_agents is None else int(max_agents)
    if counts.size and counts.max() > width:
        raise ValueError(f"a scene has {int(counts.max())} agents, more than max_agents={width}")
    num_scenes = len(counts)
    agent_mask = np.arange(width)[None, :] < counts[:, None]
    out_hist = np.zeros((num_scenes, width) + history.shape[1:], dtype=history.dtype)
    out_valid = np.zeros((num_scenes, width) + valid.shape[1:], dtype=bool)
    out_ego = np.zeros((num_scenes, width), dtype=bool)
    # Rows are stored scene by scene, so boolean assignment keeps the order.
    rows = _rows_of(seq_start_end)
    out_hist[agent_mask] = history[rows]
    out_valid[agent_mask] = valid[rows]
    out_ego[agent_mask] = is_ego[rows]
    return PaddedScenes(out_hist, out_valid, out_ego, agent_mask)


def _rows_of(seq_start_end: np.ndarray) -> np.ndarray:
    if len(seq_start_end) == 0:
        return np.zeros(0, dtype=np.int64)
    return np.concatenate([np.arange(s, e) for s, e in seq_start_end]).astype(np.int64)


@dataclass(frozen=True, eq=False)
class SceneSet(_SceneIndex):
    """One split of one benchmark: L2 arrays, scene index, ego flags, noise labels, provenance.

    `all_obs` [N, 8, 7] is the noisy history, `all_pred` [N, 20, 7] the clean truth (8 past +
    12 future steps); columns as in docs/protocol.md#columns. `strata` maps a label name to an [N] array.
    """

    all_obs: np.ndarray
    all_pred: np.ndarray
    seq_start_end: np.ndarray
    is_ego: np.ndarray
    strata: Mapping[str, np.ndarray] = field(default_factory=dict)
    provenance: Mapping[str, Any] = field(default_factory=dict)

    # ----------------------------------------------------------------- views
    @property
    def history(self) -> np.ndarray:
        return self.all_obs[:, :, COL_X : COL_Y + 1]

    @property
    def valid(self) -> np.ndarray:
        return self.all_obs[:, :, COL_VALID] > 0.5

    @property
    def past(self) -> np.ndarray:
        return self.all_pred[:, :OBS_LEN, COL_X : COL_Y + 1]

    @property
    def future(self) -> np.ndarray:
        return self.all_pred[:, OBS_LEN:, COL_X : COL_Y + 1]

    @property
    def num_agents(self) -> int:
        return int(self.all_obs.shape[0])

    def __len__(self) -> int:
        return self.num_scenes

    def __repr__(self) -> str:
        name = self.provenance.get("benchmark", "SceneSet")
        split = self.provenance.get("split", "")
        return f"<SceneSet {name} {split}: {self.num_scenes} scenes, {self.num_agents} agents>"

    # ------------------------------------------------------------ selections
    def observation(self, scenes: np.ndarray | slice | None = None) -> Observation:
        """The predictor's view of some scenes (all by default): no future, no clean past."""
        sub = self if scenes is None else self.subset(scenes)
        ids = np.arange(self.num_scenes)[scenes] if scenes is not None else np.arange(sub.num_scenes)
        return Observation(
            history=np.ascontiguousarray(sub.history, dtype=np.float32),
            valid=sub.valid,
            is_ego=sub.is_ego.copy(),
            seq_start_end=sub.seq_start_end.copy(),
            scene_ids=np.asarray(ids, dtype=np.int64).reshape(-1),
        )

    def subset(self, scenes: np.ndarray | slice | list[int]) -> SceneSet:
        """A new SceneSet with the given scenes (indices, slice or boolean mask), in that order."""
        index = np.arange(self.num_scenes)[scenes]
        index = np.asarray(index, dtype=np.int64).reshape(-1)
        sse = self.seq_start_end[index]
        rows = _rows_of(sse)
        counts = sse[:, 1] - sse[:, 0]
        ends = np.cumsum(counts)
        new_sse = np.stack([ends - counts, ends], axis=1).astype(np.int64).reshape(-1, 2)
        return SceneSet(
            all_obs=self.all_obs[rows],
            all_pred=self.all_pred[rows],
            seq_start_end=new_sse,
            is_ego=self.is_ego[rows],
            strata={k: v[rows] for k, v in self.strata.items()},
            provenance=dict(self.provenance),
        )

    def batches(self, batch_size: int) -> Iterator[tuple[np.ndarray, Observation]]:
        """Consecutive scene batches as (scene indices, Observation)."""
        if batch_size < 1:
            raise ValueError("batch_size must be at least 1")
        for start in range(0, self.num_scenes, batch_size):
            index = np.arange(start, min(start + batch_size, self.num_scenes))
            yield index, self.observation(index)

    def scene_rows(self, scene: int) -> slice:
        start, end = self.seq_start_end[scene]
        return slice(int(start), int(end))



def concatenate(parts: list[SceneSet], provenance: Mapping[str, Any] | None = None) -> SceneSet:
    """Join scene sets (e.g. the files of one split); strata kept where every part has them."""
    if not parts:
        raise ValueError("nothing to concatenate")
    offsets = np.cumsum([0] + [p.num_agents for p in parts[:-1]])
    sse = np.concatenate([p.seq_start_end + off for p, off in zip(parts, offsets, strict=True)]).astype(np.int64)
    common = set(parts[0].strata)
    for p in parts[1:]:
        common &= set(p.strata)
    return SceneSet(
        all_obs=np.concatenate([p.all_obs for p in parts]),
        all_pred=np.concatenate([p.all_pred for p in parts]),
        seq_start_end=sse.reshape(-1, 2),
        is_ego=np.concatenate([p.is_ego for p in parts]),
        strata={k: np.concatenate([p.strata[k] for p in parts]) for k in sorted(common)},
        provenance=dict(provenance if provenance is not None else parts[0].provenance),
    )


def from_clean_windows(
    windows: np.ndarray, seq_start_end: np.ndarray, agent_ids: np.ndarray | None = None,
    provenance: Mapping[str, Any] | None = None,
) -> SceneSet:
    """A clean benchmark from [N, 20, 2] windows: history = clean past, every step valid."""
    n = windows.shape[0]
    all_pred = np.zeros((n, SEQ_LEN, NUM_COLUMNS), dtype=np.float32)
    all_pred[:, :, :2] = windows
    all_pred[:, :, COL_VALID] = 1.0
    if agent_ids is not None:
        all_pred[:, :, COL_ID] = np.asarray(agent_ids, dtype=np.float32)[:, None]
    all_obs = all_pred[:, :OBS_LEN].copy()
    return SceneSet(
        all_obs=all_obs,
        all_pred=all_pred,
        seq_start_end=np.asarray(seq_start_end, dtype=np.int64).reshape(-1, 2),
        is_ego=np.zeros(n, dtype=bool),
        provenance=dict(provenance or {}),
    )
