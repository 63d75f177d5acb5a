"""Numbers reported in the EgoTraj-Bench paper (BiFlow), typed in for reference rows.

These come from real T2FPV-ETH and EgoTraj-TBD data and are not reproduced by this
repository's records (which use the simulated EgoSim benchmarks): the leaderboard shows them
as reference, labelled as such, and compares rankings only.
"""

from __future__ import annotations

from dataclasses import dataclass

SOURCE_RESULTS = "Table II of the paper (minADE@20 / minFDE@20, metres)"
SOURCE_ABLATION = "Table III of the paper (ablation of BiFlow on EgoTraj-TBD, minADE/minFDE@K, metres)"
REFERENCE_NOTE = "reported in the paper, real T2FPV-ETH / EgoTraj-TBD data, not reproduced here"

COLUMNS = ("ETH", "Hotel", "Univ", "Zara1", "Zara2", "AVG", "EgoTraj-TBD")
# Table II, one row per model: (minADE@20, minFDE@20) per column of COLUMNS. ETH..Zara2 and AVG
# are the T2FPV-ETH folds and their mean; the paper prints the folds as ETH, HOTEL, ZARA1, ZARA2, UNIV.
_T = tuple[float, float]
TABLE_II: dict[str, tuple[_T, _T, _T, _T, _T, _T, _T]] = {
    #              ETH           Hotel         Univ          Zara1         Zara2         AVG           TBD
    "vrnn":         ((1.35, 2.00), (1.30, 1.73), (2.24, 2.89), (1.14, 1.68), (1.54, 2.10), (1.51, 2.08), (0.76, 1.26)),
    "vrnn+cofe":    ((1.52, 2.35), (1.06, 1.53), (1.27, 1.62), (1.65, 2.10), (1.06, 1.63), (1.31, 1.84), (0.68, 1.19)),
    "ac-vrnn":      ((1.39, 2.04), (1.31, 1.75), (2.26, 3.00), (1.04, 1.40), (1.47, 1.93), (1.49, 2.03), (0.82, 1.38)),
    "ac-vrnn+cofe": ((1.47, 2.18), (1.16, 1.72), (1.54, 1.88), (1.03, 1.48), (1.31, 1.69), (1.30, 1.79), (0.63, 1.09)),
    "sgnet":        ((1.43, 1.97), (0.72, 1.00), (1.48, 1.73), (0.58, 0.79), (0.78, 0.91), (1.00, 1.28), (0.34, 0.52)),
    "sgnet+cofe":   ((0.98, 1.32), (0.59, 0.76), (1.23, 1.48), (0.55, 0.76), (0.73, 0.86), (0.82, 1.04), (0.37, 0.58)),
    "tutr":         ((1.25, 1.54), (1.04, 1.47), (1.10, 1.30), (0.77, 1.00), (0.75, 0.91), (0.98, 1.12), (0.58, 0.72)),
    "tutr+cofe":    ((1.02, 1.41), (0.85, 1.26), (1.02, 1.24), (0.62, 0.93), (0.72, 0.82), (0.85, 1.13), (0.52, 0.67)),
    "moflow":       ((0.85, 1.22), (0.63, 0.89), (0.92, 1.10), (0.46, 0.63), (0.50, 0.60), (0.67, 0.88), (0.21, 0.29)),
    "moflow+cofe":  ((0.88, 1.26), (0.62, 0.87), (0.92, 1.08), (0.52, 0.67), (0.53, 0.63), (0.69, 0.90), (0.26, 0.36)),
    "biflow":       ((0.66, 0.85), (0.49, 0.59), (0.91, 1.08), (0.42, 0.58), (0.50, 0.62), (0.60, 0.74), (0.19, 0.27)),
}

# As printed. One inconsistency is the paper's own: TUTR's AVG minFDE is 1.12 while its five
# folds average 1.244 (every other AVG is the fold mean to 0.01).
KNOWN_AVG_MISMATCH = {("tutr", "minFDE@20")}

