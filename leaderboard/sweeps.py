"""Robustness curves: error against the severity of one EgoSim noise stage at a time.

Records of severity sweep levels (`<base>.<stage>.x<level>-v0`, `egotraj_bench.egosim.sweeps`)
give, per stand-in, a figure (`draw_sweep`: one panel per stage and K, minADE against the
level, one line per predictor in the leaderboard's visual language, `figures.style_of`, with
its seed std as a band) and a sensitivity table (`sensitivities`: the error at 2x minus the
error at 0, per predictor and stage, with a paired 95% bootstrap interval over the test
rows both levels kept and, for learned predictors, their seeds, `significance.resampled_averages`).

A level keeps its own rows (a stage that hides people drops rows), so the curve's points are
each level's record (all of its rows), while a sensitivity pairs the rows the two levels
share, matched by `egosim.sweeps.row_keys` saved beside the records (`write_row_keys`).

`python -m egotraj_bench.leaderboard.sweeps FOLDER` renders a folder of sweep records:
`sweeps_<base>.png` and `SWEEPS.md` beside them (`--write-row-keys` first saves the row keys
of the levels 0 and 2 the records scored, from the generated test splits).

Findings (`SWEEP_CLAIMS`, `gain_changes`): how one method's gain over its reference changes
from the stage off to 2x, (reference - method at 2x) - (the same at 0) on the rows the two
levels share, so a claim such as "CoFE's gain grows with the miss rate" is tested on the
stage it names, paired over rows, with training runs as the unit where there are seeds
(a Welch test of the two predictors' per-seed sensitivities: each seed is one training run
scored at both levels).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from egotraj_bench.leaderboard.aggregate import read_folder
from egotraj_bench.leaderboard.figures import WIDTH_IN, _line, _pyplot, _save, style_of
from egotraj_bench.leaderboard.significance import (
    CONFIDENCE,
    CompareError,
    SeedTest,
    difference_seed_test,
    per_agent_errors,
    resampled_averages,
)

from egotraj_bench.egosim.sweeps import LEVELS, STAGES, parse_sweep_id
from egotraj_bench.rows import digest

ROW_KEYS_DIR = "row_keys"  # beside the records: one `<test data digest>.npy` per sweep test split
METRICS = ("minADE@20", "minADE@1")
LOW, HIGH = 0.0, 2.0  # the sensitivity: error at HIGH minus error at LOW


def sweep_frame(long: pd.DataFrame) -> pd.DataFrame:
    """The records of sweep levels, with `base`, `stage` and `level` columns. Level 1 is the
    base's test split byte for byte, so the base benchmark's own record stands for it in every
    stage swept (`with_sweeps` plans no level-1 job); a level-1 record under the sweep's id,
    where one was made, is used instead."""
    parsed = [parse_sweep_id(b) for b in long["benchmark"]]
    levels = long[[p is not None for p in parsed]].copy()
    levels["base"] = [p[0] for p in parsed if p is not None]
    levels["stage"] = [p[1] for p in parsed if p is not None]
    levels["level"] = [p[2] for p in parsed if p is not None]
    stood_in = []
    for base, stage in sorted(set(zip(levels["base"], levels["stage"], strict=True))):
        own = levels[(levels["base"] == base) & (levels["stage"] == stage) & (levels["level"] == 1.0)]
        made = set(zip(own["row"], own["seed"], strict=True))
        records = long[long["benchmark"] == base]
        records = records[[(r, s) not in made for r, s in zip(records["row"], records["seed"], strict=True)]]
        stood_in.append(records.assign(base=base, stage=stage, level=1.0))
    return pd.concat([levels, *stood_in], ignore_index=True) if stood_in else levels.reset_index(drop=True)


def curve_cells(frame: pd.DataFrame, metrics: Sequence[str] = METRICS) -> pd.DataFrame:
    """Per (base, stage, level, row): the mean over seeds of each metric, its seed std (NaN
    for one seed) and the seed count."""
    keys = ["base", "stage", "level", "row", "predictor", "order"]
    grouped = frame.groupby(keys, sort=True)
    cells = grouped[list(metrics)].mean()
    spread = grouped[list(metrics)].std(ddof=1).add_suffix(" std")
    seeds = grouped["seed"].nunique().rename("seeds")
    return pd.concat([cells, spread, seeds], axis=1).reset_index()


def _rows(cells: pd.DataFrame) -> list[str]:
    firsts = cells.drop_duplicates("row").set_index("row")["order"]
    return sorted(firsts.index, key=lambda row: (firsts[row], row))


def draw_sweep(frame: pd.DataFrame, base: str, path: Path, metrics: Sequence[str] = METRICS) -> Path:
    """One stand-in's figure: a column per stage, a row per metric, minADE against the level."""
    cells = curve_cells(frame[frame["base"] == base], metrics)
    if cells.empty:
        raise CompareError(f"no sweep records of {base}")
    stages = [s for s in STAGES if s in set(cells["stage"])]
    styles = style_of(frame)
    plt = _pyplot()
    fig, axes = plt.subplots(len(metrics), len(stages), figsize=(WIDTH_IN, 2.3 * len(metrics) + 1.2),
                             squeeze=False, sharex=True)
    rows = _rows(cells)
    for column, stage in enumerate(stages):
        part = cells[cells["stage"] == stage]
        for line, metric in enumerate(metrics):
            ax = axes[line][column]
            for row in rows:
                mine = part[part["row"] == row].sort_values("level")
                if mine.empty:
                    continue
                band = mine[f"{metric} std"].to_numpy(float) if (mine["seeds"] > 1).any() else None
                _line(ax, mine["level"].to_numpy(float), mine[metric].to_numpy(float), styles[row],
                      row if (line, column) == (0, 0) else None, band)
            ax.axvline(1.0, color="grey", linewidth=0.8, linestyle=":")
            ax.set_xticks(list(LEVELS))
            ax.grid(alpha=0.3)
            ax.tick_params(labelsize=7)
            if line == 0:
                ax.set_title(stage.replace("_", " "), fontsize=9)
            if column == 0:
                ax.set_ylabel(f"{metric} (m)", fontsize=8)
            if line == len(metrics) - 1:
                ax.set_xlabel("severity (x preset)", fontsize=8)
    fig.suptitle(f"{base}: one noise stage at a time, 0 = off, 1 = preset (dotted), 2 = twice; every other stage "
                 "at the preset\neach point is its level's record over the rows that level keeps (hiding and missing "
                 "people drop rows; the paired table compares the same rows)\nband: seed std where a point pools "
                 "seeds; colour = predictor family, as in the leaderboard's figures", fontsize=9)
    fig.legend(fontsize=7, loc="lower center", ncol=min(len(rows), 8), bbox_to_anchor=(0.5, -0.02))
    fig.tight_layout(rect=(0, 0.05, 1, 0.91))
    return _save(fig, path)


