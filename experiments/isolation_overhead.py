"""What isolated mode (`evaluate(isolate=True)`, `--isolate`) costs: wall time of one job in
the job's process and in an isolated worker, alternating, for one classical and one small
learned job, on the real ETH-UCY Hotel fold (the data root of $EGOTRAJ_BENCH_DATA).

    python experiments/isolation_overhead.py            # 3 rounds; prints one line per job and mode

- classical: `cv` on ETH-UCY-Hotel-v0 (test split, 1,053 agent rows).
- learned: `tutr` at the `test` budget (2 epochs of 2 steps) on ETH-UCY-Hotel-v0; its
  checkpoint is trained once first (into a fresh cache), so both modes then load it and
  predict: the difference is the worker's start, its imports (torch), the train/val splits
  sent to it, and the batches and answers passed both ways.

Each job runs with no results folder (nothing reused), planning included, as `evaluate`
runs it from the command line. The median over the rounds is printed, then where the
isolated learned job's time goes.
"""

from __future__ import annotations

import os
import statistics
import sys
import tempfile
import time
import warnings

JOBS = [("cv", "ETH-UCY-Hotel-v0", "cpu"), ("tutr", "ETH-UCY-Hotel-v0", "test")]


def main(rounds: int = 3) -> None:
    os.environ["EGOTRAJ_BENCH_CACHE"] = tempfile.mkdtemp(prefix="isolation-overhead-")
    import egotraj_bench as eb

    warnings.simplefilter("ignore")  # evaluate() without results_dir warns that it saves nothing
    print(f"python {sys.version.split()[0]}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}")
    for predictor, benchmark, budget in JOBS:
        run = dict(budget=budget, progress=False, k_list=(1, 20))
        eb.evaluate(benchmark, [predictor], **run)  # warm: data cache, checkpoint, imports
        times: dict[bool, list[float]] = {False: [], True: []}
        metrics = {}
        for _ in range(rounds):
            for isolate in (False, True):
                started = time.perf_counter()
                frame = eb.evaluate(benchmark, [predictor], isolate=isolate, **run)
                times[isolate].append(time.perf_counter() - started)
                metrics[isolate] = frame.attrs["records"][0]["metrics"]
        assert metrics[False] == metrics[True], "isolated and in-process numbers differ"
        shared, isolated = (statistics.median(times[m]) for m in (False, True))
        print(f"{predictor} ({budget}) on {benchmark}: in process {shared:.2f} s, isolated {isolated:.2f} s, "
              f"overhead {isolated - shared:+.2f} s ({isolated / shared:.1f}x); same metrics "
              f"(minADE@20 {metrics[True]['minADE@20']:.4f}); runs {[round(t, 2) for t in times[False]]} / "
              f"{[round(t, 2) for t in times[True]]}")


def phases(predictor: str = "tutr", benchmark: str = "ETH-UCY-Hotel-v0", budget: str = "test") -> None:
    """Where an isolated job's time goes: the planning worker, the job worker's start (its
    imports: egotraj_bench, torch) and build, sending train/val and fitting, predicting."""
    import pickle

    import egotraj_bench as eb
    from egotraj_bench.isolation import RemotePredictor, describe_isolated

    bench = eb.get(benchmark)
    train, val, test = bench.load("train"), bench.load("val"), bench.load("test")
    times = {}
    started = time.perf_counter()
    describe_isolated([(predictor, {})])
    times["planning worker"] = time.perf_counter() - started
    started = time.perf_counter()
    remote = RemotePredictor(predictor, {})
    times["job worker start + build"] = time.perf_counter() - started
    started = time.perf_counter()
    size = len(pickle.dumps((train, val)))
    remote.fit(train, val, seed=0, budget=budget, progress=False)
    times[f"send train/val ({size / 1e6:.0f} MB) + fit"] = time.perf_counter() - started
    started = time.perf_counter()
    remote.seed(0)
    for _, obs in test.batches(256):
        remote.predict(obs, 20)
    times[f"predict {test.num_agents} rows"] = time.perf_counter() - started
    remote.close()
    print(f"{predictor} isolated, by phase: " + ", ".join(f"{name} {seconds:.2f} s" for name, seconds in times.items()))


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 3)
    phases()