ABLATION_K = (1, 5, 10)
# Table III: (model, components SI/EA/SE) -> (minADE, minFDE) at K = 1, 5, 10 on EgoTraj-TBD.
ABLATION: dict[str, tuple[_T, _T, _T]] = {
    "MoFlow":                    ((0.84, 1.45), (0.46, 0.76), (0.31, 0.48)),
    "BiFlow (SI)":               ((0.76, 1.37), (0.42, 0.72), (0.29, 0.47)),
    "BiFlow (SI + EA)":          ((0.73, 1.32), (0.40, 0.69), (0.28, 0.45)),
    "BiFlow (SI + EA + SE)":     ((0.70, 1.21), (0.38, 0.63), (0.26, 0.41)),
}
ABLATION_LEGEND = "SI: social interaction in the encoder, EA: EgoAnchor distillation, SE: shared encoder"


def t2fpv_avg_ade() -> dict[str, float]:
    """The paper's T2FPV-ETH AVG minADE@20 per model (for rank agreement)."""
    return {model: row[COLUMNS.index("AVG")][0] for model, row in TABLE_II.items()}


# ------------------------------------------------------------------------------ claims
# Where a claim's numbers come from, and the stand-in it is tested on (`findings.STAND_INS`).
T2FPV, TBD, BOTH = "T2FPV-ETH", "EgoTraj-TBD", "both"


@dataclass(frozen=True)
class Claim:
    """One quantitative statement of the paper's results, stated once.

    `sentence` is the paper's own (abstract, introduction or Sec. V); `source` the data its
    numbers come from: T2FPV-ETH (Table II's five folds and AVG), EgoTraj-TBD (Table II's
    last column, Table III) or both; `numbers` the paper's figures behind it; `rows` which
    test rows it is about: "all" (as the paper reports), "nonego" (the rows whose history
    carries ego-view noise: a claim about denoising histories) or "incomplete" (rows with an
    invalid history step, the only rows CoFE changes)."""

    key: str
    statement: str
    sentence: str
    source: str
    numbers: str
    rows: str = "all"


def _gain(better: float, base: float) -> float:
    return (base - better) / base * 100


def _avg(model: str, metric: int = 0) -> float:
    return TABLE_II[model][COLUMNS.index("AVG")][metric]


def _tbd(model: str, metric: int = 0) -> float:
    return TABLE_II[model][COLUMNS.index("EgoTraj-TBD")][metric]


HEADLINE_ADE, HEADLINE_FDE = 10.0, 13.0  # "over 10% in minADE and 13% in minFDE averaged over datasets"
MARGIN_ADE, MARGIN_FDE = 11.0, 15.0      # "outperforming the prior SOTA by over 11% and 15%"
SMALL_K_GAIN = 16.0                      # "improves minADE and minFDE by around 16%" at K = 1


def _headline_numbers() -> str:
    ade = (_gain(_avg("biflow"), _avg("moflow")) + _gain(_tbd("biflow"), _tbd("moflow"))) / 2
    fde = (_gain(_avg("biflow", 1), _avg("moflow", 1)) + _gain(_tbd("biflow", 1), _tbd("moflow", 1))) / 2
    return (f"vs MoFlow, the best baseline on both: T2FPV-ETH AVG {_gain(_avg('biflow'), _avg('moflow')):.1f}% / "
            f"{_gain(_avg('biflow', 1), _avg('moflow', 1)):.1f}%, EgoTraj-TBD {_gain(_tbd('biflow'), _tbd('moflow')):.1f}% / "
            f"{_gain(_tbd('biflow', 1), _tbd('moflow', 1)):.1f}% (minADE / minFDE@20); their mean {ade:.1f}% / {fde:.1f}% "
            f"(the text says over {HEADLINE_ADE:.0f}% / {HEADLINE_FDE:.0f}%)")


