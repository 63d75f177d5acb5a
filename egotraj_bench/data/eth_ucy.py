"""ETH-UCY from the Social-GAN text files, windowed exactly as Social-GAN does.

Windowing (docs/protocol.md#eth-ucy-windowing): per file, the sorted distinct frame ids; windows of 20 consecutive
distinct frames at stride 1; a pedestrian is kept only if present in all 20 frames of the
window; a window is kept only if at least 2 pedestrians are kept. Pedestrians of a window
are ordered by id. Coordinates are kept as written (float32).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from egotraj_bench import settings
from egotraj_bench.data.scenes import SEQ_LEN, SPLITS, SceneSet, concatenate, from_clean_windows
from egotraj_bench.errors import DataFormatError, DataNotFoundError

# The leave-one-out folds: file name -> the name benchmark ids use (ETH-UCY-Hotel-v0, ...).
FOLD_NAMES = {"eth": "ETH", "hotel": "Hotel", "univ": "Univ", "zara1": "Zara1", "zara2": "Zara2"}
FOLDS = tuple(FOLD_NAMES)
SCENES = (
    "biwi_eth", "biwi_hotel", "crowds_zara01", "crowds_zara02", "crowds_zara03",
    "students001", "students003", "uni_examples",
)


def data_root(data_dir: str | os.PathLike | None = None) -> Path:
    """The ETH-UCY folder: `data_dir` if given, else `<data root>/eth_ucy`."""
    return Path(data_dir) if data_dir else settings.source_dir("eth_ucy")


def read_trajectory_file(path: str | os.PathLike) -> np.ndarray:
    """Rows of `frame_id ped_id x y` as a float64 [R, 4] array, checked for shape and NaN."""
    path = Path(path)
    try:
        table = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except ValueError as exc:
        raise DataFormatError(path, None, f"not a Social-GAN text file of 4 numeric columns ({exc})") from exc
    if table.shape[1] != 4:
        raise DataFormatError(path, None, f"expected 4 columns (frame, ped, x, y), found {table.shape[1]}")
    if not np.isfinite(table).all():
        raise DataFormatError(path, None, "contains NaN or inf values")
    keys, counts = np.unique(table[:, :2], axis=0, return_counts=True)
    if (counts > 1).any():  # one position per person and frame: a second row would silently win
        frame, ped = keys[np.argmax(counts > 1)]
        lines = np.flatnonzero((table[:, 0] == frame) & (table[:, 1] == ped)) + 1
        raise DataFormatError(path, None, f"{int((counts > 1).sum())} (frame, ped) pairs appear on more than one "
                                          f"row, first frame {frame:g} ped {ped:g} on rows {lines.tolist()}; "
                                          "keep one row per person and frame")
    return table


def windows_from_table(
    table: np.ndarray, seq_len: int = SEQ_LEN, min_peds: int = 2
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Social-GAN windows of one file.

    Returns (trajectories [N, seq_len, 2], seq_start_end [S, 2], ped ids [N], first frame id [S]).
    """
    frames = np.unique(table[:, 0])
    frame_pos = np.searchsorted(frames, table[:, 0])
    peds, ped_index = np.unique(table[:, 1], return_inverse=True)
    # Dense grid [frames, peds] of positions; NaN where a pedestrian is absent.
    grid = np.full((len(frames), len(peds), 2), np.nan)
    grid[frame_pos, ped_index] = table[:, 2:4]
    present = ~np.isnan(grid[:, :, 0])
    num_windows = max(len(frames) - seq_len + 1, 0)
    if num_windows == 0:
        return np.zeros((0, seq_len, 2)), np.zeros((0, 2), np.int64), np.zeros(0), np.zeros(0)
    # A pedestrian spans window w when it is present in all seq_len frames from w.
    counts = np.cumsum(np.vstack([np.zeros((1, len(peds)), int), present.astype(int)]), axis=0)
    full = (counts[seq_len:] - counts[:-seq_len]) == seq_len  # [num_windows, peds]
    keep = full.sum(axis=1) >= min_peds
    win_idx, ped_idx = np.nonzero(full & keep[:, None])  # row-major: windows in order, peds by id
    offsets = np.arange(seq_len)
    traj = grid[win_idx[:, None] + offsets[None, :], ped_idx[:, None]]  # [N, seq_len, 2]
    per_window = np.bincount(win_idx, minlength=num_windows)[keep]
    ends = np.cumsum(per_window)
    sse = np.stack([ends - per_window, ends], axis=1).astype(np.int64)
    return traj, sse, peds[ped_idx], frames[np.flatnonzero(keep)]


def load_file(path: str | os.PathLike) -> SceneSet:
    """One text file as a clean SceneSet (history = clean past, every step valid)."""
    path = Path(path)
    traj, sse, ped_ids, first_frames = windows_from_table(read_trajectory_file(path))
    scenes = from_clean_windows(traj.astype(np.float32), sse, agent_ids=ped_ids,
                                provenance={"files": [path.name]})
    return scenes


def load_folder(folder: str | os.PathLike, provenance: dict | None = None) -> SceneSet:
    """Every `*.txt` of a folder (sorted by name), windowed per file and joined."""
    folder = Path(folder)
    files = sorted(folder.glob("*.txt"))
    if not files:
        raise DataNotFoundError(f"{folder}: no Social-GAN .txt files here")
    parts = [load_file(f) for f in files]
    parts = [p for p in parts if p.num_scenes] or parts[:1]
    joined = concatenate(parts, provenance=provenance or {})
    return joined


def fold_folder(root: str | os.PathLike, fold: str, split: str) -> Path:
    """`<root>/splits/<fold>/<split>`, with an error naming the download command if missing."""
    if fold not in FOLDS:
        raise ValueError(f"unknown ETH-UCY fold {fold!r}; folds are {', '.join(FOLDS)}")
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; splits are {', '.join(SPLITS)}")
    folder = Path(root) / "splits" / fold / split
    if not folder.is_dir():
        raise DataNotFoundError(
            f"ETH-UCY files not found at {folder}. Run `egotraj-bench download ETH-UCY-v0`, or set "
            f"EGOTRAJ_BENCH_DATA to a folder holding eth_ucy/splits/<fold>/<split>/*.txt"
        )
    return folder


def load_fold(root: str | os.PathLike, fold: str, split: str) -> SceneSet:
    """One split of one leave-one-out fold, with file checksums in the provenance."""
    from egotraj_bench.data.l2 import sha256_of

    folder = fold_folder(root, fold, split)
    sums = {f"splits/{fold}/{split}/{f.name}": sha256_of(f) for f in sorted(folder.glob("*.txt"))}
    return load_folder(folder, provenance={"source": "eth_ucy", "fold": fold, "split": split, "sha256": sums})
