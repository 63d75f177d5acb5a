"""The v1 simulated benchmarks, at the real benchmarks' scale and construction.

- `EgoSim-ETH-{ETH,Hotel,Univ,Zara1,Zara2}-v1`, suite `EgoSim-ETH-v1`: the ETH-UCY fold
  built as T2FPV builds T2FPV-ETH (`egosim.construction`): every agent of a used window an
  observer with its own scene (a one-row scene when it sees nobody), agents kept when seen
  in 3 history frames; train/val keep 15% of the observer scenes balanced per location,
  test keeps all, so its observer rows are the Social-GAN test agents of the fold.
- `EgoSim-Crowd-v1`: EgoTraj-TBD's scale: 14 recordings of 15 simulated minutes (210 min)
  in four layouts at several densities, one robot observer each, preset `tbd-like`, each
  recording split chronologically 70/10/20 and the parts concatenated per split.

Generation runs on a process pool (`workers`, default `$EGOSIM_WORKERS` or 2); the output
does not depend on it. A generated benchmark's size is in `sizes.json` beside its splits
(`Benchmark.size()`), so listing sizes reads no data.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Mapping
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from egotraj_bench.data.eth_ucy import FOLD_NAMES as FOLDS
from egotraj_bench.data.eth_ucy import data_root as eth_root
from egotraj_bench.data.l2 import sha256_of, write_l2
from egotraj_bench.data.scenes import SceneSet, concatenate
from egotraj_bench.egosim.benchmarks import (
    CROWD_PRESET,
    ETH_PRESET,
    GENERATION_TIMES,
    SPLITS,
    _provenance,
    cache_folder,
    crowd_sources,
    load_cached,
    resolve_preset,
    split_by_time,
    split_files,
    write_sidecar,
)

if TYPE_CHECKING:
    from egotraj_bench.egosim.presets import Preset

ETH_SUITE_V1 = "EgoSim-ETH-v1"
CROWD_ID_V1 = "EgoSim-Crowd-v1"
SIZES_FILE = "sizes.json"


def eth_id_v1(fold: str) -> str:
    return f"EgoSim-ETH-{FOLDS[fold]}-v1"


def default_workers() -> int:
    """Processes for generation: $EGOSIM_WORKERS, else 2 (the benchmark machines' cores)."""
    return max(int(os.environ.get("EGOSIM_WORKERS", "2")), 1)


def write_sizes(folder: Path, parts: Mapping[str, SceneSet]) -> None:
    """Scenes, agent rows and non-ego rows per split, for `Benchmark.size()`."""
    sizes = {split: {"scenes": int(s.num_scenes), "rows": int(s.num_agents),
                     "non_ego_rows": int((~s.is_ego).sum())} for split, s in parts.items()}
    folder.mkdir(parents=True, exist_ok=True)
    (folder / SIZES_FILE).write_text(json.dumps(sizes, indent=1, sort_keys=True) + "\n")


def write_parts(folder: Path, parts: Mapping[str, SceneSet], sources_of: Callable[[str], Mapping[str, str]],
                preset: Preset, seed: int) -> None:
    """Every generated split as `<split>.npz` with its sidecar (what it was made from), then
    the sizes: what each v1/v2 `generate()` writes into its cache folder."""
    for split, scenes in parts.items():
        written = write_l2(folder / f"{split}.npz", scenes, allow_empty=True)
        write_sidecar(folder / f"{split}.json", sources_of(split), preset, seed, output=written)
    write_sizes(folder, parts)


def read_sizes(folder: Path) -> dict[str, dict[str, int]] | None:
    """The sizes of a generated benchmark, None when it is not generated yet."""
    path = folder / SIZES_FILE
    return json.loads(path.read_text()) if path.is_file() else None


# ------------------------------------------------------------------------- ETH-UCY
def simulate_eth_fold_v1(root: Path, fold: str, preset: Preset, seed: int, fractions: Mapping[str, float],
                         workers: int, splits: tuple[str, ...] = SPLITS,
                         reference: Preset | None = None) -> dict[str, SceneSet]:
    """The splits of a fold (default all three), T2FPV's construction, simulated on one process pool
    (`reference`: a severity sweep's base preset, whose random streams are kept)."""
    from egotraj_bench.egosim.construction import (
        balance,
        location_of,
        run_jobs,
        split_jobs,
        split_rng,
        used_windows,
    )
    from egotraj_bench.egosim.recording import recording_from_file
    from egotraj_bench.egosim.writer import build_scene_set

    plan = []  # (split, file position, recording, {start: observers})
    for split in splits:
        recordings = [recording_from_file(path) for path in split_files(root, fold, split)]
        windows = [used_windows(rec, preset.scenes.stride) for rec in recordings]
        listing = [(p, start, location_of(rec.name), len(obs))
                   for p, (rec, found) in enumerate(zip(recordings, windows, strict=True))
                   for start, obs in found.items()]
        if fractions[split] < 1.0:
            keep = balance([(loc, start, n) for _, start, loc, n in listing], fractions[split],
                           split_rng(seed, fold, split))
            listing = [listing[i] for i in keep]
        chosen: list[dict[int, np.ndarray]] = [{} for _ in recordings]
        for p, start, _, _ in listing:
            chosen[p][start] = windows[p][start]
        plan.extend((split, p, rec, chosen[p]) for p, rec in enumerate(recordings))
    jobs, owner = [], []
    for index, (_, _, rec, starts) in enumerate(plan):
        by_observer: dict[int, list[int]] = {}
        for start, observers in starts.items():
            for observer in observers:
                by_observer.setdefault(int(observer), []).append(int(start))
        chunks = max(1, min(2 * workers, len(by_observer) // 8))
        for job in split_jobs(rec, preset, seed, by_observer, chunks, reference):
            jobs.append(job)
            owner.append(index)
    results = run_jobs(jobs, workers)
    out = {}
    for split in splits:
        rows = []
        for index, (part_split, position, _, _) in enumerate(plan):
            if part_split != split:
                continue
            found = [r for i, result in zip(owner, results, strict=True) if i == index for r in result]
            # Chronological within a file: by start, then observer (as pipeline.simulate_with_index).
            rows.extend((position, start, observer, scene) for observer, start, scene in found)
        rows.sort(key=lambda r: r[:3])
        out[split] = build_scene_set([r[3] for r in rows])
    return out


def egosim_eth_fold_v1(fold: str, data_dir: str | os.PathLike | None = None, seed: int = 0,
                       preset: str | Preset | None = None, overrides: Mapping[str, Any] | None = None,
                       train_fraction: float = 0.15, val_fraction: float = 0.15, workers: int | None = None):
    """Benchmark factory of one EgoSim-ETH v1 fold (see the module docstring)."""
    chosen = resolve_preset(preset, ETH_PRESET, overrides)
    benchmark_id = eth_id_v1(fold)
    fractions = {"train": float(train_fraction), "val": float(val_fraction), "test": 1.0}
    extra = "" if (train_fraction, val_fraction) == (0.15, 0.15) else f"frac{train_fraction:g}-{val_fraction:g}"
    folder = cache_folder(benchmark_id, chosen, seed, extra)

    return eth_fold_benchmark(
        benchmark_id, fold, chosen, seed, fractions, folder, ETH_SUITE_V1, data_dir, workers,
        description=f"ETH-UCY fold {FOLDS[fold]} through EgoSim ({chosen.tag}), built as T2FPV-ETH: "
                    "every agent an observer, test at the Social-GAN size",
        generation=GENERATION_TIMES[ETH_SUITE_V1])


def eth_fold_benchmark(benchmark_id: str, fold: str, chosen: Preset, seed: int, fractions: Mapping[str, float],
                       folder: Path, suite: str, data_dir: str | os.PathLike | None, workers: int | None, *,
                       description: str, generation: str | None = None):
    """The Benchmark of one EgoSim-ETH fold built as T2FPV builds T2FPV-ETH (v1 and v2 differ
    in their presets and suites only): generated on first use into `folder`, from the fold's
    ETH-UCY split files, whose checksums each split's sidecar records."""
    from egotraj_bench.benchmarks import Benchmark, eth_ucy_split_files

    def sources_of(split: str) -> dict[str, str]:
        return {f"splits/{fold}/{split}/{f.name}": sha256_of(f) for f in split_files(eth_root(data_dir), fold, split)}

    def generate() -> None:
        parts = simulate_eth_fold_v1(eth_root(data_dir), fold, chosen, seed, fractions,
                                     workers or default_workers())
        write_parts(folder, parts, sources_of, chosen, seed)

    def loader(split: str) -> SceneSet:
        info = _provenance(chosen, seed, suite, fractions[split])
        info["construction"] = "t2fpv"
        return load_cached(folder, split, generate, info, sources_of(split))

    return Benchmark(
        id=benchmark_id, description=description,
        source="eth_ucy", loader=loader, suite=suite, max_agents=chosen.scenes.max_agents,
        options={"seed": seed, "preset": chosen.name, "overrides": dict(chosen.overrides)},
        sizes=lambda: read_sizes(folder),
        data_files=lambda split: eth_ucy_split_files(data_dir, fold, split), cache_dir=folder,
        generation=generation,
    )


# --------------------------------------------------------------------------- crowd
@dataclass(frozen=True)
class CrowdLayout:
    """One environment of EgoSim-Crowd-v1: CrowdConfig fields besides the density."""

    name: str
    fields: Mapping[str, Any]


HALL = CrowdLayout("hall", {})  # the v0 hall: 20 m x 14 m, six doorways, pillars, benches
ATRIUM = CrowdLayout("atrium", {
    "width": 28.0, "height": 18.0,
    "entries": ((0.0, 6.0), (0.0, 13.0), (28.0, 5.0), (28.0, 12.0), (7.0, 0.0), (20.0, 0.0),
                (9.0, 18.0), (21.0, 18.0)),
    "circles": ((7.0, 5.0, 0.4), (14.0, 5.0, 0.4), (21.0, 5.0, 0.4), (7.0, 13.0, 0.4), (14.0, 13.0, 0.4),
                (21.0, 13.0, 0.4)),
    "rectangles": ((12.5, 8.5, 15.5, 9.5), (3.0, 15.0, 5.0, 16.0), (23.0, 1.5, 25.0, 2.5)),
    "robot_waypoints": ((3.0, 3.0), (10.5, 3.0), (17.5, 3.0), (25.0, 3.0), (25.0, 9.0), (25.0, 15.5),
                        (17.5, 15.5), (10.5, 15.5), (3.0, 9.0), (10.0, 9.0), (18.0, 9.0)),
    "min_route_length": 14.0,
})
CORRIDOR = CrowdLayout("corridor", {
    "width": 40.0, "height": 7.0,
    "entries": ((0.0, 3.5), (40.0, 3.5), (10.0, 0.0), (30.0, 0.0), (15.0, 7.0), (25.0, 7.0)),
    "circles": ((20.0, 3.5, 0.4),),
    "rectangles": ((6.0, 6.2, 8.5, 6.8), (32.0, 0.2, 34.5, 0.8)),
    "robot_waypoints": ((3.0, 2.5), (12.0, 4.5), (20.0, 1.8), (28.0, 4.5), (37.0, 3.5), (20.0, 5.3)),
    "min_route_length": 10.0,
})
LOBBY = CrowdLayout("lobby", {
    "width": 16.0, "height": 12.0,
    "entries": ((0.0, 4.0), (16.0, 8.0), (5.0, 0.0), (11.0, 12.0), (16.0, 3.0)),
    "circles": ((8.0, 6.0, 0.5),),
    "rectangles": ((3.0, 8.5, 5.5, 9.3), (11.0, 2.5, 13.0, 3.3)),
    "robot_waypoints": ((2.5, 2.0), (13.5, 5.5), (13.0, 10.0), (3.0, 6.0), (8.0, 3.0), (8.0, 9.5)),
    "min_route_length": 9.0,
})

# (layout, target population, arrival rate per s): 14 recordings of 15 min. The arrival rate
# is about population / time in the space; the spawner steers towards the target.
CROWD_RECORDINGS: tuple[tuple[CrowdLayout, int, float], ...] = (
    (HALL, 28, 2.3), (HALL, 20, 1.6), (HALL, 36, 2.9), (HALL, 24, 1.9),
    (ATRIUM, 36, 2.0), (ATRIUM, 26, 1.5), (ATRIUM, 46, 2.6), (ATRIUM, 32, 1.8),
    (CORRIDOR, 22, 1.1), (CORRIDOR, 30, 1.5), (CORRIDOR, 16, 0.8),
    (LOBBY, 18, 2.0), (LOBBY, 24, 2.6), (LOBBY, 14, 1.5),
)
RECORDING_STEPS = 2250  # 15 min at 0.4 s


def crowd_config(layout: CrowdLayout, population: int, rate: float, steps: int = RECORDING_STEPS):
    """The CrowdConfig of one recording."""
    from egotraj_bench.egosim.crowd import CrowdConfig

    return CrowdConfig(**dict(layout.fields), n_steps=steps, target_population=population,
                       max_population=population + population // 2 + 2, arrival_rate=rate)


@dataclass(frozen=True)
class CrowdJob:
    """One recording of the crowd benchmark: its world, name and noise seed."""

    name: str
    config: Any  # CrowdConfig
    world_seed: int
    seed: int
    preset: Preset


def crowd_job(job: CrowdJob) -> dict[str, SceneSet]:
    """One recording generated, seen by its robot and split 70/10/20 in time."""
    from egotraj_bench.egosim.crowd import generate_crowd
    from egotraj_bench.egosim.pipeline import simulate_with_index
    from egotraj_bench.egosim.recording import recording_from_crowd
    from egotraj_bench.egosim.writer import empty_scene_set

    recording = recording_from_crowd(generate_crowd(job.world_seed, job.config), job.name)
    scenes, index = simulate_with_index(recording, job.preset, job.seed)
    return {split: scenes.subset(picked) if len(picked) else empty_scene_set()
            for split, picked in split_by_time(index.start, recording.num_steps).items()}


def crowd_jobs(preset: Preset, seed: int, world_seed: int, steps: int = RECORDING_STEPS) -> list[CrowdJob]:
    """The recordings of EgoSim-Crowd-v1 (world seed `world_seed * 1000 + position`)."""
    return [CrowdJob(f"crowd-v1-{i:02d}-{layout.name}-{population}", crowd_config(layout, population, rate, steps),
                     int(world_seed) * 1000 + i, int(seed), preset)
            for i, (layout, population, rate) in enumerate(CROWD_RECORDINGS)]


def simulate_crowd_v1(jobs: list[CrowdJob], workers: int) -> dict[str, SceneSet]:
    """Every recording on the pool, concatenated per split in recording order.

    The pool takes the busiest recordings (largest target population) first, so no worker
    is left with a long one at the end; results go back in recording order.
    """
    if workers <= 1 or len(jobs) <= 1:
        parts = [crowd_job(job) for job in jobs]
    else:
        order = sorted(range(len(jobs)), key=lambda i: (-jobs[i].config.target_population, i))
        with ProcessPoolExecutor(max_workers=workers) as pool:
            done = list(pool.map(crowd_job, [jobs[i] for i in order]))
        parts = [done[order.index(i)] for i in range(len(jobs))]
    from egotraj_bench.egosim.writer import empty_scene_set

    out = {}
    for split in SPLITS:
        found = [p[split] for p in parts if p[split].num_scenes]
        joined = concatenate(found) if found else empty_scene_set()
        out[split] = SceneSet(joined.all_obs, joined.all_pred, joined.seq_start_end, joined.is_ego,
                              dict(joined.strata), {})
    return out


def egosim_crowd_v1(seed: int = 0, preset: str | Preset | None = None, overrides: Mapping[str, Any] | None = None,
                    crowd_seed: int | None = None, steps: int = RECORDING_STEPS, workers: int | None = None):
    """Benchmark factory of EgoSim-Crowd-v1 (see the module docstring); `steps` per recording."""
    from egotraj_bench.benchmarks import Benchmark

    chosen = resolve_preset(preset, CROWD_PRESET, overrides)
    world_seed = int(seed if crowd_seed is None else crowd_seed)
    extra = "-".join(part for part in ("" if crowd_seed is None else f"crowd{world_seed}",
                                       "" if steps == RECORDING_STEPS else f"steps{steps}") if part)
    folder = cache_folder(CROWD_ID_V1, chosen, seed, extra)

    def generate() -> None:
        parts = simulate_crowd_v1(crowd_jobs(chosen, seed, world_seed, steps), workers or default_workers())
        write_parts(folder, parts, lambda split: crowd_sources(), chosen, seed)

    def loader(split: str) -> SceneSet:
        info = _provenance(chosen, seed, None, 1.0)
        info.update({"crowd_seed": world_seed, "recordings": len(CROWD_RECORDINGS), "steps_per_recording": steps})
        return load_cached(folder, split, generate, info, crowd_sources())

    return Benchmark(
        id=CROWD_ID_V1,
        description=f"synthetic crowds in four layouts (210 simulated min) seen by one robot through EgoSim "
                    f"({chosen.tag}); no download",
        source="egosim", loader=loader, max_agents=chosen.scenes.max_agents,
        options={"seed": seed, "preset": chosen.name, "overrides": dict(chosen.overrides)},
        sizes=lambda: read_sizes(folder),
        cache_dir=folder, generation=GENERATION_TIMES[CROWD_ID_V1],
    )
