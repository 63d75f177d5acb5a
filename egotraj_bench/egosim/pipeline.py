"""The simulator end to end: clean recordings in, noisy L2 scenes out.

For every observer of a recording (the robot, or each pedestrian in turn), over the
observer's whole presence: pose -> full-body image boxes -> visibility -> detections ->
ground points through the believed camera and pose -> tracks. Then every 20-step window
in which the observer is present becomes a scene: its clean agents (present in all 20
steps) are matched to the tracks, validated and filled; the observer's own row goes last,
clean and fully valid.

Every stage can be switched off (`Stages`); with all of them off the history equals the
clean past and every step is valid. Randomness comes from `numpy.random.default_rng`
seeded with (seed, recording name, stream, observer), so a scene's noise does not depend
on which other recordings or observers were simulated, or in which order.
"""

from __future__ import annotations

import copy
import dataclasses
import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from egotraj_bench.data.scenes import OBS_LEN, SEQ_LEN, SceneSet
from egotraj_bench.egosim.backproject import (
    believed_camera,
    localise,
    no_drift,
    odometry_drift,
    range_noise_field,
)
from egotraj_bench.egosim.camera import (
    Camera,
    ImageBoxes,
    back_project_to_ground,
    body_sizes,
    obstacle_boxes,
    person_boxes,
)
from egotraj_bench.egosim.detector import Detections, detect, perfect_detections
from egotraj_bench.egosim.matching import NO_DETECTION, match_window
from egotraj_bench.egosim.observer import ObserverPose, observer_pose
from egotraj_bench.egosim.presets import Preset, get_preset
from egotraj_bench.egosim.recording import Recording
from egotraj_bench.egosim.tracker import track
from egotraj_bench.egosim.visibility import compute_visibility, everyone_visible
from egotraj_bench.egosim.writer import LABELS, SceneRows, build_scene_set, ego_labels

ROBOT = -1  # observer key (and agent id) of a recording's robot
_STREAM_BODIES, _STREAM_RUN, _STREAM_SUBSAMPLE = 0, 1, 2


@dataclass(frozen=True)
class Stages:
    """Which stages run. Off means ideal: see each field."""

    camera: bool = True  # off: ideal pinhole, no lens distortion
    visibility: bool = True  # off: everyone present is in view and fully visible
    detector: bool = True  # off: every visible person detected, exact full-body box, no false positives
    backproject: bool = True  # off: detections sit exactly on the true positions
    tracker: bool = True  # off: perfect association (one track per true person)
    matching: bool = True  # off: tracks picked by true identity, validity = has a detection

    @classmethod
    def all_off(cls) -> Stages:
        return cls(**{f.name: False for f in dataclasses.fields(cls)})

    @classmethod
    def only(cls, *names: str) -> Stages:
        """Just the named stages on."""
        unknown = set(names) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise KeyError(f"unknown stages {sorted(unknown)}")
        return cls(**{f.name: f.name in names for f in dataclasses.fields(cls)})


@dataclass(frozen=True, eq=False)
class SceneIndex:
    """Where each simulated scene comes from (one entry per scene)."""

    recording: np.ndarray  # [S] recording names
    observer: np.ndarray  # [S] observer id (-1: robot)
    start: np.ndarray  # [S] first step of the window in its recording


def stream(seed: int, name: str, kind: int, key: int = 0) -> np.random.Generator:
    """The random generator of one (seed, recording, stream, observer)."""
    return np.random.default_rng([int(seed), zlib.crc32(name.encode()), kind, int(key) + 1])


def simulate(tracks: Recording | Sequence[Recording], preset: str | Preset = "tbd-like", seed: int = 0,
             stages: Stages | None = None, keep_fraction: float = 1.0) -> SceneSet:
    """Simulated ego-view scenes of clean recordings (see the module docstring)."""
    return simulate_with_index(tracks, preset, seed, stages, keep_fraction)[0]