@dataclass
class Sensitivity:
    """One predictor's error at level HIGH minus at LOW of one stage, paired over rows."""

    base: str
    row: str
    stage: str
    metric: str
    agents: int  # rows both levels kept
    share: float  # of the rows either level has
    seeds: int
    at_low: float  # paired rows only
    at_high: float
    diff: float
    low: float
    high: float


def write_row_keys(folder: str | os.PathLike, benchmarks: Sequence[str]) -> list[Path]:
    """Save the row keys of each benchmark's test split beside the records (named by the
    split's checksum, as the records name it), so sensitivities render from the folder alone."""
    from egotraj_bench import benchmarks as bench_mod
    from egotraj_bench.egosim.sweeps import row_keys

    out = []
    target = Path(folder) / ROW_KEYS_DIR
    target.mkdir(parents=True, exist_ok=True)
    for benchmark in benchmarks:
        scenes = bench_mod.get(benchmark).load("test")
        path = target / f"{digest(dict(scenes.provenance['sha256']))}.npy"  # the records' `data` column
        if not path.is_file():
            np.save(path, row_keys(scenes))
        out.append(path)
    return out


def read_row_keys(folder: str | os.PathLike) -> dict[str, np.ndarray]:
    """test data digest (the records' `data`) -> the row keys of that test split."""
    target = Path(folder) / ROW_KEYS_DIR
    return {path.stem: np.load(path) for path in sorted(target.glob("*.npy"))} if target.is_dir() else {}


