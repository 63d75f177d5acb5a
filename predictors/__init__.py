"""Every predictor of egotraj-bench, registered by name with lazy targets.

Importing this package imports no model code: each name points at `module:Class`, loaded
when first made. Learned models import torch only then.
"""

from egotraj_bench.registry import predictor_registry

BUILTIN = {
    "cv": ("predictors.classical:ConstantVelocity", "constant velocity from the last two valid steps"),
    "interp-cv": ("predictors.classical:InterpolatedConstantVelocity",
                  "linear interpolation of invalid steps, then constant velocity"),
    "kalman": ("predictors.classical:KalmanCV", "constant-velocity Kalman filter that skips invalid steps"),
    "moflow": ("predictors.moflow:MoFlow", "MoFlow: single-stream flow matching, K learned query slots (torch)"),
    "biflow": ("predictors.biflow:BiFlow",
               "BiFlow: dual-stream flow matching with history reconstruction and EgoAnchor (torch)"),
}

for _name, (_target, _summary) in BUILTIN.items():
    if _name not in predictor_registry._entries:
        predictor_registry.register(_name, _target, summary=_summary)
