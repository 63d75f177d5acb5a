"""The registered benchmarks: one uniform way to get a split of any of them as a SceneSet.

Each benchmark id names data + split rule + metric protocol; bump its version when any of
them changes. Suites (`ETH-UCY-v0`, `T2FPV-ETH-v0`, ...) expand to their folds and are
reported as the mean of the folds, like the paper's AVG row.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from egotraj_bench import settings
from egotraj_bench.data import eth_ucy
from egotraj_bench.data.eth_ucy import FOLD_NAMES
from egotraj_bench.data.l2 import read_l2
from egotraj_bench.data.scenes import SPLITS, SceneSet
from egotraj_bench.errors import DataNotFoundError
from egotraj_bench.registry import benchmark_registry


@dataclass
class Benchmark:
    """A benchmark (or suite): how to load each split and what it is."""

    id: str
    description: str
    source: str
    loader: Callable[[str], SceneSet] | None = None
    members: tuple[str, ...] = ()
    suite: str | None = None
    max_agents: int | None = None
    options: dict[str, Any] = field(default_factory=dict)
    sizes: Callable[[], dict[str, dict[str, int]] | None] | None = field(default=None, repr=False)
    # What `availability` says without reading any data: which files a split is read from
    # (present: ready; absent: a download), and for a generated benchmark its cache folder
    # and the measured time to generate it (egosim.benchmarks.GENERATION_TIMES).
    data_files: Callable[[str], list[Path]] | None = field(default=None, repr=False)
    cache_dir: Path | None = field(default=None, repr=False)
    generation: str | None = None

    @property
    def is_suite(self) -> bool:
        return bool(self.members)

    def size(self) -> dict[str, dict[str, int]] | None:
        """Scenes and rows per split when known without reading data (a generated EgoSim v1); else None."""
        return self.sizes() if self.sizes is not None else None

    @property
    def version(self) -> int:
        return int(self.id.rsplit("-v", 1)[1])

    def load(self, split: str = "test") -> SceneSet:
        """One split as a SceneSet, with the benchmark id and split in its provenance."""
        if self.is_suite:
            raise ValueError(f"{self.id} is a suite of {len(self.members)} benchmarks; load one of {', '.join(self.members)}")
        if split not in SPLITS:
            raise ValueError(f"unknown split {split!r}; splits are {', '.join(SPLITS)}")
        scenes = freeze(self.loader(split))
        sha = scenes.provenance.get("sha256")
        if isinstance(sha, str):  # a loader that returns `read_l2(path)` as it is
            scenes.provenance["sha256"] = {str(scenes.provenance.get("file", f"{split}.npz")): sha}  # type: ignore[index]
        scenes.provenance.update({"benchmark": self.id, "split": split})  # type: ignore[attr-defined]
        return scenes

    def availability(self) -> str:
        """`ready`, `needs a download (...)` or `generated on first use (~N s)`, from the files
        on disk alone (nothing is read or generated); a suite says it of its members."""
        if self.is_suite:
            states = list(dict.fromkeys(member.availability() for member in self.folds()))
            return states[0] if len(states) == 1 else "partly ready: " + "; ".join(states)
        if self.cache_dir is not None and all((self.cache_dir / f"{split}.npz").is_file() for split in SPLITS):
            return "ready"
        present = self.data_files is None or all(path.is_file() for split in SPLITS for path in self.data_files(split))
        if not present:
            needed = "ETH-UCY-v0" if self.source == "eth_ucy" else self.id  # EgoSim-ETH is made from ETH-UCY
            then = ", then generated on first use" if self.cache_dir is not None else ""
            return f"needs a download (`egotraj-bench download {needed}`){then}"
        if self.cache_dir is not None:
            return "generated on first use" + (f" ({self.generation})" if self.generation else "")
        return "ready"

    def folds(self) -> list[Benchmark]:
        """The benchmarks to run: its members for a suite, itself otherwise."""
        return [get(m, **self.options) for m in self.members] if self.is_suite else [self]


def freeze(scenes: SceneSet) -> SceneSet:
    """The SceneSet with read-only arrays. Loaders memoise splits, so every job of a process
    gets the same arrays: a predictor that wrote into its training split in place would
    change the next job's data under the same job key. Now such a write raises instead
    (copy what you change: `np.array(train.all_obs)`)."""
    for array in (scenes.all_obs, scenes.all_pred, scenes.seq_start_end, scenes.is_ego, *scenes.strata.values()):
        if isinstance(array, np.ndarray):
            array.flags.writeable = False
    return scenes


def get(benchmark_id: str, **options: Any) -> Benchmark:
    """The Benchmark registered under an id (options override its defaults, e.g. data_dir)."""
    return benchmark_registry.make(benchmark_id, **options)


def load(benchmark_id: str, split: str = "test", **options: Any) -> SceneSet:
    return get(benchmark_id, **options).load(split)


def list_benchmarks(sweeps: bool = False) -> list[str]:
    """The registered ids; the severity sweep levels (`egosim.sweeps`) only with `sweeps=True`."""
    return sorted(i for i in benchmark_registry.ids() if sweeps or not benchmark_registry.spec(i).metadata.get("sweep"))


def is_suite(benchmark_id: str) -> bool:
    """Whether an id names a suite, read from its registration (builds nothing, loads no data)."""
    return "members" in benchmark_registry.spec(benchmark_id).kwargs


def suite_of(benchmark_id: str) -> str | None:
    """The suite that lists this benchmark among its members, read from the registrations
    (builds nothing); None for a benchmark in no suite."""
    for candidate in benchmark_registry.ids():
        if benchmark_id in benchmark_registry.spec(candidate).kwargs.get("members", ()):
            return candidate
    return None


def register_benchmark(benchmark_id: str, factory: Callable[..., Benchmark] | str | None = None, /, *,
                       l2_files: Mapping[str, str | os.PathLike] | str | os.PathLike | None = None,
                       replace: bool = False, exist_ok: bool = False, **defaults: Any) -> None:
    """Register a benchmark factory (called with keyword options, returns a Benchmark), or
    your own L2 files: `l2_files={"train": ..., "val": ..., "test": ...}`, one file, or a folder."""
    if l2_files is not None:
        if factory is not None:
            raise TypeError("give a factory or l2_files, not both")
        from egotraj_bench.custom import register_l2_benchmark

        register_l2_benchmark(benchmark_id, l2_files, replace=replace, **defaults)
        return
    if factory is None:
        raise TypeError("register_benchmark needs a factory or l2_files")
    benchmark_registry.register(benchmark_id, factory, replace=replace, exist_ok=exist_ok, kwargs=defaults)


def expand(ids: str | Sequence[str]) -> list[Benchmark]:
    """Benchmark ids or suites (or "all") to the list of runnable benchmarks, in order, deduplicated."""
    if isinstance(ids, str):
        ids = list_benchmarks() if ids == "all" else [ids]
    seen: dict[str, Benchmark] = {}
    for benchmark_id in ids:
        for bench in get(benchmark_id).folds():
            seen.setdefault(bench.id, bench)
    return list(seen.values())


# ----------------------------------------------------------------------------- loaders
@lru_cache(maxsize=64)
def _cached_fold(root: str, fold: str, split: str) -> SceneSet:
    return eth_ucy.load_fold(root, fold, split)


def eth_ucy_fold(fold: str, data_dir: str | os.PathLike | None = None) -> Benchmark:
    name = FOLD_NAMES[fold]

    def loader(split: str) -> SceneSet:
        scenes = _cached_fold(str(eth_ucy.data_root(data_dir)), fold, split)
        return SceneSet(scenes.all_obs, scenes.all_pred, scenes.seq_start_end, scenes.is_ego,
                        dict(scenes.strata), dict(scenes.provenance))

    return Benchmark(
        id=f"ETH-UCY-{name}-v0",
        description=f"clean ETH-UCY, leave-one-out fold {name} (history = clean past, all valid)",
        source="eth_ucy", loader=loader, suite="ETH-UCY-v0",
        data_files=lambda split: eth_ucy_split_files(data_dir, fold, split),
    )


def eth_ucy_split_files(data_dir: str | os.PathLike | None, fold: str, split: str) -> list[Path]:
    """The Social-GAN files of one fold's split, or the folder that should hold them (absent)."""
    folder = eth_ucy.data_root(data_dir) / "splits" / fold / split
    return sorted(folder.glob("*.txt")) or [folder / "*.txt"]


