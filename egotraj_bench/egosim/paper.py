"""The paper's Table I beside a stand-in's noise statistics, with a pass/fail per band.

Table I gives, per T2FPV-ETH fold and for EgoTraj-TBD, the FPV noisy rate and the
"History MSE (m)". How T2FPV computes both (its `stats.py`, `process_model`, on the test
split): over the *detection* rows only (every scene's first row, the observer, is left
out), the noisy rate is the share of invalid history steps, `missing_rate = missing /
(8 * (rows - egos))`, and "Hist MSE" is `DetHistMinADE`, the mean Euclidean *distance*
between the filled noisy history and the clean past over all 8 steps (`metrics.ADE`: the
sum of distances over rows and steps divided by rows x steps). So the statistics compared
here are those of the non-ego rows, and the history error is read as a mean distance; the
mean squared distance is printed beside it, with its own pass/fail, to show the other
reading. Bands: noisy rate within +-0.05, history error within +-20% of the paper's value.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

import numpy as np

from egotraj_bench.data.scenes import SceneSet

# Table I of the paper: (FPV noisy rate, History MSE (m)) of each T2FPV-ETH fold and of EgoTraj-TBD.
TABLE_I: dict[str, tuple[float, float]] = {
    "ETH": (0.44, 5.66),
    "Hotel": (0.51, 4.55),
    "Univ": (0.45, 2.47),
    "Zara1": (0.28, 1.23),
    "Zara2": (0.32, 2.50),
    "EgoTraj-TBD": (0.37, 0.66),
}
NOISY_RATE_BAND = 0.05  # absolute
HISTORY_ERROR_BAND = 0.20  # relative


def paper_row(benchmark_id: str) -> str | None:
    """The Table I row a benchmark stands in for (`EgoSim-ETH-Zara1-v2` -> `Zara1`), else None."""
    found = re.fullmatch(r"EgoSim-ETH-(ETH|Hotel|Univ|Zara1|Zara2)-v\d+", benchmark_id)
    if found:
        return found.group(1)
    if re.fullmatch(r"EgoSim-Crowd-v\d+", benchmark_id):
        return "EgoTraj-TBD"
    return None


@dataclass(frozen=True)
class Comparison:
    """One split's statistics over its non-ego rows beside one Table I row."""

    row: str
    rows: int
    noisy_rate: float
    mean_distance: float
    mean_squared_distance: float

    @property
    def target(self) -> tuple[float, float]:
        return TABLE_I[self.row]

    @property
    def noisy_rate_ok(self) -> bool:
        return bool(abs(self.noisy_rate - self.target[0]) <= NOISY_RATE_BAND + 1e-12)

    def history_ok(self, value: float) -> bool:
        return bool(abs(value - self.target[1]) <= HISTORY_ERROR_BAND * self.target[1] + 1e-12)

    @property
    def passed(self) -> bool:
        """Inside both bands, the history error read as a mean distance (T2FPV's computation)."""
        return self.noisy_rate_ok and self.history_ok(self.mean_distance)

    def to_dict(self) -> dict[str, Any]:
        return {"paper_row": self.row, "rows": self.rows, "noisy_rate": self.noisy_rate,
                "mean_distance": self.mean_distance, "mean_squared_distance": self.mean_squared_distance,
                "paper_noisy_rate": self.target[0], "paper_history": self.target[1],
                "noisy_rate_ok": self.noisy_rate_ok, "mean_distance_ok": self.history_ok(self.mean_distance),
                "mean_squared_distance_ok": self.history_ok(self.mean_squared_distance), "passed": self.passed}


def compare(scenes: SceneSet, row: str) -> Comparison:
    """The non-ego rows' noisy rate and history error (both readings) against Table I's `row`."""
    if row not in TABLE_I:
        raise KeyError(f"no Table I row {row!r}; rows are {', '.join(TABLE_I)}")
    seen = ~np.asarray(scenes.is_ego, dtype=bool)
    distance = np.linalg.norm(scenes.history[seen].astype(np.float64) - scenes.past[seen], axis=-1)
    valid = np.asarray(scenes.valid[seen], dtype=bool)
    nan = float("nan")
    return Comparison(row=row, rows=int(seen.sum()),
                      noisy_rate=float((~valid).mean()) if valid.size else nan,
                      mean_distance=float(distance.mean()) if distance.size else nan,
                      mean_squared_distance=float((distance**2).mean()) if distance.size else nan)


def format_comparisons(entries: list[tuple[str, str, Comparison]]) -> str:
    """A table: one line per (benchmark, split), the paper's values and a pass/fail per band."""
    head = (f"{'benchmark':22s} {'split':5s} {'rows':>7s}  {'noisy':>6s} {'paper':>5s} {'ok':>4s}  "
            f"{'dist m':>6s} {'sq m2':>6s} {'paper':>5s} {'ok(d)':>5s} {'ok(sq)':>6s}  result")
    lines = [head]
    for benchmark, split, c in entries:
        mark = {True: "pass", False: "FAIL"}
        lines.append(f"{benchmark:22s} {split:5s} {c.rows:7d}  {c.noisy_rate:6.3f} {c.target[0]:5.2f} "
                     f"{mark[c.noisy_rate_ok]:>4s}  {c.mean_distance:6.2f} {c.mean_squared_distance:6.2f} "
                     f"{c.target[1]:5.2f} {mark[c.history_ok(c.mean_distance)]:>5s} "
                     f"{mark[c.history_ok(c.mean_squared_distance)]:>6s}  {mark[c.passed]}")
    lines.append(f"non-ego rows (T2FPV's stats.py leaves the observer out); bands: noisy rate +-{NOISY_RATE_BAND:g}, "
                 f"history error +-{HISTORY_ERROR_BAND:.0%}; 'result' reads History MSE as a mean distance "
                 "(T2FPV's DetHistMinADE); test is the reported split, train and val the fitted ones")
    return "\n".join(lines)
