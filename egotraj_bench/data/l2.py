"""The L2 npz format of the EgoTraj-Bench release: reading, validation, writing.

Four official keys (`all_obs` [N,8,7], `all_pred` [N,20,7], `num_peds` [S],
`seq_start_end` [S,2]) plus our optional extras (`is_ego` [N] bool, `strata_<name>` [N]).
Files written here hold float32 arrays and int64 indices, so the official loader reads
them unchanged.

The ego-row rule for files without `is_ego` (see `find_ego_rows`): within a scene, a row is
an ego candidate when all 8 history steps are valid and the noisy history equals the clean
past (to 1e-4 m). With one candidate, that row is the ego. With several, the last row of
the scene is taken if it is a candidate (the paper's convention), else the first row
(T2FPV's convention), else no row. A scene of only clean rows (a clean benchmark) therefore
marks its last row; pass `ego="none"` to mark no row at all.
"""

from __future__ import annotations

import hashlib
import os
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

import numpy as np

from egotraj_bench.data.scenes import COL_VALID, NUM_COLUMNS, OBS_LEN, SEQ_LEN, SceneSet
from egotraj_bench.errors import DataFormatError
from egotraj_bench.fileio import atomic_open

OFFICIAL_KEYS = ("all_obs", "all_pred", "num_peds", "seq_start_end")
STRATA_PREFIX = "strata_"
EgoRule = Literal["auto", "first", "last", "none"]


