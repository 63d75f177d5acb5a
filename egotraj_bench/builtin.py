"""Every built-in benchmark and predictor: one flat table of `register(id, "module:attr", ...)`.

As in gymnasium's `envs/__init__.py`, each id is one line with a lazy target, so registering
imports nothing (no simulator, no torch), `grep <id>` lands here, and the registry itself
imports no plugins. `import egotraj_bench` runs this module once; third-party predictors come
from entry points (see `egotraj_bench.registry`).
"""

from __future__ import annotations

from egotraj_bench.registry import benchmark_registry, predictor_registry

BENCH = "egotraj_bench.benchmarks"
EGOSIM = "egotraj_bench.egosim.benchmarks"
EGOSIM_V1 = "egotraj_bench.egosim.benchmarks_v1"
EGOSIM_V2 = "egotraj_bench.egosim.benchmarks_v2"
MODELS = "egotraj_bench.predictors"


# ----------------------------------------------------------------------------- benchmarks
def benchmark(benchmark_id: str, target: str, /, **defaults: object) -> None:
    benchmark_registry.register(benchmark_id, target, kwargs=defaults)


# Clean ETH-UCY, leave-one-out folds and their suite.
benchmark("ETH-UCY-ETH-v0", f"{BENCH}:eth_ucy_fold", fold="eth")
benchmark("ETH-UCY-Hotel-v0", f"{BENCH}:eth_ucy_fold", fold="hotel")
benchmark("ETH-UCY-Univ-v0", f"{BENCH}:eth_ucy_fold", fold="univ")
benchmark("ETH-UCY-Zara1-v0", f"{BENCH}:eth_ucy_fold", fold="zara1")
benchmark("ETH-UCY-Zara2-v0", f"{BENCH}:eth_ucy_fold", fold="zara2")
benchmark("ETH-UCY-v0", f"{BENCH}:suite", benchmark_id="ETH-UCY-v0", source="eth_ucy",
          members=["ETH-UCY-ETH-v0", "ETH-UCY-Hotel-v0", "ETH-UCY-Univ-v0", "ETH-UCY-Zara1-v0", "ETH-UCY-Zara2-v0"],
          description="clean ETH-UCY, average of the five leave-one-out folds")


# T2FPV-ETH: real FPV-derived histories, downloaded L2 files.
def t2fpv(fold: str, name: str) -> None:
    benchmark(f"T2FPV-ETH-{name}-v0", f"{BENCH}:l2_benchmark", benchmark_id=f"T2FPV-ETH-{name}-v0",
              source="t2fpv", pattern=f"t2fpv_{fold}_{{split}}.npz", max_agents=32, suite="T2FPV-ETH-v0",
              description=f"T2FPV-ETH fold {name}: real FPV-derived histories (L2 npz, downloaded)")


t2fpv("eth", "ETH")
t2fpv("hotel", "Hotel")
t2fpv("univ", "Univ")
t2fpv("zara1", "Zara1")
t2fpv("zara2", "Zara2")
benchmark("T2FPV-ETH-v0", f"{BENCH}:suite", benchmark_id="T2FPV-ETH-v0", source="t2fpv",
          members=["T2FPV-ETH-ETH-v0", "T2FPV-ETH-Hotel-v0", "T2FPV-ETH-Univ-v0", "T2FPV-ETH-Zara1-v0",
                   "T2FPV-ETH-Zara2-v0"],
          description="T2FPV-ETH, average of the five folds (the paper's AVG row)")

benchmark("EgoTraj-TBD-v0", f"{BENCH}:l2_benchmark", benchmark_id="EgoTraj-TBD-v0", source="egotraj",
          pattern="egotraj_tbd_{split}.npz", max_agents=16,
          description="EgoTraj-TBD: real robot ego-view histories (L2 npz, downloaded)")

# EgoSim: ETH-UCY folds and a synthetic crowd seen through the simulator (generated, cached).
# v0: observer scenes where someone is seen, 15% train/val; v1: built as T2FPV-ETH (every agent
# an observer, 3-of-8 rule) and a crowd at EgoTraj-TBD's scale (210 simulated minutes); v2: T2FPV's
# matching as its code does it, noise fitted per fold to Table I, and real UCY motion for the crowd.
def egosim_eth(fold: str, name: str) -> None:
    benchmark(f"EgoSim-ETH-{name}-v0", f"{EGOSIM}:egosim_eth_fold", fold=fold)
    benchmark(f"EgoSim-ETH-{name}-v1", f"{EGOSIM_V1}:egosim_eth_fold_v1", fold=fold)
    benchmark(f"EgoSim-ETH-{name}-v2", f"{EGOSIM_V2}:egosim_eth_fold_v2", fold=fold)


