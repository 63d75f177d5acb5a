"""Fit EgoSim-ETH-v2's per-fold detector rate and range noise to the paper's Table I.

    nice -n 10 python experiments/egosim_v2_fit.py [--fraction 0.03] [--folds eth hotel ...]
                                                   [--seed 0] [--workers 2] [--max-evals 5]

Two knobs per fold, on top of the `t2fpv-v2` preset: `detector.max_detection_rate` (mostly
sets the noisy rate) and `backproject.range_noise` (mostly sets the history error). Each
evaluation simulates the fold's **train and val splits only** (T2FPV's construction,
`--fraction` of the observer scenes, balanced per location as the benchmark draws them) and
measures the non-ego rows' noisy rate and mean history distance: T2FPV's `stats.py`
definitions of Table I's "FPV noisy rate" and "History MSE" (see `egosim.paper`). The test
split is never simulated here. The search is Newton's method on (noisy rate, log distance)
with a finite-difference Jacobian measured once on the first fold and updated per fold by
Broyden's rule; it stops inside half the bands (+-0.025, +-10%), leaving room for the
difference between the fitted subset and the benchmark's splits. Every evaluation is printed,
and the last lines are the values to freeze in `egosim/presets.py` (T2FPV_V2_FITTED).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from egotraj_bench.data.eth_ucy import FOLD_NAMES, data_root  # noqa: E402
from egotraj_bench.data.scenes import concatenate  # noqa: E402
from egotraj_bench.egosim.benchmarks_v1 import simulate_eth_fold_v1  # noqa: E402
from egotraj_bench.egosim.benchmarks_v2 import simulate_crowd_v2  # noqa: E402
from egotraj_bench.egosim.paper import TABLE_I, compare  # noqa: E402
from egotraj_bench.egosim.presets import T2FPV_V2, TBD_LIKE_V2  # noqa: E402

ETH_KNOBS = ("detector.max_detection_rate", "backproject.range_noise")
# Zara1's second knob: its history error sits below the floor that range noise 0 leaves
# (docs/egosim.md), set by the tracker's association (a wide gate lets a track jump between
# neighbours, which ungated matching then scores), so the tracker gate takes range noise's place.
GATE_KNOBS = ("detector.max_detection_rate", "tracker.max_gate_distance")
# A gate tight enough for Zara1's error fragments tracks (noisy rate ~0.45 even at detection
# rate 0.98), so its last search holds the rate at 0.98 and moves the occlusion misses instead.
MISS_KNOBS = ("detector.miss_half_fraction", "tracker.max_gate_distance")
CROWD_KNOBS = ("detector.max_detection_rate", "backproject.pitch_jitter_deg")
SETTINGS = {  # knobs, lower and upper bounds, start, finite-difference steps of the first Jacobian
    "eth": (ETH_KNOBS, np.array([0.2, 0.0]), np.array([0.98, 3.0]), np.array([0.6, 1.6]), np.array([-0.1, 0.4])),
    "gate": (GATE_KNOBS, np.array([0.2, 0.5]), np.array([0.98, 6.0]), np.array([0.6657, 2.0]), np.array([0.15, -0.5])),
    "miss": (MISS_KNOBS, np.array([0.02, 0.3]), np.array([0.9, 6.0]), np.array([0.55, 0.65]), np.array([-0.2, 0.2])),
    "crowd": (CROWD_KNOBS, np.array([0.3, 0.0]), np.array([0.99, 4.0]), np.array([0.92, 0.5]), np.array([-0.05, 0.5])),
}
CROWD = "crowd"  # the EgoSim-Crowd-v2 "fold", fitted to Table I's EgoTraj-TBD row
FIXED: dict[str, float] = {}  # `--set` values held fixed during a fit (on top of t2fpv-v2)


def measure(fold: str, x: np.ndarray, fraction: float, seed: int, workers: int,
            kind: str | None = None) -> tuple[np.ndarray, dict]:
    """(noisy rate, log mean distance) of the fold's train+val at knob values `x`, and the details."""
    kind = kind or ("crowd" if fold == CROWD else "eth")
    knobs = SETTINGS[kind][0]
    values = {k: float(v) for k, v in zip(knobs, x, strict=True)}
    start = time.perf_counter()
    if fold == CROWD:
        parts = simulate_crowd_v2(data_root(None), TBD_LIKE_V2.with_overrides(**values), seed, workers)
        parts.pop("test")  # simulated with the rest (one run per recording), never looked at here
        row = "EgoTraj-TBD"
    else:
        parts = simulate_eth_fold_v1(data_root(None), fold, T2FPV_V2.with_overrides(**FIXED, **values), seed,
                                     {"train": fraction, "val": fraction, "test": 1.0}, workers,
                                     splits=("train", "val"))
        row = FOLD_NAMES[fold]
    c = compare(concatenate(list(parts.values())), row)
    info = {**{k.split(".")[-1]: round(v, 4) for k, v in values.items()}, "rows": c.rows,
            "noisy_rate": round(c.noisy_rate, 4), "mean_distance": round(c.mean_distance, 3),
            "mean_squared_distance": round(c.mean_squared_distance, 2),
            "seconds": round(time.perf_counter() - start, 1), "load": round(os.getloadavg()[0], 1)}
    print(f"  {fold:5s} {json.dumps(info)}", flush=True)
    return np.array([c.noisy_rate, math.log(max(c.mean_distance, 1e-6))]), info


