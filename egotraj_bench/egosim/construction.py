"""T2FPV's construction of ego-view scenes: every agent of a window an observer.

T2FPV (`vrnntools/utils/datasets/fpv_dataset.py`, `FPVDataset.__init__`, `_balance_locs`,
`_get_detections`; settings in `config/fpv_det_train/base_config.json`) builds its data so:

- windows: Social-GAN's sliding 20-step windows at stride 1; an agent belongs to a window
  when present in all 20 steps, and a window is used when at least `min_agents` = 2 agents
  do (`n_agents >= min_agents`);
- observers: every agent of a used window is the ego of its own scene, whether it sees
  anybody or not (its row comes first there, and its scene may hold only that row);
- kept agents: the other agents present in all 20 steps whose mask covers at least
  `vis_ratio` = 100 pixels in at least `min_detection_len` = 3 of the 8 history frames;
  tracks with at least 3 detections are matched to them by Hungarian assignment;
- train and val keep `factor` = 0.15 of the split's observer scenes, balanced per location
  (eth, hotel, univ, zara): the locations, smallest first, each get up to an equal share of
  what is left; windows are drawn in random order, whole, while the location's quota is not
  exceeded (so it may overshoot by one window); test keeps everything.

Here the EgoSim pipeline supplies the camera, detections and tracks (`ObserverRun`), the
ego row goes last as everywhere in egotraj-bench, and the random draws are our own
(`numpy.random.default_rng`), so the windows drawn differ from T2FPV's, not the rule.
"""

from __future__ import annotations

import zlib
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np

from egotraj_bench.data.scenes import OBS_LEN, SEQ_LEN
from egotraj_bench.egosim.presets import Preset
from egotraj_bench.egosim.recording import Recording
from egotraj_bench.egosim.writer import SceneRows

MIN_AGENTS = 2  # agents present throughout a window for it to be used
MIN_SEEN_FRAMES = 3  # T2FPV min_detection_len
MIN_VISIBLE_PX = 100.0  # T2FPV vis_ratio (mask pixels)
TRAIN_FACTOR = 0.15  # T2FPV balance factors: train 0.15, val 0.15, test 1

# T2FPV's input_loc (vrnntools/utils/cache_fpv.py): the location of each source file.
LOCATIONS = {"biwi_eth": "eth", "biwi_hotel": "hotel", "students001": "univ", "students003": "univ",
             "uni_examples": "univ", "crowds_zara01": "zara", "crowds_zara02": "zara", "crowds_zara03": "zara"}

Window = tuple[int, int]  # (observer column, start step)


def location_of(recording_name: str) -> str:
    """The location of a Social-GAN split file (`crowds_zara02_train` -> `zara`)."""
    for stem in sorted(LOCATIONS, key=len, reverse=True):
        if recording_name.startswith(stem):
            return LOCATIONS[stem]
    return recording_name


def full_presence(recording: Recording) -> np.ndarray:
    """[W, P] whether person p is present in all 20 steps of the window starting at w."""
    present = np.isfinite(recording.positions[..., 0])
    if recording.num_steps < SEQ_LEN:
        return np.zeros((0, recording.num_people), dtype=bool)
    counts = np.vstack([np.zeros((1, present.shape[1]), int), np.cumsum(present, axis=0)])
    return (counts[SEQ_LEN:] - counts[:-SEQ_LEN]) == SEQ_LEN


def used_windows(recording: Recording, stride: int = 1, min_agents: int = MIN_AGENTS) -> dict[int, np.ndarray]:
    """Start step -> observer columns (everyone present throughout) of every used window."""
    full = full_presence(recording)
    out = {}
    for start in range(0, full.shape[0], stride):
        people = np.flatnonzero(full[start])
        if len(people) >= min_agents:
            out[start] = people
    return out


