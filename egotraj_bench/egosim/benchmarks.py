"""The simulated benchmarks: EgoSim-ETH-{fold}-v0, the suite EgoSim-ETH-v0, EgoSim-Crowd-v0.

- `EgoSim-ETH-{ETH,Hotel,Univ,Zara1,Zara2}-v0`: the clean ETH-UCY split files of a
  leave-one-out fold as continuous tracks (so tracking runs over time), every pedestrian
  an observer in turn, preset `t2fpv-like`. Train and val keep 15% of each file's observer
  windows (balanced per location, as T2FPV does), test keeps all of them.
- `EgoSim-Crowd-v0`: the embedded default. A synthetic crowd (`egosim.crowd`) seen by
  one robot, preset `tbd-like`, split chronologically 70/10/20 (a window belongs to the
  part its 20 steps lie in; windows across a boundary are dropped).

Splits are generated on first use and cached as L2 files under
`cache_root()/egosim/<benchmark-id>/<preset tag>-seed<seed>[-<fractions>]/{train,val,test}.npz`;
the same seed regenerates the same bytes. Each file's sidecar `<split>.json` records its
sha256; a cached file that does not match it (or cannot be read) is regenerated with a warning. Loaders return SceneSets with the sha256 of the
file they read (`provenance["sha256"] = {"<split>.npz": sha}`) and the suite name.

They are registered in `egotraj_bench/builtin.py`. Options of every EgoSim benchmark: `seed`, `preset` (name or Preset), `overrides` (dict of
`section.field` -> value); the ETH ones also take `data_dir`, `train_fraction` and
`val_fraction`, the crowd `crowd_seed` (default: `seed`).
"""

from __future__ import annotations

import contextlib
import contextvars
import json
import os
import sys
import tempfile
import time
import warnings
from collections.abc import Callable, Iterator, Mapping
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from egotraj_bench import settings
from egotraj_bench.data.eth_ucy import FOLD_NAMES, data_root
from egotraj_bench.data.l2 import read_l2, sha256_of, write_l2
from egotraj_bench.data.scenes import SEQ_LEN, SPLITS, SceneSet, concatenate
from egotraj_bench.errors import DataFormatError, DataNotFoundError, EgoTrajError
from egotraj_bench.fileio import atomic_write_text

if TYPE_CHECKING:
    from egotraj_bench.egosim.presets import Preset

# The simulator itself (OpenCV, SciPy) is imported when a benchmark is first generated, so
# registering these benchmarks costs nothing at `import egotraj_bench`.

ETH_SUITE = "EgoSim-ETH-v0"
CROWD_ID = "EgoSim-Crowd-v0"
ETH_PRESET = "t2fpv-like"
CROWD_PRESET = "tbd-like"
DEFAULT_FRACTION = 0.15
CROWD_SPLIT = (0.7, 0.1, 0.2)
# EgoTraj-TBD is dense: the crowd of EgoSim-Crowd-v0 keeps about 28 people in the hall
# (the crowd module's own default is sparser). Changing this changes the data: bump the id.
CROWD_DENSITY = {"target_population": 28, "max_population": 44, "arrival_rate": 2.3}


# Measured time to generate each benchmark from an empty cache on 2 cores (wall), for
# `egotraj-bench list`: v0 from README's EgoSim section (`python tests/perf/egosim_speed.py`),
# v1 from docs/egosim.md#generation-time (`--version v1`, idle machine). A fold's entry is
# its suite's: the folds were timed together.
GENERATION_TIMES = {
    "EgoSim-Crowd-v0": "~18 s",
    "EgoSim-ETH-v0": "~186 s for all 5 folds",
    "EgoSim-Crowd-v1": "~152 s",
    "EgoSim-ETH-v1": "~144 s for all 5 folds",
}


def eth_id(fold: str) -> str:
    return f"EgoSim-ETH-{FOLD_NAMES[fold]}-v0"


def resolve_preset(preset: str | Preset | None, default: str, overrides: Mapping[str, Any] | None) -> Preset:
    """A preset object from a name (or object), with overrides applied."""
    from egotraj_bench.egosim.presets import get_preset

    return get_preset(preset if preset is not None else default, **dict(overrides or {}))


def cache_folder(benchmark_id: str, preset: Preset, seed: int, extra: str = "") -> Path:
    """Where a generated benchmark's split files live."""
    name = f"{preset.tag}-seed{int(seed)}" + (f"-{extra}" if extra else "")
    return settings.cache_root() / "egosim" / benchmark_id / name