def _cell(frame: pd.DataFrame, base: str, row: str, stage: str, level: float) -> pd.DataFrame:
    return frame[(frame["base"] == base) & (frame["row"] == row) & (frame["stage"] == stage)
                 & (frame["level"] == level)].sort_values("seed")


def sensitivities(frame: pd.DataFrame, keys: Mapping[str, np.ndarray], metrics: Sequence[str] = METRICS,
                  confidence: float = CONFIDENCE) -> list[Sensitivity]:
    """Every (base, predictor, stage) with records at both LOW and HIGH, per metric.

    Rows are matched by key; seeds must match (the same training runs, scored twice), and
    are resampled together with the rows (one group: a sweep reuses the base's fit)."""
    out = []
    for (base, row, stage), _ in frame.groupby(["base", "row", "stage"], sort=True):
        paired = _paired_levels(frame, keys, base, row, stage)
        if paired is None:
            continue
        low_cell, high_cell, at_low, at_high = paired
        either = len(keys[str(low_cell["data"].iloc[0])]) + len(keys[str(high_cell["data"].iloc[0])]) - len(at_low)
        share = len(at_low) / max(either, 1)
        for metric in metrics:
            errors_low = per_agent_errors(low_cell, metric)[:, at_low]
            errors_high = per_agent_errors(high_cell, metric)[:, at_high]
            replicates = resampled_averages([{"high": errors_high, "low": errors_low}],
                                            groups={"high": row, "low": row})
            gap = replicates["high"] - replicates["low"]
            low, high = np.quantile(gap, [(1 - confidence) / 2, (1 + confidence) / 2])
            out.append(Sensitivity(base, row, stage, metric, len(at_low), share, len(low_cell),
                                   float(errors_low.mean()), float(errors_high.mean()),
                                   float(errors_high.mean() - errors_low.mean()), float(low), float(high)))
    return out


@dataclass(frozen=True)
class GainClaim:
    """A claim about a sweep: `method`'s gain over `reference` grows from the stage off to 2x
    (`grows=True`), or does not change (`grows=False`)."""

    method: str
    reference: str
    stage: str
    grows: bool
    text: str


# Stated before any gain change was computed (the classical sensitivities had been seen; no
# learned sweep is run yet), from what each stage does to a history (docs/egosim.md):
# gap filling should pay more the more gaps there are; a filter should pay more the noisier the
# boxes; CoFE corrects missing and displaced points, so its gain should grow with misses and
# hiding but not with the small per-box localisation noise (the example).
SWEEP_CLAIMS: tuple[GainClaim, ...] = (
    GainClaim("interp-cv", "cv", "occlusion", True, "Interpolating the history's gaps helps CV more the more people are hidden"),
    GainClaim("interp-cv", "cv", "miss", True, "Interpolating the history's gaps helps CV more the more detections are missed"),
    GainClaim("kalman", "cv", "box_noise", True, "A Kalman filter's gain over CV grows with the box localisation noise"),
    GainClaim("kalman", "cv", "perspective", True, "A Kalman filter's gain over CV grows with the calibration error"),
    GainClaim("moflow+cofe", "moflow", "miss", True, "CoFE's gain (on MoFlow) grows with the miss rate"),
    GainClaim("moflow+cofe", "moflow", "occlusion", True, "CoFE's gain (on MoFlow) grows with occlusion"),
    GainClaim("moflow+cofe", "moflow", "box_noise", False, "CoFE's gain (on MoFlow) does not grow with the box localisation noise"),
    GainClaim("biflow", "moflow", "miss", True, "BiFlow's gain over MoFlow grows with the miss rate"),
)


@dataclass
class GainChange:
    """(reference - method) at HIGH minus at LOW on the rows both levels kept, one stand-in."""

    claim: GainClaim
    base: str
    metric: str
    agents: int
    seeds: tuple[int, int]  # method's, reference's
    gain_low: float
    gain_high: float
    change: float
    low: float
    high: float
    seed: SeedTest | None  # Welch test over the per-seed sensitivities; None for one seed each

    @property
    def verdict(self) -> str:
        interval_clear = not self.low <= 0 <= self.high
        seed_clear = self.seed is None or (self.seed.excludes_zero and self.seed.p < 0.05)
        if self.claim.grows:
            if interval_clear and seed_clear:
                return "confirmed" if self.change > 0 else "refuted (the gain shrinks)"
            return "not shown (0 is inside)" if not interval_clear else "not significant over seeds"
        if interval_clear and seed_clear:
            return f"refuted (the gain {'grows' if self.change > 0 else 'shrinks'})"
        return "consistent (no change detected)"


