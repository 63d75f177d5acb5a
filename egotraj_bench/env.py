"""The gymnasium environment: a benchmark split as an episode, one scene per step.

    env = make("EgoTraj-TBD-v0", split="test")          # or gymnasium.make("egotraj_bench/EgoTraj-TBD-v0")
    # without `import egotraj_bench` first: gymnasium.make("egotraj_bench:egotraj_bench/EgoTraj-TBD-v0")
    obs, info = env.reset(seed=0)
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs, info))
        if terminated:
            break
    env.episode_metrics()                                # == evaluate()'s numbers, to the last digit

Why it looks like this (see docs/protocol.md#the-gymnasium-environment):
- One episode is one pass over a split, so an episode covers every scene exactly once and
  `terminated` means "the split is done". The order is a pure function of the seed: no seed
  gives the split's own order, `reset(seed=s)` a permutation drawn from `np_random`.
- Scenes have different agent counts; gymnasium spaces need fixed shapes, so every scene is
  padded to the benchmark's maximum agent count with an `agent_mask` (a variable `Sequence`
  space would not batch in a vector env).
- Every Box has finite bounds taken from the data (a box around every position of every
  split, in whole metres, plus a margin), so `check_env` is quiet and a sampled action is a
  valid prediction.
- The action is float64: the metrics are computed in float64 and `evaluate` scores a
  predictor's float64 output, so a float32 action could not reproduce its numbers exactly
  (a float32 prediction fits into it without loss).
- Per-scene metrics go through `MetricAccumulator`, and `episode_metrics()` merges the
  scenes in split order, the order `evaluate` uses: the pooled numbers are identical.
- Ids are registered when `egotraj_bench` is imported. gymnasium 1.x no longer loads plugin
  environments from entry points, so `gymnasium.make("egotraj_bench/...")` alone raises
  NamespaceNotFound; the `egotraj_bench:` prefix makes gymnasium import the package first.
- A benchmark's `-vN` is a data set, not a revision: gymnasium's "out of date" warning for an
  older N is switched off for this namespace (`VERSION_WARNING`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.envs.registration import EnvSpec
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from egotraj_bench import benchmarks as bench_mod
from egotraj_bench import settings
from egotraj_bench.data.scenes import OBS_LEN, PRED_LEN, SceneSet
from egotraj_bench.errors import DataNotFoundError, PredictionError
from egotraj_bench.metrics import DEFAULT_K, MetricAccumulator

NAMESPACE = "egotraj_bench"
ENTRY_POINT = "egotraj_bench.env:EgoTrajEnv"
VECTOR_ENTRY_POINT = "egotraj_bench.env:EgoTrajVectorEnv"
OBS_MARGIN = 10.0  # metres around the data box for observed positions
ACTION_MARGIN = 1000.0  # metres around the data box for predicted positions: never binding in practice
RENDER_SIZE = (480, 480)  # width, height in pixels


# ------------------------------------------------------------------------------ layout
@dataclass(frozen=True)
class Layout:
    """What fixes the spaces of a benchmark: the padded agent count and the data box."""

    max_agents: int
    low: tuple[float, float]  # whole metres, the origin included (padding is zero)
    high: tuple[float, float]


_LAYOUTS: dict[tuple[str, str, str], Layout] = {}  # see benchmark_layout


def benchmark_layout(benchmark: bench_mod.Benchmark, options: Mapping[str, Any] | None = None,
                     loaded: Mapping[str, SceneSet] | None = None) -> Layout:
    """The layout of a benchmark from the data of all its splits that load here.

    Every split gets the same spaces, so a policy built for one split runs on the others.
    `Benchmark.max_agents` is used where the benchmark fixes it (the official A_max).
    Cached per benchmark, options, data root and cache root: loading three splits is not
    free (`loaded` passes splits already in hand).
    """
    key = (benchmark.id, json.dumps(dict(options or {}), sort_keys=True, default=str),
           f"{settings.data_root()}|{settings.cache_root()}")
    if key in _LAYOUTS:
        return _LAYOUTS[key]
    parts: list[SceneSet] = []
    for split in bench_mod.SPLITS:
        if loaded is not None and split in loaded:
            parts.append(loaded[split])
            continue
        try:
            parts.append(benchmark.load(split))
        except DataNotFoundError:
            continue
    if not parts:
        benchmark.load("test")  # raises the benchmark's own "how to get the data" message
    positions = np.concatenate(
        [p.all_obs[:, :, :2].reshape(-1, 2) for p in parts] + [p.all_pred[:, :, :2].reshape(-1, 2) for p in parts]
    ).astype(np.float64)
    low = positions.min(axis=0, initial=0.0)  # initial=0 keeps the origin (zero padding) inside
    high = positions.max(axis=0, initial=0.0)
    max_agents = benchmark.max_agents or max(p.max_agents for p in parts)
    layout = Layout(
        max_agents=max(int(max_agents), 1),
        low=(float(np.floor(low[0])), float(np.floor(low[1]))),
        high=(float(np.ceil(high[0])), float(np.ceil(high[1]))),
    )
    _LAYOUTS[key] = layout
    return layout


def k_list_for(k: int) -> tuple[int, ...]:
    """The K values reported for a K-candidate action: the paper's (1, 3, 5, 20) up to K, and K."""
    return tuple(sorted({j for j in DEFAULT_K if j <= k} | {int(k)}))


