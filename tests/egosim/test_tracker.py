"""Tracker: clean tracks stay whole; crossings make identity switches, perfect association none."""

from __future__ import annotations

import numpy as np

from egotraj_bench.egosim.detector import Detections
from egotraj_bench.egosim.pipeline import ROBOT, ObserverRun, Stages, simulate
from egotraj_bench.egosim.presets import get_preset
from egotraj_bench.egosim.tracker import TrackerConfig, track

from .scenarios import line, recording, standing_robot


def detections_of(paths: list[np.ndarray]) -> tuple[Detections, np.ndarray]:
    steps = len(paths[0])
    step = np.repeat(np.arange(steps), len(paths))
    person = np.tile(np.arange(len(paths)), steps)
    positions = np.stack(paths, axis=1).reshape(-1, 2)
    keep = np.isfinite(positions).all(axis=1)
    det = Detections(step[keep], person[keep], np.zeros((keep.sum(), 4)), np.ones(keep.sum()))
    return det, positions[keep]


def test_parallel_walkers_keep_their_tracks():
    a = line((0.0, 0.0), (1.2, 0.0), 30)
    b = line((0.0, 0.7), (1.2, 0.0), 30)
    det, pos = detections_of([a, b])
    out = track(det, pos, np.full(len(det), 5.0), 0.4, TrackerConfig())
    assert out.num_tracks == 2
    for person in (0, 1):
        assert len(np.unique(out.track[det.person == person])) == 1


def test_tracks_start_after_n_init_hits_and_end_after_max_age_misses():
    a = line((0.0, 0.0), (1.0, 0.0), 20)
    a[8:13] = np.nan  # five missed steps: longer than max_age
    det, pos = detections_of([a])
    out = track(det, pos, np.full(len(det), 5.0), 0.4, TrackerConfig(max_age=3))
    assert out.num_tracks == 2


def crossing_recording(pairs: int = 6) -> tuple:
    """A standing robot watching pairs of people cross in front of it, close in the image."""
    steps = 40 * pairs
    people = []
    for k in range(pairs):
        first = 40 * k
        depth = 5.0 + 0.5 * k
        people.append(line((depth, -3.0), (0.0, 1.3), 36, first=first, total=steps))
        people.append(line((depth + 0.6, 3.0), (0.0, -1.3), 36, first=first, total=steps))
    return recording(people, standing_robot(steps), name="crossings"), steps


def motion_only():
    return get_preset("tbd-like", **{"tracker.appearance_weight": 0.0, "detector.false_positive_rate": 0.0})


def mixed_tracks(run: ObserverRun) -> int:
    sources = [np.unique(s[s >= 0]) for s in run.track_source]
    return sum(len(s) > 1 for s in sources)


def test_crossings_produce_identity_switches_and_perfect_association_none():
    rec, _ = crossing_recording()
    preset = motion_only()
    radius, height = np.full(rec.num_people, 0.25), np.full(rec.num_people, 1.7)
    tracked = ObserverRun(rec, ROBOT, preset, Stages(), 0, radius, height)
    assert mixed_tracks(tracked) >= 1
    oracle = ObserverRun(rec, ROBOT, preset, Stages(tracker=False), 0, radius, height)
    assert mixed_tracks(oracle) == 0
    # The same shows in the per-row labels of the written scenes.
    assert simulate(rec, preset, 0).strata["id_switch"].any()
    assert not simulate(rec, preset, 0, Stages(tracker=False)).strata["id_switch"].any()


def test_perfect_association_is_one_track_per_person():
    a, b = line((0.0, 0.0), (1.0, 0.0), 10), line((0.0, 0.3), (1.0, 0.0), 10)
    det, pos = detections_of([a, b])
    out = track(det, pos, np.ones(len(det)), 0.4, TrackerConfig(), perfect_association=True)
    np.testing.assert_array_equal(out.track, det.person)
