"""Social-force crowd simulator: the clean bird's-eye-view truth of `EgoSim-Crowd-v0`.

A rectangular hall (an indoor/campus space) has entries in its walls, pillars and benches.
People arrive at the entries, alone or in small groups, walk to an entry on another wall and
leave there; a robot walks between waypoints through the crowd. People follow the
Helbing-Molnar social-force model: a drive towards their preferred velocity, anisotropic
exponential repulsion from other people and the robot, repulsion from walls and obstacles,
cohesion within groups and a little noise. A simple look-ahead steers them around obstacles
and the robot, so nobody pushes against a bench for ever, and hard constraints keep bodies from
overlapping (the stiff contact force of the full model would need a far shorter step). The
robot keeps to its path and slows down or stops when someone is in its way (turning back if
blocked for long), so the camera module that later looks through its front camera sees a
robot-like ego motion.

Forces are computed over all present people at once with numpy broadcasting; only time (and
the rare arrival) is a Python loop. The default hall runs in about 3-4 s.

The same seed gives the same crowd on every machine. A crowd is chaotic: a last-bit difference
in one force (np.exp, np.sin or a BLAS product take CPU-specific code paths) grows within
minutes into other people in other places. So the simulator uses no BLAS products, and every
integration step ends by rounding the state (positions, velocities, the robot's heading and
speed) to a grid of 2^-16 m (15 micrometres), which erases such differences before they grow;
a difference survives only when a value lands within a last bit of a grid boundary (about
1e-10 per value and step).

    rec = generate_crowd(seed=0)
    rec.positions   # [T, P, 2] metres, NaN where person p is not in the hall
    rec.robot       # [T, 2]
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

Point = tuple[float, float]


@dataclass(frozen=True)
class CrowdConfig:
    """Every number of the simulation, so a benchmark version pins the whole crowd."""

    # Space and time.
    width: float = 20.0  # m, hall spans x in [0, width]
    height: float = 14.0  # m, y in [0, height]
    n_steps: int = 2250  # recorded steps (2250 x 0.4 s = 15 min)
    dt: float = 0.4  # s between recorded steps
    sim_dt: float = 0.1  # s, integration step; dt must be a multiple of it
    warmup_s: float = 40.0  # s simulated before recording, so the hall is already busy

    # Arrivals: people per second at the target population; the rate rises when the hall is
    # emptier and falls when fuller, which keeps the population near the target.
    arrival_rate: float = 1.1
    target_population: int = 14
    max_population: int = 24
    group_size_probs: tuple[float, float, float] = (0.6, 0.3, 0.1)  # arrivals of 1, 2, 3 people
    entries: tuple[Point, ...] = (
        (0.0, 7.0), (20.0, 7.0), (5.0, 0.0), (15.0, 0.0), (5.0, 14.0), (15.0, 14.0),
    )  # points on the walls
    entry_width: float = 2.0  # m, width of each doorway
    min_route_length: float = 12.0  # m, goal entries closer than this to the start are not used
    exit_radius: float = 0.6  # m, a person leaves once this close to the goal
    max_lifetime_s: float = 150.0  # s, safety net: people still inside after this leave

    # People.
    radius: float = 0.25  # m, body radius
    min_gap: float = 0.4  # m, centres never get closer than this (bodies touch)
    speed_mean: float = 1.3  # m/s, preferred speed ~ N(mean, std) clipped to [min, max]
    speed_std: float = 0.25
    speed_min: float = 0.6
    speed_max: float = 2.0
    max_speed_factor: float = 1.3  # speed cap as a multiple of the preferred speed
    tau: float = 0.5  # s, relaxation time towards the preferred velocity
    agent_strength: float = 2.0  # m/s^2, repulsion between people (and from the robot)
    agent_range: float = 0.3  # m
    anisotropy: float = 0.35  # weight of what is behind a person (1 = isotropic)
    obstacle_strength: float = 3.0  # m/s^2
    obstacle_range: float = 0.2  # m
    wall_strength: float = 3.0  # m/s^2
    wall_range: float = 0.2  # m
    group_strength: float = 1.5  # 1/s^2, spring towards the group centroid
    group_slack: float = 0.3  # m, distance to the centroid (per extra member) felt as no pull
    group_max_pull: float = 1.0  # m/s^2, well below the drive, so a group cannot pin itself
    group_repulsion: float = 0.3  # repulsion between members, as a fraction of agent_strength
    noise_std: float = 0.2  # m/s^2, random acceleration per integration step
    detour_lookahead: float = 5.0  # m, obstacles nearer than this on the way are walked around
    detour_margin: float = 0.3  # m, clearance kept when walking around

    # Static obstacles: pillars (x, y, r) and benches/kiosks (xmin, ymin, xmax, ymax).
    circles: tuple[tuple[float, float, float], ...] = (
        (6.5, 4.0, 0.35), (13.5, 4.0, 0.35), (6.5, 10.0, 0.35), (13.5, 10.0, 0.35),
    )
    rectangles: tuple[tuple[float, float, float, float], ...] = (
        (9.2, 6.75, 10.8, 7.25), (16.2, 10.2, 17.6, 11.4), (0.6, 2.5, 1.1, 4.1),
    )

    # The robot.
    robot_waypoints: tuple[Point, ...] = (
        (3.5, 3.0), (10.0, 2.5), (16.5, 3.0), (17.5, 7.0), (14.5, 12.0),
        (10.0, 11.5), (3.5, 10.0), (10.0, 5.0), (10.0, 9.0),
    )
    robot_speed: float = 0.9  # m/s when unobstructed
    robot_radius: float = 0.35  # m, how large people take it to be
    robot_accel: float = 1.0  # m/s^2, speed change limit
    robot_turn_rate: float = 1.5  # rad/s, heading change limit
    robot_stop_rate: float = 1.0 / 40.0  # random stops per second of walking
    robot_stop_duration: tuple[float, float] = (2.0, 6.0)  # s, uniform
    robot_slow_distance: float = 1.6  # m, starts slowing when someone is this close ahead
    robot_stop_distance: float = 0.6  # m, stands still when someone is this close ahead
    robot_lane_halfwidth: float = 0.6  # m, half width of the corridor it checks ahead
    robot_patience_s: float = 3.0  # s blocked by people before it gives up and picks a new goal

    def __post_init__(self) -> None:
        ratio = self.dt / self.sim_dt
        if self.sim_dt <= 0 or abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(f"dt={self.dt} must be a positive multiple of sim_dt={self.sim_dt}")
        if self.n_steps < 1:
            raise ValueError(f"n_steps must be at least 1, got {self.n_steps}")
        if abs(sum(self.group_size_probs) - 1.0) > 1e-9:
            raise ValueError(f"group_size_probs must sum to 1, got {self.group_size_probs}")
        if self.target_population < 1 or self.max_population < self.target_population:
            raise ValueError("need 1 <= target_population <= max_population")
        for x, y in self.entries:
            if not _on_border(x, y, self.width, self.height):
                raise ValueError(f"entry ({x}, {y}) is not on the hall's walls")
        for x, y in self.robot_waypoints:
            if not (0.0 < x < self.width and 0.0 < y < self.height):
                raise ValueError(f"robot waypoint ({x}, {y}) is outside the hall")
        if len(self.robot_waypoints) < 2:
            raise ValueError("the robot needs at least two waypoints")

    @property
    def substeps(self) -> int:
        """Integration steps per recorded step."""
        return int(round(self.dt / self.sim_dt))


def _on_border(x: float, y: float, width: float, height: float) -> bool:
    """Whether (x, y) lies on one of the four walls."""
    on_vertical = (x == 0.0 or x == width) and 0.0 <= y <= height
    on_horizontal = (y == 0.0 or y == height) and 0.0 <= x <= width
    return on_vertical or on_horizontal


@dataclass(frozen=True, eq=False)
class Obstacles:
    """Static obstacles; `signed_distance` is what tests and the camera's occlusion need."""

    circles: np.ndarray  # [M, 3] x, y, r
    rectangles: np.ndarray  # [R, 4] xmin, ymin, xmax, ymax (axis aligned)

    @classmethod
    def from_config(cls, config: CrowdConfig) -> Obstacles:
        circles = np.asarray(config.circles, dtype=np.float64).reshape(-1, 3)
        rectangles = np.asarray(config.rectangles, dtype=np.float64).reshape(-1, 4)
        return cls(circles=circles, rectangles=rectangles)

    @property
    def count(self) -> int:
        return len(self.circles) + len(self.rectangles)

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """Distance [..., M + R] from each point to each obstacle's surface (negative inside)."""
        points = np.asarray(points, dtype=np.float64)
        flat = points.reshape(-1, 2)
        dist, _ = self.distance_and_normal(flat)
        return dist.reshape(points.shape[:-1] + (self.count,))

    def distance_and_normal(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance [n, K] and outward unit normal [n, K, 2]; circles first."""
        # Circles.
        rel = points[:, None, :] - self.circles[None, :, :2]
        norm = np.hypot(rel[..., 0], rel[..., 1])
        c_dist = norm - self.circles[None, :, 2]
        c_normal = rel / np.maximum(norm, 1e-9)[..., None]
        # Rectangles: outside, the nearest point is the clipped point; inside (rare, so only
        # computed when it happens), the nearest edge.
        lo = self.rectangles[None, :, :2]
        hi = self.rectangles[None, :, 2:]
        p = points[:, None, :]
        out = p - np.minimum(np.maximum(p, lo), hi)
        r_dist = np.hypot(out[..., 0], out[..., 1])
        r_normal = out / np.maximum(r_dist, 1e-9)[..., None]
        inside = r_dist == 0.0
        if inside.any():
            i, k = np.nonzero(inside)
            x, y = points[i, 0], points[i, 1]
            rect = self.rectangles[k]
            edge = np.stack([x - rect[:, 0], rect[:, 2] - x, y - rect[:, 1], rect[:, 3] - y], axis=1)
            nearest = np.argmin(edge, axis=1)
            r_dist[i, k] = -edge[np.arange(len(i)), nearest]
            r_normal[i, k] = np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]])[nearest]
        return (np.concatenate([c_dist, r_dist], axis=1),
                np.concatenate([c_normal, r_normal], axis=1))

    def bounding_circles(self) -> np.ndarray:
        """Circles [K, 3] that contain each obstacle: what the detour look-ahead avoids."""
        centre = 0.5 * (self.rectangles[:, :2] + self.rectangles[:, 2:])
        half = 0.5 * (self.rectangles[:, 2:] - self.rectangles[:, :2])
        rect_circles = np.column_stack([centre, np.hypot(half[:, 0], half[:, 1])])
        return np.concatenate([self.circles, rect_circles.reshape(-1, 3)], axis=0)


@dataclass
class CrowdRecording:
    """The clean truth: every person and the robot at every recorded step."""

    positions: np.ndarray  # float64 [T, P, 2], NaN where absent; one contiguous interval each
    robot: np.ndarray  # float64 [T, 2]
    robot_heading: np.ndarray  # float64 [T], radians, where the robot (and its camera) faces
    group_id: np.ndarray  # int64 [P], -1 for people walking alone
    obstacles: Obstacles
    dt: float
    config: CrowdConfig
    seed: int = 0
    info: dict[str, float] = field(default_factory=dict)  # counters, e.g. people who timed out

    @property
    def present(self) -> np.ndarray:
        """Bool [T, P]: person p is in the hall at step t."""
        return ~np.isnan(self.positions[..., 0])


STATE_GRID = 2.0 ** -16  # m, m/s, rad: what the state is rounded to after every integration step


def _on_grid(value: np.ndarray) -> np.ndarray:
    """`value` rounded to STATE_GRID; exact arithmetic (a power-of-two grid), the same everywhere."""
    return np.round(value / STATE_GRID) * STATE_GRID


def _unit(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors and norms of v [..., 2] (zero vectors stay zero)."""
    norm = np.hypot(v[..., 0], v[..., 1])
    return v / np.maximum(norm, 1e-9)[..., None], norm


def _steer(pos: np.ndarray, goal: np.ndarray, discs: np.ndarray, margin: np.ndarray,
           lookahead: float) -> np.ndarray:
    """Walking directions [n, 2]: straight to the goal, or tangent past the nearest obstacle.

    The obstacle's disc (inflated by the walker's `margin` [n]) blocks when the straight line to the goal passes
    through it, ahead and within `lookahead`; the walker then heads along the tangent on the side
    the line already passes, which is stable as the walker moves sideways.
    """
    e, dist_goal = _unit(goal - pos)
    if len(discs) == 0:
        return e
    rel = discs[None, :, :2] - pos[:, None, :]  # walker -> obstacle centre [n, K, 2]
    ahead = rel[..., 0] * e[:, None, 0] + rel[..., 1] * e[:, None, 1]
    lateral = e[:, None, 0] * rel[..., 1] - e[:, None, 1] * rel[..., 0]  # > 0: obstacle on left
    reach = discs[None, :, 2] + margin[:, None]
    blocking = ((ahead > 0) & (ahead < np.minimum(dist_goal, lookahead)[:, None])
                & (np.abs(lateral) < reach))
    ahead_blocking = np.where(blocking, ahead, np.inf)
    k = np.argmin(ahead_blocking, axis=1)
    rows = np.arange(len(pos))
    has = np.isfinite(ahead_blocking[rows, k])
    if not has.any():
        return e
    to_centre, d_centre = _unit(rel[rows, k])
    half_angle = np.arcsin(np.minimum(reach[rows, k] / np.maximum(d_centre, 1e-9), 1.0))
    angle = np.where(lateral[rows, k] > 0, -half_angle, half_angle)  # pass on the open side
    cos, sin = np.cos(angle), np.sin(angle)
    tangent = np.stack([cos * to_centre[:, 0] - sin * to_centre[:, 1],
                        sin * to_centre[:, 0] + cos * to_centre[:, 1]], axis=1)
    return np.where(has[:, None], tangent, e)


def _rows(n: int, person: float, robot: float) -> np.ndarray:
    """A per-row value [n + 1] for n people and the robot in the last row."""
    out = np.empty(n + 1)
    out[:n] = person
    out[n] = robot
    return out


@dataclass
class _People:
    """The people present now, as compact arrays (one row each)."""

    pid: np.ndarray  # int64 [n], column in the recording
    pos: np.ndarray  # [n, 2]
    vel: np.ndarray  # [n, 2]
    goal: np.ndarray  # [n, 2]
    v0: np.ndarray  # [n], preferred speed
    group: np.ndarray  # int64 [n], -1 alone
    born: np.ndarray  # [n], s

    @classmethod
    def empty(cls) -> _People:
        return cls(pid=np.zeros(0, np.int64), pos=np.zeros((0, 2)), vel=np.zeros((0, 2)),
                   goal=np.zeros((0, 2)), v0=np.zeros(0), group=np.zeros(0, np.int64),
                   born=np.zeros(0))

    def __len__(self) -> int:
        return len(self.pid)

    def keep(self, mask: np.ndarray) -> None:
        for name in ("pid", "pos", "vel", "goal", "v0", "group", "born"):
            setattr(self, name, getattr(self, name)[mask])

    def add(self, pid: np.ndarray, pos: np.ndarray, vel: np.ndarray, goal: np.ndarray,
            v0: np.ndarray, group: np.ndarray, born: np.ndarray) -> None:
        new = {"pid": pid, "pos": pos, "vel": vel, "goal": goal, "v0": v0, "group": group,
               "born": born}
        for name, value in new.items():
            setattr(self, name, np.concatenate([getattr(self, name), value], axis=0))


def _people_acceleration(people: _People, desired: np.ndarray, robot_pos: np.ndarray,
                         cfg: CrowdConfig, obstacles: Obstacles, discs: np.ndarray,
                         rng: np.random.Generator) -> np.ndarray:
    """Social-force acceleration [n, 2] of every present person at once."""
    pos, vel = people.pos, people.vel
    n = len(pos)
    # Drive towards the preferred velocity.
    acc = (people.v0[:, None] * desired - vel) / cfg.tau

    # People and the robot: exponential repulsion, weaker from behind (anisotropy).
    sources = np.concatenate([pos, robot_pos[None, :]], axis=0)
    source_radius = _rows(n, cfg.radius, cfg.robot_radius)
    away, dist = _unit(pos[:, None, :] - sources[None, :, :])  # [n, n + 1, 2], points j -> i
    magnitude = cfg.agent_strength * np.exp((cfg.radius + source_radius[None, :] - dist)
                                            / cfg.agent_range)
    cos_phi = -(away[..., 0] * desired[:, None, 0] + away[..., 1] * desired[:, None, 1])
    weight = cfg.anisotropy + (1.0 - cfg.anisotropy) * 0.5 * (1.0 + cos_phi)
    magnitude = magnitude * weight
    magnitude[np.arange(n), np.arange(n)] = 0.0  # nobody repels themselves
    in_group = people.group >= 0
    same_group = None
    if in_group.any():
        same_group = (people.group[:, None] == people.group[None, :]) & in_group[:, None]
        magnitude[:, :n] = np.where(same_group, cfg.group_repulsion * magnitude[:, :n],
                                    magnitude[:, :n])
    acc += np.einsum("ij,ijk->ik", magnitude, away)

    # Obstacles (only for people near one: further away the force is below 1% of the drive)
    # and walls.
    near = _near_discs(pos, discs, source_radius[:n] + 7.0 * cfg.obstacle_range)
    if near.any():
        o_dist, o_normal = obstacles.distance_and_normal(pos[near])
        o_mag = cfg.obstacle_strength * np.exp((cfg.radius - o_dist) / cfg.obstacle_range)
        acc[near] += np.einsum("ij,ijk->ik", o_mag, o_normal)
    def wall_push(dist: np.ndarray) -> np.ndarray:
        return cfg.wall_strength * np.exp((cfg.radius - dist) / cfg.wall_range)

    acc[:, 0] += wall_push(pos[:, 0]) - wall_push(cfg.width - pos[:, 0])
    acc[:, 1] += wall_push(pos[:, 1]) - wall_push(cfg.height - pos[:, 1])

    # Groups: a spring towards the centroid of the members present, slack when close.
    if same_group is not None and same_group.any():
        members = same_group | np.eye(n, dtype=bool)
        size = members.sum(axis=1)
        centroid = np.einsum("ij,jk->ik", members.astype(np.float64), pos) / size[:, None]
        to_centroid, d_centroid = _unit(centroid - pos)
        slack = cfg.group_slack * np.maximum(size - 1, 1)
        pull = np.minimum(cfg.group_strength * np.maximum(d_centroid - slack, 0.0),
                          cfg.group_max_pull)
        acc += np.where(size > 1, pull, 0.0)[:, None] * to_centroid

    acc += rng.normal(0.0, cfg.noise_std, size=(n, 2))
    return acc


def _near_discs(pos: np.ndarray, discs: np.ndarray, reach: np.ndarray) -> np.ndarray:
    """Bool [n]: point i is within `reach[i]` of some disc [K, 3] (a cheap pre-filter)."""
    rel = pos[:, None, :] - discs[None, :, :2]
    limit = (discs[None, :, 2] + reach[:, None]) ** 2
    return np.any(rel[..., 0] ** 2 + rel[..., 1] ** 2 < limit, axis=1)


def _push_out(pos: np.ndarray, vel: np.ndarray, obstacles: Obstacles, discs: np.ndarray,
              clearance: np.ndarray, width: float, height: float,
              wall_clearance: np.ndarray) -> None:
    """Hard constraint, in place: centres stay `clearance` [n] outside obstacles, and
    `wall_clearance` [n] inside the hall.

    Only rows near an obstacle's bounding disc get the exact geometry, which keeps it cheap.
    """
    if len(pos):
        near = _near_discs(pos, discs, clearance)
        if near.any():
            p, v = pos[near], vel[near]
            dist, normal = obstacles.distance_and_normal(p)
            depth = np.maximum(clearance[near, None] - dist, 0.0)  # [n, K]
            p += np.einsum("ij,ijk->ik", depth, normal)
            inward = np.minimum(np.einsum("ik,ijk->ij", v, normal), 0.0)
            v -= np.einsum("ij,ijk->ik", np.where(depth > 0, inward, 0.0), normal)
            pos[near], vel[near] = p, v
    pos[:, 0] = np.minimum(np.maximum(pos[:, 0], wall_clearance), width - wall_clearance)
    pos[:, 1] = np.minimum(np.maximum(pos[:, 1], wall_clearance), height - wall_clearance)


def _separate(pos: np.ndarray, min_gap: float) -> None:
    """Hard constraint, in place: people closer than `min_gap` are pushed apart equally.

    It stands in for the stiff body-contact force of Helbing's model, which would need a much
    shorter integration step.
    """
    if len(pos) < 2:
        return
    offset = pos[:, None, :] - pos[None, :, :]
    dist = np.hypot(offset[..., 0], offset[..., 1])
    overlap = np.maximum(min_gap - dist, 0.0)
    np.fill_diagonal(overlap, 0.0)
    if overlap.any():  # the directions (as `_unit`) only when someone overlaps
        away = offset / np.maximum(dist, 1e-9)[..., None]
        pos += 0.5 * np.einsum("ij,ijk->ik", overlap, away)


def _keep_off(pos: np.ndarray, point: np.ndarray, min_gap: float) -> None:
    """Hard constraint, in place: people step out of `min_gap` around the robot at `point`."""
    away, dist = _unit(pos - point)
    push = np.maximum(min_gap - dist, 0.0)
    if push.any():  # adding zeros would change nothing
        pos += push[:, None] * away


class _Robot:
    """The observer: walks waypoint to waypoint, slows for people ahead, now and then stops.

    It shares the people's obstacle look-ahead (`target` goes into `_steer`) but not their
    forces: it keeps to its path and only changes speed, like a cautious delivery robot.
    """

    def __init__(self, cfg: CrowdConfig, rng: np.random.Generator):
        self.cfg = cfg
        self.waypoints = np.asarray(cfg.robot_waypoints, dtype=np.float64)
        self.node = int(rng.integers(len(self.waypoints)))
        self.pos = self.waypoints[self.node].copy()
        self._next_node(rng)
        to_target = self.waypoints[self.node] - self.pos
        self.heading = math.atan2(to_target[1], to_target[0])
        self.speed = 0.0
        self.stop_left = 0.0
        self.blocked_for = 0.0

    def _next_node(self, rng: np.random.Generator) -> None:
        """Pick a different waypoint at random."""
        shift = int(rng.integers(1, len(self.waypoints)))
        self.node = (self.node + shift) % len(self.waypoints)

    def target(self, rng: np.random.Generator) -> np.ndarray:
        """The waypoint it walks to: the next one once there, or once blocked for too long.

        Giving up after `robot_patience_s` breaks the deadlock of a person wedged between
        the robot and an obstacle, each waiting for the other.
        """
        if self.blocked_for > self.cfg.robot_patience_s:
            # Turn back: the waypoint whose bearing is furthest from the blocked heading.
            rel = self.waypoints - self.pos
            bearing_cos = ((rel[:, 0] * math.cos(self.heading) + rel[:, 1] * math.sin(self.heading))
                           / np.maximum(np.hypot(rel[:, 0], rel[:, 1]), 1e-9))
            self.node = int(np.argmin(bearing_cos))
            self.blocked_for = 0.0
        elif math.hypot(*(self.waypoints[self.node] - self.pos)) < 0.3:
            self._next_node(rng)
        return self.waypoints[self.node]

    def velocity(self, desired: np.ndarray, people_pos: np.ndarray,
                 rng: np.random.Generator) -> np.ndarray:
        """Turn and change speed for one integration step; returns the new velocity."""
        cfg, dt = self.cfg, self.cfg.sim_dt
        # Turn towards the desired direction at a limited rate.
        turn = math.atan2(desired[1], desired[0]) - self.heading
        error = math.atan2(math.sin(turn), math.cos(turn))  # wrapped to [-pi, pi]
        max_turn = cfg.robot_turn_rate * dt
        self.heading = math.remainder(self.heading + min(max(error, -max_turn), max_turn),
                                      2.0 * math.pi)
        forward = np.array([math.cos(self.heading), math.sin(self.heading)])

        # Random stops, then the free distance ahead in a corridor of the robot's width.
        if self.stop_left > 0.0:
            self.stop_left -= dt
        elif rng.random() < cfg.robot_stop_rate * dt:
            self.stop_left = float(rng.uniform(*cfg.robot_stop_duration))
        stopped = self.stop_left > 0.0
        target_speed = 0.0 if stopped else cfg.robot_speed * max(math.cos(error), 0.0)
        clear = 1.0
        if len(people_pos):
            rel = people_pos - self.pos
            ahead = rel[:, 0] * forward[0] + rel[:, 1] * forward[1]
            lateral = np.abs(forward[0] * rel[:, 1] - forward[1] * rel[:, 0])
            in_lane = (ahead > 0) & (lateral < cfg.robot_lane_halfwidth)
            if in_lane.any():
                free = float(ahead[in_lane].min())
                span = cfg.robot_slow_distance - cfg.robot_stop_distance
                clear = min(max((free - cfg.robot_stop_distance) / span, 0.0), 1.0)
        target_speed *= clear
        self.blocked_for = self.blocked_for + dt if (clear < 0.1 and not stopped) else 0.0
        step = cfg.robot_accel * dt
        self.speed = min(max(target_speed, self.speed - step), self.speed + step)
        return self.speed * forward


def _inward_normal(point: np.ndarray, width: float, height: float) -> np.ndarray:
    """Unit normal into the hall at a wall point."""
    x, y = point
    if x == 0.0:
        return np.array([1.0, 0.0])
    if x == width:
        return np.array([-1.0, 0.0])
    if y == 0.0:
        return np.array([0.0, 1.0])
    return np.array([0.0, -1.0])


class _Spawner:
    """Arrivals at the entries: Poisson in time, rate steered by the present population."""

    def __init__(self, cfg: CrowdConfig):
        self.cfg = cfg
        self.entries = np.asarray(cfg.entries, dtype=np.float64)
        self.normals = np.stack([_inward_normal(p, cfg.width, cfg.height) for p in self.entries])
        gap = np.hypot(*(self.entries[:, None, :] - self.entries[None, :, :]).transpose(2, 0, 1))
        self.routes = [np.flatnonzero(gap[i] >= cfg.min_route_length) for i in range(len(gap))]
        if any(len(r) == 0 for r in self.routes):
            raise ValueError("every entry needs another entry at least min_route_length away")
        self.sizes = np.arange(1, len(cfg.group_size_probs) + 1)
        self.mean_size = float(sum((i + 1) * prob for i, prob in enumerate(cfg.group_size_probs)))
        self.next_pid = 0
        self.next_group = 0
        self.rejected = 0
        self.group_of: list[int] = []  # group of every person ever spawned, by pid

    def _doorway(self, entry: int, offsets: np.ndarray) -> np.ndarray:
        """Points 0.4 m inside doorway `entry`, at `offsets` along the wall."""
        normal = self.normals[entry]
        tangent = np.array([-normal[1], normal[0]])
        return self.entries[entry] + 0.4 * normal + offsets[:, None] * tangent

    def spawn(self, people: _People, robot_pos: np.ndarray, now: float,
              rng: np.random.Generator) -> None:
        cfg = self.cfg
        fill = len(people) / cfg.target_population
        rate = cfg.arrival_rate * min(max(2.0 - fill, 0.0), 2.0) / self.mean_size
        for _ in range(int(rng.poisson(rate * cfg.sim_dt))):
            size = int(rng.choice(self.sizes, p=cfg.group_size_probs))
            entry = int(rng.integers(len(self.entries)))
            exit_ = int(rng.choice(self.routes[entry]))
            spacing = 0.7
            half_room = 0.5 * cfg.entry_width - 0.5 * spacing * (size - 1)
            members = (np.arange(size) - 0.5 * (size - 1)) * spacing
            start = self._doorway(entry, rng.uniform(-half_room, half_room) + members)
            # The exit doorway faces the other way, so mirror the row to keep neighbours apart.
            goal = self._doorway(exit_, rng.uniform(-half_room, half_room) - members)
            speed = float(np.clip(rng.normal(cfg.speed_mean, cfg.speed_std), cfg.speed_min,
                                  cfg.speed_max))
            if len(people) + size > cfg.max_population:
                self.rejected += size
                continue
            others = np.concatenate([people.pos, robot_pos[None, :]], axis=0)
            gaps = np.hypot(*(start[:, None, :] - others[None, :, :]).transpose(2, 0, 1))
            if gaps.min() < 2.0 * cfg.radius + 0.2:  # doorway busy: this arrival walks away
                self.rejected += size
                continue
            direction, _ = _unit(goal - start)
            group = self.next_group if size > 1 else -1
            self.next_group += int(size > 1)
            pid = np.arange(self.next_pid, self.next_pid + size)
            self.next_pid += size
            self.group_of.extend([group] * size)
            people.add(pid=pid, pos=start, vel=speed * direction, goal=goal,
                       v0=np.full(size, speed), group=np.full(size, group, np.int64),
                       born=np.full(size, now))


def generate_crowd(seed: int = 0, config: CrowdConfig | None = None) -> CrowdRecording:
    """Simulate the hall and return the recorded truth; the same seed gives the same arrays."""
    cfg = config if config is not None else CrowdConfig()
    rng = np.random.default_rng(seed)
    obstacles = Obstacles.from_config(cfg)
    discs = obstacles.bounding_circles()
    people = _People.empty()
    spawner = _Spawner(cfg)
    robot = _Robot(cfg, rng)

    warmup_records = int(round(cfg.warmup_s / cfg.dt))
    capacity = int(cfg.arrival_rate * (cfg.warmup_s + cfg.n_steps * cfg.dt) * 1.5) + 64
    positions = np.full((cfg.n_steps, capacity, 2), np.nan)
    robot_track = np.zeros((cfg.n_steps, 2))
    robot_heading = np.zeros(cfg.n_steps)
    timed_out = 0
    now = 0.0
    for record in range(warmup_records + cfg.n_steps):
        t = record - warmup_records
        if t >= 0:
            if spawner.next_pid > positions.shape[1]:
                grow = np.full((cfg.n_steps, spawner.next_pid * 2, 2), np.nan)
                grow[:, : positions.shape[1]] = positions
                positions = grow
            positions[t, people.pid] = people.pos
            robot_track[t] = robot.pos
            robot_heading[t] = robot.heading
        for _ in range(cfg.substeps):
            spawner.spawn(people, robot.pos, now, rng)
            n = len(people)
            # People and robot (last row) step together from the same state.
            walkers = np.concatenate([people.pos, robot.pos[None, :]], axis=0)
            goals = np.concatenate([people.goal, robot.target(rng)[None, :]], axis=0)
            margin = _rows(n, cfg.radius, cfg.robot_radius) + cfg.detour_margin
            # People also plan around the robot, which does not make way for them; the robot's
            # own row never sees its disc as ahead of it.
            robot_disc = np.array([[robot.pos[0], robot.pos[1], cfg.robot_radius]])
            desired = _steer(walkers, goals, np.concatenate([discs, robot_disc]), margin,
                             cfg.detour_lookahead)
            robot_vel = robot.velocity(desired[n], people.pos, rng)
            if n:
                acc = _people_acceleration(people, desired[:n], robot.pos, cfg, obstacles, discs,
                                           rng)
                vel = people.vel + acc * cfg.sim_dt
                vel_dir, speed = _unit(vel)
                vmax = cfg.max_speed_factor * people.v0
                people.vel = vel_dir * np.minimum(speed, vmax)[:, None]
                people.pos = people.pos + people.vel * cfg.sim_dt
                _separate(people.pos, cfg.min_gap)
                _keep_off(people.pos, robot.pos + robot_vel * cfg.sim_dt,
                          cfg.min_gap + cfg.robot_radius - cfg.radius)
            walkers = np.concatenate([people.pos, (robot.pos + robot_vel * cfg.sim_dt)[None, :]])
            velocities = np.concatenate([people.vel, robot_vel[None, :]], axis=0)
            clearance = _rows(n, 0.1, cfg.robot_radius)
            wall_clearance = _rows(n, 0.05, cfg.robot_radius)
            _push_out(walkers, velocities, obstacles, discs, clearance, cfg.width, cfg.height,
                      wall_clearance)
            walkers, velocities = _on_grid(walkers), _on_grid(velocities)
            people.pos, people.vel, robot.pos = walkers[:n], velocities[:n], walkers[n]
            robot.heading, robot.speed = float(_on_grid(robot.heading)), float(_on_grid(robot.speed))
            now += cfg.sim_dt
            if n:
                arrived = np.hypot(*(people.pos - people.goal).T) < cfg.exit_radius
                too_old = (now - people.born) > cfg.max_lifetime_s
                leaving = arrived | too_old
                if leaving.any():
                    timed_out += int(np.count_nonzero(too_old & ~arrived))
                    people.keep(~leaving)

    # Keep only people seen while recording; renumber groups, dropping groups of one.
    positions = positions[:, : spawner.next_pid]
    group_of = np.asarray(spawner.group_of, dtype=np.int64)
    seen = ~np.all(np.isnan(positions[..., 0]), axis=0)
    positions = positions[:, seen]
    group_id = group_of[seen]
    ids, counts = np.unique(group_id[group_id >= 0], return_counts=True)
    kept = ids[counts >= 2]
    group_id = np.where(np.isin(group_id, kept), np.searchsorted(kept, group_id), -1)
    info = {"timed_out": float(timed_out), "rejected_arrivals": float(spawner.rejected),
            "people_total": float(spawner.next_pid)}
    return CrowdRecording(positions=positions, robot=robot_track, robot_heading=robot_heading,
                          group_id=group_id.astype(np.int64), obstacles=obstacles, dt=cfg.dt, config=cfg,
                          seed=seed, info=info)


def crowd_stats(rec: CrowdRecording) -> dict[str, float]:
    """Summary numbers that say whether a recording looks like a real crowd."""
    pos = rec.positions
    present = rec.present
    count = present.sum(axis=1)
    steps = np.hypot(*(pos[1:] - pos[:-1]).transpose(2, 0, 1))
    steps = steps[~np.isnan(steps)]

    # Pairwise distances over pairs present together (upper triangle only).
    pair_dist = []
    for t in range(len(pos)):
        who = np.flatnonzero(present[t])
        if len(who) > 1:
            a, b = np.triu_indices(len(who), k=1)
            pair_dist.append(np.hypot(*(pos[t, who[a]] - pos[t, who[b]]).T))
    pair = np.concatenate(pair_dist) if pair_dist else np.zeros(0)

    # In-group distances: every pair of members present together.
    group_dist = []
    for g in np.unique(rec.group_id[rec.group_id >= 0]):
        members = np.flatnonzero(rec.group_id == g)
        a, b = np.triu_indices(len(members), k=1)
        d = np.hypot(*(pos[:, members[a]] - pos[:, members[b]]).transpose(2, 0, 1))
        group_dist.append(d[~np.isnan(d)])
    group = np.concatenate(group_dist) if group_dist else np.zeros(0)

    obstacle = rec.obstacles.signed_distance(pos[present])
    robot_obstacle = rec.obstacles.signed_distance(rec.robot)
    robot_steps = np.hypot(*np.diff(rec.robot, axis=0).T)
    lifetimes = present.sum(axis=0)
    return {
        "people": float(pos.shape[1]),
        "groups": float(len(group_dist)),
        "present_min": float(count.min()),
        "present_median": float(np.median(count)),
        "present_max": float(count.max()),
        "step_median_m": float(np.median(steps)),
        "speed_median_mps": float(np.median(steps) / rec.dt),
        "pair_min_m": float(pair.min()) if len(pair) else np.inf,
        "pair_below_0.3m": float(np.mean(pair < 0.3)) if len(pair) else 0.0,
        "pair_below_0.5m": float(np.mean(pair < 0.5)) if len(pair) else 0.0,
        "group_median_m": float(np.median(group)) if len(group) else 0.0,
        "obstacle_min_m": float(obstacle.min()) if obstacle.size else np.inf,
        "lifetime_median_steps": float(np.median(lifetimes)),
        "lifetime_at_least_20": float(np.mean(lifetimes >= 20)),
        "robot_path_m": float(robot_steps.sum()),
        "robot_moving": float(np.mean(robot_steps > 0.05)),
        "robot_obstacle_min_m": float(robot_obstacle.min()) if robot_obstacle.size else np.inf,
        **rec.info,
    }


if __name__ == "__main__":
    start = time.perf_counter()
    recording = generate_crowd(seed=0)
    elapsed = time.perf_counter() - start
    print(f"generate_crowd(seed=0): {elapsed:.2f} s, positions {recording.positions.shape}")
    for key, value in crowd_stats(recording).items():
        print(f"  {key:22s} {value:.3f}")