def _xy_bounds(layout: Layout, margin: float, shape: tuple[int, ...], dtype: type) -> spaces.Box:
    low = np.empty(shape, dtype=dtype)
    high = np.empty(shape, dtype=dtype)
    low[..., 0], low[..., 1] = layout.low[0] - margin, layout.low[1] - margin
    high[..., 0], high[..., 1] = layout.high[0] + margin, layout.high[1] + margin
    return spaces.Box(low=low, high=high, dtype=dtype)


def observation_space(layout: Layout) -> spaces.Dict:
    """Noisy histories [A, 8, 2] (metres, world frame), validity, agent mask, ego flag."""
    agents = layout.max_agents
    return compact(spaces.Dict({
        "history": _xy_bounds(layout, OBS_MARGIN, (agents, OBS_LEN, 2), np.float32),
        "valid": spaces.MultiBinary((agents, OBS_LEN)),
        "agent_mask": spaces.MultiBinary(agents),
        "is_ego": spaces.MultiBinary(agents),
    }))


def action_space(layout: Layout, k: int) -> spaces.Dict:
    """K candidate futures [A, K, 12, 2] per agent (metres) and scores [A, K] in [0, 1]."""
    agents = layout.max_agents
    return compact(spaces.Dict({
        "trajectories": _xy_bounds(layout, ACTION_MARGIN, (agents, k, PRED_LEN, 2), np.float64),
        "scores": spaces.Box(low=0.0, high=1.0, shape=(agents, k), dtype=np.float64),
    }))


def compact(space: spaces.Space) -> spaces.Space:
    """The space with a one-line repr: a Box whose bounds are one value per x and y (the
    data box) prints as `Box(x -14.0 y -20.0, x 25.0 y 23.0, (16, 8, 2), float32)` instead
    of every element (gymnasium shortens only bounds that are one value throughout).
    Only the repr changes: bounds, sampling and checks are the Box's own."""
    if isinstance(space, spaces.Dict):
        for part in space.spaces.values():
            compact(part)
    elif isinstance(space, spaces.Box) and space.shape and space.shape[-1] == 2:
        for name, bound in (("low_repr", space.low), ("high_repr", space.high)):
            x, y = bound[..., 0], bound[..., 1]
            if x.size and (x == x.flat[0]).all() and (y == y.flat[0]).all() and x.flat[0] != y.flat[0]:
                setattr(space, name, f"x {x.flat[0]:g} y {y.flat[0]:g}")
    return space


