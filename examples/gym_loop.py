"""A benchmark as a gymnasium environment, stepped by hand with a predictor as the policy.

    python examples/gym_loop.py                                       # kalman on ETH-UCY Hotel
    python examples/gym_loop.py --benchmark EgoTraj-TBD-v0 --data-dir path/to/egotraj --compare

One episode is one pass over the split, one step one scene: the observation holds the
padded noisy histories and masks, the action K candidate futures and scores per agent,
the reward is minus the scene's minADE@K and `info` holds all of its metrics. At the end
the episode's pooled metrics are printed; `--compare` also runs `egotraj_bench.evaluate`
on the same predictor, benchmark and seed and checks that every number is identical.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import gymnasium

import egotraj_bench as eb
from egotraj_bench.env import gym_id, register_gym_envs
from egotraj_bench.policy import PredictorPolicy

SHOWN = ("minADE@1", "minFDE@1", "minADE@{k}", "minFDE@{k}", "JADE@{k}", "JFDE@{k}", "MR@{k}",
         "collision_rate", "history_error")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--benchmark", default="ETH-UCY-Hotel-v0", help="a benchmark id (not a suite)")
    parser.add_argument("--data-dir", help="folder with the benchmark's files (default: the data root)")
    parser.add_argument("--split", default="test", choices=("train", "val", "test"))
    parser.add_argument("--predictor", default="kalman", help="a registered predictor (see `egotraj-bench list`)")
    parser.add_argument("--k", type=int, default=20, help="candidates per agent")
    parser.add_argument("--seed", type=int, default=0, help="scene order of the episode and the predictor's seed")
    parser.add_argument("--limit", type=int, help="stop after this many scenes (a truncated episode)")
    parser.add_argument("--render", type=Path, help="save the first scored scene as a PNG here")
    parser.add_argument("--compare", action="store_true", help="check the numbers against egotraj_bench.evaluate")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    options = {"data_dir": args.data_dir} if args.data_dir else {}
    register_gym_envs()  # idempotent; `import egotraj_bench` registers the ids too
    env = gymnasium.make(gym_id(args.benchmark), split=args.split, k=args.k,
                         render_mode="rgb_array" if args.render else None, **options)
    policy = PredictorPolicy.for_env(env, args.predictor, seed=args.seed)
    print(f"{args.benchmark}/{args.split}: {env.unwrapped.num_scenes} scenes, "
          f"up to {env.unwrapped.layout.max_agents} agents, {args.predictor} with K={args.k}")

    obs, info = env.reset(seed=args.seed)
    total_reward, steps = 0.0, 0
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs, info))
        total_reward += reward
        steps += 1
        if args.render and steps == 1:
            save_png(env.render(), args.render)
        if steps % 100 == 0:
            print(f"  step {steps}: scene {info['scene_id']}, reward {reward:.3f}")
        if terminated or truncated or (args.limit and steps >= args.limit):
            break
    metrics = env.unwrapped.episode_metrics()
    print(f"episode: {steps} scenes, mean reward {total_reward / steps:.4f} (per scene), pooled over agents:")
    for name in SHOWN:
        key = name.format(k=args.k)
        if key in metrics:
            print(f"  {key:<16} {metrics[key]:.4f}")

    if args.compare:
        if steps < env.unwrapped.num_scenes:
            print("--compare needs the whole split: drop --limit")
            return 1
        frame = eb.evaluate(args.benchmark, [args.predictor], seeds=[args.seed], split=args.split,
                            k_list=env.unwrapped.k_list, benchmark_options=options or None, progress=False)
        expected = frame.attrs["records"][0]["metrics"]
        differ = [key for key in expected if not _same(metrics.get(key, math.nan), expected[key])]
        print(f"evaluate: minADE@{args.k} {expected[f'minADE@{args.k}']!r}, gym loop {metrics[f'minADE@{args.k}']!r}")
        print("identical to the last digit" if not differ else f"DIFFERENT: {', '.join(differ)}")
        return 0 if not differ else 1
    env.close()
    return 0


def _same(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


def save_png(frame, path: Path) -> None:
    from matplotlib.image import imsave

    path.parent.mkdir(parents=True, exist_ok=True)
    imsave(path, frame)
    print(f"  scene drawn to {path}")


if __name__ == "__main__":
    raise SystemExit(main())
