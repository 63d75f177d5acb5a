"""Simulated scenes to a SceneSet in the L2 layout, with the ego flag and noise labels.

Columns follow docs/protocol.md#columns: `x, y, yaw, img_x, img_y, valid, agent_id`. `all_obs` holds
the filled noisy history (yaw from its own displacements, img from the detections'
bottom-centre pixels), `all_pred` the clean 20 steps (yaw from the clean path, valid = 1).
The ego row comes last in its scene, with its clean past as history, every step valid.

Per-row labels go to `SceneSet.strata` (written as `strata_<name>` by `write_l2`):
`occluded` (int, history steps in view but mostly hidden), `out_of_view` (int, history
steps outside the field of view or range), `id_switch` (bool, the track mixes detections
of more than one true person), `loc_error` (float32, mean error in m over valid steps) and
`range` (float32, mean distance to the observer in m). The ego row has zeros.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from egotraj_bench.data.scenes import (
    COL_ID,
    COL_IMG_X,
    COL_IMG_Y,
    COL_VALID,
    COL_YAW,
    NUM_COLUMNS,
    OBS_LEN,
    SEQ_LEN,
    SceneSet,
)

LABELS = ("occluded", "out_of_view", "id_switch", "loc_error", "range")
LABEL_DTYPES = {"occluded": np.int64, "out_of_view": np.int64, "id_switch": bool,
                "loc_error": np.float32, "range": np.float32}


@dataclass(frozen=True)
class SceneConfig:
    """How windows become scenes: stride, scene size, and scenes without agents."""

    stride: int = 1  # steps between window starts (Social-GAN: 1)
    max_agents: int = 16  # rows per scene, the ego included; the nearest agents are kept
    min_agents: int = 1  # non-ego agents a scene needs to be kept


@dataclass(frozen=True, eq=False)
class SceneRows:
    """One scene before writing: agents first (by id), the ego last."""

    clean: np.ndarray  # [A, 20, 2]
    history: np.ndarray  # [A, 8, 2] filled noisy history
    pixels: np.ndarray  # [A, 8, 2]
    valid: np.ndarray  # [A, 8] bool
    agent_id: np.ndarray  # [A]
    is_ego: np.ndarray  # [A] bool
    labels: Mapping[str, np.ndarray]  # name -> [A]


STANDING = 1e-9  # metres per step below which a path has no direction of its own


def heading_of(path: np.ndarray, hold: bool = False) -> np.ndarray:
    """Heading [..., T] of paths [..., T, 2] from their displacements.

    Where a path stands still its displacement has no direction: `hold=False` (the EgoSim
    v0/v1 data, whose bytes their records checksum) writes 0 there, i.e. facing +x, whatever
    the way it came; `hold=True` (for new data versions) keeps the last heading it moved
    with, and steps before its first move take that first heading (0 if it never moves)."""
    if path.shape[-2] < 2:
        return np.zeros(path.shape[:-1])
    velocity = np.gradient(path, axis=-2)
    heading = np.arctan2(velocity[..., 1], velocity[..., 0])
    if not hold:
        return heading
    moving = np.hypot(velocity[..., 0], velocity[..., 1]) > STANDING
    steps = np.arange(path.shape[-2])
    last = np.maximum.accumulate(np.where(moving, steps, -1), axis=-1)  # latest moving step so far
    first = np.where(moving.any(axis=-1), moving.argmax(axis=-1), 0)[..., None]
    source = np.where(last >= 0, last, first)
    held = np.take_along_axis(heading, source, axis=-1)
    return np.where(moving.any(axis=-1, keepdims=True), held, 0.0)


def build_scene_set(scenes: Sequence[SceneRows], provenance: Mapping[str, Any] | None = None,
                    hold_heading: bool = False) -> SceneSet:
    """Concatenate scenes into one SceneSet (rows scene by scene). `hold_heading` is
    `heading_of`'s `hold` for the yaw column: False for EgoSim v0/v1, whose files must stay
    byte for byte what their records checksum; a new data version should pass True."""
    if not scenes:
        return empty_scene_set(provenance)
    clean = np.concatenate([s.clean for s in scenes]).astype(np.float64)
    history = np.concatenate([s.history for s in scenes]).astype(np.float64)
    n = clean.shape[0]
    all_pred = np.zeros((n, SEQ_LEN, NUM_COLUMNS), dtype=np.float32)
    all_pred[:, :, :2] = clean
    all_pred[:, :, COL_YAW] = heading_of(clean, hold_heading)
    all_pred[:, :, COL_VALID] = 1.0
    agent_id = np.concatenate([s.agent_id for s in scenes]).astype(np.float32)
    all_pred[:, :, COL_ID] = agent_id[:, None]
    all_obs = np.zeros((n, OBS_LEN, NUM_COLUMNS), dtype=np.float32)
    all_obs[:, :, :2] = history
    all_obs[:, :, COL_YAW] = heading_of(history, hold_heading)
    pixels = np.concatenate([s.pixels for s in scenes])
    all_obs[:, :, COL_IMG_X] = pixels[..., 0]
    all_obs[:, :, COL_IMG_Y] = pixels[..., 1]
    all_obs[:, :, COL_VALID] = np.concatenate([s.valid for s in scenes]).astype(np.float32)
    all_obs[:, :, COL_ID] = agent_id[:, None]
    counts = np.array([len(s.agent_id) for s in scenes], dtype=np.int64)
    ends = np.cumsum(counts)
    strata = {
        name: np.concatenate([np.asarray(s.labels[name]) for s in scenes]).astype(LABEL_DTYPES[name])
        for name in LABELS
    }
    return SceneSet(
        all_obs=all_obs, all_pred=all_pred,
        seq_start_end=np.stack([ends - counts, ends], axis=1).astype(np.int64),
        is_ego=np.concatenate([s.is_ego for s in scenes]).astype(bool),
        strata=strata, provenance=dict(provenance or {}),
    )


def empty_scene_set(provenance: Mapping[str, Any] | None = None) -> SceneSet:
    """A SceneSet with no scenes (every array of the right width, zero rows)."""
    return SceneSet(
        all_obs=np.zeros((0, OBS_LEN, NUM_COLUMNS), dtype=np.float32),
        all_pred=np.zeros((0, SEQ_LEN, NUM_COLUMNS), dtype=np.float32),
        seq_start_end=np.zeros((0, 2), dtype=np.int64), is_ego=np.zeros(0, dtype=bool),
        strata={name: np.zeros(0, dtype=LABEL_DTYPES[name]) for name in LABELS},
        provenance=dict(provenance or {}),
    )


def ego_labels() -> dict[str, np.ndarray]:
    """Labels of an ego row: no noise of any kind."""
    return {name: np.zeros(1, dtype=LABEL_DTYPES[name]) for name in LABELS}
