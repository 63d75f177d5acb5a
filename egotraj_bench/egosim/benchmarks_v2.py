"""The v2 simulated benchmarks: stand-ins fitted fold by fold to the paper's Table I.

- `EgoSim-ETH-{ETH,Hotel,Univ,Zara1,Zara2}-v2`, suite `EgoSim-ETH-v2`: v1's T2FPV
  construction (every agent of a used window an observer, agents kept when seen in 3
  history frames, 15% of train/val balanced per location, all of test), with T2FPV's
  matching as its code does it (`presets.T2FPV_V2`: ungated Hungarian assignment, valid =
  detected) and each fold's own preset `t2fpv-v2-<fold>`, whose detector rate and range
  noise were fitted on the fold's train and val splits to Table I's noisy rate and History
  MSE (experiments/egosim_v2_fit.py). The test split was generated once, after freezing.
- `EgoSim-Crowd-v2`, the EgoTraj-TBD stand-in: real pedestrian motion. The six UCY
  recordings (`raw/students001`, `students003`, `uni_examples`, `crowds_zara01..03`, 29 min
  of ETH-UCY's denser scenes) are seen through a robot-height camera (`tbd-like-v2`: the
  `tbd-like` camera, detector, odometry and EgoTraj validity rules, noise fitted to the
  EgoTraj-TBD row) carried by every `OBSERVER_EVERY`-th pedestrian in turn; each recording is
  split chronologically 70/10/20 and the parts are concatenated per split.

Generation runs on a process pool (`workers`, default `$EGOSIM_WORKERS` or 2); the files do
not depend on it.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from egotraj_bench.data.eth_ucy import FOLD_NAMES as FOLDS
from egotraj_bench.data.eth_ucy import data_root as eth_root
from egotraj_bench.data.l2 import sha256_of
from egotraj_bench.data.scenes import SceneSet, concatenate
from egotraj_bench.egosim.benchmarks import (
    SPLITS,
    _provenance,
    cache_folder,
    load_cached,
    resolve_preset,
    split_by_time,
)
from egotraj_bench.egosim.benchmarks_v1 import (
    default_workers,
    eth_fold_benchmark,
    read_sizes,
    write_parts,
)
from egotraj_bench.errors import DataNotFoundError

if TYPE_CHECKING:
    from egotraj_bench.egosim.presets import Preset

ETH_SUITE_V2 = "EgoSim-ETH-v2"
CROWD_ID_V2 = "EgoSim-Crowd-v2"
CROWD_PRESET_V2 = "tbd-like-v2"
CROWD_FILES = ("students001", "students003", "uni_examples", "crowds_zara01", "crowds_zara02", "crowds_zara03")
OBSERVER_EVERY = 4  # every 4th pedestrian (by column) who is present for a whole window carries the camera


def eth_id_v2(fold: str) -> str:
    return f"EgoSim-ETH-{FOLDS[fold]}-v2"


# ------------------------------------------------------------------------- ETH-UCY
def egosim_eth_fold_v2(fold: str, data_dir: str | os.PathLike | None = None, seed: int = 0,
                       preset: str | Preset | None = None, overrides: Mapping[str, Any] | None = None,
                       workers: int | None = None):
    """Benchmark factory of one EgoSim-ETH v2 fold (see the module docstring)."""
    chosen = resolve_preset(preset, f"t2fpv-v2-{fold}", overrides)
    benchmark_id = eth_id_v2(fold)
    fractions = {"train": 0.15, "val": 0.15, "test": 1.0}
    folder = cache_folder(benchmark_id, chosen, seed)

    return eth_fold_benchmark(
        benchmark_id, fold, chosen, seed, fractions, folder, ETH_SUITE_V2, data_dir, workers,
        description=f"ETH-UCY fold {FOLDS[fold]} through EgoSim ({chosen.tag}), built as T2FPV's code builds "
                    "T2FPV-ETH, noise fitted on train+val to the paper's Table I")


# --------------------------------------------------------------------------- crowd
def crowd_recording(root: Path, name: str):
    """One UCY recording with every OBSERVER_EVERY-th pedestrian allowed to observe."""
    from egotraj_bench.egosim.construction import full_presence
    from egotraj_bench.egosim.recording import recording_from_file

    recording = recording_from_file(root / "raw" / f"{name}.txt")
    eligible = np.flatnonzero(full_presence(recording).any(axis=0))
    return recording.with_observers(eligible[::OBSERVER_EVERY])


@dataclass(frozen=True)
class CrowdV2Job:
    """One recording of EgoSim-Crowd-v2 and how to see it."""

    root: Path
    name: str
    preset: Preset
    seed: int


def crowd_v2_job(job: CrowdV2Job) -> dict[str, SceneSet]:
    """One recording seen by its observers, split 70/10/20 in time."""
    from egotraj_bench.egosim.pipeline import simulate_with_index
    from egotraj_bench.egosim.writer import empty_scene_set

    recording = crowd_recording(job.root, job.name)
    scenes, index = simulate_with_index(recording, job.preset, job.seed)
    return {split: scenes.subset(picked) if len(picked) else empty_scene_set()
            for split, picked in split_by_time(index.start, recording.num_steps).items()}


def simulate_crowd_v2(root: Path, preset: Preset, seed: int, workers: int,
                      files: tuple[str, ...] = CROWD_FILES) -> dict[str, SceneSet]:
    """Every recording on the pool, concatenated per split in recording order."""
    from egotraj_bench.egosim.writer import empty_scene_set

    jobs = [CrowdV2Job(Path(root), name, preset, int(seed)) for name in files]
    if workers <= 1 or len(jobs) <= 1:
        parts = [crowd_v2_job(job) for job in jobs]
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            parts = list(pool.map(crowd_v2_job, jobs))
    out = {}
    for split in SPLITS:
        found = [p[split] for p in parts if p[split].num_scenes]
        joined = concatenate(found) if found else empty_scene_set()
        out[split] = SceneSet(joined.all_obs, joined.all_pred, joined.seq_start_end, joined.is_ego,
                              dict(joined.strata), {})
    return out


def egosim_crowd_v2(data_dir: str | os.PathLike | None = None, seed: int = 0, preset: str | Preset | None = None,
                    overrides: Mapping[str, Any] | None = None, workers: int | None = None):
    """Benchmark factory of EgoSim-Crowd-v2 (see the module docstring)."""
    from egotraj_bench.benchmarks import Benchmark

    chosen = resolve_preset(preset, CROWD_PRESET_V2, overrides)
    folder = cache_folder(CROWD_ID_V2, chosen, seed)

    def sources() -> dict[str, str]:
        root = eth_root(data_dir)
        missing = [name for name in CROWD_FILES if not (root / "raw" / f"{name}.txt").is_file()]
        if missing:  # its motion is real UCY motion: the ETH-UCY files are its data
            raise DataNotFoundError(
                f"EgoSim-Crowd-v2 is made from ETH-UCY's UCY recordings, and {root / 'raw'} lacks "
                f"{', '.join(f'{name}.txt' for name in missing)}. Run `egotraj-bench download ETH-UCY-v0`, or set "
                "EGOTRAJ_BENCH_DATA to a folder holding eth_ucy/raw/*.txt")
        return {f"raw/{name}.txt": sha256_of(root / "raw" / f"{name}.txt") for name in CROWD_FILES}

    def generate() -> None:
        parts = simulate_crowd_v2(eth_root(data_dir), chosen, seed, workers or default_workers())
        write_parts(folder, parts, lambda split: sources(), chosen, seed)

    def loader(split: str) -> SceneSet:
        info = _provenance(chosen, seed, None, 1.0)
        info.update({"recordings": list(CROWD_FILES), "observer_every": OBSERVER_EVERY})
        return load_cached(folder, split, generate, info, sources())

    return Benchmark(
        id=CROWD_ID_V2,
        description=f"real UCY pedestrian motion (29 min, six recordings) seen from a robot-height camera "
                    f"carried by pedestrians in turn, through EgoSim ({chosen.tag}); noise fitted to EgoTraj-TBD",
        source="eth_ucy", loader=loader, max_agents=chosen.scenes.max_agents,
        options={"seed": seed, "preset": chosen.name, "overrides": dict(chosen.overrides)},
        sizes=lambda: read_sizes(folder),
        data_files=lambda split: [eth_root(data_dir) / "raw" / f"{name}.txt" for name in CROWD_FILES],
        cache_dir=folder,
    )