def l2_benchmark(benchmark_id: str, source: str, pattern: str, max_agents: int, description: str,
                 suite: str | None = None, data_dir: str | os.PathLike | None = None) -> Benchmark:
    """A benchmark read from L2 npz files named `pattern.format(split=...)` in a folder."""

    def loader(split: str) -> SceneSet:
        folder = Path(data_dir) if data_dir else settings.source_dir(source)
        path = folder / pattern.format(split=split)
        if not path.is_file():
            raise DataNotFoundError(
                f"{benchmark_id}: {path} not found. Run `egotraj-bench download {benchmark_id}`, or pass "
                f"data_dir=<folder with {pattern.format(split='{train,val,test}')}>, or set "
                f"{settings.DATA_ENV} to a folder whose {source}/ subfolder has them"
            )
        scenes = read_l2(path)
        if scenes.max_agents > max_agents:
            raise DataNotFoundError(f"{path}: a scene has {scenes.max_agents} agents, above this benchmark's {max_agents}")
        scenes.provenance["sha256"] = {path.name: scenes.provenance.pop("sha256")}  # type: ignore[attr-defined]
        return scenes

    def data_files(split: str) -> list[Path]:
        return [(Path(data_dir) if data_dir else settings.source_dir(source)) / pattern.format(split=split)]

    return Benchmark(id=benchmark_id, description=description, source=source, loader=loader,
                     suite=suite, max_agents=max_agents, data_files=data_files)


def suite(benchmark_id: str, members: Sequence[str], description: str, source: str, **options: Any) -> Benchmark:
    """A suite: its options (e.g. data_dir) are passed on to every member."""
    return Benchmark(id=benchmark_id, description=description, source=source, members=tuple(members),
                     options=dict(options))
