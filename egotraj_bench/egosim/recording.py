"""Clean continuous trajectories of one recording: what the simulator turns into noise.

A `Recording` is a dense table, step x person, of ground positions at a fixed time step
(0.4 s, 2.5 Hz), NaN while a person is absent; optionally the path of a robot observer
and the pedestrians to use as observers. Tracking needs continuous tracks, which is why
the simulator reads recordings, not pre-cut 20-step windows.

Sources: a Social-GAN text table (frames put on a regular grid, so a gap in the frame
ids is a gap in time), a synthetic crowd (`egosim.crowd`), or the clean part of an L2
file (each scene a 20-step recording of its own, its ego row as the robot).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from egotraj_bench.data.eth_ucy import read_trajectory_file
from egotraj_bench.data.scenes import SceneSet

STEP_SECONDS = 0.4


@dataclass(frozen=True, eq=False)
class StaticObstacles:
    """Things that hide people but are never detected: pillars and benches/kiosks."""

    circles: np.ndarray  # [M, 3] x, y, radius
    rectangles: np.ndarray  # [R, 4] xmin, ymin, xmax, ymax (axis aligned)
    circle_height: float = 3.0  # m: pillars reach above the image
    rectangle_height: float = 0.9  # m: benches hide legs, so boxes lose their bottom

    @property
    def count(self) -> int:
        return int(len(self.circles) + len(self.rectangles))


@dataclass(frozen=True, eq=False)
class Recording:
    """Clean trajectories of one recording on a regular time grid."""

    name: str  # seeds the noise, so it must be stable (e.g. the file stem)
    positions: np.ndarray  # [T, P, 2] float64 metres, NaN where absent
    person_ids: np.ndarray  # [P] int64
    dt: float = STEP_SECONDS
    robot: np.ndarray | None = None  # [T, 2] path of a robot observer, NaN where absent
    robot_heading: np.ndarray | None = None  # [T] where the robot's camera faces; None: from its path
    obstacles: StaticObstacles | None = None
    observers: np.ndarray | None = None  # person columns that may observe (every-agent); None: all
    frame_ids: np.ndarray | None = None  # [T] original frame ids, for reference

    @property
    def num_steps(self) -> int:
        return int(self.positions.shape[0])

    @property
    def num_people(self) -> int:
        return int(self.positions.shape[1])

    def with_observers(self, observers: np.ndarray | None) -> Recording:
        return replace(self, observers=None if observers is None else np.asarray(observers, dtype=np.int64))


def recording_from_table(table: np.ndarray, name: str, dt: float = STEP_SECONDS) -> Recording:
    """A Social-GAN table (rows `frame ped x y`) on the grid of its smallest frame step."""
    frames = np.unique(table[:, 0])
    step = float(np.min(np.diff(frames))) if len(frames) > 1 else 1.0
    grid_pos = np.rint((table[:, 0] - frames[0]) / step).astype(np.int64)
    num_steps = int(grid_pos.max(initial=-1)) + 1
    peds, ped_index = np.unique(table[:, 1], return_inverse=True)
    positions = np.full((num_steps, len(peds), 2), np.nan)
    positions[grid_pos, ped_index] = table[:, 2:4]
    frame_ids = frames[0] + step * np.arange(num_steps)
    return Recording(name=name, positions=positions, person_ids=peds.astype(np.int64), dt=dt,
                     frame_ids=frame_ids)


def recording_from_file(path: str | os.PathLike, dt: float = STEP_SECONDS) -> Recording:
    """One Social-GAN `.txt` file; the recording is named after the file stem."""
    path = Path(path)
    return recording_from_table(read_trajectory_file(path), path.stem, dt)


def recording_from_crowd(crowd: Any, name: str) -> Recording:
    """A synthetic crowd (`egosim.crowd.CrowdRecording`).

    Uses `positions` [T, P, 2] and `robot` [T, 2], and where present `robot_heading` [T],
    `dt` and `obstacles` (with `circles` [M, 3] and `rectangles` [R, 4]).
    """
    positions = np.asarray(crowd.positions, dtype=np.float64)
    robot = getattr(crowd, "robot", None)
    heading = getattr(crowd, "robot_heading", None)
    dt = float(getattr(crowd, "dt", STEP_SECONDS))
    found = getattr(crowd, "obstacles", None)
    obstacles = None
    if found is not None and hasattr(found, "circles"):
        obstacles = StaticObstacles(np.asarray(found.circles, dtype=np.float64).reshape(-1, 3),
                                    np.asarray(getattr(found, "rectangles", np.zeros((0, 4))),
                                               dtype=np.float64).reshape(-1, 4))
    return Recording(name=name, positions=positions, person_ids=np.arange(positions.shape[1], dtype=np.int64),
                     dt=dt, robot=None if robot is None else np.asarray(robot, dtype=np.float64),
                     robot_heading=None if heading is None else np.asarray(heading, dtype=np.float64),
                     obstacles=obstacles)


def recordings_from_scenes(scenes: SceneSet, name: str) -> list[Recording]:
    """The clean part (`all_pred`) of an L2 split: one 20-step recording per scene.

    A scene's ego row (`is_ego`) becomes the robot observer; scenes without one use every
    agent as an observer.
    """
    out = []
    ids = scenes.all_pred[:, 0, -1].astype(np.int64)
    for s, (start, end) in enumerate(scenes.seq_start_end):
        rows = np.arange(start, end)
        ego = rows[scenes.is_ego[rows]]
        people = rows[~scenes.is_ego[rows]]
        positions = np.transpose(scenes.all_pred[people, :, :2].astype(np.float64), (1, 0, 2))
        robot = scenes.all_pred[ego[0], :, :2].astype(np.float64) if len(ego) else None
        out.append(Recording(name=f"{name}/{s}", positions=positions, person_ids=ids[people], robot=robot))
    return out
