"""Clean-motion statistics of a benchmark's splits: speed, density, constant-velocity error.

    python tests/perf/egosim_motion.py EgoSim-Crowd-v1 ETH-UCY-v0 [--split test]

Per benchmark (a suite pools its folds): walking speed percentiles over the clean 20-step
rows (non-ego), people per scene, and the ADE/FDE of a constant-velocity extrapolation of
the *clean* history (last step's velocity; deterministic, so minADE@20 = ADE).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from egotraj_bench import benchmarks  # noqa: E402
from egotraj_bench.data.scenes import OBS_LEN  # noqa: E402


def motion(scenes, dt: float = 0.4) -> dict[str, float]:
    rows = ~scenes.is_ego
    clean = scenes.all_pred[rows, :, :2].astype(np.float64)
    speed = np.linalg.norm(np.diff(clean, axis=1), axis=-1).ravel() / dt
    past, future = clean[:, :OBS_LEN], clean[:, OBS_LEN:]
    velocity = past[:, -1] - past[:, -2]
    guess = past[:, -1:] + velocity[:, None] * np.arange(1, future.shape[1] + 1)[None, :, None]
    error = np.linalg.norm(guess - future, axis=-1)
    per_scene = np.diff(scenes.seq_start_end, axis=1).ravel() - np.array(
        [scenes.is_ego[a:b].sum() for a, b in scenes.seq_start_end])
    return {"rows": int(rows.sum()), "speed_p10": np.percentile(speed, 10), "speed_p50": np.median(speed),
            "speed_p90": np.percentile(speed, 90), "standing_share": float(np.mean(speed < 0.2)),
            "people_per_scene": float(per_scene.mean()), "cv_ade": float(error.mean()),
            "cv_fde": float(error[:, -1].mean())}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("ids", nargs="+")
    parser.add_argument("--split", default="test")
    args = parser.parse_args()
    from egotraj_bench.data.scenes import concatenate

    for benchmark_id in args.ids:
        parts = [b.load(args.split) for b in benchmarks.get(benchmark_id).folds()]
        stats = motion(concatenate(parts))
        print(benchmark_id, " ".join(f"{k} {v:.2f}" if isinstance(v, float) else f"{k} {v}" for k, v in stats.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