egosim_eth("eth", "ETH")
egosim_eth("hotel", "Hotel")
egosim_eth("univ", "Univ")
egosim_eth("zara1", "Zara1")
egosim_eth("zara2", "Zara2")
for version, built_as in ((0, "t2fpv-like"), (1, "t2fpv-like, built as T2FPV-ETH"),
                          (2, "built as T2FPV's code builds T2FPV-ETH, noise fitted per fold to Table I")):
    benchmark(f"EgoSim-ETH-v{version}", f"{BENCH}:suite", benchmark_id=f"EgoSim-ETH-v{version}", source="eth_ucy",
              members=[f"EgoSim-ETH-{name}-v{version}" for name in ("ETH", "Hotel", "Univ", "Zara1", "Zara2")],
              description=f"ETH-UCY through EgoSim ({built_as}), average of the five folds")
benchmark("EgoSim-Crowd-v0", f"{EGOSIM}:egosim_crowd")
benchmark("EgoSim-Crowd-v1", f"{EGOSIM_V1}:egosim_crowd_v1")
benchmark("EgoSim-Crowd-v2", f"{EGOSIM_V2}:egosim_crowd_v2")


# ----------------------------------------------------------------------------- predictors
def predictor(name: str, target: str, summary: str, /, **defaults: object) -> None:
    predictor_registry.register(name, target, kwargs=defaults, summary=summary)


predictor("cv", f"{MODELS}.classical:ConstantVelocity", "constant velocity from the last two valid steps")
predictor("interp-cv", f"{MODELS}.classical:InterpolatedConstantVelocity",
          "linear interpolation of invalid steps, then constant velocity")
predictor("kalman", f"{MODELS}.classical:KalmanCV", "constant-velocity Kalman filter that skips invalid steps")
predictor("moflow", f"{MODELS}.moflow:MoFlow", "MoFlow: single-stream flow matching, K learned query slots (torch)")
predictor("biflow", f"{MODELS}.biflow:BiFlow",
          "BiFlow: dual-stream flow matching with history reconstruction and EgoAnchor (torch)")
predictor("vrnn", f"{MODELS}.vrnn:VRNN", "VRNN: variational recurrent network, T2FPV baseline (torch)")
predictor("ac-vrnn", f"{MODELS}.ac_vrnn:ACVRNN", "A-VRNN / AC-VRNN: VRNN with graph attention over the scene (torch)")
predictor("sgnet", f"{MODELS}.sgnet:SGNet", "SGNet-CVAE: stepwise goal-driven network with a CVAE (torch)")
predictor("tutr", f"{MODELS}.tutr:TUTR", "TUTR: motion modes from k-means + social transformer (torch)")

# `<name>+cofe`: the learned predictor behind T2FPV's CoFE history correction. Models whose
# batches carry the history are trained end-to-end with it (e2e), the flow models get a
# pretrained, frozen CoFE (pre). Written out here so that listing needs no torch; a test checks
# these modes against `egotraj_bench.predictors.cofe.cofe_variants`, which reads the classes.
COFE = f"{MODELS}.cofe:CoFE"


def cofe(base: str, mode: str) -> None:
    predictor(f"{base}+cofe", COFE, f"{base} behind CoFE history correction ({mode})", base=base, mode=mode)


cofe("vrnn", "e2e")
cofe("ac-vrnn", "e2e")
cofe("sgnet", "e2e")
cofe("tutr", "e2e")
cofe("moflow", "pre")
cofe("biflow", "pre")


# `<name>+cofe-fv`: the same, with CoFE's reconstruction anchored at the first *valid* history
# step rather than at the first (possibly extrapolated) point as T2FPV does; end-to-end only.
def cofe_first_valid(base: str) -> None:
    predictor(f"{base}+cofe-fv", COFE, f"{base} behind CoFE anchored at the first valid step (e2e)",
              base=base, mode="e2e", anchor="first_valid")


cofe_first_valid("vrnn")
cofe_first_valid("ac-vrnn")
cofe_first_valid("sgnet")
cofe_first_valid("tutr")


# Budgets defined outside the model modules (the schedule study's, `cpu-v2`): added to a
# learned class's `budgets` when it loads; their settings enter the identity of their jobs.
def _install_table_budgets(target: object) -> None:
    from egotraj_bench.budget_table import install

    install(target)


predictor_registry.add_load_hook(_install_table_budgets)


# Severity sweeps of the v2 stand-ins: `<base>.<stage>.x<level>-v0`, one noise stage scaled
# from off (0) through the preset (1) to 2x (egotraj_bench/egosim/sweeps.py); `list --sweeps`.
def _register_sweeps() -> None:
    from egotraj_bench.egosim.sweeps import register_sweeps

    register_sweeps(registry=benchmark_registry)


benchmark_registry.add_loader(_register_sweeps)