# ---------------------------------------------------------------------------- the env
class EgoTrajEnv(gymnasium.Env):
    """One pass over a benchmark split; one step predicts one scene.

    Observation: `history` [A, 8, 2] float32, `valid` [A, 8], `agent_mask` [A], `is_ego` [A]
    (0/1 int8), rows past the scene's agents zero. Action: `trajectories` [A, K, 12, 2] and
    `scores` [A, K] (higher = more likely; only their order counts; padding rows ignored).
    Reward: minus the scene's minADE@K over its agents.

    `info` after `reset` describes the observed scene (`scene_index`, `scene_id`,
    `num_agents`) and nothing derived from its truth: the noise labels (`loc_error` is the
    history's distance from the clean past) come only once the scene is scored. `info` after
    `step` holds every metric of the scene just scored (undefined ones, e.g. `nonego/*` of a
    scene without a non-ego agent, are left out), the same keys for that scene with its
    `strata` (the noise labels of its rows, when the data has them), and
    `next_scene_index` for the scene in the returned observation (-1 at the end, where the
    observation is all zero). The last step also carries `episode_metrics`.

    `seed` is the default for `reset()` without a seed: None keeps the split's order.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(self, benchmark: str, split: str = "test", k: int = 20, seed: int | None = None,
                 render_mode: str | None = None, **benchmark_options: Any):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} is not supported; use one of {self.metadata['render_modes']} or None")
        if int(k) < 1:
            raise ValueError(f"k must be at least 1, got {k}")
        self.benchmark = bench_mod.get(strip_namespace(benchmark), **benchmark_options)
        if self.benchmark.is_suite:
            raise ValueError(f"{self.benchmark.id} is a suite; make an environment for one of its benchmarks: "
                             f"{', '.join(self.benchmark.members)}")
        self.split = split
        self.scenes = self.benchmark.load(split)
        if self.scenes.num_scenes == 0:
            raise ValueError(f"{self.benchmark.id}/{split} has no scenes")
        self.layout = benchmark_layout(self.benchmark, benchmark_options, {split: self.scenes})
        if self.scenes.max_agents > self.layout.max_agents:
            raise ValueError(f"{self.benchmark.id}/{split} has a scene with {self.scenes.max_agents} agents, "
                             f"above the benchmark's maximum of {self.layout.max_agents}")
        self.k = int(k)
        self.k_list = k_list_for(self.k)
        self.default_seed = seed
        self.render_mode = render_mode
        self.observation_space = observation_space(self.layout)
        self.action_space = action_space(self.layout, self.k)
        # Arrays read every step, computed once; the observed history is clipped to its space
        # (a no-op for the splits that fixed the bounds).
        history_box = self.observation_space["history"]
        self._obs_history = np.clip(self.scenes.history.astype(np.float32), history_box.low[0], history_box.high[0])
        self._valid = self.scenes.valid
        self._order = np.arange(self.scenes.num_scenes)
        self._cursor = 0
        self._started = False
        self._scored: dict[int, MetricAccumulator] = {}
        self._shown: tuple[int, np.ndarray | None] = (0, None)

    # ------------------------------------------------------------------ properties
    @property
    def num_scenes(self) -> int:
        return self.scenes.num_scenes

    @property
    def order(self) -> np.ndarray:
        """Scene indices in this episode's order."""
        return self._order.copy()

    # ------------------------------------------------------------------- gym api
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}; this environment takes none")
        if seed is None:
            seed = self.default_seed
        super().reset(seed=seed)
        if seed is None:
            self._order = np.arange(self.num_scenes)
        else:
            self._order = self.np_random.permutation(self.num_scenes)
        self._cursor = 0
        self._started = True
        self._scored = {}
        first = int(self._order[0])
        self._shown = (first, None)
        return self.scene_observation(first), self.scene_info(first, scored=False)

    def step(self, action: Mapping[str, np.ndarray]
             ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        if not self._started:
            raise RuntimeError("call reset() before step()")
        if self._cursor >= self.num_scenes:
            raise RuntimeError("the episode is over (every scene of the split was scored); call reset()")
        index = int(self._order[self._cursor])
        metrics = self.score_scene(index, action)
        self._cursor += 1
        terminated = self._cursor >= self.num_scenes
        next_index = None if terminated else int(self._order[self._cursor])
        info: dict[str, Any] = {**metrics, **self.scene_info(index)}
        info["next_scene_index"] = -1 if next_index is None else next_index
        if terminated:
            info["episode_metrics"] = self.episode_metrics()
        return self.scene_observation(next_index), -metrics[f"minADE@{self.k}"], terminated, False, info

    def render(self) -> np.ndarray | None:
        """The scene last observed (after reset) or last scored, with its candidates, as RGB."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() needs render_mode='rgb_array' at construction")
            return None
        index, candidates = self._shown
        return render_scene(self.scenes, index, candidates, RENDER_SIZE)

    # ------------------------------------------------------------- scene helpers
    def scene_observation(self, index: int | None) -> dict[str, np.ndarray]:
        """The padded observation of one scene (all zero for None: no scene left)."""
        agents = self.layout.max_agents
        history = np.zeros((agents, OBS_LEN, 2), dtype=np.float32)
        valid = np.zeros((agents, OBS_LEN), dtype=np.int8)
        mask = np.zeros(agents, dtype=np.int8)
        is_ego = np.zeros(agents, dtype=np.int8)
        if index is not None:
            rows = self.scenes.scene_rows(index)
            count = rows.stop - rows.start
            history[:count] = self._obs_history[rows]
            valid[:count] = self._valid[rows]
            mask[:count] = 1
            is_ego[:count] = self.scenes.is_ego[rows]
        return {"history": history, "valid": valid, "agent_mask": mask, "is_ego": is_ego}

    def scene_info(self, index: int, scored: bool = True) -> dict[str, Any]:
        """What `info` says of a scene; its noise labels (truth-derived) only once `scored`."""
        rows = self.scenes.scene_rows(index)
        info: dict[str, Any] = {
            "scene_index": int(index),
            "scene_id": f"{self.benchmark.id}/{self.split}/{index}",
            "num_agents": rows.stop - rows.start,
        }
        if scored and self.scenes.strata:
            info["strata"] = {name: np.array(values[rows]) for name, values in self.scenes.strata.items()}
        return info

    def score_scene(self, index: int, action: Mapping[str, np.ndarray]) -> dict[str, float]:
        """Every metric of one scene for an action; remembered for `episode_metrics`."""
        rows = self.scenes.scene_rows(index)
        count = rows.stop - rows.start
        trajectories, scores = self._read_action(action, index, count)
        accumulator = MetricAccumulator(self.k_list)
        accumulator.update(
            trajectories, scores, self.scenes.future[rows], np.array([[0, count]], dtype=np.int64),
            is_ego=self.scenes.is_ego[rows], history=self.scenes.history[rows],
            past=self.scenes.past[rows], valid=self._valid[rows],
        )
        self._scored[index] = accumulator
        self._shown = (index, trajectories)
        return {name: value for name, value in accumulator.compute().items() if math.isfinite(value)}

    def _read_action(self, action: Mapping[str, np.ndarray], index: int, count: int
                     ) -> tuple[np.ndarray, np.ndarray | None]:
        if not isinstance(action, Mapping) or "trajectories" not in action:
            raise PredictionError(f"scene {index}: the action must be a dict with 'trajectories' "
                                  f"{list(self.action_space['trajectories'].shape)} and 'scores' "
                                  f"{list(self.action_space['scores'].shape)}; got {type(action).__name__}")
        trajectories = np.asarray(action["trajectories"], dtype=np.float64)
        expected = self.action_space["trajectories"].shape
        if trajectories.shape != expected:
            raise PredictionError(f"scene {index}: action trajectories have shape {list(trajectories.shape)}, "
                                  f"expected {list(expected)} (max agents, K, {PRED_LEN} steps, xy)")
        trajectories = trajectories[:count]
        if not np.isfinite(trajectories).all():
            raise PredictionError(f"scene {index}: action trajectories hold NaN/inf for a real agent")
        if action.get("scores") is None:
            return trajectories, None
        scores = np.asarray(action["scores"], dtype=np.float64)
        if scores.shape != self.action_space["scores"].shape:
            raise PredictionError(f"scene {index}: action scores have shape {list(scores.shape)}, "
                                  f"expected {list(self.action_space['scores'].shape)}")
        scores = scores[:count]
        if not np.isfinite(scores).all():
            raise PredictionError(f"scene {index}: action scores hold NaN/inf for a real agent")
        return trajectories, scores

    # ----------------------------------------------------------- episode results
    def episode_accumulator(self) -> MetricAccumulator:
        """The scenes scored this episode, merged in split order (the order `evaluate` uses)."""
        total = MetricAccumulator(self.k_list)
        for index in sorted(self._scored):
            total.merge(self._scored[index])
        return total

    def episode_metrics(self) -> dict[str, float]:
        """Pooled metrics of the scenes scored so far: `evaluate`'s `metrics` for a full episode."""
        return self.episode_accumulator().compute()

    def episode_strata(self, k: int | None = None) -> dict[str, dict[str, float]]:
        """minADE/minFDE@k per noise label value over the scenes scored so far ({} without labels)."""
        if not self.scenes.strata or not self._scored:
            return {}
        order = sorted(self._scored)
        labels = {
            name: np.concatenate([values[self.scenes.scene_rows(i)] for i in order])
            for name, values in self.scenes.strata.items()
        }
        return self.episode_accumulator().compute_strata(labels, k or self.k)


# ------------------------------------------------------------------------ vector env
class EgoTrajVectorEnv(VectorEnv):
    """The same episode, B scenes per step: a batch for predictors that like batches.

    Slot b of step t holds scene `order[t * B + b]`; slots past the end of the split hold
    an all-zero observation (agent mask empty), get reward 0, and are masked out of the
    infos (`infos["_minADE@20"]` False). `terminations` turn True together when the split
    is done; there is no autoreset: call `reset()` for another pass.
    """

    metadata = {"autoreset_mode": AutoresetMode.DISABLED, "render_modes": []}

    def __init__(self, benchmark: str, num_envs: int = 16, split: str = "test", k: int = 20,
                 seed: int | None = None, render_mode: str | None = None, **benchmark_options: Any):
        if render_mode is not None:
            raise ValueError("the vector environment does not render; use EgoTrajEnv(render_mode='rgb_array')")
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be at least 1, got {num_envs}")
        self.env = EgoTrajEnv(benchmark, split=split, k=k, seed=seed, **benchmark_options)
        self.num_envs = int(num_envs)
        self.single_observation_space = self.env.observation_space
        self.single_action_space = self.env.action_space
        self.observation_space = compact(batch_space(self.single_observation_space, self.num_envs))
        self.action_space = compact(batch_space(self.single_action_space, self.num_envs))
        self._cursor = 0
        self._batch: list[int] = []

    @property
    def k(self) -> int:
        return self.env.k

    def reset(self, *, seed: int | Sequence[int] | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        if seed is not None and not isinstance(seed, (int, np.integer)):
            raise ValueError("one episode covers the whole split: give one int seed, not one per slot")
        self.env.reset(seed=None if seed is None else int(seed), options=options)
        self._np_random = self.env.np_random
        self._cursor = 0
        self._batch = self._next_batch()
        return self._observe(self._batch), _stack_infos([self._slot_info(i) for i in self._batch], self.num_envs)

    def step(self, actions: Mapping[str, np.ndarray]
             ) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if not self.env._started:
            raise RuntimeError("call reset() before step()")
        if not self._batch:
            raise RuntimeError("the episode is over (every scene of the split was scored); call reset()")
        rewards = np.zeros(self.num_envs, dtype=np.float64)
        slots: list[dict[str, Any]] = []
        for slot, index in enumerate(self._batch):
            slot_action = {name: np.asarray(value)[slot] for name, value in actions.items()}
            metrics = self.env.score_scene(index, slot_action)
            rewards[slot] = -metrics[f"minADE@{self.k}"]
            slots.append({**metrics, **self._slot_info(index)})
        self._cursor += len(self._batch)
        self._batch = self._next_batch()
        for slot, info in enumerate(slots):
            info["next_scene_index"] = self._batch[slot] if slot < len(self._batch) else -1
        done = not self._batch
        terminations = np.full(self.num_envs, done)
        truncations = np.zeros(self.num_envs, dtype=bool)
        return self._observe(self._batch), rewards, terminations, truncations, _stack_infos(slots, self.num_envs)

    def episode_metrics(self) -> dict[str, float]:
        return self.env.episode_metrics()

    def episode_strata(self, k: int | None = None) -> dict[str, dict[str, float]]:
        return self.env.episode_strata(k)

    def _next_batch(self) -> list[int]:
        return [int(i) for i in self.env.order[self._cursor : self._cursor + self.num_envs]]

    def _observe(self, batch: list[int]) -> dict[str, np.ndarray]:
        slots = [self.env.scene_observation(batch[b] if b < len(batch) else None) for b in range(self.num_envs)]
        return {name: np.stack([slot[name] for slot in slots]) for name in slots[0]}

    def _slot_info(self, index: int) -> dict[str, Any]:
        info = self.env.scene_info(index, scored=False)
        return {"scene_index": info["scene_index"], "num_agents": info["num_agents"]}


def _stack_infos(slots: list[dict[str, Any]], num_envs: int) -> dict[str, np.ndarray]:
    """Per-slot info dicts to gymnasium's vector layout: one array per key plus a `_key` mask."""
    out: dict[str, np.ndarray] = {}
    names = sorted({name for slot in slots for name in slot})
    for name in names:
        is_int = all(isinstance(slot.get(name, 0), (int, np.integer)) for slot in slots)
        values = np.full(num_envs, -1 if is_int else np.nan, dtype=np.int64 if is_int else np.float64)
        present = np.zeros(num_envs, dtype=bool)
        for b, slot in enumerate(slots):
            if name in slot:
                values[b] = slot[name]
                present[b] = True
        out[name] = values
        out[f"_{name}"] = present
    return out


# ------------------------------------------------------------------------ rendering
def render_scene(scenes: SceneSet, index: int, candidates: np.ndarray | None = None,
                 size: tuple[int, int] = RENDER_SIZE) -> np.ndarray:
    """A bird's-eye view of one scene as an RGB uint8 array [H, W, 3] (EgoSim's renderer)."""
    from egotraj_bench.egosim.render import render_scene as egosim_render_scene

    return egosim_render_scene(scenes, index, candidates=candidates, size=size)


# ------------------------------------------------------------------ make / register
def strip_namespace(env_id: str) -> str:
    """`egotraj_bench/EgoTraj-TBD-v0` -> `EgoTraj-TBD-v0` (benchmark ids have no namespace)."""
    prefix = f"{NAMESPACE}/"
    return env_id[len(prefix):] if env_id.startswith(prefix) else env_id


def gym_id(benchmark_id: str) -> str:
    return f"{NAMESPACE}/{strip_namespace(benchmark_id)}"


def make(benchmark_id: str, split: str = "test", k: int = 20, seed: int | None = None, *,
         render_mode: str | None = None, **benchmark_options: Any) -> EgoTrajEnv:
    """The environment of one benchmark split (options such as `data_dir` go to the benchmark).

    The env gets a gymnasium `spec`, so `check_env` and `env.spec.make()` work on it as on
    one made by `gymnasium.make`, without the wrappers `gymnasium.make` adds.
    """
    env = EgoTrajEnv(benchmark_id, split=split, k=k, seed=seed, render_mode=render_mode, **benchmark_options)
    env.spec = EnvSpec(
        id=gym_id(env.benchmark.id), entry_point=ENTRY_POINT, vector_entry_point=VECTOR_ENTRY_POINT,
        nondeterministic=False,
        kwargs={"benchmark": env.benchmark.id, "split": split, "k": k, "seed": seed, **benchmark_options},
    )
    return env


def make_vec(benchmark_id: str, num_envs: int = 16, split: str = "test", k: int = 20, seed: int | None = None,
             **benchmark_options: Any) -> EgoTrajVectorEnv:
    """The vector environment: `num_envs` scenes of the same episode per step."""
    return EgoTrajVectorEnv(benchmark_id, num_envs=num_envs, split=split, k=k, seed=seed, **benchmark_options)


def register_gym_envs() -> list[str]:
    """Register every non-suite benchmark with gymnasium as `egotraj_bench/<id>`.

    Safe to call again (e.g. after registering a new benchmark): only missing ids are added.
    Returns the ids added. Nothing is built or loaded, so no data is needed here.
    """
    added = []
    for benchmark_id in bench_mod.list_benchmarks():
        env_id = gym_id(benchmark_id)
        if env_id in gymnasium.registry:
            continue
        if bench_mod.is_suite(benchmark_id):
            continue
        gymnasium.register(id=env_id, entry_point=ENTRY_POINT, vector_entry_point=VECTOR_ENTRY_POINT,
                           kwargs={"benchmark": benchmark_id}, nondeterministic=False)
        added.append(env_id)
    quiet_version_warning()
    return added


# gymnasium reads `Name-vN` as revision N of one environment and warns at every make of an
# older N ("out of date, consider upgrading to v1"). A benchmark's -vN names another data set
# (EgoSim-Crowd-v0 and -v1 are both current, with their own records), so that one warning,
# for this namespace only, is switched off; every other gymnasium warning is left alone.
VERSION_WARNING = rf"(?s).*The environment {NAMESPACE}/[^ ]+ is out of date"


def quiet_version_warning() -> None:
    """Ignore gymnasium's "out of date" warning for `egotraj_bench/` ids (see VERSION_WARNING)."""
    import warnings

    warnings.filterwarnings("ignore", message=VERSION_WARNING, category=DeprecationWarning)
