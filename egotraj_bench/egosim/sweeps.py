"""Severity sweeps: one EgoSim noise stage turned from off (0) through the preset (1) to 2x.

A sweep level is a benchmark of its own, `<base>.<stage>.x<level>-v0` (for example
`EgoSim-Crowd-v2.occlusion.x1.5-v0`): the base benchmark's train and val splits unchanged
(so a learned predictor fitted on the base is scored on every level from the same
checkpoint), and a test split simulated from the same clean test scenes with that one
stage's severity parameters scaled by the level, every other stage at the preset.

Same random streams at every level: the pipeline draws one shared stream per observer
run (`pipeline.stream`), and a stage's severity must not move the draws of the stages
after it. Scaled parameters (box noise, calibration, odometry, range noise) never change
how many numbers are drawn; where a level changes what is drawn (the detector's misses and
false positives, occlusion through the visible fraction) the run keeps the base preset as
its `reference`: the base's detector advances the shared stream, the level's draws from a
copy of the same state (common random numbers), and the range noise uses the base's draws
(`pipeline.shared_range_draws`). So level 1 reproduces the base's test split byte for
byte, and two levels differ only through the swept stage.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from egotraj_bench.benchmarks import Benchmark
from egotraj_bench.data.scenes import SceneSet

if TYPE_CHECKING:
    from egotraj_bench.egosim.presets import Preset

SWEEP_VERSION = 0
LEVELS = (0.0, 0.5, 1.0, 1.5, 2.0)
STAND_INS = ("EgoSim-Crowd-v2", *(f"EgoSim-ETH-{name}-v2" for name in ("ETH", "Hotel", "Univ", "Zara1", "Zara2")))


@dataclass(frozen=True)
class SweepStage:
    """A noise stage with a severity: which preset values a level scales, and what 0 and 2 mean."""

    name: str
    parameters: tuple[str, ...]  # `section.field` values multiplied by the level
    off: str  # what level 0 means physically
    double: str  # what level 2 means


STAGES: dict[str, SweepStage] = {stage.name: stage for stage in (
    SweepStage("occlusion", ("visibility.occluder_scale",),
               "nearer people and obstacles hide nobody", "every occluder hides a box twice as wide"),
    SweepStage("miss", ("detector.max_detection_rate",),
               "a fully visible person is always detected (misses from hiding stay)",
               "twice the miss share of a fully visible person (1 - rate), capped at always missed"),
    SweepStage("box_noise", ("detector.pixel_noise",),
               "exact box edges", "twice the box-edge pixel noise"),
    SweepStage("false_positives", ("detector.false_positive_rate",),
               "no false positives", "twice as many false positives per step"),
    SweepStage("perspective", ("backproject.focal_error", "backproject.principal_error_px",
                               "backproject.distortion_error", "backproject.height_error",
                               "backproject.pitch_error_deg", "backproject.pitch_jitter_deg",
                               "backproject.pitch_wander_deg"),
               "exact calibration and camera tilt", "twice the calibration and tilt errors"),
    SweepStage("odometry", ("backproject.odometry_position_std", "backproject.odometry_heading_std_deg",
                            "backproject.yaw_jitter_deg"),
               "the observer's pose exactly known", "twice the drift and yaw jitter per step"),
    SweepStage("range_noise", ("backproject.range_noise",),
               "no range error beyond geometry", "twice the log-normal range noise's std"),
)}

_ID = re.compile(r"^(?P<base>.+-v\d+)\.(?P<stage>[a-z_]+)\.x(?P<level>\d+(?:\.\d+)?)-v(?P<version>\d+)$")


def sweep_id(base: str, stage: str, level: float) -> str:
    """`<base>.<stage>.x<level>-v0`, e.g. `EgoSim-Crowd-v2.occlusion.x1.5-v0`."""
    return f"{base}.{stage}.x{float(level):g}-v{SWEEP_VERSION}"


def parse_sweep_id(benchmark_id: str) -> tuple[str, str, float] | None:
    """(base, stage, level) of a sweep id, None for any other id."""
    match = _ID.match(benchmark_id)
    if match is None or match.group("stage") not in STAGES:
        return None
    return match.group("base"), match.group("stage"), float(match.group("level"))


def is_sweep(benchmark_id: str) -> bool:
    return parse_sweep_id(benchmark_id) is not None


def stage_values(preset: Preset, stage: str, level: float) -> dict[str, Any]:
    """The `section.field` values of `stage` at `level` (the preset's own values at 1)."""
    spec = STAGES[stage]
    values = {}
    for key in spec.parameters:
        section, _, name = key.partition(".")
        value = getattr(getattr(preset, section), name)
        if level == 1.0:
            values[key] = value
        elif key == "detector.max_detection_rate":  # the miss share scales, not the rate
            values[key] = min(max(1.0 - level * (1.0 - value), 0.0), 1.0)
        else:
            values[key] = level * value
    return values


def is_active(preset: Preset, stage: str) -> bool:
    """Whether the stage does anything in `preset` (a stage whose values are all 0 has no sweep)."""
    if stage == "miss":
        return preset.detector.max_detection_rate < 1.0
    return any(value != 0 for value in stage_values(preset, stage, 1.0).values())


def level_preset(base: Preset, stage: str, level: float) -> Preset:
    """The base preset with one stage at `level`."""
    return base.with_overrides(**stage_values(base, stage, level))


def sweep_ids(base: str, stages: tuple[str, ...] | None = None) -> list[str]:
    """Every level's id of every active stage of one base benchmark (level 1 included)."""
    preset = base_preset(base)
    return [sweep_id(base, stage, level) for stage in (stages or tuple(STAGES))
            if is_active(preset, stage) for level in LEVELS]


def base_preset(base: str) -> Preset:
    from egotraj_bench import benchmarks as bench_mod
    from egotraj_bench.egosim.benchmarks import resolve_preset

    options = bench_mod.get(base).options
    return resolve_preset(options["preset"], options["preset"], options.get("overrides"))


def _family(base: str) -> tuple[str, str | None]:
    """('eth', fold) for an EgoSim-ETH v1/v2 fold, ('crowd-v2', None) for EgoSim-Crowd-v2."""
    from egotraj_bench.data.eth_ucy import FOLD_NAMES

    for fold, name in FOLD_NAMES.items():
        if base in (f"EgoSim-ETH-{name}-v1", f"EgoSim-ETH-{name}-v2"):
            return "eth", fold
    if base == "EgoSim-Crowd-v2":
        return "crowd-v2", None
    raise ValueError(f"severity sweeps are built on the EgoSim-ETH v1/v2 folds and EgoSim-Crowd-v2; {base} is "
                     "not one of them")


def simulate_test(base: str, stage: str, level: float, seed: int = 0, data_dir: str | os.PathLike | None = None,
                  workers: int | None = None) -> SceneSet:
    """The test split of one sweep level, from the base's clean test scenes and streams."""
    from egotraj_bench.data.eth_ucy import data_root
    from egotraj_bench.egosim.benchmarks_v1 import default_workers, simulate_eth_fold_v1

    reference = base_preset(base)
    chosen = level_preset(reference, stage, level)
    workers = workers or default_workers()
    kind, fold = _family(base)
    if kind == "eth":
        fractions = {"train": 0.15, "val": 0.15, "test": 1.0}
        return simulate_eth_fold_v1(data_root(data_dir), fold, chosen, seed, fractions, workers, splits=("test",),
                                    reference=reference)["test"]
    return _crowd_v2_test(data_root(data_dir), chosen, reference, seed, workers)


@dataclass(frozen=True)
class _CrowdTestJob:
    root: Path
    name: str
    preset: Preset
    reference: Preset
    seed: int


def _crowd_test_job(job: _CrowdTestJob) -> list[tuple[int, int, Any]]:
    """(start, observer, scene) of one UCY recording's test windows (the last 20% of its time)."""
    from egotraj_bench.egosim.benchmarks import split_by_time
    from egotraj_bench.egosim.benchmarks_v2 import crowd_recording
    from egotraj_bench.egosim.pipeline import (
        Stages,
        candidate_windows,
        observer_mode,
        simulate_windows,
    )

    recording = crowd_recording(job.root, job.name)
    preset = job.preset
    windows = candidate_windows(recording, observer_mode(recording, preset), preset.scenes.stride)
    starts = [start for _, start in windows]
    test = set(split_by_time(np.asarray(starts, dtype=int), recording.num_steps)["test"].tolist())
    windows = [w for i, w in enumerate(windows) if i in test]
    out = simulate_windows(recording, windows, preset, job.seed, Stages(), reference=job.reference)
    return sorted(((start, observer, scene) for observer, start, scene in out), key=lambda r: r[:2])


def _crowd_v2_test(root: Path, preset: Preset, reference: Preset, seed: int, workers: int,
                   files: tuple[str, ...] | None = None) -> SceneSet:
    from concurrent.futures import ProcessPoolExecutor

    from egotraj_bench.data.scenes import concatenate
    from egotraj_bench.egosim.benchmarks_v2 import CROWD_FILES
    from egotraj_bench.egosim.writer import build_scene_set, empty_scene_set

    jobs = [_CrowdTestJob(Path(root), name, preset, reference, int(seed)) for name in (files or CROWD_FILES)]
    if workers <= 1:
        parts = [_crowd_test_job(job) for job in jobs]
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            parts = list(pool.map(_crowd_test_job, jobs))
    found = [build_scene_set([row[2] for row in part]) for part in parts if part]
    joined = concatenate(found) if found else empty_scene_set()
    return SceneSet(joined.all_obs, joined.all_pred, joined.seq_start_end, joined.is_ego, dict(joined.strata), {})


def sweep_benchmark(base: str, stage: str, level: float, seed: int = 0,
                    data_dir: str | os.PathLike | None = None, workers: int | None = None) -> Benchmark:
    """The Benchmark of one sweep level (registered as `<base>.<stage>.x<level>-v0`)."""
    from egotraj_bench import benchmarks as bench_mod
    from egotraj_bench.data.l2 import write_l2
    from egotraj_bench.egosim.benchmarks import cache_folder, load_cached, write_sidecar

    if stage not in STAGES:
        raise ValueError(f"unknown sweep stage {stage!r}; stages are {', '.join(STAGES)}")
    if level < 0:
        raise ValueError(f"a sweep level is at least 0 (stage off), got {level:g}")
    options = {"seed": seed} if data_dir is None else {"seed": seed, "data_dir": data_dir}
    base_bench = bench_mod.get(base, **options)
    _family(base)
    reference = base_preset(base)
    if not is_active(reference, stage):
        raise ValueError(f"stage {stage} is off in {base}'s preset {reference.tag} ({', '.join(STAGES[stage].parameters)} "
                         "all 0): it has no sweep there")
    chosen = level_preset(reference, stage, level)
    benchmark_id = sweep_id(base, stage, level)
    folder = cache_folder(benchmark_id, chosen, seed)

    def sources() -> dict[str, str]:  # the base test split the level is made beside, and its sources
        return {f"{base}/test.npz": next(iter(dict(base_bench.load("test").provenance["sha256"]).values()))}

    def generate() -> None:
        scenes = simulate_test(base, stage, level, seed, data_dir, workers)
        written = write_l2(folder / "test.npz", scenes, allow_empty=True)
        write_sidecar(folder / "test.json", sources(), chosen, seed, output=written)

    def loader(split: str) -> SceneSet:
        from egotraj_bench.egosim.benchmarks import _provenance

        info = _provenance(chosen, seed, None, 1.0)
        info["sweep"] = {"base": base, "stage": stage, "level": float(level)}
        return load_cached(folder, split, generate, info, sources())

    return SweepBenchmark(
        id=benchmark_id,
        description=f"{base} with {stage} at {level:g}x the preset ({STAGES[stage].off} at 0); "
                    "train/val are the base's, test simulated from the same clean scenes and streams",
        source=base_bench.source, loader=loader, max_agents=base_bench.max_agents,
        options={"seed": seed, "preset": chosen.name, "overrides": dict(chosen.overrides),
                 "sweep": {"base": base, "stage": stage, "level": float(level)}},
        data_files=base_bench.data_files, cache_dir=folder, base=base_bench,
    )


@dataclass
class SweepBenchmark(Benchmark):
    """A sweep level: its own test split, the base benchmark's train and val (one fit for all levels)."""

    base: Benchmark | None = None

    @property
    def training_benchmark(self) -> str:
        """The benchmark whose training splits (and so checkpoints) this level uses."""
        return self.base.id

    def load(self, split: str = "test") -> SceneSet:
        if split in ("train", "val"):  # the base's own split, provenance and all: its checkpoints apply
            return self.base.load(split)
        return super().load(split)

    def availability(self) -> str:
        if self.cache_dir is not None and (self.cache_dir / "test.npz").is_file():
            return "ready"
        return f"test split generated on first use (train/val are {self.base.id}'s: {self.base.availability()})"


def register_sweeps(bases: tuple[str, ...] = STAND_INS, registry: Any = None) -> None:
    """Register every level of every stage of `bases` (lazy: registering imports no simulator)."""
    from egotraj_bench.registry import benchmark_registry

    registry = registry or benchmark_registry
    for base in bases:
        for stage in STAGES:
            for level in LEVELS:
                registry.register(sweep_id(base, stage, level), f"{__name__}:sweep_benchmark",
                                  kwargs={"base": base, "stage": stage, "level": level}, exist_ok=True,
                                  sweep=True)


def with_sweeps(benchmark_ids: Iterable[str], stages: Iterable[str] = ()) -> list[str]:
    """Each benchmark id followed by the sweep levels of `stages` (none: every stage) that are
    active in it; suites are expanded to their folds. The levels' train/val are the base's,
    so a learned predictor is fitted once per (benchmark, seed) and only predicts on them.
    Level 1 is left out: its test split is the base's byte for byte, and the base, listed
    first, is its record (`leaderboard.sweeps.sweep_frame`), so no job scores it twice."""
    from egotraj_bench import benchmarks as bench_mod
    from egotraj_bench.errors import EgoTrajError

    chosen = tuple(stages) or tuple(STAGES)
    unknown = [stage for stage in chosen if stage not in STAGES]
    if unknown:
        raise EgoTrajError(f"unknown sweep stage {', '.join(unknown)}; stages are {', '.join(STAGES)}")
    out: list[str] = []
    for benchmark_id in benchmark_ids:
        for bench in bench_mod.expand(benchmark_id):
            try:
                _family(bench.id)
            except ValueError as exc:
                raise EgoTrajError(str(exc)) from None
            levels = [i for i in sweep_ids(bench.id, chosen) if i not in out and not _at_preset(i)]
            out.extend([bench.id] * (bench.id not in out) + levels)
    return out


def _at_preset(sweep: str) -> bool:
    parsed = parse_sweep_id(sweep)
    return parsed is not None and parsed[2] == 1.0


def listed(ids: Iterable[str]) -> list[str]:
    """The sweep ids among `ids` whose stage is active in its base's preset (what `list --sweeps` shows)."""
    out = []
    for benchmark_id in ids:
        parsed = parse_sweep_id(benchmark_id)
        if parsed is not None and is_active(base_preset(parsed[0]), parsed[1]):
            out.append(benchmark_id)
    return out


__all__ = ["LEVELS", "STAGES", "STAND_INS", "SweepBenchmark", "SweepStage", "is_active", "is_sweep", "level_preset",
           "parse_sweep_id", "simulate_test", "stage_values", "sweep_benchmark", "sweep_id", "sweep_ids"]


def row_keys(scenes: SceneSet) -> np.ndarray:
    """[rows] uint64: who a test row is, the same at every level of a sweep.

    A row is one person in one window of one observer; its clean 20 steps (`all_pred`: the
    clean past and future, which no noise stage touches) and its agent id name it, and its
    observer's clean path (the scene's ego row) names the observer. Levels keep or drop
    rows (a person seen 3 times or not), so paired comparisons match rows by these keys.
    """
    import hashlib

    from egotraj_bench.data.scenes import COL_ID

    clean = np.ascontiguousarray(np.asarray(scenes.all_pred[..., :2], dtype=np.float64))
    ids = np.asarray(scenes.all_obs[:, 0, COL_ID], dtype=np.float64)
    ego = np.zeros(len(clean), dtype=np.int64)
    for start, end in np.asarray(scenes.seq_start_end):
        rows = np.arange(start, end)
        ego[rows] = rows[np.asarray(scenes.is_ego)[rows]][-1] if np.asarray(scenes.is_ego)[rows].any() else start
    keys = np.empty(len(clean), dtype=np.uint64)
    for i in range(len(clean)):
        digest = hashlib.blake2b(clean[i].tobytes() + ids[i].tobytes() + clean[ego[i]].tobytes(), digest_size=8)
        keys[i] = np.frombuffer(digest.digest(), dtype=np.uint64)[0]
    return keys
