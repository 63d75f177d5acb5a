"""Your own L2 files as benchmarks: one `.npz` (a test split) or a folder of train/val/test.

Files are read with the same validation, ego-row rule and checksums as the built-in L2
benchmarks, so records of a custom benchmark carry the sha256 of exactly the files scored.

    eb.register_benchmark("Mine-v0", l2_files={"train": "a.npz", "val": "b.npz", "test": "c.npz"})
    egotraj-bench evaluate -b path/to/folder -p cv kalman        # or -b path/to/test.npz

A path given as a benchmark is registered under an id made from its name (`folder-v0`,
`file-v0`); a folder's split files may be named `train.npz`/`val.npz`/`test.npz` or any
`*_{split}.npz` (the official `egotraj_tbd_test.npz`, `t2fpv_hotel_test.npz`, ...).
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path

from egotraj_bench.data.l2 import read_l2
from egotraj_bench.data.scenes import SPLITS, SceneSet
from egotraj_bench.errors import DataNotFoundError, EgoTrajError

UNSAFE = re.compile(r"[^A-Za-z0-9_.+-]+")


def find_split_files(folder: str | os.PathLike) -> dict[str, Path]:
    """The L2 file of each split present in a folder (`test.npz` or one `*_test.npz`)."""
    folder = Path(folder)
    found: dict[str, Path] = {}
    for split in SPLITS:
        exact = folder / f"{split}.npz"
        matches = [exact] if exact.is_file() else sorted(folder.glob(f"*_{split}.npz"))
        if len(matches) > 1:
            names = ", ".join(p.name for p in matches)
            raise EgoTrajError(f"{folder}: several {split} files ({names}); keep one, or name it {split}.npz")
        if matches:
            found[split] = matches[0]
    if "test" not in found:
        raise DataNotFoundError(f"{folder}: no test split (expected test.npz or *_test.npz beside train/val)")
    return found


def l2_files_benchmark(benchmark_id: str, l2_files: Mapping[str, str | os.PathLike], *, description: str = "",
                       suite: str | None = None):
    """A Benchmark whose splits are the given L2 files (a split not given is not available)."""
    from egotraj_bench.benchmarks import Benchmark

    files = {split: Path(path) for split, path in l2_files.items()}
    unknown = sorted(set(files) - set(SPLITS))
    if unknown:
        raise EgoTrajError(f"{benchmark_id}: unknown split(s) {unknown} in l2_files; splits are {', '.join(SPLITS)}")

    def loader(split: str) -> SceneSet:
        path = files.get(split)
        if path is None:
            raise DataNotFoundError(f"{benchmark_id} has no {split} split (it has {', '.join(files)}); "
                                    "learned predictors need train and val files")
        if not path.is_file():
            raise DataNotFoundError(f"{benchmark_id}: {path} not found")
        scenes = read_l2(path)
        scenes.provenance["sha256"] = {path.name: scenes.provenance.pop("sha256")}  # type: ignore[attr-defined]
        return scenes

    listed = ", ".join(f"{s}={p.name}" for s, p in files.items())
    return Benchmark(id=benchmark_id, description=description or f"custom L2 files ({listed})", source="custom",
                     loader=loader, suite=suite)


def register_l2_benchmark(benchmark_id: str, l2_files: Mapping[str, str | os.PathLike] | str | os.PathLike, *,
                          description: str = "", suite: str | None = None, replace: bool = False) -> str:
    """Register L2 files (a {split: path} mapping, one test file, or a folder) under an id."""
    from egotraj_bench.registry import benchmark_registry

    if isinstance(l2_files, (str, os.PathLike)):
        path = Path(l2_files)
        l2_files = find_split_files(path) if path.is_dir() else {"test": path}
    files = {split: str(Path(p).resolve()) for split, p in l2_files.items()}
    check_l2_files(benchmark_id, files)
    benchmark_registry.register(benchmark_id, l2_files_benchmark, replace=replace, kwargs={
        "benchmark_id": benchmark_id, "l2_files": files, "description": description, "suite": suite})
    return benchmark_id


def check_l2_files(benchmark_id: str, files: Mapping[str, str | os.PathLike]) -> None:
    """Fail at registration, not hours later in a job: each split file must exist, be an npz,
    and hold the L2 keys (read from the zip's directory: the arrays are checked when loaded)."""
    import zipfile

    from egotraj_bench.data.l2 import OFFICIAL_KEYS

    unknown = sorted(set(files) - set(SPLITS))
    if unknown:
        raise EgoTrajError(f"{benchmark_id}: unknown split(s) {unknown} in l2_files; splits are {', '.join(SPLITS)}")
    for split, name in files.items():
        path = Path(name)
        if not path.is_file():
            raise DataNotFoundError(f"{benchmark_id}: the {split} file {path} does not exist")
        try:
            with zipfile.ZipFile(path) as archive:
                keys = {Path(member).stem for member in archive.namelist()}
        except (OSError, zipfile.BadZipFile) as exc:
            raise EgoTrajError(f"{benchmark_id}: the {split} file {path} is not an .npz file ({exc})") from exc
        missing = [key for key in OFFICIAL_KEYS if key not in keys]
        if missing:
            raise EgoTrajError(f"{benchmark_id}: the {split} file {path} is not an L2 file: it lacks "
                               f"{', '.join(missing)} (docs/protocol.md#l2-file-format)")


def register_l2_suite(suite_id: str, members: Sequence[str], description: str = "") -> str:
    """A suite of registered benchmarks, reported as the mean of its members. The id is
    versioned like every benchmark id (`Mine-suite-v0`); every member must be registered."""
    from egotraj_bench.benchmarks import register_benchmark, suite
    from egotraj_bench.registry import benchmark_registry, parse_id

    if parse_id(suite_id)[1] is None:
        raise EgoTrajError(f"suite id {suite_id!r} needs a version suffix like every benchmark id, "
                           f"e.g. '{suite_id}-v0'")
    if not members:
        raise EgoTrajError(f"suite {suite_id}: give its member benchmarks")
    for member in members:
        benchmark_registry.spec(member)  # an unknown member fails here, with did-you-mean

    register_benchmark(suite_id, suite, benchmark_id=suite_id, members=list(members), source="custom",
                       description=description or f"custom suite of {len(members)} benchmarks")
    return suite_id


def looks_like_path(name: str) -> bool:
    if "/" in name or os.sep in name or name.endswith(".npz"):
        return True
    try:
        return Path(name).is_dir()
    except OSError:  # e.g. a name too long for a file name: an id, not a path
        return False


def id_for_path(path: str | os.PathLike) -> str:
    """`data/mine/` -> `mine-v0`, `runs/test_split.npz` -> `test_split-v0`."""
    path = Path(path)
    stem = path.name if path.is_dir() else path.stem
    return f"{UNSAFE.sub('_', stem).strip('_.') or 'custom'}-v0"


def resolve_benchmark_ids(names: Sequence[str]) -> list[str]:
    """Benchmark ids, with paths (an L2 file or folder) registered as custom benchmarks."""
    from egotraj_bench.registry import benchmark_registry

    out = []
    for name in names:
        if name in benchmark_registry or not looks_like_path(name):
            out.append(name)
            continue
        path = Path(name)
        if not path.exists():
            raise DataNotFoundError(f"{name}: no such L2 file or folder")
        if path.is_file() and path.suffix != ".npz":
            raise EgoTrajError(f"{name}: a custom benchmark is an L2 .npz file or a folder of them")
        benchmark_id = id_for_path(path)
        files = find_split_files(path) if path.is_dir() else {"test": path}
        resolved = {split: str(p.resolve()) for split, p in files.items()}
        if benchmark_id in benchmark_registry:
            known = benchmark_registry.spec(benchmark_id).kwargs.get("l2_files")
            if known != resolved:
                raise EgoTrajError(f"{name}: the id {benchmark_id} is taken by other files ({known}); "
                                   "register this one under its own id with eb.register_benchmark")
        else:
            register_l2_benchmark(benchmark_id, files)
        out.append(benchmark_id)
    return out