def simulate_with_index(tracks: Recording | Sequence[Recording], preset: str | Preset = "tbd-like",
                        seed: int = 0, stages: Stages | None = None,
                        keep_fraction: float = 1.0) -> tuple[SceneSet, SceneIndex]:
    """`simulate`, plus where every scene comes from (to split a recording by time).

    `keep_fraction` < 1 keeps that share of each recording's candidate windows, drawn at
    random per recording (balanced per location when a recording is a location's file).
    """
    preset = get_preset(preset)
    stages = stages or Stages()
    recordings = [tracks] if isinstance(tracks, Recording) else list(tracks)
    rows: list[SceneRows] = []
    keys: list[tuple[int, int, int]] = []  # (recording position, start, observer): chronological order
    for position, recording in enumerate(recordings):
        for observer, start, scene in simulate_recording(recording, preset, seed, stages, keep_fraction):
            rows.append(scene)
            keys.append((position, start, observer))
    provenance: dict[str, Any] = {"simulator": "egosim", "preset": preset.name, "preset_version": preset.version,
                                  "preset_tag": preset.tag, "seed": int(seed),
                                  "stages": dataclasses.asdict(stages), "keep_fraction": keep_fraction,
                                  "camera": {"hfov_deg": preset.camera.hfov_deg,
                                             "max_range": preset.visibility.max_range}}
    if preset.overrides:
        provenance["overrides"] = dict(preset.overrides)
    order = sorted(range(len(rows)), key=keys.__getitem__)
    scenes = build_scene_set([rows[i] for i in order], provenance)
    index = SceneIndex(
        recording=np.asarray([recordings[keys[i][0]].name for i in order], dtype=object),
        observer=np.asarray([keys[i][2] for i in order], dtype=np.int64),
        start=np.asarray([keys[i][1] for i in order], dtype=np.int64),
    )
    return scenes, index


def observer_mode(recording: Recording, preset: Preset) -> str:
    mode = preset.observer.mode
    if mode == "auto":
        return "robot" if recording.robot is not None else "every-agent"
    if mode == "robot" and recording.robot is None:
        raise ValueError(f"preset {preset.name} wants a robot observer, but recording {recording.name} has none")
    return mode


def candidate_windows(recording: Recording, mode: str, stride: int) -> list[tuple[int, int]]:
    """(observer, start) of every window with the observer and one other agent present throughout."""
    present = np.isfinite(recording.positions[..., 0])  # [T, P]
    steps = recording.num_steps
    if steps < SEQ_LEN:
        return []
    counts = np.vstack([np.zeros((1, present.shape[1]), int), np.cumsum(present, axis=0)])
    full = (counts[SEQ_LEN:] - counts[:-SEQ_LEN]) == SEQ_LEN  # [W, P]
    starts = np.arange(0, steps - SEQ_LEN + 1)
    on_stride = (starts % stride) == 0
    if mode == "robot":
        robot_ok = np.isfinite(recording.robot[:, 0]).astype(int)
        rc = np.concatenate([[0], np.cumsum(robot_ok)])
        robot_full = (rc[SEQ_LEN:] - rc[:-SEQ_LEN]) == SEQ_LEN
        ok = robot_full & (full.sum(axis=1) >= 1) & on_stride
        return [(ROBOT, int(w)) for w in np.flatnonzero(ok)]
    allowed = np.ones(present.shape[1], dtype=bool)
    if recording.observers is not None:
        allowed[:] = False
        allowed[recording.observers] = True
    others = full.sum(axis=1, keepdims=True) - full  # agents besides the observer
    ok = full & (others >= 1) & allowed[None, :] & on_stride[:, None]
    windows, people = np.nonzero(ok)
    return sorted(zip(people.tolist(), windows.tolist(), strict=True))


def simulate_recording(recording: Recording, preset: Preset, seed: int, stages: Stages,
                       keep_fraction: float = 1.0) -> list[tuple[int, int, SceneRows]]:
    """(observer, start, scene) for the kept windows of one recording."""
    mode = observer_mode(recording, preset)
    windows = candidate_windows(recording, mode, preset.scenes.stride)
    if keep_fraction < 1.0 and windows:
        rng = stream(seed, recording.name, _STREAM_SUBSAMPLE)
        count = int(round(keep_fraction * len(windows)))
        chosen = np.sort(rng.choice(len(windows), size=count, replace=False))
        windows = [windows[i] for i in chosen]
    return simulate_windows(recording, windows, preset, seed, stages)


