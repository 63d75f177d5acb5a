"""Numbers reported in the EgoTraj-Bench paper (BiFlow), typed in for reference rows.

These come from real T2FPV-ETH and EgoTraj-TBD data and are not reproduced by this
repository's records (which use the simulated EgoSim benchmarks): the leaderboard shows them
as reference, labelled as such, and compares rankings only.
"""

from __future__ import annotations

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
