"""egotraj-bench: evaluate trajectory predictors under realistic ego-view observation noise.

    import egotraj_bench as eb
    results = eb.evaluate(benchmarks="EgoSim-Crowd-v0", predictors=["cv", "kalman"], results_dir="results")
    print(eb.leaderboard.main_table(results))

The predictor contract (`eb.Predictor`, `eb.Prediction`) is part of the core; the models in
`egotraj_bench.predictors` are imported by name on first use (see `egotraj_bench/builtin.py`),
so importing the core needs no torch.
"""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0"

from egotraj_bench import builtin  # noqa: F401  (registers the built-in benchmarks and predictors)
from egotraj_bench.benchmarks import (
    Benchmark,
    expand,
    get,
    list_benchmarks,
    load,
    register_benchmark,
)
from egotraj_bench.data.l2 import read_l2, write_l2
from egotraj_bench.data.scenes import Observation, SceneSet
from egotraj_bench.env import make, make_vec, register_gym_envs
from egotraj_bench.errors import (
    DataFormatError,
    DataNotFoundError,
    DownloadError,
    EgoTrajError,
    PredictionError,
    UnknownIdError,
)
from egotraj_bench.evaluate import evaluate
from egotraj_bench.predictor import Prediction, Predictor
from egotraj_bench.registry import list_predictors, make_predictor, register_predictor

register_gym_envs()

_LAZY = {
    "PredictorPolicy": ("egotraj_bench.policy", "PredictorPolicy"),
    "leaderboard": ("egotraj_bench.leaderboard", None),
    "metrics": ("egotraj_bench.metrics", None),
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        module_name, attribute = _LAZY[name]
        module = importlib.import_module(module_name)
        return module if attribute is None else getattr(module, attribute)
    raise AttributeError(f"module 'egotraj_bench' has no attribute {name!r}")


__all__ = [
    "Benchmark", "DataFormatError", "DataNotFoundError", "DownloadError", "EgoTrajError", "Observation",
    "Prediction", "PredictionError", "Predictor", "PredictorPolicy", "SceneSet", "UnknownIdError", "__version__", "evaluate",
    "expand", "get", "leaderboard", "list_benchmarks", "list_predictors", "load", "make", "make_predictor", "make_vec", "metrics",
    "read_l2", "register_benchmark", "register_gym_envs", "register_predictor", "write_l2",
]
