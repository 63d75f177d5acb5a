"""Wall time of one plan under each executor: 12 classical jobs (cv, kalman, interp-cv x
seeds 0-3) and 2 small learned jobs (vrnn at the `test` budget x seeds 0-1) on a 12-scene
EgoTraj-TBD fixture, into a fresh results folder and checkpoint cache.

    python experiments/scale_out_timing.py sequential
    python experiments/scale_out_timing.py process      # --workers 2 --threads-per-worker 1
    python experiments/scale_out_timing.py ray          # a local cluster of 2 CPUs, started here

The plan takes two `evaluate` calls (one seed list each), so for Ray the cluster is started
once, inside the timed span, as the executor would start it.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.fixtures import write_tbd  # noqa: E402


def main(executor: str) -> None:
    work = Path(tempfile.mkdtemp(prefix="scale-timing-"))
    os.environ["EGOTRAJ_BENCH_CACHE"] = str(work / "cache")  # learned jobs train afresh
    import egotraj_bench as eb

    options = {"data_dir": str(write_tbd(work / "egotraj", num_scenes=12))}
    resources = {"workers": 2, "threads_per_worker": 1} if executor != "sequential" else {}
    started = time.perf_counter()
    ray = None
    if executor == "ray":
        import ray

        ray.init(num_cpus=2, include_dashboard=False)
    cluster_s = time.perf_counter() - started
    try:
        for predictors, seeds in ((["cv", "kalman", "interp-cv"], [0, 1, 2, 3]), (["vrnn"], [0, 1])):
            eb.evaluate("EgoTraj-TBD-v0", predictors, seeds, benchmark_options=options, budget="test",
                        results_dir=work / "results", executor=executor, progress=False,
                        **({} if executor == "ray" else resources))
    finally:
        if ray is not None:
            ray.shutdown()
    elapsed = time.perf_counter() - started
    print(f"{executor}: {len(list((work / 'results').rglob('*.json')))} records in {elapsed:.1f} s "
          f"(load {os.getloadavg()[0]:.2f}" + (f"; Ray cluster start {cluster_s:.1f} s)" if ray else ")"))


if __name__ == "__main__":
    main(sys.argv[1])
