"""The gymnasium environment: env checker on every benchmark, episodes, exact agreement with evaluate."""

from __future__ import annotations

import math
import warnings
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import egotraj_bench as eb
from egotraj_bench.env import (
    EgoTrajEnv,
    EgoTrajVectorEnv,
    gym_id,
    make,
    make_vec,
    register_gym_envs,
)
from egotraj_bench.errors import PredictionError
from egotraj_bench.jobs import data_problem
from egotraj_bench.policy import PredictorPolicy, rank_scores
from tests.fixtures import every, write_t2fpv, write_tbd

TBD = "EgoTraj-TBD-v0"
CLASSICAL = ("cv", "interp-cv", "kalman")


@pytest.fixture(scope="module")
def fixture_dirs(tmp_path_factory) -> dict[str, Path]:
    """Format-exact L2 fixtures for the benchmarks whose real files are downloaded."""
    root = tmp_path_factory.mktemp("l2")
    return {"egotraj": write_tbd(root / "egotraj", num_scenes=30), "t2fpv": write_t2fpv(root / "t2fpv", num_scenes=12)}


@pytest.fixture
def tbd(fixture_dirs) -> dict[str, str]:
    return {"data_dir": str(fixture_dirs["egotraj"])}


def options_for(benchmark_id: str, fixture_dirs: dict[str, Path]) -> dict[str, Any]:
    """Benchmark options that give this benchmark data here, or skip with the reason.

    Downloaded benchmarks get the L2 fixtures; the others read the data root, which
    conftest points at the real ETH-UCY when it is here (generated ones need nothing).
    """
    source = eb.get(benchmark_id).source
    if source in fixture_dirs:
        return {"data_dir": str(fixture_dirs[source])}
    problem = data_problem(benchmark_id)
    if problem is not None:
        pytest.skip(f"{benchmark_id} has no data here: {problem}")
    return {}


def run_episode(env: Any, policy: PredictorPolicy, seed: int | None) -> list[tuple[float, int]]:
    """The gym loop by hand: (reward, agents) per scene."""
    obs, info = env.reset(seed=seed)
    steps = []
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs, info))
        steps.append((reward, info["num_agents"]))
        assert not truncated
        if terminated:
            return steps


def same_metrics(ours: dict[str, float], theirs: dict[str, float]) -> list[str]:
    """Keys whose values differ in any digit (NaN equals NaN)."""
    keys = set(ours) | set(theirs)
    return sorted(
        key for key in keys
        if not (key in ours and key in theirs and (ours[key] == theirs[key] or (math.isnan(ours[key]) and math.isnan(theirs[key]))))
    )


def evaluate_metrics(benchmark_id: str, predictor: str, options: dict[str, Any], batch_size: int = 256) -> dict[str, float]:
    frame = eb.evaluate(benchmark_id, [predictor], seeds=[0], benchmark_options=options, progress=False,
                        batch_size=batch_size)
    return frame.attrs["records"][0]["metrics"]


# ------------------------------------------------------------------- the env checker
@pytest.mark.parametrize("benchmark_id", every(b for b in eb.list_benchmarks() if not eb.get(b).is_suite))
def test_check_env_passes_on_every_benchmark(benchmark_id, fixture_dirs):
    options = options_for(benchmark_id, fixture_dirs)
    env = make(benchmark_id, **options)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    # gymnasium's logger prefixes its checker warnings with "WARN:"; ours come from egotraj_bench.
    relevant = [str(w.message) for w in caught if "WARN:" in str(w.message) or "egotraj_bench" in w.filename]
    assert relevant == []
    assert env.observation_space["history"].shape == (env.layout.max_agents, 8, 2)
    assert np.isfinite(env.action_space["trajectories"].low).all()


def test_gymnasium_make_finds_every_benchmark(tbd):
    register_gym_envs()
    assert register_gym_envs() == []  # a second call adds nothing
    ids = {spec_id for spec_id in gymnasium.registry if spec_id.startswith("egotraj_bench/")}
    assert ids == {gym_id(b) for b in eb.list_benchmarks() if not eb.get(b).is_suite}
    env = gymnasium.make("egotraj_bench/EgoTraj-TBD-v0", split="val", **tbd)
    obs, info = env.reset(seed=0)
    assert obs in env.observation_space
    assert env.unwrapped.split == "val" and env.unwrapped.layout.max_agents == 16
    env.close()


