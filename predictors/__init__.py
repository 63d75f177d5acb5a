"""Every predictor of egotraj-bench, registered by name with lazy targets.

Importing this package imports no model code: each name points at `module:Class`, loaded
when first made. Learned models import torch only then.
"""

from egotraj_bench.registry import predictor_registry

BUILTIN = {
    "cv": ("egotraj_bench.predictors.classical:ConstantVelocity", "constant velocity from the last two valid steps"),
    "interp-cv": ("egotraj_bench.predictors.classical:InterpolatedConstantVelocity",
                  "linear interpolation of invalid steps, then constant velocity"),
    "kalman": ("egotraj_bench.predictors.classical:KalmanCV", "constant-velocity Kalman filter that skips invalid steps"),
    "moflow": ("egotraj_bench.predictors.moflow:MoFlow", "MoFlow: single-stream flow matching, K learned query slots (torch)"),
    "biflow": ("egotraj_bench.predictors.biflow:BiFlow",
               "BiFlow: dual-stream flow matching with history reconstruction and EgoAnchor (torch)"),
    "vrnn": ("egotraj_bench.predictors.vrnn:VRNN", "VRNN: variational recurrent network, T2FPV baseline (torch)"),
    "ac-vrnn": ("egotraj_bench.predictors.ac_vrnn:ACVRNN", "A-VRNN / AC-VRNN: VRNN with graph attention over the scene (torch)"),
    "sgnet": ("egotraj_bench.predictors.sgnet:SGNet", "SGNet-CVAE: stepwise goal-driven network with a CVAE (torch)"),
    "tutr": ("egotraj_bench.predictors.tutr:TUTR", "TUTR: motion modes from k-means + social transformer (torch)"),
}

# `<name>+cofe`: the learned predictor behind T2FPV's CoFE history correction. Models whose
# batches carry the history are trained end-to-end with it (e2e), the flow models get a
# pretrained, frozen CoFE (pre). Declared here so that listing needs no torch; a test checks
# this table against `egotraj_bench.predictors.cofe.cofe_variants`, which reads the classes themselves.
COFE_MODES = {"vrnn": "e2e", "ac-vrnn": "e2e", "sgnet": "e2e", "tutr": "e2e", "moflow": "pre", "biflow": "pre"}

for _name, (_target, _summary) in BUILTIN.items():
    if _name not in predictor_registry._entries:
        predictor_registry.register(_name, _target, summary=_summary)
for _base, _mode in COFE_MODES.items():
    if f"{_base}+cofe" not in predictor_registry._entries:
        predictor_registry.register(f"{_base}+cofe", "egotraj_bench.predictors.cofe:CoFE", kwargs={"base": _base, "mode": _mode},
                                    summary=f"{_base} behind CoFE history correction ({_mode})")
# `<name>+cofe-fv`: the same, with CoFE's reconstruction anchored at the first *valid* history
# step rather than at the first (possibly extrapolated) point as T2FPV does; end-to-end only.
for _base, _mode in COFE_MODES.items():
    if _mode == "e2e" and f"{_base}+cofe-fv" not in predictor_registry._entries:
        predictor_registry.register(f"{_base}+cofe-fv", "egotraj_bench.predictors.cofe:CoFE",
                                    kwargs={"base": _base, "mode": _mode, "anchor": "first_valid"},
                                    summary=f"{_base} behind CoFE anchored at the first valid step (e2e)")