def sha256_of(path: str | os.PathLike) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def read_l2(path: str | os.PathLike, *, ego: EgoRule = "auto", checksum: bool = True) -> SceneSet:
    """Read and validate one L2 npz file into a SceneSet."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such L2 file")
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {key: npz[key] for key in npz.files}
    except (OSError, ValueError) as exc:
        raise DataFormatError(path, None, f"not a readable npz file ({exc})") from exc
    validate_l2(arrays, path)
    all_obs = arrays["all_obs"].astype(np.float32, copy=False)
    all_pred = arrays["all_pred"].astype(np.float32, copy=False)
    sse = arrays["seq_start_end"].astype(np.int64)
    if "is_ego" in arrays:
        is_ego = arrays["is_ego"].astype(bool)
        ego_source = "key"
    else:
        is_ego = find_ego_rows(all_obs, all_pred, sse, rule=ego)
        ego_source = f"rule:{ego}"
    strata = {
        key[len(STRATA_PREFIX) :]: arrays[key] for key in sorted(arrays) if key.startswith(STRATA_PREFIX)
    }
    provenance: dict[str, Any] = {"file": path.name, "ego_source": ego_source}
    if checksum:
        provenance["sha256"] = sha256_of(path)
    return SceneSet(all_obs, all_pred, sse, is_ego, strata, provenance)


def validate_l2(arrays: Mapping[str, np.ndarray], path: str | os.PathLike = "<arrays>") -> None:
    """Raise DataFormatError naming the file, key, expected and found shape/dtype."""
    for key in OFFICIAL_KEYS:
        if key not in arrays:
            raise DataFormatError(path, key, f"missing key; the file has {sorted(arrays)}")
    obs, pred, num_peds, sse = (np.asarray(arrays[k]) for k in OFFICIAL_KEYS)
    _expect(path, "all_obs", obs, (None, OBS_LEN, NUM_COLUMNS), "float")
    n = obs.shape[0]
    _expect(path, "all_pred", pred, (n, SEQ_LEN, NUM_COLUMNS), "float")
    _expect(path, "num_peds", num_peds, (None,), "int")
    s = num_peds.shape[0]
    _expect(path, "seq_start_end", sse, (s, 2), "int")
    for key, arr in (("all_obs", obs), ("all_pred", pred)):
        bad = ~np.isfinite(arr)
        if bad.any():
            where = tuple(int(i) for i in np.argwhere(bad)[0])
            raise DataFormatError(path, key, f"{int(bad.sum())} NaN/inf values, first at index {where}")
    flags = obs[:, :, COL_VALID]
    if not np.isin(flags, (0.0, 1.0)).all():
        odd = np.unique(flags[~np.isin(flags, (0.0, 1.0))])[:5]
        raise DataFormatError(path, "all_obs", f"valid flags (column {COL_VALID}) must be 0 or 1, found {odd.tolist()}")
    if s and (sse[:, 1] - sse[:, 0] != num_peds).any():
        scene = int(np.argmax(sse[:, 1] - sse[:, 0] != num_peds))
        raise DataFormatError(
            path, "seq_start_end",
            f"scene {scene} spans {int(sse[scene, 1] - sse[scene, 0])} rows but num_peds says {int(num_peds[scene])}",
        )
    if s and (sse[0, 0] != 0 or (sse[1:, 0] != sse[:-1, 1]).any() or sse[-1, 1] != n):
        raise DataFormatError(
            path, "seq_start_end", f"scenes must tile rows 0..{n} contiguously in order (found {sse[:3].tolist()}...)"
        )
    if (num_peds < 1).any():
        raise DataFormatError(path, "num_peds", "every scene needs at least one agent")
    if "is_ego" in arrays:
        _expect(path, "is_ego", np.asarray(arrays["is_ego"]), (n,), "bool")
    for key in arrays:
        if key.startswith(STRATA_PREFIX):
            _expect(path, key, np.asarray(arrays[key]), (n,), None)


def _expect(path, key: str, arr: np.ndarray, shape: tuple, kind: str | None) -> None:
    expected = "[" + ", ".join("N" if d is None else str(d) for d in shape) + "]"
    if arr.ndim != len(shape) or any(d is not None and d != f for d, f in zip(shape, arr.shape, strict=True)):
        raise DataFormatError(path, key, f"expected shape {expected}, found {list(arr.shape)}")
    kinds = {"float": "f", "int": "iu", "bool": "biu"}
    if kind is not None and arr.dtype.kind not in kinds[kind]:
        raise DataFormatError(path, key, f"expected {kind} dtype, found {arr.dtype}")


def find_ego_rows(
    all_obs: np.ndarray, all_pred: np.ndarray, seq_start_end: np.ndarray, *, rule: EgoRule = "auto",
    tol: float = 1e-4,
) -> np.ndarray:
    """Mark the ego row of each scene by the documented rule (module docstring)."""
    n = all_obs.shape[0]
    is_ego = np.zeros(n, dtype=bool)
    if rule == "none":
        return is_ego
    if rule in ("first", "last"):
        rows = seq_start_end[:, 0] if rule == "first" else seq_start_end[:, 1] - 1
        is_ego[rows] = True
        return is_ego
    if rule != "auto":
        raise ValueError(f"unknown ego rule {rule!r}; use auto, first, last or none")
    fully_valid = (all_obs[:, :, COL_VALID] > 0.5).all(axis=1)
    exact = np.abs(all_obs[:, :, :2] - all_pred[:, :OBS_LEN, :2]).max(axis=(1, 2)) <= tol
    candidate = fully_valid & exact
    for start, end in seq_start_end:
        found = np.flatnonzero(candidate[start:end])
        if len(found) == 1:
            is_ego[start + found[0]] = True
        elif len(found) > 1:
            if candidate[end - 1]:
                is_ego[end - 1] = True
            elif candidate[start]:
                is_ego[start] = True
    return is_ego


def write_l2(path: str | os.PathLike, scenes: SceneSet, *, extras: bool = True) -> Path:
    """Write a SceneSet atomically (temp file + rename); extras add `is_ego` and strata."""
    path = Path(path)
    arrays: dict[str, np.ndarray] = {
        "all_obs": np.ascontiguousarray(scenes.all_obs, dtype=np.float32),
        "all_pred": np.ascontiguousarray(scenes.all_pred, dtype=np.float32),
        "num_peds": scenes.num_peds.astype(np.int64),
        "seq_start_end": scenes.seq_start_end.astype(np.int64),
    }
    if extras:
        arrays["is_ego"] = scenes.is_ego.astype(bool)
        for name, values in scenes.strata.items():
            arrays[STRATA_PREFIX + name] = np.asarray(values)
    validate_l2(arrays, path)
    with atomic_open(path, "wb") as handle:
        _write_npz_deterministic(handle, arrays)
    return path


def _write_npz_deterministic(handle, arrays: Mapping[str, np.ndarray]) -> None:
    """Like np.savez_compressed, but with fixed zip timestamps so equal data gives equal bytes."""
    with zipfile.ZipFile(handle, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for key, value in arrays.items():
            info = zipfile.ZipInfo(f"{key}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            with archive.open(info, "w", force_zip64=True) as member:
                np.lib.format.write_array(member, np.asanyarray(value), allow_pickle=False)
