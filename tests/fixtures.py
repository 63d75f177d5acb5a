"""L2 files in exactly the official format, generated for tests of the downloaded benchmarks.

The real EgoTraj-TBD / T2FPV-ETH files cannot be fetched here, so these fixtures copy their
layout: float32 `all_obs` [N, 8, 7] / `all_pred` [N, 20, 7], int64 `num_peds` [S] and
`seq_start_end` [S, 2], no extra keys, invalid steps interpolated with valid = 0, and the ego
row last (EgoTraj-TBD, the paper) or first (T2FPV) with a clean, fully valid history.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

TBD_SPLITS = ("train", "val", "test")
# Benchmarks generated at full scale on first use (minutes: EgoSim-Crowd-v1 is 210 simulated
# minutes; the five EgoSim-ETH v0 folds took 28 of the 72 wall minutes of a default run at
# load 8-16): the tests looping over every benchmark run them with `pytest -m slow` only; the
# default run covers them on tiny data (tests/egosim/test_benchmarks.py: small copies of the
# real ETH-UCY files for the ETH folds, a small crowd for Crowd).
ETH_FOLDS = ("ETH", "Hotel", "Univ", "Zara1", "Zara2")
FULL_SCALE = frozenset({"EgoSim-Crowd-v1", "EgoSim-Crowd-v2",
                        *(f"EgoSim-ETH-{f}-{v}" for f in ETH_FOLDS for v in ("v0", "v1", "v2"))})


def every(ids):
    """Pytest params of benchmark ids, the full-scale ones marked slow."""
    import pytest

    return [pytest.param(i, marks=pytest.mark.slow) if i in FULL_SCALE else i for i in ids]
T2FPV_FOLDS = ("eth", "hotel", "univ", "zara1", "zara2")


def official_arrays(num_scenes: int, max_agents: int, ego: str, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    counts = rng.integers(2, max_agents + 1, size=num_scenes)
    n = int(counts.sum())
    start = rng.uniform(-6, 6, size=(n, 1, 2))
    heading = rng.uniform(0, 2 * np.pi, size=(n, 1))
    speed = rng.uniform(0.2, 0.6, size=(n, 1))
    step = np.stack([np.cos(heading), np.sin(heading)], -1) * speed[..., None]
    clean = start + step * np.arange(20)[None, :, None]
    all_pred = np.zeros((n, 20, 7), np.float32)
    all_pred[:, :, :2] = clean
    all_pred[:, :, 2] = heading
    all_pred[:, :, 5] = 1
    all_pred[:, :, 6] = np.arange(n)[:, None]
    all_obs = all_pred[:, :8].copy()
    all_obs[:, :, :2] += rng.normal(0, 0.15, size=(n, 8, 2))
    valid = rng.random((n, 8)) > 0.35
    valid[:, 3] = True  # at least 3 valid steps, as the upstream filter guarantees
    valid[:, 5] = True
    valid[:, 7] = True
    t = np.arange(8)
    for i in range(n):  # fill invalid steps by interpolation, as the release does
        for c in range(2):
            all_obs[i, ~valid[i], c] = np.interp(t[~valid[i]], t[valid[i]], all_obs[i, valid[i], c])
    ends = np.cumsum(counts)
    ego_rows = ends - 1 if ego == "last" else ends - counts
    all_obs[ego_rows, :, :2] = all_pred[ego_rows, :8, :2]
    valid[ego_rows] = True
    all_obs[:, :, 5] = valid
    sse = np.stack([ends - counts, ends], axis=1).astype(np.int64)
    return {"all_obs": all_obs, "all_pred": all_pred, "num_peds": counts.astype(np.int64), "seq_start_end": sse}


def write_tbd(folder: Path, num_scenes: int = 30, seed: int = 0) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for i, split in enumerate(TBD_SPLITS):
        np.savez(folder / f"egotraj_tbd_{split}.npz", **official_arrays(num_scenes, 13, "last", seed + i))
    return folder


def write_t2fpv(folder: Path, num_scenes: int = 20, seed: int = 0) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for f, fold in enumerate(T2FPV_FOLDS):
        for i, split in enumerate(TBD_SPLITS):
            arrays = official_arrays(num_scenes, 8, "first", seed + 10 * f + i)
            np.savez(folder / f"t2fpv_{fold}_{split}.npz", **arrays)
    return folder


def write_all(data_root: Path) -> Path:
    write_tbd(data_root / "egotraj")
    write_t2fpv(data_root / "t2fpv")
    return data_root