class NotGeneratedError(EgoTrajError):
    """A simulated split that is generated on first use, asked for where generating is off
    (`generation(False)`: a dry run plans without spending minutes simulating)."""


_GENERATE = contextvars.ContextVar("egosim_generate", default=True)


@contextlib.contextmanager
def generation(allowed: bool) -> Iterator[None]:
    """Within the block, a split not generated yet raises `NotGeneratedError` instead of
    being generated (allowed=False), or is generated as usual (allowed=True)."""
    token = _GENERATE.set(allowed)
    try:
        yield
    finally:
        _GENERATE.reset(token)


def _generate_saying(folder: Path, generate: Callable[[], None]) -> None:
    """Generate with a status line on stderr: first use takes seconds to minutes."""
    if not _GENERATE.get():
        raise NotGeneratedError(f"{folder.parent.name} is generated on first use and not generated yet ({folder})")
    print(f"EgoSim: generating {folder.parent.name} (first use; cached in {folder}) ...", file=sys.stderr, flush=True)
    started = time.perf_counter()
    generate()
    print(f"EgoSim: {folder.parent.name} generated in {time.perf_counter() - started:.1f} s", file=sys.stderr,
          flush=True)


def load_cached(folder: Path, split: str, generate: Callable[[], None], provenance: Mapping[str, Any],
                sources: Mapping[str, str] | None = None) -> SceneSet:
    """Read `<folder>/<split>.npz`, generating it first when missing, stale or damaged.

    The sidecar `<split>.json` records the file's own sha256 and, for `sources` (file ->
    sha256), what it was made from. A cached file whose sidecar is missing, unreadable or
    from an older version (no sha256), whose sha256 differs (truncated, or another file put
    in its place), whose sources changed, or that cannot be read is regenerated with one
    warning naming it and why: it is never used.
    """
    path = folder / f"{split}.npz"
    sidecar = path.with_suffix(".json")
    problem, recorded = _cache_problem(path, sidecar, sources)
    if problem is not None:
        if path.exists() or sidecar.exists():
            warnings.warn(f"regenerating the cached {path}: {problem}", stacklevel=2)
        if _GENERATE.get():  # a dry run generates nothing and writes nothing
            _check_writable(folder)  # before minutes of simulation, not after
        _generate_saying(folder, generate)
        recorded = _read_sidecar(sidecar)
    sha = sha256_of(path)
    try:
        scenes = read_l2(path, checksum=False, allow_empty=True)
    except DataFormatError as exc:
        if problem is not None:  # just generated, yet unreadable: a real bug, not a stale cache
            raise
        warnings.warn(f"regenerating the cached {path}: it cannot be read ({exc.problem})", stacklevel=2)
        _generate_saying(folder, generate)
        recorded = _read_sidecar(sidecar)
        sha = sha256_of(path)
        scenes = read_l2(path, checksum=False, allow_empty=True)
    info = dict(provenance)
    if sidecar.is_file():
        info["sources"] = (recorded or {}).get("source_sha256", {})
    info["sha256"] = {path.name: sha}
    info["cache_file"] = str(path)
    scenes.provenance.update(info)  # type: ignore[attr-defined]
    return scenes


def _check_writable(folder: Path) -> None:
    """Raise the OSError (its file name in the cache) that writing a split into `folder` would."""
    folder.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryFile(dir=folder):
        pass