def match_rows(keys_low: np.ndarray, keys_high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the rows two levels share, matched by row key. Rows with the same key in one
    split (a standing person seen by a standing observer in several windows: their clean steps
    and the observer's clean path are identical; 123 of EgoSim-ETH-Hotel-v2's 1,180 test rows)
    are told apart by their order in the split, the n-th such row of one level pairing the n-th
    of the other."""
    frames = []
    for keys in (keys_low, keys_high):
        frame = pd.DataFrame({"key": np.asarray(keys, dtype=np.uint64)})
        frame["occurrence"] = frame.groupby("key").cumcount()
        frame["index"] = np.arange(len(frame))
        frames.append(frame)
    both = frames[0].merge(frames[1], on=["key", "occurrence"], suffixes=("_low", "_high")).sort_values("index_low")
    return both["index_low"].to_numpy(), both["index_high"].to_numpy()


def _paired_levels(frame: pd.DataFrame, keys: Mapping[str, np.ndarray], base: str, row: str, stage: str
                   ) -> tuple[pd.DataFrame, pd.DataFrame, np.ndarray, np.ndarray] | None:
    """One row's LOW and HIGH cells with the indices of the rows both levels kept (None if a level is missing)."""
    low_cell, high_cell = (_cell(frame, base, row, stage, level) for level in (LOW, HIGH))
    if low_cell.empty or high_cell.empty:
        return None
    if list(low_cell["seed"]) != list(high_cell["seed"]):
        raise CompareError(f"{row} on {base} {stage}: seeds {list(low_cell['seed'])} at {LOW:g} but "
                           f"{list(high_cell['seed'])} at {HIGH:g}; a paired interval needs the same seeds")
    data = (str(low_cell["data"].iloc[0]), str(high_cell["data"].iloc[0]))
    missing = [d for d in data if d not in keys]
    if missing:
        raise CompareError(f"no row keys of test split {missing[0]} ({row} on {base} {stage}); "
                           f"write them with write_row_keys")
    at_low, at_high = match_rows(keys[data[0]], keys[data[1]])
    return low_cell, high_cell, at_low, at_high


def gain_changes(frame: pd.DataFrame, keys: Mapping[str, np.ndarray], claims: Sequence[GainClaim] = SWEEP_CLAIMS,
                 metrics: Sequence[str] = METRICS, confidence: float = CONFIDENCE) -> list[GainChange]:
    """Every claim on every stand-in with both predictors at both levels of its stage. The
    bootstrap draws the shared rows once for the four arrays and each predictor's seeds once
    for its two levels (the same training runs); the seed test compares the predictors'
    per-seed sensitivities (its own level 2 minus level 0 per training run)."""
    out = []
    for base in sorted(frame["base"].unique()):
        for claim in claims:
            method = _paired_levels(frame, keys, base, claim.method, claim.stage)
            reference = _paired_levels(frame, keys, base, claim.reference, claim.stage)
            if method is None or reference is None:
                continue
            for level, (m, r) in enumerate(zip(method[:2], reference[:2], strict=True)):
                if str(m["data"].iloc[0]) != str(r["data"].iloc[0]):
                    raise CompareError(f"{claim.method} and {claim.reference} on {base} {claim.stage} "
                                       f"x{(LOW, HIGH)[level]:g} scored other test splits")
            _, _, at_low, at_high = method
            for metric in metrics:
                arrays = {f"{who} {name}": per_agent_errors(cell, metric)[:, index]
                          for who, found in (("m", method), ("r", reference))
                          for name, cell, index in (("low", found[0], at_low), ("high", found[1], at_high))}
                replicates = resampled_averages([arrays], groups={name: name.split()[0] for name in arrays})
                change = (replicates["r high"] - replicates["m high"]) - (replicates["r low"] - replicates["m low"])
                low, high = np.quantile(change, [(1 - confidence) / 2, (1 + confidence) / 2])
                means = {name: float(a.mean()) for name, a in arrays.items()}
                per_seed = {who: (arrays[f"{who} high"] - arrays[f"{who} low"]).mean(axis=1) for who in ("m", "r")}
                seed = (difference_seed_test(per_seed["r"], per_seed["m"])
                        if min(len(per_seed["m"]), len(per_seed["r"])) > 1 else None)
                gain_low, gain_high = means["r low"] - means["m low"], means["r high"] - means["m high"]
                out.append(GainChange(claim, base, metric, len(at_low), (len(per_seed["m"]), len(per_seed["r"])),
                                      gain_low, gain_high, gain_high - gain_low, float(low), float(high), seed))
    return out


GAIN_HEADER = ["Claim", "Stand-in", "Metric", "Rows paired", "Seeds", f"gain at {LOW:g}", f"gain at {HIGH:g}",
               "change [95% CI] (m)", "seed test", "Verdict"]


def gain_table(found: Sequence[GainChange]) -> str:
    from tabulate import tabulate

    rows = [[g.claim.text, g.base, g.metric, f"{g.agents:,}", "{} / {}".format(*g.seeds), f"{g.gain_low:+.3f}",
             f"{g.gain_high:+.3f}", f"{g.change:+.3f} [{g.low:+.3f}, {g.high:+.3f}]",
             g.seed.text() if g.seed is not None else "-", g.verdict] for g in found]
    return tabulate(rows, headers=GAIN_HEADER, tablefmt="github", disable_numparse=True)


SENSITIVITY_HEADER = ["Stand-in", "Predictor", "Stage", "Metric", "Rows paired (share)", "Seeds",
                      f"at {LOW:g}", f"at {HIGH:g}", f"{HIGH:g}x − {LOW:g} [95% CI] (m)"]


def sensitivity_rows(found: Sequence[Sensitivity]) -> list[list[str]]:
    return [[s.base, s.row, s.stage, s.metric, f"{s.agents:,} ({s.share:.0%})", str(s.seeds), f"{s.at_low:.3f}",
             f"{s.at_high:.3f}", f"{s.diff:+.3f} [{s.low:+.3f}, {s.high:+.3f}]"] for s in found]


def sensitivity_table(found: Sequence[Sensitivity]) -> str:
    from tabulate import tabulate

    return tabulate(sensitivity_rows(found), headers=SENSITIVITY_HEADER, tablefmt="github", disable_numparse=True)


def ranked(found: Sequence[Sensitivity], metric: str = "minADE@20") -> list[Sensitivity]:
    """The sensitivities of one metric, strongest (largest 2x - 0 gap) first."""
    return sorted((s for s in found if s.metric == metric), key=lambda s: -s.diff)


def render(folder: str | os.PathLike) -> list[Path]:
    """The figure of every stand-in with sweep records in `folder`, and SWEEPS.md (the table)."""
    from egotraj_bench.leaderboard.aggregate import long_frame

    folder = Path(folder)
    frame = sweep_frame(long_frame(read_folder(folder)))
    if frame.empty:
        raise CompareError(f"no sweep records in {folder}")
    written = [draw_sweep(frame, base, folder / f"sweeps_{base}.png") for base in sorted(frame["base"].unique())]
    found = sensitivities(frame, read_row_keys(folder))
    strongest = ranked(found)
    lines = ["# Robustness curves: one EgoSim noise stage at a time", "",
             f"Rendered from the records in this folder by `python -m egotraj_bench.leaderboard.sweeps {folder}`. "
             f"Sensitivity = error at {HIGH:g}x the preset minus at {LOW:g} (the stage off), over the test rows both "
             "levels kept (matched by their clean trajectory), 95% paired bootstrap interval over those rows "
             "(and seeds, where a predictor has several).", ""]
    lines += [f"![{p.stem}]({p.name})" for p in written] + [""]
    changes = [g for g in gain_changes(frame, read_row_keys(folder)) if g.metric == "minADE@20"]
    lines += ["## Findings: whose gain grows with which stage (minADE@20)", "",
              f"Each claim (`leaderboard/sweeps.py` `SWEEP_CLAIMS`, stated before any gain change was computed) "
              f"on every stand-in "
              f"with both predictors swept: the method's gain over its reference, (reference − method) on the "
              f"rows levels {LOW:g} and {HIGH:g} both kept, at {HIGH:g}x minus at {LOW:g}; 95% paired bootstrap "
              "interval over those rows and each predictor's seeds, and, where both have several seeds, a Welch "
              "test of their per-seed sensitivities (training runs as the unit). Claims whose predictors have "
              "no sweep records here are not listed. Each row is one test at 95%; with this many rows, about one "
              "in twenty true-null rows would read as significant by chance.", "",
              gain_table(changes) if changes else "No claim has both of its predictors swept yet.", "",
              "## Sensitivities, strongest first (minADE@20)", "", sensitivity_table(strongest), "",
              "## Every sensitivity", "", sensitivity_table(found), ""]
    table = folder / "SWEEPS.md"
    table.write_text("\n".join(lines), encoding="utf-8")
    return [*written, table]


def leaderboard_section(folder: str | os.PathLike, document_dir: str | os.PathLike, shown: int = 3) -> str:
    """The leaderboard's robustness section, from a folder `render` has rendered: its figures
    (linked, relative to the document), the `shown` strongest and weakest sensitivities at
    minADE@20, the findings whose predictors are swept, and a link to SWEEPS.md for the rest."""
    from egotraj_bench.leaderboard.aggregate import long_frame

    folder = Path(folder)
    where = Path(os.path.relpath(folder, Path(document_dir))).as_posix()
    title = "## Robustness: one noise stage at a time"
    records = read_folder(folder) if folder.is_dir() else []
    frame = sweep_frame(long_frame(records)) if records else pd.DataFrame()
    if frame.empty:
        return f"{title}\n\nNo sweep records in `{where}/` yet."
    keys = read_row_keys(folder)
    strongest = ranked(sensitivities(frame, keys, metrics=("minADE@20",)))
    picked = strongest if len(strongest) <= 2 * shown else strongest[:shown] + strongest[-shown:]
    changes = gain_changes(frame, keys, metrics=("minADE@20",))
    bases = sorted(frame["base"].unique())
    lines = [title, f"Each EgoSim noise stage turned from {LOW:g} (off) through the preset to {HIGH:g}x it, one "
             "at a time, every other stage at the preset, on the same clean scenes; a learned predictor is scored "
             "at every level from its fits on the base benchmark. Sensitivity: the error at "
             f"{HIGH:g}x minus at {LOW:g}, on the test rows both levels kept, 95% paired bootstrap interval over "
             f"those rows and the seeds. Every curve, sensitivity and finding: [SWEEPS.md]({where}/SWEEPS.md) "
             f"(records in `{where}/`).",
             *[f"![Robustness curves of {base}]({where}/sweeps_{base}.png)" for base in bases
               if (folder / f"sweeps_{base}.png").is_file()],
             (f"The {shown} strongest and the {shown} weakest sensitivities (minADE@20, of {len(strongest)}):"
              if len(picked) < len(strongest) else "Every sensitivity (minADE@20), strongest first:"),
             sensitivity_table(picked)]
    if changes:
        lines += ["Findings (`SWEEP_CLAIMS`, stated before any gain change was computed): the method's gain over "
                  f"its reference at {HIGH:g}x minus at {LOW:g}, paired over rows (and seeds).", gain_table(changes)]
    return "\n\n".join(lines)


def keys_needed(folder: str | os.PathLike) -> list[str]:
    """The sweep benchmarks of the folder's records whose row keys a sensitivity reads (LOW and HIGH)."""
    from egotraj_bench.leaderboard.aggregate import long_frame

    frame = sweep_frame(long_frame(read_folder(folder)))
    return sorted(set(frame.loc[frame["level"].isin((LOW, HIGH)), "benchmark"]))


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    write_keys = "--write-row-keys" in args
    args = [a for a in args if a != "--write-row-keys"]
    if len(args) != 1:
        print("usage: python -m egotraj_bench.leaderboard.sweeps FOLDER [--write-row-keys]  (the keys are read "
              "from the generated test splits, so writing them needs the data; rendering does not)", file=sys.stderr)
        return 2
    try:
        if write_keys:
            for path in write_row_keys(args[0], keys_needed(args[0])):
                print(path)
        for path in render(args[0]):
            print(path)
    except CompareError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