# ------------------------------------------------------------------- the episode
def test_observation_holds_the_scene_padded_and_the_step_scores_it(tbd):
    env = make(TBD, **tbd)
    scenes = env.scenes
    obs, info = env.reset()
    assert info["scene_index"] == 0 and info["scene_id"] == f"{TBD}/test/0"
    rows = scenes.scene_rows(0)
    count = rows.stop - rows.start
    np.testing.assert_array_equal(obs["history"][:count], scenes.history[rows])
    np.testing.assert_array_equal(obs["valid"][:count].astype(bool), scenes.valid[rows])
    assert obs["agent_mask"].sum() == count and not obs["history"][count:].any()
    assert obs["is_ego"][count - 1] == 1  # TBD: the ego row is last

    truth = np.zeros(env.action_space["trajectories"].shape)
    truth[:count] = scenes.future[rows][:, None]  # every candidate the truth
    obs, reward, terminated, truncated, info = env.step({"trajectories": truth, "scores": np.zeros((16, 20))})
    assert reward == 0.0 and info["minFDE@1"] == 0.0 and info["JADE@20"] == 0.0
    assert info["scene_index"] == 0 and info["next_scene_index"] == 1 and info["num_agents"] == count
    assert {f"minADE@{k}" for k in (1, 3, 5, 20)} <= set(info) and "history_error" in info
    assert not terminated and not truncated


def test_episode_covers_the_split_once_in_a_seeded_order(tbd):
    env = make(TBD, **tbd)
    policy = PredictorPolicy.for_env(env, "cv")
    seen = []
    obs, info = env.reset(seed=3)
    order = env.order
    while True:
        obs, _, terminated, _, info = env.step(policy(obs, info))
        seen.append(info["scene_index"])
        if terminated:
            break
    assert seen == list(order) and sorted(seen) == list(range(env.num_scenes))
    assert not obs["agent_mask"].any() and info["next_scene_index"] == -1
    assert set(info["episode_metrics"]) == set(env.episode_metrics())
    with pytest.raises(RuntimeError, match="reset"):
        env.step(policy(obs, info))
    env.reset(seed=3)
    np.testing.assert_array_equal(env.order, order)
    env.reset()
    np.testing.assert_array_equal(env.order, np.arange(env.num_scenes))  # no seed: the split's order
    seeded = make(TBD, seed=3, **tbd)
    seeded.reset()
    np.testing.assert_array_equal(seeded.order, order)  # the constructor seed is reset()'s default


def test_bad_actions_are_stopped_with_the_scene(tbd):
    env = make(TBD, **tbd)
    env.reset()
    action = env.action_space.sample()
    action["trajectories"][0, 0, 0, 0] = np.nan
    with pytest.raises(PredictionError, match="scene 0"):
        env.step(action)
    with pytest.raises(PredictionError, match="shape"):
        env.step({"trajectories": np.zeros((3, 20, 12, 2))})
    with pytest.raises(ValueError, match="suite"):
        make("T2FPV-ETH-v0")


def test_render_draws_the_scene(tbd):
    env = make(TBD, render_mode="rgb_array", **tbd)
    env.reset()
    first = env.render()
    env.step(PredictorPolicy.for_env(env, "kalman")(*env.reset()))
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.shape == first.shape and frame.std() > 0


# ----------------------------------------------------------- agreement with evaluate
@pytest.mark.parametrize("predictor", CLASSICAL)
def test_gym_loop_agrees_with_evaluate_to_the_last_digit(predictor, tbd):
    env = make(TBD, **tbd)
    steps = run_episode(env, PredictorPolicy.for_env(env, predictor, seed=0), seed=11)
    expected = evaluate_metrics(TBD, predictor, tbd, batch_size=7)
    assert same_metrics(env.episode_metrics(), expected) == []
    # The per-scene rewards, weighted by agents, are the pooled minADE@20 (up to summation order).
    weighted = sum(-reward * agents for reward, agents in steps) / sum(agents for _, agents in steps)
    assert weighted == pytest.approx(expected["minADE@20"], rel=1e-12)


