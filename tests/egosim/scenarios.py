"""Small synthetic recordings for the EgoSim tests (and a stand-in for the crowd module)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from egotraj_bench.egosim.recording import Recording


def line(start: tuple[float, float], velocity: tuple[float, float], steps: int, dt: float = 0.4,
         first: int = 0, total: int | None = None) -> np.ndarray:
    """A straight walk [total, 2] starting at step `first`, NaN outside its `steps` steps."""
    total = first + steps if total is None else total
    path = np.full((total, 2), np.nan)
    t = np.arange(steps)[:, None] * dt
    path[first:first + steps] = np.asarray(start) + t * np.asarray(velocity)
    return path


def recording(people: list[np.ndarray], robot: np.ndarray | None = None, name: str = "test") -> Recording:
    positions = np.stack(people, axis=1).astype(np.float64)
    return Recording(name=name, positions=positions, person_ids=np.arange(positions.shape[1], dtype=np.int64),
                     robot=robot)


def standing_robot(steps: int, at: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """A robot that never moves: its camera keeps the default heading, +x."""
    return np.tile(np.asarray(at, dtype=np.float64), (steps, 1))


def walkers(num_people: int, steps: int, seed: int, size: tuple[float, float] = (14.0, 10.0)) -> Recording:
    """People crossing a hall on straight lines, each for a random stretch, and a robot."""
    rng = np.random.default_rng(seed)
    people = []
    for _ in range(num_people):
        length = int(rng.integers(25, 60))
        first = int(rng.integers(0, max(steps - length, 1)))
        start = rng.uniform((0, 0), size)
        angle = rng.uniform(0, 2 * np.pi)
        speed = rng.uniform(0.8, 1.5)
        path = line(tuple(start), (speed * np.cos(angle), speed * np.sin(angle)), min(length, steps - first),
                    first=first, total=steps)
        people.append(path)
    phase = (0.2 * np.arange(steps)) % 20.0  # 0.5 m/s, back and forth along y = 5
    robot = np.stack([2.0 + np.abs(phase - 10.0), np.full(steps, 5.0)], axis=1)
    return recording(people, robot, name=f"walkers-{seed}")


def fake_crowd(seed: int = 0, steps: int = 120, num_people: int = 30) -> SimpleNamespace:
    """Something shaped like `egosim.crowd.CrowdRecording`: positions, robot, obstacles, dt."""
    rec = walkers(num_people, steps, seed)
    obstacles = SimpleNamespace(circles=np.array([[7.0, 3.0, 0.35]]), rectangles=np.array([[9.0, 6.0, 10.5, 6.5]]))
    return SimpleNamespace(positions=rec.positions, robot=rec.robot, dt=0.4, obstacles=obstacles)
