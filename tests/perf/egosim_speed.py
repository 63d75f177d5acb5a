"""Time the generation of every EgoSim benchmark and print its noise statistics.

    python tests/perf/egosim_speed.py [--seed 0] [--cache DIR] [--only crowd|eth] [--version v0|v1|v2]

Targets: v0: all EgoSim-ETH folds and splits in under 5 minutes on 2 cores, EgoSim-Crowd-v0
in under 30 s; v1: EgoSim-Crowd-v1 in under 240 s, all EgoSim-ETH-v1 folds in under 10 min;
v2: EgoSim-Crowd-v2 and each EgoSim-ETH-v2 fold in under 240 s (each fold's time is printed).
The machine's load (`os.getloadavg`) is printed with every timing: the cores may be shared, so
beside the wall time each line gives the CPU time (user + sys of this process and its finished
pool workers), which other jobs affect less. The cache defaults to a fresh temporary folder, so
the timings include generation. The ETH-UCY data comes from EGOTRAJ_BENCH_DATA or a fallback data folder beside the
repository.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO_ROOT))

from egotraj_bench.data.scenes import concatenate  # noqa: E402
from egotraj_bench.egosim import benchmarks as egobench  # noqa: E402
from egotraj_bench.egosim import benchmarks_v1, benchmarks_v2  # noqa: E402
from egotraj_bench.egosim.stats import noise_statistics  # noqa: E402


def data_dir() -> Path | None:
    if os.environ.get("EGOTRAJ_BENCH_DATA"):
        return Path(os.environ["EGOTRAJ_BENCH_DATA"]) / "eth_ucy"
    shared = REPO_ROOT.parent / "shared" / "data" / "eth_ucy"
    return shared if shared.is_dir() else None


def line(name: str, split: str, seconds: float, scenes) -> str:
    stats = noise_statistics(scenes)
    every, seen = stats["all"], stats["non_ego"]
    return (f"{name:22s} {split:5s} {seconds:7.1f}s  scenes {scenes.num_scenes:6d} rows {scenes.num_agents:7d}  "
            f"noisy {every['noisy_rate']:.3f} / {seen['noisy_rate']:.3f}  "
            f"err {every['history_error']:.2f} / {seen['history_error']:.2f} m  "
            f"idsw {seen.get('id_switch_share', float('nan')):.3f}")


def load() -> str:
    return "/".join(f"{value:.1f}" for value in os.getloadavg())


def cpu_seconds() -> float:
    """User + sys time of this process and of its children that have ended (the pool workers)."""
    times = os.times()
    return times.user + times.system + times.children_user + times.children_system


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--cache", type=Path, default=None)
    parser.add_argument("--only", choices=("crowd", "eth"), default=None)
    parser.add_argument("--version", choices=("v0", "v1", "v2"), default="v0")
    parser.add_argument("--folds", nargs="+", choices=list(egobench.FOLD_NAMES), default=list(egobench.FOLD_NAMES))
    args = parser.parse_args()
    crowd_factory = {"v0": egobench.egosim_crowd, "v1": benchmarks_v1.egosim_crowd_v1,
                     "v2": benchmarks_v2.egosim_crowd_v2}[args.version]
    eth_factory = {"v0": egobench.egosim_eth_fold, "v1": benchmarks_v1.egosim_eth_fold_v1,
                   "v2": benchmarks_v2.egosim_eth_fold_v2}[args.version]
    cache = args.cache or Path(tempfile.mkdtemp(prefix="egosim-speed-"))
    os.environ["EGOTRAJ_BENCH_CACHE"] = str(cache)
    print(f"cache: {cache}   (statistics: all rows / non-ego rows)")
    if args.only in (None, "crowd"):
        start, cpu = time.perf_counter(), cpu_seconds()
        bench = crowd_factory(seed=args.seed)
        parts = [bench.load(split) for split in egobench.SPLITS]
        elapsed, cpu = time.perf_counter() - start, cpu_seconds() - cpu
        print(line(bench.id, "all", elapsed, concatenate(parts)))
        for split, scenes in zip(egobench.SPLITS, parts, strict=True):
            print(line(bench.id, split, 0.0, scenes))
        print(f"{bench.id} generated in {elapsed:.1f} s wall, {cpu:.1f} s CPU, load {load()}")
    if args.only in (None, "eth"):
        root = data_dir()
        if root is None:
            print("ETH-UCY data not found: set EGOTRAJ_BENCH_DATA; skipping EgoSim-ETH")
            return 0
        total, cpu = time.perf_counter(), cpu_seconds()
        for fold in args.folds:
            bench = eth_factory(fold, data_dir=root, seed=args.seed)
            fold_start, fold_cpu = time.perf_counter(), cpu_seconds()
            for split in egobench.SPLITS:
                start = time.perf_counter()
                scenes = bench.load(split)
                print(line(bench.id, split, time.perf_counter() - start, scenes) + f"  load {load()}", flush=True)
            print(f"{bench.id} generated in {time.perf_counter() - fold_start:.1f} s wall, "
                  f"{cpu_seconds() - fold_cpu:.1f} s CPU, load {load()}", flush=True)
        elapsed, cpu = time.perf_counter() - total, cpu_seconds() - cpu
        print(f"EgoSim-ETH-{args.version} ({len(args.folds)} folds x 3 splits) generated in {elapsed:.1f} s wall, {cpu:.1f} s CPU, "
              f"load {load()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