def _read_sidecar(sidecar: Path) -> dict[str, Any] | None:
    """The sidecar's content, or None when it is missing or unreadable."""
    try:
        payload = json.loads(sidecar.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    return payload if isinstance(payload, dict) else None


def _cache_problem(path: Path, sidecar: Path, sources: Mapping[str, str] | None
                   ) -> tuple[str | None, dict[str, Any] | None]:
    """Why a cached split cannot be used as it is (None when it can), and its sidecar."""
    if not path.is_file():
        return "it is missing", None
    if not sidecar.is_file():
        return f"its sidecar {sidecar.name} is missing", None
    recorded = _read_sidecar(sidecar)
    if recorded is None:
        return f"its sidecar {sidecar.name} cannot be read", None
    expected = recorded.get("sha256")
    if not isinstance(expected, str):
        return f"its sidecar {sidecar.name} records no sha256 of the file (written by an older version)", recorded
    if sources is not None and recorded.get("source_sha256") != dict(sources):
        return "its source files changed", recorded
    actual = sha256_of(path)
    if actual != expected:
        return (f"its sha256 {actual[:12]}... differs from the {expected[:12]}... recorded in {sidecar.name} "
                "(a truncated, damaged or substituted file)"), recorded
    return None, recorded


def write_sidecar(path: Path, sources: Mapping[str, str], preset: Preset, seed: int, *, output: Path) -> None:
    """What a split was made from (source checksums, the full preset, the seed) and the
    sha256 of the written split file `output` itself, checked at every load."""
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {"source_sha256": dict(sources), "preset": preset.to_dict(), "seed": int(seed),
               "file": output.name, "sha256": sha256_of(output)}
    atomic_write_text(path, json.dumps(payload, indent=1, sort_keys=True, default=str) + "\n")


# ------------------------------------------------------------------------- ETH-UCY
def split_files(root: Path, fold: str, split: str) -> list[Path]:
    """The fold's Social-GAN files of one split, with an error naming the download command."""
    folder = root / "splits" / fold / split
    files = sorted(folder.glob("*.txt")) if folder.is_dir() else []
    if not files:
        raise DataNotFoundError(
            f"ETH-UCY files not found at {folder}. Run `egotraj-bench download ETH-UCY-v0`, or pass "
            f"data_dir=<folder holding splits/<fold>/<split>/*.txt>, or set {settings.DATA_ENV} to a folder "
            f"holding eth_ucy/"
        )
    return files


@lru_cache(maxsize=48)
def _simulated_file(path: str, sha: str, preset: Preset, seed: int, fraction: float) -> SceneSet:
    """One split file simulated (memoised: folds share their train and val files)."""
    del sha  # part of the cache key only: a changed file is simulated again
    from egotraj_bench.egosim.pipeline import simulate_with_index
    from egotraj_bench.egosim.recording import recording_from_file

    return simulate_with_index(recording_from_file(path), preset, seed, keep_fraction=fraction)[0]


def simulate_eth_split(root: Path, fold: str, split: str, preset: Preset, seed: int, fraction: float) -> SceneSet:
    """A fold's split: each file its own recording, simulated and joined in file order."""
    parts = []
    sources = {}
    for path in split_files(root, fold, split):
        sha = sha256_of(path)
        sources[f"splits/{fold}/{split}/{path.name}"] = sha
        part = _simulated_file(str(path), sha, preset, int(seed), float(fraction))
        if part.num_scenes:
            parts.append(part)
    from egotraj_bench.egosim.writer import empty_scene_set

    joined = concatenate(parts) if parts else empty_scene_set()
    return SceneSet(joined.all_obs, joined.all_pred, joined.seq_start_end, joined.is_ego, dict(joined.strata),
                    {"source_sha256": sources})


def egosim_eth_fold(fold: str, data_dir: str | os.PathLike | None = None, seed: int = 0,
                    preset: str | Preset | None = None, overrides: Mapping[str, Any] | None = None,
                    train_fraction: float = DEFAULT_FRACTION, val_fraction: float = DEFAULT_FRACTION):
    """Benchmark factory of one EgoSim-ETH fold (see the module docstring)."""
    from egotraj_bench.benchmarks import Benchmark, eth_ucy_split_files

    chosen = resolve_preset(preset, ETH_PRESET, overrides)
    benchmark_id = eth_id(fold)
    fractions = {"train": float(train_fraction), "val": float(val_fraction), "test": 1.0}
    extra = "" if (train_fraction, val_fraction) == (DEFAULT_FRACTION, DEFAULT_FRACTION) else \
        f"frac{train_fraction:g}-{val_fraction:g}"
    folder = cache_folder(benchmark_id, chosen, seed, extra)

    def loader(split: str) -> SceneSet:
        def generate() -> None:
            scenes = simulate_eth_split(data_root(data_dir), fold, split, chosen, seed, fractions[split])
            written = write_l2(folder / f"{split}.npz", scenes, allow_empty=True)
            write_sidecar(folder / f"{split}.json", scenes.provenance.get("source_sha256", {}), chosen, seed,
                          output=written)

        root = data_root(data_dir)
        sources = {f"splits/{fold}/{split}/{f.name}": sha256_of(f) for f in split_files(root, fold, split)}
        return load_cached(folder, split, generate, _provenance(chosen, seed, ETH_SUITE, fractions[split]), sources)

    return Benchmark(
        id=benchmark_id,
        description=f"ETH-UCY fold {FOLD_NAMES[fold]} through EgoSim ({chosen.tag}): every pedestrian an observer",
        source="eth_ucy", loader=loader, suite=ETH_SUITE, max_agents=chosen.scenes.max_agents,
        options={"seed": seed, "preset": chosen.name, "overrides": dict(chosen.overrides)},
        data_files=lambda split: eth_ucy_split_files(data_dir, fold, split), cache_dir=folder,
        generation=GENERATION_TIMES[ETH_SUITE],
    )


# --------------------------------------------------------------------------- crowd
def split_by_time(index_start: np.ndarray, num_steps: int, fractions: tuple[float, float, float] = CROWD_SPLIT
                  ) -> dict[str, np.ndarray]:
    """Scene indices of each split: windows entirely inside the split's stretch of time."""
    bounds = np.round(np.cumsum((0.0,) + tuple(fractions)) * num_steps).astype(int)
    out = {}
    for split, low, high in zip(SPLITS, bounds[:-1], bounds[1:], strict=True):
        out[split] = np.flatnonzero((index_start >= low) & (index_start + SEQ_LEN <= high))
    return out


def crowd_sources() -> dict[str, str]:
    """What a crowd benchmark is made from: the simulator's source, by sha256. A cache that
    other simulator code wrote (such as one from before its state grid, whose crowd depended
    on the CPU) is regenerated, never read."""
    return {"egosim/crowd.py": sha256_of(Path(__file__).with_name("crowd.py"))}


def dense_crowd(seed: int) -> Any:
    """The benchmark's crowd: `generate_crowd` with the density of CROWD_DENSITY."""
    import dataclasses

    from egotraj_bench.egosim.crowd import CrowdConfig, generate_crowd

    base = CrowdConfig()
    density = {key: value for key, value in CROWD_DENSITY.items() if hasattr(base, key)}
    return generate_crowd(seed, dataclasses.replace(base, **density))


def egosim_crowd(seed: int = 0, preset: str | Preset | None = None, overrides: Mapping[str, Any] | None = None,
                 crowd_seed: int | None = None):
    """Benchmark factory of EgoSim-Crowd-v0 (see the module docstring)."""
    from egotraj_bench.benchmarks import Benchmark

    chosen = resolve_preset(preset, CROWD_PRESET, overrides)
    world_seed = int(seed if crowd_seed is None else crowd_seed)
    extra = "" if crowd_seed is None else f"crowd{world_seed}"
    folder = cache_folder(CROWD_ID, chosen, seed, extra)

    def generate() -> None:
        from egotraj_bench.egosim.pipeline import simulate_with_index
        from egotraj_bench.egosim.recording import recording_from_crowd
        from egotraj_bench.egosim.writer import empty_scene_set

        recording = recording_from_crowd(dense_crowd(world_seed), f"crowd-{world_seed}")
        scenes, index = simulate_with_index(recording, chosen, seed)
        for split, picked in split_by_time(index.start, recording.num_steps).items():
            written = write_l2(folder / f"{split}.npz", scenes.subset(picked) if len(picked) else empty_scene_set(),
                               allow_empty=True)
            write_sidecar(folder / f"{split}.json", crowd_sources(), chosen, seed, output=written)

    def loader(split: str) -> SceneSet:
        info = _provenance(chosen, seed, None, 1.0)
        info["crowd_seed"] = world_seed
        return load_cached(folder, split, generate, info, crowd_sources())

    return Benchmark(
        id=CROWD_ID,
        description=f"synthetic crowd seen by one robot through EgoSim ({chosen.tag}); no download",
        source="egosim", loader=loader, max_agents=chosen.scenes.max_agents,
        options={"seed": seed, "preset": chosen.name, "overrides": dict(chosen.overrides)},
        cache_dir=folder, generation=GENERATION_TIMES[CROWD_ID],
    )


def _provenance(preset: Preset, seed: int, suite: str | None, fraction: float) -> dict[str, Any]:
    info: dict[str, Any] = {"simulator": "egosim", "preset": preset.name, "preset_version": preset.version,
                            "preset_tag": preset.tag, "seed": int(seed), "keep_fraction": fraction,
                            "camera": {"hfov_deg": preset.camera.hfov_deg, "max_range": preset.visibility.max_range}}
    if preset.overrides:
        info["overrides"] = dict(preset.overrides)
    if suite:
        info["suite"] = suite
    return info


def generate_all(seed: int = 0, data_dir: str | os.PathLike | None = None) -> dict[str, dict[str, Path]]:
    """Generate (or find) every split of every EgoSim benchmark; the cache files by id."""
    out: dict[str, dict[str, Path]] = {}
    benches = [egosim_eth_fold(fold, data_dir=data_dir, seed=seed) for fold in FOLD_NAMES] + [egosim_crowd(seed=seed)]
    for bench in benches:
        out[bench.id] = {}
        for split in SPLITS:
            scenes = bench.load(split)
            out[bench.id][split] = Path(scenes.provenance["cache_file"])
    return out