def simulate_windows(recording: Recording, windows: list[tuple[int, int]], preset: Preset, seed: int,
                     stages: Stages, reference: Preset | None = None) -> list[tuple[int, int, SceneRows]]:
    """(observer, start, scene) of the given (observer, start) windows of one recording, one
    observer run per observer; `reference` is the stream reference of a severity sweep."""
    bodies = stream(seed, recording.name, _STREAM_BODIES)
    radius, height = body_sizes(recording.num_people, preset.body, bodies)
    appearance = identity_vectors(recording.num_people, preset.detector.appearance_dim, bodies)
    by_observer: dict[int, list[int]] = {}
    for observer, start in windows:
        by_observer.setdefault(observer, []).append(start)
    out = []
    for observer, starts in by_observer.items():
        run = ObserverRun(recording, observer, preset, stages, seed, radius, height, appearance, reference=reference)
        for start in starts:
            scene = run.scene(start)
            if scene is not None:
                out.append((observer, start, scene))
    return out


def identity_vectors(count: int, dim: int, rng: np.random.Generator) -> np.ndarray | None:
    """A random unit appearance vector per person (None when `dim` is 0)."""
    if dim <= 0:
        return None
    vectors = rng.standard_normal((count, dim))
    return vectors / np.linalg.norm(vectors, axis=1, keepdims=True)


def compact_slots(present: np.ndarray) -> np.ndarray:
    """[T, Q] columns of the people present at each step (Q = most at once), -1 padding."""
    order = np.argsort(~present, axis=1, kind="stable")
    width = max(int(present.sum(axis=1).max(initial=0)), 1) if present.shape[1] else 0
    order = order[:, :width]
    return np.where(np.take_along_axis(present, order, axis=1), order, -1)


def scatter_slots(values: np.ndarray, slot_col: np.ndarray, count: int) -> np.ndarray:
    """Slot values [T, Q] back to a dense [T, P] array (False/0 where nobody is)."""
    dense = np.zeros((slot_col.shape[0], count), dtype=values.dtype)
    t, q = np.nonzero(slot_col >= 0)
    dense[t, slot_col[t, q]] = values[t, q]
    return dense


def _to_columns(det: Detections, slot_col: np.ndarray) -> Detections:
    """Detections with slot indices turned into run columns (-1 stays a false positive)."""
    real = det.person >= 0
    mapped = np.full(len(det), -1, dtype=np.int64)
    mapped[real] = slot_col[det.step[real], det.person[real]]
    return dataclasses.replace(det, person=mapped)


def shared_range_draws(det: Detections, reference: Detections, steps: int, correlation: float,
                       rng: np.random.Generator) -> np.ndarray:
    """Range-noise draws [D] of `det` that are the `reference` run's wherever it has them.

    The shared stream advances exactly as in the reference run (its detections' draws). A
    person's correlated series is the reference's; an uncorrelated draw follows its
    (step, person) detection; false positives take the reference's in order. Draws the
    reference lacks (a person it never detected, an extra false positive) come from a copy
    of the stream taken after it, so they never shift anything else.
    """
    independent, field = range_noise_field(reference.step, reference.person, steps, correlation, rng)
    extra = copy.deepcopy(rng)  # an independent twin: the same numbers from here on
    out = extra.standard_normal(len(det))  # the fallback of every detection the reference lacks
    real = det.person >= 0
    if field is not None:
        known = real & (det.person < field.shape[1])
        out[known] = field[det.step[known], det.person[known]]
    else:
        ref_real = np.flatnonzero(reference.person >= 0)
        lookup = {(int(t), int(p)): i for i, t, p in zip(ref_real, reference.step[ref_real],
                                                        reference.person[ref_real], strict=True)}
        for i in np.flatnonzero(real):
            j = lookup.get((int(det.step[i]), int(det.person[i])))
            if j is not None:
                out[i] = independent[j]
    ref_fake = np.flatnonzero(reference.person < 0)
    fake = np.flatnonzero(~real)
    shared = min(len(ref_fake), len(fake))
    out[fake[:shared]] = independent[ref_fake[:shared]]
    return out


