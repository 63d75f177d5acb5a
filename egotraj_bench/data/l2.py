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
import math
import os
import zipfile
import zlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

import numpy as np

from egotraj_bench.data.scenes import COL_VALID, NUM_COLUMNS, OBS_LEN, SEQ_LEN, SceneSet
from egotraj_bench.errors import DataFormatError
from egotraj_bench.fileio import atomic_open

OFFICIAL_KEYS = ("all_obs", "all_pred", "num_peds", "seq_start_end")
STRATA_PREFIX = "strata_"
# The largest |x| or |y| a file may hold, in metres: scenes span tens of metres (ETH-UCY's
# largest is 16 m), and a value far beyond is a unit or offset error that evaluate would
# otherwise blame on every predictor.
MAX_ABS_COORD = 1e4
EgoRule = Literal["auto", "first", "last", "none"]


def sha256_of(path: str | os.PathLike) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def read_l2(path: str | os.PathLike, *, ego: EgoRule = "auto", checksum: bool = True,
            allow_empty: bool = False) -> SceneSet:
    """Read and validate one L2 npz file into a SceneSet.

    Any file that is not a readable L2 npz (empty, truncated, corrupt, text, a bare .npy,
    pickled objects, a header claiming more data than the file holds) raises one
    DataFormatError naming the file, before any large allocation. A file of zero scenes is
    refused too unless `allow_empty` (a generated split may legitimately be empty).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such L2 file")
    arrays = read_npz_arrays(path)
    validate_l2(arrays, path, allow_empty=allow_empty)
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


def read_npz_arrays(path: str | os.PathLike, hint: str | None = None) -> dict[str, np.ndarray]:
    """Every array of an npz file, read without pickle and with each .npy header checked first.

    A member's header is checked against the member's uncompressed size before its array is
    allocated, so a corrupt or hostile header (say 10^12 rows) costs nothing. `hint` (what
    to do about a bad file) ends every error message; the default is the L2 one.
    """
    hint = _REDO if hint is None else hint
    path = Path(path)
    size = path.stat().st_size
    if size == 0:
        raise DataFormatError(path, None, f"not a readable npz file: the file is empty (0 bytes). {hint}")
    with open(path, "rb") as handle:
        head = handle.read(64)
    if not zipfile.is_zipfile(path):
        raise DataFormatError(path, None, f"not a readable npz file: {_what_it_is(head)}. {hint}")
    arrays: dict[str, np.ndarray] = {}
    try:
        with zipfile.ZipFile(path) as archive:
            check_unpacked_sizes(archive, path, hint)
            for info in archive.infolist():
                if info.is_dir():
                    continue
                if not info.filename.endswith(".npy"):
                    raise DataFormatError(path, None, f"not a readable npz file: member {info.filename!r} is "
                                                      f"not a .npy array. {hint}")
                key = info.filename[: -len(".npy")]
                if key in arrays:  # zip allows one name twice; numpy would silently keep the later one
                    raise DataFormatError(path, key, f"the archive holds two members named {info.filename!r}; "
                                                     f"which one is meant is unknown. {hint}")
                arrays[key] = _read_member(path, archive, info, key, hint)
    except DataFormatError:
        raise
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, RuntimeError,
            NotImplementedError, MemoryError) as exc:
        detail = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
        raise DataFormatError(path, None, f"not a readable npz file: the archive is truncated or corrupt "
                                          f"({detail}). {hint}") from exc
    return arrays


# Limits on what an npz may unpack to, checked from its zip directory before anything is
# inflated: a few kilobytes of zeros can claim gigabytes. Real files pack at most ~30:1 (flags
# and indices; float arrays 2-20:1); deflate reaches ~1000:1 on constant data.
MAX_UNPACKED_BYTES = 8 << 30  # all members together
MAX_PACKING_RATIO = 200  # uncompressed / compressed, for members above RATIO_FROM_BYTES
RATIO_FROM_BYTES = 16 << 20


def check_unpacked_sizes(archive: zipfile.ZipFile, path: str | os.PathLike, hint: str = "") -> None:
    """Refuse an archive whose members would unpack to more than the limits above."""
    infos = [info for info in archive.infolist() if not info.is_dir()]
    total = sum(info.file_size for info in infos)
    if total > MAX_UNPACKED_BYTES:
        raise DataFormatError(path, None, f"its members unpack to {total / 2**30:.1f} GiB, above the "
                                          f"{MAX_UNPACKED_BYTES / 2**30:.0f} GiB limit of one file. {hint}".rstrip())
    for info in infos:
        if info.file_size > RATIO_FROM_BYTES and info.file_size > MAX_PACKING_RATIO * max(info.compress_size, 1):
            raise DataFormatError(path, info.filename.removesuffix(".npy"),
                                  f"{info.compress_size} packed bytes unpack to {info.file_size} "
                                  f"({info.file_size // max(info.compress_size, 1)}:1, data packs at most "
                                  f"~30:1): a decompression bomb or a padded file, not read. {hint}".rstrip())


_REDO = ("Check it is an L2 npz file; if it was downloaded, re-download it "
         "(`egotraj-bench download <benchmark-id>`), if it was generated, delete it to regenerate it")


def _what_it_is(head: bytes) -> str:
    """A plain-words guess of what a file that is not a zip archive holds."""
    if head.startswith(b"\x93NUMPY"):
        return "it is a single .npy array, not an npz archive (an .npy renamed to .npz?)"
    if head.startswith(b"PK\x03\x04"):
        return "it is a truncated zip archive (its directory at the end is missing)"
    if head[:1] == b"\x80":
        return "it holds pickled Python objects, which are never loaded (unpickling can run code)"
    text = head.decode("utf-8", errors="ignore")  # a character cut at byte 64 is ignored
    if len(text) >= len(head) - 3 and all(c.isprintable() or c.isspace() for c in text):
        return f"it is a text file, not a zip archive (it starts with {text[:20]!r})"
    return f"it is not a zip archive (it starts with {head[:8]!r})"


def _read_member(path: Path, archive: zipfile.ZipFile, info: zipfile.ZipInfo, key: str, hint: str) -> np.ndarray:
    with archive.open(info) as member:
        try:
            version = np.lib.format.read_magic(member)
            if version == (1, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_1_0(member)
            elif version == (2, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_2_0(member)
            else:
                raise ValueError(f"unsupported .npy format version {version}")
        except ValueError as exc:
            raise DataFormatError(path, key, f"not a readable .npy array ({exc}). {hint}") from exc
        if dtype.hasobject:
            raise DataFormatError(path, key, "holds Python objects (pickled data), which are never loaded "
                                             f"(unpickling can run code). {hint}")
        header_size = member.tell()
    claimed = math.prod(int(d) for d in shape) * dtype.itemsize
    held = info.file_size - header_size
    if claimed != held:
        raise DataFormatError(
            path, key, f"the .npy header claims shape {list(shape)} of {dtype} ({claimed} bytes) but the member "
                       f"holds {held} bytes: the file is truncated or corrupt. {hint}")
    with archive.open(info) as member:
        return np.lib.format.read_array(member, allow_pickle=False)


def validate_l2(arrays: Mapping[str, np.ndarray], path: str | os.PathLike = "<arrays>", *,
                allow_empty: bool = False) -> None:
    """Raise DataFormatError naming the file, key, expected and found shape/dtype.

    Zero scenes with zero rows pass only with `allow_empty`; rows without scenes never do.
    """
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
    if s == 0 and n == 0:
        if allow_empty:
            return
        raise DataFormatError(path, "num_peds", "no scenes: the file holds zero scenes and zero rows")
    if s == 0:
        raise DataFormatError(path, "num_peds", f"rows not covered by scenes: {n} rows but zero scenes "
                                                "(num_peds and seq_start_end are empty)")
    for key, arr in (("all_obs", obs), ("all_pred", pred)):
        bad = ~np.isfinite(arr)
        if bad.any():
            where = tuple(int(i) for i in np.argwhere(bad)[0])
            raise DataFormatError(path, key, f"{int(bad.sum())} NaN/inf values, first at index {where}")
    for key, arr in (("all_obs", obs), ("all_pred", pred)):
        far = np.abs(arr[:, :, :2]) > MAX_ABS_COORD
        if far.any():
            where = tuple(int(i) for i in np.argwhere(far)[0])
            raise DataFormatError(path, key, f"{int(far.sum())} x/y values beyond {MAX_ABS_COORD:g} m (first "
                                             f"{float(arr[where]):g} at index {where}): scenes span tens of metres; "
                                             "write coordinates in metres relative to the scene")
    flags = obs[:, :, COL_VALID]
    if not np.isin(flags, (0.0, 1.0)).all():
        odd = np.unique(flags[~np.isin(flags, (0.0, 1.0))])[:5]
        raise DataFormatError(path, "all_obs", f"valid flags (column {COL_VALID}) must be 0 or 1, found {odd.tolist()}")
    if (num_peds < 1).any():
        scene = int(np.argmax(num_peds < 1))
        raise DataFormatError(path, "num_peds", f"every scene needs at least one agent; scene {scene} has "
                                                f"{int(num_peds[scene])}")
    if (sse[:, 1] - sse[:, 0] != num_peds).any():
        scene = int(np.argmax(sse[:, 1] - sse[:, 0] != num_peds))
        raise DataFormatError(
            path, "seq_start_end",
            f"scene {scene} spans {int(sse[scene, 1] - sse[scene, 0])} rows but num_peds says {int(num_peds[scene])}",
        )
    if sse[0, 0] != 0 or (sse[1:, 0] != sse[:-1, 1]).any() or sse[-1, 1] != n:
        raise DataFormatError(
            path, "seq_start_end", f"scenes must tile rows 0..{n} contiguously in order, without gaps or "
                                   f"overlaps (found {sse[:3].tolist()}...)"
        )
    if "is_ego" in arrays:
        is_ego = np.asarray(arrays["is_ego"])
        _expect(path, "is_ego", is_ego, (n,), "bool")
        if is_ego.dtype.kind != "b" and not np.isin(is_ego, (0, 1)).all():
            odd = np.unique(is_ego[~np.isin(is_ego, (0, 1))])[:5]
            raise DataFormatError(path, "is_ego", f"must be bool (or integers 0/1), found values {odd.tolist()}")
    for key in arrays:
        if key.startswith(STRATA_PREFIX):
            _expect(path, key, np.asarray(arrays[key]), (n,), None)


def _expect(path, key: str, arr: np.ndarray, shape: tuple, kind: str | None) -> None:
    expected = "[" + ", ".join("N" if d is None else str(d) for d in shape) + "]"
    if arr.ndim != len(shape) or any(d is not None and d != f for d, f in zip(shape, arr.shape, strict=True)):
        raise DataFormatError(path, key, f"expected shape {expected}, found {list(arr.shape)}")
    kinds = {"float": "f", "int": "iu", "bool": "biu"}  # bool: also 0/1 integers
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


def write_l2(path: str | os.PathLike, scenes: SceneSet, *, extras: bool = True, allow_empty: bool = False) -> Path:
    """Write a SceneSet atomically (temp file + rename); extras add `is_ego` and strata.

    An empty SceneSet is refused unless `allow_empty` (readers refuse such files by default).
    """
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
    validate_l2(arrays, path, allow_empty=allow_empty)
    with atomic_open(path, "wb") as handle:
        write_npz(handle, arrays)
    return path


def write_npz(handle, arrays: Mapping[str, np.ndarray]) -> None:
    """Like np.savez_compressed, but with fixed zip timestamps so equal data gives equal bytes."""
    with zipfile.ZipFile(handle, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for key, value in arrays.items():
            info = zipfile.ZipInfo(f"{key}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            with archive.open(info, "w", force_zip64=True) as member:
                np.lib.format.write_array(member, np.asanyarray(value), allow_pickle=False)
