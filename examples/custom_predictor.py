"""Register your own predictor, evaluate it against the classical baselines, write a leaderboard.

    python examples/custom_predictor.py                                  # ETH-UCY Hotel (download it first)
    python examples/custom_predictor.py --benchmark EgoTraj-TBD-v0 --data-dir path/to/egotraj
    egotraj-bench evaluate --import examples/custom_predictor.py -p stand-still damped-cv cv

The model here, `damped-cv`, is a mask-aware constant velocity whose speed decays a little
every step (people slow down and turn more than constant velocity assumes), with K
candidates that turn the velocity by up to `max_turn_deg`. Replace `predict` with yours:
it gets an `Observation` (noisy histories, validity, ego flags, scene index; no future)
and returns `Prediction(trajectories [N, K, 12, 2], scores [N, K])` in world metres.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

import egotraj_bench as eb
from egotraj_bench.data.scenes import OBS_LEN, PRED_LEN

BASELINES = ["cv", "interp-cv", "kalman"]


@eb.register_predictor("damped-cv", replace=True)
class DampedVelocity(eb.Predictor):
    """Velocity between the last two valid steps, decayed by `decay` per step, in a fan of turns."""

    def __init__(self, *, decay: float = 0.99, max_turn_deg: float = 25.0, **config: Any):
        if not 0.0 < decay <= 1.0:
            raise ValueError(f"decay must be in (0, 1], got {decay}")
        super().__init__(decay=float(decay), max_turn_deg=float(max_turn_deg), **config)

    def predict(self, obs: eb.Observation, k: int) -> eb.Prediction:
        history = np.asarray(obs.history, dtype=np.float64)
        valid = np.asarray(obs.valid, dtype=bool)
        valid = valid | ~valid.any(axis=1, keepdims=True)  # no valid step: trust the filled history
        steps = np.arange(OBS_LEN)
        rows = np.arange(history.shape[0])
        last = OBS_LEN - 1 - np.argmax(valid[:, ::-1], axis=1)
        before = valid & (steps[None, :] < last[:, None])
        has_before = before.any(axis=1)
        prev = np.where(has_before, OBS_LEN - 1 - np.argmax(before[:, ::-1], axis=1), last)
        gap = np.maximum(last - prev, 1)[:, None]
        velocity = np.where(has_before[:, None], (history[rows, last] - history[rows, prev]) / gap, 0.0)
        anchor = history[rows, last] + velocity * (OBS_LEN - 1 - last)[:, None]  # up to step 7

        # Candidate turns 0, +d, -d, +2d, -2d, ... up to max_turn_deg; each one's score is minus its turn.
        ring = (np.arange(k) + 1) // 2
        sign = np.where(np.arange(k) % 2 == 1, 1.0, -1.0)
        step = self.config["max_turn_deg"] / max(int(ring.max()), 1)
        turns = np.deg2rad(sign * ring * step)
        cos, sin = np.cos(turns)[None, :], np.sin(turns)[None, :]
        vx, vy = velocity[:, :1], velocity[:, 1:]
        turned = np.stack([cos * vx - sin * vy, sin * vx + cos * vy], axis=-1)  # [N, K, 2]
        decay = self.config["decay"]
        ahead = np.arange(1, PRED_LEN + 1)
        travelled = ahead.astype(np.float64) if decay == 1.0 else decay * (1.0 - decay**ahead) / (1.0 - decay)
        trajectories = anchor[:, None, None, :] + turned[:, :, None, :] * travelled[None, None, :, None]
        scores = np.broadcast_to(-np.abs(turns), (history.shape[0], k)).copy()
        return eb.Prediction(trajectories=trajectories, scores=scores)


@eb.register_predictor("stand-still", replace=True)
class StandStill(eb.Predictor):
    """Every agent stays where it was last seen (the README's quick start)."""

    def predict(self, obs: eb.Observation, k: int) -> eb.Prediction:
        last = obs.history[:, -1]  # [N, 2] world metres
        paths = np.repeat(last[:, None, None], PRED_LEN, axis=2)  # [N, 1, 12, 2]
        return eb.Prediction(trajectories=np.repeat(paths, k, axis=1))  # [N, K, 12, 2]


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--benchmark", default="ETH-UCY-Hotel-v0", help="benchmark or suite id (see `egotraj-bench list`)")
    parser.add_argument("--data-dir", help="folder with the benchmark's files (default: the data root)")
    parser.add_argument("--out", type=Path, default=Path("runs/custom_predictor"), help="output folder")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--baselines", nargs="*", default=BASELINES, help="predictors to compare with")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    options = {"data_dir": args.data_dir} if args.data_dir else None
    results = eb.evaluate(
        benchmarks=args.benchmark, predictors=["damped-cv", *args.baselines], seeds=args.seeds,
        results_dir=args.out / "results", benchmark_options=options, progress=False,
    )
    print(eb.leaderboard.main_table(results))
    path = eb.leaderboard.write(results, args.out / "LEADERBOARD.md")
    print(f"\nleaderboard written to {path}; one JSON record per job in {args.out / 'results'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