def score(y: np.ndarray, target: np.ndarray) -> float:
    """The larger of the two deviations in band widths (<= 1: inside both bands)."""
    return float(np.abs((y - target) / np.array([0.05, math.log(1.2)])).max())


def inside(y: np.ndarray, target: np.ndarray) -> bool:
    return abs(y[0] - target[0]) <= 0.025 and abs(math.exp(y[1]) / math.exp(target[1]) - 1) <= 0.10


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--fraction", type=float, default=0.03)
    parser.add_argument("--folds", nargs="+", default=list(FOLD_NAMES), choices=[*FOLD_NAMES, CROWD])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--max-evals", type=int, default=5)
    parser.add_argument("--start", type=float, nargs=2, default=None, metavar=("KNOB1", "KNOB2"),
                        help="where the first fold's search starts (default: SETTINGS' start)")
    parser.add_argument("--knobs", choices=("range-noise", "gate", "miss"), default="range-noise",
                        help="the ETH folds' knobs: detection rate and backproject.range_noise (default), detection "
                             "rate and tracker.max_gate_distance (gate), or detector.miss_half_fraction and the gate (miss)")
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                        help="preset values held fixed during the fit, e.g. backproject.range_noise=0")
    args = parser.parse_args()
    FIXED.update({key: float(value) for key, _, value in (item.partition("=") for item in args.set)})
    if FIXED:
        print(f"held fixed: {FIXED}")
    print(f"fitting on train+val (ETH folds: t2fpv-v2, fraction {args.fraction} of the observer scenes; crowd: "
          "tbd-like-v2, all of it) to Table I (non-ego noisy rate, mean history distance)")
    jacobians: dict[str, np.ndarray] = {}
    fitted = {}
    for fold in args.folds:
        kind = "crowd" if fold == CROWD else args.knobs if args.knobs in ("gate", "miss") else "eth"
        knobs, lower, upper, start, steps = SETTINGS[kind]
        rate, distance = TABLE_I["EgoTraj-TBD" if fold == CROWD else FOLD_NAMES[fold]]
        target = np.array([rate, math.log(distance)])
        print(f"{fold}: target noisy rate {rate}, history error {distance} m", flush=True)
        earlier = [v["x"] for f, v in fitted.items() if (f == CROWD) == (fold == CROWD)]
        x = np.array(earlier[-1]) if earlier else np.array(args.start) if args.start else start.copy()
        y, info = measure(fold, x, args.fraction, args.seed, args.workers, kind)
        tried = [(score(y, target), x, info)]  # every evaluation of this fold, the best one is kept
        jacobian = jacobians.get(kind)
        if jacobian is None and not inside(y, target) and args.max_evals > 1:  # 1: evaluate the start only
            columns = []
            for i in range(2):
                dx = np.zeros(2)
                dx[i] = steps[i]
                y2, info2 = measure(fold, x + dx, args.fraction, args.seed, args.workers, kind)
                columns.append((y2 - y) / steps[i])
                tried.append((score(y2, target), x + dx, info2))
            jacobian = jacobians[kind] = np.stack(columns, axis=1)
            print(f"  jacobian d(noisy, log dist)/d{knobs} = {jacobian.round(3).tolist()}", flush=True)
        J = None if jacobian is None else jacobian.copy()
        evals = 1
        while not inside(y, target) and evals < args.max_evals:
            step = np.linalg.lstsq(J, target - y, rcond=None)[0]
            x_new = np.clip(x + step, lower, upper)
            y_new, info = measure(fold, x_new, args.fraction, args.seed, args.workers, kind)
            evals += 1
            dx, dy = x_new - x, y_new - y
            if np.dot(dx, dx) > 0:
                J = J + np.outer(dy - J @ dx, dx) / np.dot(dx, dx)  # Broyden's update
            x, y = x_new, y_new
            tried.append((score(y, target), x, info))
        best = min(tried, key=lambda entry: entry[0])
        fitted[fold] = {"x": best[1].tolist(), "measured": best[2], "knobs": knobs}
        print(f"{fold}: fitted {dict(zip(knobs, np.round(best[1], 4).tolist(), strict=True))} -> {best[2]}", flush=True)
    print("frozen values (egosim/presets.py: T2FPV_V2_FITTED per fold, TBD_V2_FITTED for the crowd):")
    for fold, entry in fitted.items():
        values = ", ".join(f'"{k}": {v:.4f}' for k, v in zip(entry["knobs"], entry["x"], strict=True))
        print(f'    "{fold}": {{{values}}},')
    return 0


if __name__ == "__main__":
    sys.exit(main())