def test_vector_env_agrees_with_evaluate(tbd):
    register_gym_envs()
    envs = gymnasium.make_vec("egotraj_bench/EgoTraj-TBD-v0", num_envs=7, **tbd)  # 30 scenes: last batch partial
    assert isinstance(envs, EgoTrajVectorEnv) and envs.observation_space["history"].shape == (7, 16, 8, 2)
    policy = PredictorPolicy.for_env(envs, "kalman")
    obs, info = envs.reset(seed=5)
    scored = []
    while True:
        assert obs in envs.observation_space
        obs, rewards, terminations, truncations, info = envs.step(policy(obs, info))
        scored.extend(info["scene_index"][info["_scene_index"]].tolist())
        if terminations.all():
            break
    assert sorted(scored) == list(range(30)) and not info["_minADE@20"][2:].any()
    assert same_metrics(envs.episode_metrics(), evaluate_metrics(TBD, "kalman", tbd)) == []


def test_gym_loop_agrees_with_evaluate_on_real_eth_ucy(eth_ucy_dir):
    options = {"data_dir": str(eth_ucy_dir)}
    env = make("ETH-UCY-Hotel-v0", **options)  # 301 scenes: several evaluate batches
    run_episode(env, PredictorPolicy.for_env(env, "kalman"), seed=0)
    assert same_metrics(env.episode_metrics(), evaluate_metrics("ETH-UCY-Hotel-v0", "kalman", options)) == []


def test_noise_labels_reach_info_and_strata(tbd, tmp_path):
    scenes = eb.load(TBD, "test", **tbd)
    labels = {"occluded": (np.arange(scenes.num_agents) % 3).astype(np.int64)}
    labelled = eb.SceneSet(scenes.all_obs, scenes.all_pred, scenes.seq_start_end, scenes.is_ego, labels)
    folder = tmp_path / "labelled"
    folder.mkdir()
    for split in ("train", "val", "test"):
        eb.write_l2(folder / f"egotraj_tbd_{split}.npz", labelled)
    env = make(TBD, data_dir=str(folder))
    obs, info = env.reset()
    assert "strata" not in info  # truth-derived (loc_error is the history's error): only after the step
    obs, _, _, _, info = env.step(PredictorPolicy.for_env(env, "cv")(obs, info))
    np.testing.assert_array_equal(info["strata"]["occluded"], labels["occluded"][scenes.scene_rows(0)])
    assert info["next_scene_index"] == 1 and "strata" not in env.scene_info(1, scored=False)
    run_episode(env, PredictorPolicy.for_env(env, "cv"), seed=None)
    strata = env.episode_strata()
    assert len(strata) >= 2 and all(name.startswith("occluded=") for name in strata)
    assert sum(s["num_agents"] for s in strata.values()) == scenes.num_agents


# ------------------------------------------------------------------------ the policy
def test_rank_scores_keep_the_metric_order_ties_included():
    scores = np.array([[0.1, 0.9, 0.9, -5.0], [3.0, 2.0, 1.0, 0.0]])
    ranked = rank_scores(scores, 2, 4)
    assert (ranked >= 0).all() and (ranked <= 1).all()
    np.testing.assert_array_equal(np.argsort(-ranked, axis=1, kind="stable"),
                                  np.argsort(-scores, axis=1, kind="stable"))
    np.testing.assert_allclose(rank_scores(None, 1, 3), [[1.0, 2 / 3, 1 / 3]])


def test_policy_takes_an_instance_and_a_batch(tbd):
    env = make(TBD, k=5, **tbd)
    policy = PredictorPolicy(eb.make_predictor("kalman"), k=5)
    obs, info = env.reset()
    single = policy(obs, info)
    assert single["trajectories"].shape == (16, 5, 12, 2) and single in env.action_space
    batch = {name: np.stack([value, np.zeros_like(value)]) for name, value in obs.items()}  # 2nd slot empty
    both = policy(batch)
    np.testing.assert_array_equal(both["trajectories"][0], single["trajectories"])
    assert not both["trajectories"][1].any()
    assert env.k_list == (1, 3, 5)
    _, _, _, _, info = env.step(single)
    assert "minADE@5" in info and "minADE@20" not in info


def test_make_vec_helper_and_direct_construction(tbd):
    envs = make_vec(TBD, num_envs=4, **tbd)
    assert envs.single_action_space == envs.env.action_space
    assert isinstance(EgoTrajEnv(TBD, **tbd), gymnasium.Env)
    with pytest.raises(ValueError, match="one int seed"):
        envs.reset(seed=[1, 2, 3, 4])