def balance(windows: Sequence[tuple[str, int, int]], factor: float, rng: np.random.Generator,
            max_scenes: int = 1_000_000) -> np.ndarray:
    """Indices (sorted) of the windows T2FPV keeps; `windows` are (location, start, observers).

    Quotas: `factor` of all observer scenes, split over locations smallest first, each
    getting at most an equal share of what is left. Windows are then taken in random order
    while their location's remaining quota is not negative.
    """
    if not windows:
        return np.zeros(0, dtype=np.int64)
    locations = np.array([w[0] for w in windows])
    agents = np.array([w[2] for w in windows], dtype=np.int64)
    desired = min(float(max_scenes), float(agents.sum()) * factor)
    available = {loc: int(agents[locations == loc].sum()) for loc in np.unique(locations)}
    quota: dict[str, float] = {}
    for i, loc in enumerate(sorted(available, key=lambda name: (available[name], name))):
        share = desired // (len(available) - i)
        quota[loc] = min(share, available[loc])
        desired -= quota[loc]
    keep = []
    for index in rng.permutation(len(windows)):
        loc = locations[index]
        if quota[loc] >= 0:
            quota[loc] -= agents[index]
            keep.append(int(index))
    return np.sort(np.asarray(keep, dtype=np.int64))


def split_rng(seed: int, *names: str) -> np.random.Generator:
    """The generator of one subsampling draw (e.g. fold and split)."""
    return np.random.default_rng([int(seed), *(zlib.crc32(name.encode()) for name in names), 3])


def seen_agents(run, start: int, min_frames: int = MIN_SEEN_FRAMES, min_px: float = MIN_VISIBLE_PX) -> np.ndarray:
    """Run columns T2FPV keeps for this observer and window.

    Present in all 20 steps, and in view with at least `min_px` visible pixels in at least
    `min_frames` history steps.
    """
    w = start - run.first
    present = np.isfinite(run.people[w:w + SEQ_LEN, :, 0]).all(axis=0)
    visible = run.in_view[w:w + OBS_LEN] & (run.visible_px[w:w + OBS_LEN] >= min_px)
    return np.flatnonzero(present & (visible.sum(axis=0) >= min_frames))


@dataclass(frozen=True)
class ObserverJob:
    """The windows of some observers of one recording, to simulate in one process."""

    recording: Recording
    preset: Preset
    seed: int
    windows: Mapping[int, tuple[int, ...]]  # observer column -> starts
    reference: Preset | None = None  # a severity sweep's base preset, whose random streams are kept


def run_job(job: ObserverJob) -> list[tuple[int, int, SceneRows]]:
    """(observer, start, scene) of every window of the job; every window yields a scene.

    The random streams are those of `pipeline.simulate_recording`, so an observer's noise
    is the same as in the v0 benchmarks.
    """
    from egotraj_bench.egosim.camera import body_sizes
    from egotraj_bench.egosim.pipeline import (
        _STREAM_BODIES,
        ObserverRun,
        Stages,
        identity_vectors,
        stream,
    )

    recording, preset = job.recording, job.preset
    bodies = stream(job.seed, recording.name, _STREAM_BODIES)
    radius, height = body_sizes(recording.num_people, preset.body, bodies)
    appearance = identity_vectors(recording.num_people, preset.detector.appearance_dim, bodies)
    out = []
    for observer in sorted(job.windows):
        run = ObserverRun(recording, observer, preset, Stages(), job.seed, radius, height, appearance,
                          reference=job.reference)
        for start in sorted(job.windows[observer]):
            scene = run.scene(start, candidates=seen_agents(run, start), keep_alone=True)
            out.append((observer, start, scene))
    return out


def split_jobs(recording: Recording, preset: Preset, seed: int, windows: Mapping[int, Sequence[int]],
               chunks: int, reference: Preset | None = None) -> list[ObserverJob]:
    """The observers of a recording in `chunks` jobs of about equal work (window count)."""
    observers = sorted(windows)
    weight = np.cumsum([len(windows[o]) + 20 for o in observers])  # a run costs about 20 windows
    part = np.minimum((weight - 1) * chunks // max(int(weight[-1]), 1), chunks - 1) if observers else []
    jobs = []
    for c in range(chunks):
        chosen = [o for o, p in zip(observers, part, strict=True) if p == c]
        if chosen:
            jobs.append(ObserverJob(recording, preset, seed, {o: tuple(windows[o]) for o in chosen}, reference))
    return jobs


def run_jobs(jobs: Sequence[ObserverJob], workers: int) -> list[list[tuple[int, int, SceneRows]]]:
    """Every job's scenes, in job order, on `workers` processes (1: in this process)."""
    if workers <= 1 or len(jobs) <= 1:
        return [run_job(job) for job in jobs]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(run_job, jobs))