def _mixes_people(source: np.ndarray) -> np.ndarray:
    """[A] whether a row's detections [A, 8] (person columns, < 0: none or false positive)
    come from more than one person: its smallest and largest person differ."""
    real = source >= 0
    lowest = np.where(real, source, np.iinfo(np.int64).max).min(axis=1, initial=np.iinfo(np.int64).max)
    highest = np.where(real, source, -1).max(axis=1, initial=-1)
    return real.any(axis=1) & (lowest != highest)


class ObserverRun:
    """Everything one observer perceives over its presence, and its scenes."""

    def __init__(self, recording: Recording, observer: int, preset: Preset, stages: Stages, seed: int,
                 radius: np.ndarray, height: np.ndarray, appearance: np.ndarray | None = None,
                 reference: Preset | None = None):
        """`reference`: the preset whose random streams this run keeps (a severity sweep's
        base, see `egosim.sweeps`): its detector runs first on the shared stream, this
        preset's from the same stream state, and the range noise is the reference's."""
        self.recording = recording
        self.observer = observer
        self.preset = preset
        self.stages = stages
        dt = recording.dt
        path_full = recording.robot if observer == ROBOT else recording.positions[:, observer]
        present = np.flatnonzero(np.isfinite(path_full[:, 0]))
        self.first, self.last = int(present[0]), int(present[-1]) + 1
        span = slice(self.first, self.last)
        others = np.ones(recording.num_people, dtype=bool)
        if observer != ROBOT:
            others[observer] = False
        people = recording.positions[span]
        others &= np.isfinite(people[..., 0]).any(axis=0)
        self.columns = np.flatnonzero(others)  # recording columns of the people in this run
        self.people = people[:, self.columns]  # [T, P, 2]
        rng = stream(seed, recording.name, _STREAM_RUN, observer)
        known_heading = recording.robot_heading[span] if observer == ROBOT and recording.robot_heading is not None else None
        self.pose = observer_pose(path_full[span], dt, preset.observer, rng, heading=known_heading)
        camera = Camera.from_config(preset.camera, lens=stages.camera)
        # Work in a compact layout: per step, only the people present (slots), so long
        # recordings with many people over time stay cheap.
        present = np.isfinite(self.people[..., 0])
        relevant = self._could_be_seen(camera, present) if stages.visibility else present
        slot_col = compact_slots(relevant)  # [T, Q] run column of each slot, -1 if empty
        filled = slot_col >= 0
        safe = np.maximum(slot_col, 0)
        rows = np.arange(len(slot_col))[:, None]
        slot_people = np.where(filled[..., None], self.people[rows, safe], np.nan)
        boxes = None
        if stages.visibility or stages.detector or stages.backproject:
            run_radius, run_height = radius[self.columns], height[self.columns]
            boxes = person_boxes(slot_people, run_radius[safe], run_height[safe], self.pose.position,
                                 self.pose.heading, camera)
        if stages.visibility:
            vis = compute_visibility(boxes, camera.width, camera.height, preset.visibility,
                                     self._obstacle_boxes(camera))
        else:
            vis = everyone_visible(filled)
        slot_looks = None if appearance is None else appearance[self.columns][safe]
        reference_det = None
        if stages.detector and reference is not None:
            # Common random numbers: the reference's detector advances the shared stream as
            # the base run does; this preset's detector draws from a copy of the same state.
            own = copy.deepcopy(rng)
            reference_vis = vis
            if stages.visibility and reference.visibility != preset.visibility:
                reference_vis = compute_visibility(boxes, camera.width, camera.height, reference.visibility,
                                                   self._obstacle_boxes(camera))
            reference_det = _to_columns(detect(boxes, reference_vis, camera, self.pose.position, self.pose.heading,
                                               reference.detector, rng, slot_looks), slot_col)
            det = detect(boxes, vis, camera, self.pose.position, self.pose.heading, preset.detector, own, slot_looks)
        elif stages.detector:
            det = detect(boxes, vis, camera, self.pose.position, self.pose.heading, preset.detector, rng, slot_looks)
        else:
            det = perfect_detections(vis, boxes, slot_looks)
        det = _to_columns(det, slot_col)
        self.detections = det
        # Per-person labels back in the dense [T, P] layout.
        self.in_view = scatter_slots(vis.in_view, slot_col, self.people.shape[1])
        self.occluded = scatter_slots(vis.occluded, slot_col, self.people.shape[1])
        self.visible_px = scatter_slots(vis.visible_area, slot_col, self.people.shape[1])
        ground, distance = self._localise(det, camera, rng, reference_det)
        assignment = track(det, ground, distance, dt, preset.tracker, perfect_association=not stages.tracker)
        self._dense_tracks(det, ground, assignment.track, assignment.num_tracks)

    def _could_be_seen(self, camera: Camera, present: np.ndarray) -> np.ndarray:
        """[T, P] the `present` people within a cheap bound: ahead within the field of view
        (plus a margin) and range.

        Nobody outside it can be visible, nor hide anyone who is (they are farther away or
        off to the side), so the image stages skip them. Computed for present people only:
        a long recording has far more people than are there at any one step.
        """
        t, p = np.nonzero(present)
        offset = self.people[t, p] - self.pose.position[t]
        distance = np.hypot(offset[:, 0], offset[:, 1])
        angle = np.arctan2(offset[:, 1], offset[:, 0]) - self.pose.heading[t]
        angle = np.abs((angle + np.pi) % (2 * np.pi) - np.pi)
        half_width = np.arctan2(1.0, distance)
        near = (distance <= self.preset.visibility.max_range + 2.0) & (angle <= camera.hfov / 2 + 0.25 + half_width)
        out = np.zeros(present.shape, dtype=bool)
        out[t[near], p[near]] = True
        return out

    def _obstacle_boxes(self, camera: Camera) -> ImageBoxes | None:
        obstacles = self.recording.obstacles
        if obstacles is None or obstacles.count == 0:
            return None
        return obstacle_boxes(obstacles.circles, obstacles.rectangles, obstacles.circle_height,
                              obstacles.rectangle_height, self.pose.position, self.pose.heading, camera)

    def _localise(self, det: Detections, camera: Camera, rng: np.random.Generator,
                  reference: Detections | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Ground points of the detections; exact where the stage is off or no box exists.
        With the `reference` run's detections, the range noise draws are the reference's."""
        pose: ObserverPose = self.pose
        true_pos = np.full((len(det), 2), np.nan)
        real = det.person >= 0
        true_pos[real] = self.people[det.step[real], det.person[real]]
        distance = np.linalg.norm(true_pos - pose.position[det.step], axis=1)
        has_box = np.isfinite(det.box).all(axis=1)
        if self.stages.backproject:
            believed = believed_camera(camera, self.preset.backproject, rng)
            drift = odometry_drift(len(pose.heading), self.recording.dt, camera.pitch, self.preset.backproject, rng)
            draws = None
            if reference is not None:
                draws = shared_range_draws(det, reference, len(pose.heading),
                                           self.preset.backproject.range_noise_correlation, rng)
            ground, believed_distance = localise(det.bottom_centre, det.step, pose.position, pose.heading,
                                                 believed, drift, self.preset.backproject, rng,
                                                 box_height=det.box[:, 3] - det.box[:, 1], person=det.person,
                                                 range_draws=draws)
            use = has_box
            true_pos[use] = ground[use]
            distance[use] = believed_distance[use]
        else:
            # False positives still need a place: the true camera, exactly posed.
            fake = ~real & has_box
            if fake.any():
                drift = no_drift(len(pose.heading), camera.pitch)
                ground, _ = back_project_to_ground(det.bottom_centre[fake], pose.position[det.step[fake]],
                                                   pose.heading[det.step[fake]], camera, drift.pitch[det.step[fake]])
                true_pos[fake] = ground
                distance[fake] = np.linalg.norm(ground - pose.position[det.step[fake]], axis=1)
        return true_pos, distance

    def _dense_tracks(self, det: Detections, ground: np.ndarray, track_of: np.ndarray, count: int) -> None:
        steps = self.people.shape[0]
        self.track_pos = np.full((count, steps, 2), np.nan)
        self.track_source = np.full((count, steps), NO_DETECTION, dtype=np.int64)
        self.track_area = np.zeros((count, steps))
        self.track_pixels = np.full((count, steps, 2), np.nan)
        ok = (track_of >= 0) & np.isfinite(ground).all(axis=1)
        k, t = track_of[ok], det.step[ok]
        self.track_pos[k, t] = ground[ok]
        self.track_source[k, t] = det.person[ok]
        self.track_area[k, t] = det.visible_area[ok]
        self.track_pixels[k, t] = det.bottom_centre[ok]

    def scene(self, start: int, candidates: np.ndarray | None = None, keep_alone: bool = False) -> SceneRows | None:
        """The scene of the window starting at recording step `start` (None if no agent is kept).

        `candidates`: the run columns tracks may be matched to (default: everyone present
        during the history); `keep_alone`: an observer who keeps nobody still gets its own
        one-row scene (T2FPV's construction, `egosim.construction`).
        """
        preset, recording = self.preset, self.recording
        w = start - self.first
        full = slice(w, w + SEQ_LEN)
        hist = slice(w, w + OBS_LEN)
        if candidates is None:
            candidates = np.flatnonzero(np.isfinite(self.people[hist, :, 0]).any(axis=0))
        seen = np.isfinite(self.track_pos[:, hist, 0]).any(axis=1)
        match = match_window(self.track_pos[seen, hist], self.track_source[seen, hist],
                             self.track_area[seen, hist], self.track_pixels[seen, hist],
                             self.people[hist][:, candidates].transpose(1, 0, 2), candidates, recording.dt,
                             preset.matching, enabled=self.stages.matching)
        # Keep the matched people who are present through the whole window (Social-GAN rule).
        throughout = np.isfinite(self.people[full][:, candidates[match.agent], 0]).all(axis=0)
        kept = np.flatnonzero(throughout)
        agents = candidates[match.agent[kept]]  # run columns of the kept agents
        clean = self.people[full][:, agents].transpose(1, 0, 2)  # [A, 20, 2]
        offset = self.people[hist][:, agents] - self.pose.position[hist][:, None, :]
        mean_range = np.linalg.norm(offset, axis=-1).mean(axis=0)
        limit = max(preset.scenes.max_agents - 1, 0)
        nearest = np.sort(np.argsort(mean_range, kind="stable")[:limit])
        if len(nearest) < preset.scenes.min_agents and not keep_alone:
            return None
        ids = recording.person_ids[self.columns[agents[nearest]]]
        order = nearest[np.argsort(ids, kind="stable")]
        cols, ids = agents[order], recording.person_ids[self.columns[agents[order]]]
        history = match.history[kept[order]]
        valid = match.valid[kept[order]]
        source = match.source[kept[order]]
        pixels = match.pixels[kept[order]]
        true_hist = clean[order, :OBS_LEN]
        error = np.linalg.norm(history - true_hist, axis=-1)
        labels = {
            "occluded": self.occluded[hist][:, cols].sum(axis=0),
            "out_of_view": (~self.in_view[hist][:, cols]).sum(axis=0),
            "id_switch": _mixes_people(source),
            "loc_error": np.where(valid.any(axis=1), (error * valid).sum(axis=1) / np.maximum(valid.sum(axis=1), 1), 0.0),
            "range": mean_range[order],
        }
        ego_path = self.pose.position[full]
        ego_id = ROBOT if self.observer == ROBOT else int(recording.person_ids[self.observer])
        ego = ego_labels()
        return SceneRows(
            clean=np.concatenate([clean[order], ego_path[None]]),
            history=np.concatenate([history, ego_path[None, :OBS_LEN]]),
            pixels=np.concatenate([pixels, np.zeros((1, OBS_LEN, 2))]),
            valid=np.concatenate([valid, np.ones((1, OBS_LEN), dtype=bool)]),
            agent_id=np.concatenate([ids, [ego_id]]),
            is_ego=np.concatenate([np.zeros(len(ids), dtype=bool), [True]]),
            labels={name: np.concatenate([np.asarray(labels[name]), ego[name]]) for name in LABELS},
        )