CLAIMS: tuple[Claim, ...] = (
    Claim("degradation", "Noise degrades every method",
          "Across architectures, ego-view noise substantially degrades performance relative to clean-history results.",
          T2FPV, "Table II vs clean ETH-UCY; Sec. III: MoFlow's minADE@20 rises to 0.67 m from about 0.20 m"),
    Claim("tutr-vs-recurrent", "TUTR beats recurrent models",
          "Recurrent models (VRNN/AC-VRNN/SGNet) degrade more severely due to error accumulation under corrupted "
          "histories, while the attention-based predictor TUTR is generally more competitive but still struggles "
          "under realistic noise.",
          T2FPV, f"T2FPV-ETH AVG minADE@20: TUTR {_avg('tutr'):.2f}, SGNet {_avg('sgnet'):.2f}, AC-VRNN "
                 f"{_avg('ac-vrnn'):.2f}, VRNN {_avg('vrnn'):.2f} (on EgoTraj-TBD SGNet {_tbd('sgnet'):.2f} beats "
                 f"TUTR {_tbd('tutr'):.2f}: 'generally')"),
    Claim("moflow-strongest", "MoFlow strongest prior method",
          "Among prior methods, the flow-matching model MoFlow is the strongest competitor, ...",
          BOTH, f"minADE@20: T2FPV-ETH AVG {_avg('moflow'):.2f} (next: MoFlow + CoFE {_avg('moflow+cofe'):.2f}); "
                f"EgoTraj-TBD {_tbd('moflow'):.2f} (next: MoFlow + CoFE {_tbd('moflow+cofe'):.2f})"),
    Claim("biflow-best", "BiFlow is the best method",
          "On T2FPV-ETH, it achieves state-of-the-art (SOTA) performance with minADE@20 of 0.60 and minFDE@20 of "
          "0.74 [...] On EgoTraj-TBD, it shows consistent improvements over existing methods.",
          BOTH, f"minADE@20: T2FPV-ETH AVG {_avg('biflow'):.2f} vs {_avg('moflow'):.2f}; EgoTraj-TBD "
                f"{_tbd('biflow'):.2f} vs {_tbd('moflow'):.2f} (MoFlow second on both)"),
    Claim("biflow-margin", f"BiFlow > prior SOTA by {MARGIN_ADE:.0f}%/{MARGIN_FDE:.0f}%",
          "... outperforming the prior SOTA by over 11% and 15%, respectively.",
          T2FPV, f"T2FPV-ETH AVG vs MoFlow: minADE@20 {_gain(_avg('biflow'), _avg('moflow')):.1f}%, minFDE@20 "
                 f"{_gain(_avg('biflow', 1), _avg('moflow', 1)):.1f}% (the text says over {MARGIN_ADE:.0f}% / "
                 f"{MARGIN_FDE:.0f}%)"),
    Claim("headline", f"BiFlow +{HEADLINE_ADE:.0f}%/{HEADLINE_FDE:.0f}% over baselines",
          "... outperforms baselines by over 10% in minADE and 13% in minFDE averaged over datasets ...",
          BOTH, _headline_numbers()),
    Claim("joint-denoising", "BiFlow beats MoFlow (noisy)",
          "... BiFlow's consistent improvements over MoFlow suggest that jointly modeling history denoising and "
          "future forecasting is beneficial under ego-view noise.",
          BOTH, f"minADE@20: T2FPV-ETH AVG {_avg('biflow'):.2f} vs {_avg('moflow'):.2f}; EgoTraj-TBD "
                f"{_tbd('biflow'):.2f} vs {_tbd('moflow'):.2f}; Table III at K = 1: "
                f"{ABLATION['BiFlow (SI + EA + SE)'][0][0]:.2f} vs {ABLATION['MoFlow'][0][0]:.2f}", rows="nonego"),
    Claim("small-k", "BiFlow gains most at small K",
          "Notably, as shown in Table III, our model achieves significant improvements when generating fewer future "
          "trajectory candidates (i.e., smaller K). Specifically, with the same reduced number of samples, our "
          "approach improves minADE and minFDE by around 16% compared to the prior SOTA.",
          TBD, f"EgoTraj-TBD minADE vs MoFlow: {_gain(ABLATION['BiFlow (SI + EA + SE)'][0][0], ABLATION['MoFlow'][0][0]):.0f}% "
               f"at K = 1 (Table III: {ABLATION['BiFlow (SI + EA + SE)'][0][0]:.2f} vs {ABLATION['MoFlow'][0][0]:.2f}), "
               f"{_gain(_tbd('biflow'), _tbd('moflow')):.0f}% at K = 20 (Table II: {_tbd('biflow'):.2f} vs "
               f"{_tbd('moflow'):.2f})"),
    *(Claim(f"cofe-{base}", f"CoFE helps {name}",
            "... while integrating CoFE brings improvements for some models, the gains are limited, ...",
            BOTH, f"minADE@20 with / without CoFE: T2FPV-ETH AVG {_avg(base + '+cofe'):.2f} vs {_avg(base):.2f}, "
                  f"EgoTraj-TBD {_tbd(base + '+cofe'):.2f} vs {_tbd(base):.2f}", rows="incomplete")
      for base, name in (("vrnn", "VRNN"), ("ac-vrnn", "AC-VRNN"), ("tutr", "TUTR"))),
    Claim("cofe-sgnet", "CoFE helps SGNet",
          "... while integrating CoFE brings improvements for some models, the gains are limited, ...",
          T2FPV, f"T2FPV-ETH AVG minADE@20 {_avg('sgnet+cofe'):.2f} vs {_avg('sgnet'):.2f} (on EgoTraj-TBD the "
                 "other way: the next claim)", rows="incomplete"),
    Claim("cofe-sgnet-tbd", "CoFE hurts SGNet",
          "... while integrating CoFE brings improvements for some models, the gains are limited, ...",
          TBD, f"EgoTraj-TBD minADE@20 {_tbd('sgnet+cofe'):.2f} vs {_tbd('sgnet'):.2f}", rows="incomplete"),
    Claim("cofe-flow", "CoFE degrades MoFlow",
          "... and flow-based methods can even degrade.",
          BOTH, f"minADE@20 with / without CoFE: T2FPV-ETH AVG {_avg('moflow+cofe'):.2f} vs {_avg('moflow'):.2f}, "
                f"EgoTraj-TBD {_tbd('moflow+cofe'):.2f} vs {_tbd('moflow'):.2f}", rows="incomplete"),
    Claim("tbd-lower", "All methods lower on TBD",
          "Note that for all models, including BiFlow, the ADE/FDE values on EgoTraj-TBD are lower than those "
          "evaluated on T2FPV-ETH.",
          BOTH, "Table II: every row's EgoTraj-TBD column below its T2FPV-ETH AVG"),
    Claim("ablation-si", "Social interaction helps",
          "When only SI is added, BiFlow achieves notable improvements over MoFlow, reducing minADE/minFDE by over "
          "9% at K=1.",
          TBD, f"Table III minADE@1 {ABLATION['BiFlow (SI)'][0][0]:.2f} vs {ABLATION['MoFlow'][0][0]:.2f}"),
    Claim("ablation-ea", "EgoAnchor helps",
          "Incorporating EA further enhances performance, yielding a 13% improvement with the same K.",
          TBD, f"Table III minADE@1 {ABLATION['BiFlow (SI + EA)'][0][0]:.2f} vs {ABLATION['BiFlow (SI)'][0][0]:.2f}"),
    Claim("ablation-se", "The shared encoder helps",
          "With all components (SI, EA, and SE) integrated, the full model achieves the best performance, improving "
          "minADE and minFDE by 16%, 17%, and 16% at K=1, K=5, and K=10, respectively.",
          TBD, f"Table III minADE@1 {ABLATION['BiFlow (SI + EA + SE)'][0][0]:.2f} vs "
               f"{ABLATION['BiFlow (SI + EA)'][0][0]:.2f}"),
    Claim("ranking", "Methods rank as in Table II",
          "(not a claim of the paper: the test of our stand-ins) Table II's order of the methods.",
          BOTH, "Table II minADE@20: T2FPV-ETH AVG and EgoTraj-TBD columns"),
)


def claim(key: str) -> Claim:
    return next(c for c in CLAIMS if c.key == key)
