"""EgoSim: ego-view (first-person) observation noise simulated from clean trajectories.

Clean bird's-eye-view recordings go through an observer's camera, visibility, a detector,
back-projection through a believed camera and pose, a tracker and matching to truth, and
come out as L2 scenes with validity masks and per-row noise labels (see
`docs/egosim.md`). Every stage can be switched off; the same seed gives the same bytes.

    from egotraj_bench.egosim import noise_statistics, recording_from_file, simulate
    scenes = simulate(recording_from_file("crowds_zara01.txt"), "t2fpv-like", seed=0)
    noise_statistics(scenes)["non_ego"]["noisy_rate"]

Benchmarks (`egosim.benchmarks`, registered in `egotraj_bench/builtin.py`): EgoSim-ETH-{ETH,Hotel,Univ,Zara1,Zara2}-v0, the suite
EgoSim-ETH-v0, and the embedded default EgoSim-Crowd-v0 (a synthetic crowd, `crowd.py`).
Names are imported on first use, so `import egotraj_bench` does not load OpenCV.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "egosim_crowd": "benchmarks", "egosim_eth_fold": "benchmarks",
    "ROBOT": "pipeline", "SceneIndex": "pipeline", "Stages": "pipeline", "simulate": "pipeline",
    "simulate_with_index": "pipeline",
    "PRESETS": "presets", "T2FPV_LIKE": "presets", "TBD_LIKE": "presets", "Preset": "presets",
    "get_preset": "presets",
    "Recording": "recording", "StaticObstacles": "recording", "recording_from_crowd": "recording",
    "recording_from_file": "recording", "recording_from_table": "recording",
    "recordings_from_scenes": "recording",
    "render_scene": "render",
    "format_statistics": "stats", "noise_statistics": "stats",
}


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        module = importlib.import_module(f"egotraj_bench.egosim.{_EXPORTS[name]}")
        return getattr(module, name)
    raise AttributeError(f"module 'egotraj_bench.egosim' has no attribute {name!r}")


__all__ = sorted(_EXPORTS)
