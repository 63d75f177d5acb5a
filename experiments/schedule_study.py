"""The schedule study's table (issue 40), rendered from its records into experiments/schedule-study.md.

    python experiments/schedule_study.py              # write experiments/schedule-study.md and its curves figure
    python experiments/schedule_study.py --estimate   # job-time estimate of the whole run file

Records: leaderboard/studies/schedule/results (run file beside them; budgets in
egotraj_bench/budget_table.py), and as the `cpu-converged` arm the leaderboard's committed
records of the same jobs (leaderboard/results, seeds 0-2, labelled "(committed)"; the old `cpu`
records of clean ETH-UCY Hotel too, the clean-data target). Per family, benchmark and budget: the
best validation minADE@20 (the epoch the trainer kept) and the test minADE@20, mean and seed std
(ddof 1) over the seeds there, epochs and steps trained, training wall time (training +
validation, the trainer's clock) and job wall time (`elapsed_s`), and the 1-minute load during
each job: the mean of `load-samples.csv` (one sample per 30 s, written by a sampler beside the
run) over the job's window, else the start and end of `loads.csv` (the pilot's driver).

The targets table compares each fixed-schedule budget with the long reference and the
committed `cpu-converged` arm, family by family, on the issue's terms: test minADE@20 within
3% of `study-long`, seed std at most half of cpu-converged's (VRNN/AC-VRNN), steps and
training seconds as a share of cpu-converged's. The choice itself is made on validation
(the `val` columns), never on test.

The estimate: for every job of the run file, the median `elapsed_s` of the committed
`cpu-converged` records of its predictor and benchmark (leaderboard/results), scaled by the
budget's steps over the median steps those records trained (the study's budgets run a fixed
number of steps; cpu-converged's own jobs are not scaled).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
STUDY = ROOT / "leaderboard" / "studies" / "schedule"
OUT = ROOT / "experiments" / "schedule-study.md"
COMMITTED = ROOT / "leaderboard" / "results"
COMMITTED_TAG = " (committed)"
BASELINE = "cpu-converged" + COMMITTED_TAG
BUDGET_ORDER = ("cpu" + COMMITTED_TAG, BASELINE, "cpu-converged", "study-cosine", "study-cosine-2x",
                "study-cosine-ema", "study-cosine-fullval", "study-long", "cpu-v2")
FIXED = ("study-cosine", "study-cosine-2x", "study-cosine-ema", "study-cosine-fullval", "cpu-v2")  # fixed lengths
REFERENCE = "study-long"
BASE_SEEDS = (0, 1, 2)
METRIC = "minADE@20"


def records(folder: Path, superseded: bool = False) -> list[dict[str, Any]]:
    """The result records under a folder: the current ones, or (`superseded`) those moved aside."""
    found = []
    for path in sorted(folder.rglob("*.json")):
        if ("superseded" in path.parts) != superseded or "failed" in path.parts:
            continue
        record = json.loads(path.read_text())
        if isinstance(record, dict) and "metrics" in record:
            found.append(record)
    return found


def with_training_time(found: list[dict[str, Any]], moved: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """A record rescored from a cached checkpoint (a re-keyed job: prediction only) keeps its
    training run's `elapsed_s` and `created`, from the record it superseded with the same run
    (same training seconds and curve), so job seconds and load are those of the training."""
    runs = {(_job(r), r.get("split", "test"), r["training"].get("seconds"), tuple(r["training"].get("val_curve") or ())): r
            for r in moved if r.get("training")}
    out = []
    for record in found:
        training = record.get("training") or {}
        original = runs.get((_job(record), record.get("split", "test"), training.get("seconds"),
                             tuple(training.get("val_curve") or ())))
        if original is not None and original["elapsed_s"] > record["elapsed_s"]:
            record = {**record, "elapsed_s": original["elapsed_s"], "created": original["created"], "rescored": True}
        out.append(record)
    return out


def study_scope(run_file: Path = STUDY / "runs.toml") -> set[tuple[str, str]]:
    """The (predictor, benchmark) pairs the study's run file names (tomllib: no registry needed)."""
    import tomllib

    entries = tomllib.loads(run_file.read_text(encoding="utf-8")).get("entry", [])
    return {(p, b) for e in entries for p in e.get("predictors", []) for b in e.get("benchmarks", [])}


def committed_arm(folder: Path = COMMITTED, run_file: Path = STUDY / "runs.toml") -> list[dict[str, Any]]:
    """The leaderboard's records of the study's jobs under the modules' own budgets (seeds 0-2):
    the `cpu-converged` arm, and the old `cpu` ones, relabelled "<budget> (committed)"."""
    scope = study_scope(run_file)
    arm = []
    for record in records(folder):
        if ((record["predictor"], record["benchmark"]) in scope
                and record["budget"] in ("cpu", "cpu-converged") and record["seed"] in BASE_SEEDS
                and record.get("split", "test") == "test"):
            arm.append({**record, "budget": record["budget"] + COMMITTED_TAG, "training": record.get("training") or {}})
    return arm


def load_samples(path: Path) -> pd.DataFrame:
    """The sampler's (utc, load1) rows, times as UTC timestamps; empty without the file."""
    if not path.is_file():
        return pd.DataFrame({"utc": pd.Series([], dtype="datetime64[ns, UTC]"), "load1": []})
    frame = pd.read_csv(path)
    frame["utc"] = pd.to_datetime(frame["utc"], utc=True)
    return frame


def window_load(samples: pd.DataFrame, record: dict[str, Any]) -> float | None:
    """Mean sampled load over a job's run: from `created` minus `elapsed_s` to `created`."""
    if samples.empty or "created" not in record:
        return None
    end = pd.Timestamp(record["created"])
    start = end - pd.Timedelta(seconds=float(record["elapsed_s"]))
    inside = samples[(samples["utc"] >= start) & (samples["utc"] <= end)]["load1"]
    return float(inside.mean()) if len(inside) else None


def load_cell(samples: pd.DataFrame, record: dict[str, Any]) -> str:
    """`window_load` as a table cell ("-" without samples in the job's window)."""
    load = window_load(samples, record)
    return f"{load:.1f}" if load is not None else "-"


def loads(path: Path) -> dict[tuple[str, str, str, int], tuple[float, float, str]]:
    """(predictor, benchmark, budget, seed) -> (load at start, load at end, end time), the pilot
    driver's last run of each."""
    if not path.is_file():
        return {}
    frame = pd.read_csv(path)
    return {(r.predictor, r.benchmark, r.budget, int(r.seed)): (float(r.load1_start), float(r.load1_end), r.end_utc)
            for r in frame.itertuples()}


PILOT_MATCH_S = 300  # a record written this close to a pilot run's end is that run's


def job_load(record: dict[str, Any], load_of: dict, samples: pd.DataFrame) -> str:
    """One job's load: the pilot driver's start-end pair where the record is that run's (a later
    run of the same job, e.g. under newer code, is not), else the sampled mean over its window."""
    pair = load_of.get((record["predictor"], record["benchmark"], record["budget"], record["seed"]))
    if pair and "created" in record and abs(
            (pd.Timestamp(record["created"]) - pd.Timestamp(pair[2])).total_seconds()) <= PILOT_MATCH_S:
        return f"{pair[0]:.1f}-{pair[1]:.1f}"
    return load_cell(samples, record)


def best_val(training: dict[str, Any]) -> float | None:
    curve, best = training.get("val_curve") or [], training.get("best_epoch")
    return curve[best - 1] if best and len(curve) >= best and curve[best - 1] is not None else None


def mean_std(values: list[float]) -> str:
    if not values:
        return "-"
    if len(values) == 1:
        return f"{values[0]:.3f}"
    return f"{statistics.mean(values):.3f} ± {statistics.stdev(values):.3f}"


def _job(record: dict[str, Any]) -> tuple[str, str, str, int]:
    return record["predictor"], record["benchmark"], record["budget"], record["seed"]


def test_records(found: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [r for r in found if r.get("split", "test") == "test"]


def val_scores(found: list[dict[str, Any]]) -> dict[tuple[str, str, str, int], float]:
    """(predictor, benchmark, budget, seed) -> minADE@20 of the kept model on the whole val split
    (the val-split records: the same training job's checkpoint, scored alike for every budget)."""
    return {_job(r): float(r["metrics"][METRIC]) for r in found if r.get("split") == "val"}


def study_table(found: list[dict[str, Any]], load_of: dict, samples: pd.DataFrame | None = None) -> pd.DataFrame:
    samples = load_samples(STUDY / "no-samples") if samples is None else samples  # no file: an empty frame
    groups: dict[tuple[str, str, str], list[dict[str, Any]]] = defaultdict(list)
    for record in test_records(found):
        groups[(record["predictor"], record["benchmark"], record["budget"])].append(record)
    full_val = val_scores(found)
    rows = []
    order = {b: i for i, b in enumerate(BUDGET_ORDER)}
    for (predictor, benchmark, budget), group in sorted(groups.items(),
                                                        key=lambda kv: (kv[0][0], kv[0][1], order.get(kv[0][2], 99))):
        group.sort(key=lambda r: r["seed"])
        training = [r["training"] for r in group]
        vals = [v for v in (best_val(t) for t in training) if v is not None]
        job_loads = [job_load(r, load_of, samples) for r in group]
        rows.append({
            "predictor": predictor, "benchmark": benchmark, "budget": budget,
            "seeds": ",".join(str(r["seed"]) for r in group),
            f"val {METRIC}": mean_std(vals),
            f"full-val {METRIC}": mean_std([full_val[_job(r)] for r in group if _job(r) in full_val]),
            f"test {METRIC}": mean_std([float(r["metrics"][METRIC]) for r in group]),
            "epochs (best)": " ".join(f"{t.get('epochs_run', '-')}({t.get('best_epoch', '-')})" for t in training),
            "steps": " ".join(str(t.get("steps", "-")) for t in training),
            "train s": " ".join(f"{t['seconds']:.0f}" if "seconds" in t else "-" for t in training),
            "job s": " ".join(f"{r['elapsed_s']:.0f}" for r in group),
            "load": " ".join(job_loads) if any(x != "-" for x in job_loads) else "-",
        })
    return pd.DataFrame(rows)


def _stats(group: list[dict[str, Any]]) -> dict[str, float]:
    test = [float(r["metrics"][METRIC]) for r in group]
    vals = [v for v in (best_val(r["training"]) for r in group) if v is not None]
    return {"n": len(group), "test": statistics.mean(test), "std": statistics.stdev(test) if len(test) > 1 else float("nan"),
            "val": statistics.mean(vals) if vals else float("nan"),
            "steps": statistics.mean(r["training"]["steps"] for r in group),
            "train_s": statistics.mean(r["training"]["seconds"] for r in group)}


def targets_table(found: list[dict[str, Any]]) -> pd.DataFrame:
    """Per family, benchmark and fixed-schedule budget: the issue's targets against the long
    reference and the committed cpu-converged arm, on the seeds each has (n in the columns).
    `val vs base` compares the trainer's validation on the same fixed subset (fullval's is on
    every val scene, so it is left out), a minimum over the validated epochs and so biased low the
    more epochs a budget validates; `full-val` scores every kept model alike on the whole val
    split (the val-split records), the selection criterion across budgets. Steps and train-s
    ratios are per-seed means (train s at other loads)."""
    full_val = val_scores(found)
    groups: dict[tuple[str, str, str], list[dict[str, Any]]] = defaultdict(list)
    for record in test_records(found):
        if record["seed"] in BASE_SEEDS:
            groups[(record["predictor"], record["benchmark"], record["budget"])].append(record)
    rows = []
    for (predictor, benchmark, budget), group in sorted(groups.items()):
        if budget not in FIXED:
            continue
        own = _stats(group)
        base = groups.get((predictor, benchmark, BASELINE))
        ref = groups.get((predictor, benchmark, REFERENCE))
        b = _stats(base) if base else None
        r = _stats(ref) if ref else None
        rows.append({
            "predictor": predictor, "benchmark": benchmark, "budget": budget,
            "n (base, ref)": f"{own['n']} ({b['n'] if b else 0}, {r['n'] if r else 0})",
            f"test {METRIC}": f"{own['test']:.3f} ± {own['std']:.3f}" if own["n"] > 1 else f"{own['test']:.3f}",
            "base": f"{b['test']:.3f} ± {b['std']:.3f}" if b else "-",
            "long ref": f"{r['test']:.3f}" if r else "-",
            "vs ref": f"{100 * (own['test'] / r['test'] - 1):+.1f}%" if r else "-",
            "std / base std": f"{own['std'] / b['std']:.2f}" if b and own["n"] > 1 and b["n"] > 1 else "-",
            "val vs base": (f"{100 * (own['val'] / b['val'] - 1):+.1f}%"
                            if b and budget != "study-cosine-fullval" else "-"),
            f"full-val {METRIC}": mean_std([full_val[_job(x)] for x in group if _job(x) in full_val]),
            "steps / base": f"{own['steps'] / b['steps']:.2f}" if b else "-",
            "train s / base": f"{own['train_s'] / b['train_s']:.2f}" if b else "-",
        })
    return pd.DataFrame(rows)


# The rule that chooses cpu-v2 (experiments/schedule-study.md, "How cpu-v2 is chosen"; fixed
# before any whole-val score was read): on the whole-val minADE@20, mean of seeds 0-2.
SHORT, DOUBLE, SHORT_EMA = "study-cosine", "study-cosine-2x", "study-cosine-ema"
LENGTH_TOLERANCE = 0.03  # 1x is kept if within 3% of 2x on every benchmark
WINDOWS = (0.2, 0.3, 0.5)  # val_last_frac candidates, smallest first
WINDOW_TOLERANCE = 0.01  # the window's best epoch within 1% of the whole curve's best, in every run
ARM_LABEL = {SHORT: "1x", DOUBLE: "2x", SHORT_EMA: "1x EMA"}


def window_start(epochs: int, frac: float) -> int:
    """The first validated epoch of `val_last_frac` (as the v2 trainer computes it)."""
    return max(1, epochs - math.ceil(frac * epochs) + 1)


def window_choice(curves: list[list[float | None]]) -> float | None:
    """The smallest window under which every run's best validated epoch stays within 1% of the
    best of its whole curve; None when none does (validate every epoch)."""
    for frac in WINDOWS:
        if all(min(v for v in curve[window_start(len(curve), frac) - 1:] if v is not None)
               <= (1 + WINDOW_TOLERANCE) * min(v for v in curve if v is not None) for curve in curves):
            return frac
    return None


def choice_table(found: list[dict[str, Any]], benchmarks: tuple[str, ...] = ("EgoSim-ETH-Hotel-v1",
                                                                              "EgoSim-Crowd-v1")) -> pd.DataFrame:
    """Per family: the whole-val means of 1x, 2x and 1x+EMA on each benchmark and the rule's
    choice. A decision waits while its arms lack a seed's val-split record: the length and the
    validation window need 1x and 2x, EMA needs 1x EMA too."""
    full_val = val_scores(found)
    curves = {_job(r): r["training"].get("val_curve") or [] for r in test_records(found)}
    rows = []
    for predictor in sorted({r["predictor"] for r in found if r["budget"] == SHORT}):
        row: dict[str, Any] = {"predictor": predictor}
        means: dict[tuple[str, str], float] = {}
        missing = []
        for budget in (SHORT, DOUBLE, SHORT_EMA):
            for bench in benchmarks:
                scores = [full_val.get((predictor, bench, budget, s)) for s in BASE_SEEDS]
                label = f"{ARM_LABEL[budget]} {bench.split('-')[-2]}"
                if None in scores:
                    missing.append(label)
                    row[label] = "-"
                    continue
                means[(budget, bench)] = statistics.mean(scores)
                row[label] = f"{means[(budget, bench)]:.3f}"
        waiting = "no whole-val records yet: " + ", ".join(missing)
        if any(k not in means for k in [(SHORT, b) for b in benchmarks] + [(DOUBLE, b) for b in benchmarks]):
            row.update({"length": "waiting", "EMA": "waiting", "val_last_frac": "waiting", "why": waiting})
            rows.append(row)
            continue
        short_ok = all(means[(SHORT, b)] <= (1 + LENGTH_TOLERANCE) * means[(DOUBLE, b)] for b in benchmarks)
        length = SHORT if short_ok else DOUBLE
        gaps = ", ".join(f"{b.split('-')[-2]} {100 * (means[(SHORT, b)] / means[(DOUBLE, b)] - 1):+.1f}%"
                         for b in benchmarks)
        chosen = [curves[(predictor, b, length, s)] for b in benchmarks for s in BASE_SEEDS
                  if curves.get((predictor, b, length, s))]
        frac = window_choice(chosen) if len(chosen) == len(benchmarks) * len(BASE_SEEDS) else None
        why = f"1x vs 2x on whole val: {gaps}"
        if all((SHORT_EMA, b) in means for b in benchmarks):
            ema = all(means[(SHORT_EMA, b)] < means[(SHORT, b)] for b in benchmarks)
            row["EMA"] = "yes" if ema else "no"
            why += "; EMA measured at 1x only" if ema and not short_ok else ""
        else:
            row["EMA"] = "waiting"
            why += "; " + waiting
        row.update({"length": "1x" if short_ok else "2x", "val_last_frac": "-" if frac is None else f"{frac:g}",
                    "why": why})
        rows.append(row)
    return pd.DataFrame(rows)


def estimate() -> pd.DataFrame:
    """Hours of job time per entry of the study's run file, from the committed cpu-converged records."""
    from egotraj_bench.leaderboard import runfile

    from egotraj_bench.registry import make_predictor

    run = runfile.load(STUDY / "runs.toml")
    committed: dict[tuple[str, str], list[dict[str, Any]]] = defaultdict(list)
    for record in records(COMMITTED):
        if record.get("budget") == "cpu-converged" and record.get("training"):
            committed[(record["predictor"], record["benchmark"])].append(record)
    rows = []
    for entry in run.entries:
        seconds, missing = 0.0, 0
        for predictor in entry.predictors:
            budgets = make_predictor(predictor).budgets
            settings = budgets[entry.budget]
            for benchmark in entry.benchmarks:
                past = committed.get((predictor, benchmark), [])
                if not past:
                    missing += len(entry.seeds)
                    continue
                elapsed = statistics.median(r["elapsed_s"] for r in past)
                steps = statistics.median(r["training"]["steps"] for r in past)
                steps_per_epoch = statistics.median(r["training"]["steps"] / r["training"]["epochs_run"] for r in past)
                scale = 1.0 if entry.budget == "cpu-converged" else settings["epochs"] * steps_per_epoch / steps
                seconds += elapsed * scale * len(entry.seeds)
        rows.append({"entry": entry.name, "jobs": len(entry.predictors) * len(entry.benchmarks) * len(entry.seeds),
                     "estimate_h": round(seconds / 3600, 2), "unestimated": missing})
    frame = pd.DataFrame(rows)
    total = {"entry": "all", "jobs": int(frame["jobs"].sum()), "estimate_h": round(float(frame["estimate_h"].sum()), 2),
             "unestimated": int(frame["unestimated"].sum())}
    return pd.concat([frame, pd.DataFrame([total])], ignore_index=True)


def walltime_table(found: list[dict[str, Any]], samples: pd.DataFrame) -> pd.DataFrame:
    """The side-by-side run (walltime.toml): per family, each budget's training and job seconds,
    its mean sampled load, and cpu-v2's share of cpu-converged's training seconds (target <= 0.5)."""
    by: dict[tuple[str, str], dict[str, Any]] = {}
    for record in test_records(found):
        by[(record["predictor"], record["budget"])] = record
    rows = []
    for predictor in sorted({p for p, _ in by}):
        base, new = by.get((predictor, "cpu-converged")), by.get((predictor, "cpu-v2"))
        row: dict[str, Any] = {"predictor": predictor}
        for label, record in (("cpu-converged", base), ("cpu-v2", new)):
            seconds, load = timed_cells(record, samples)
            row[f"{label} train s (job s)"] = f"{seconds} ({record['elapsed_s']:.0f})" if record else "-"
            row[f"{label} load"] = load
        row["train s ratio"] = train_ratio(base, new)
        rows.append(row)
    return pd.DataFrame(rows)


def timed_cells(record: dict[str, Any] | None, samples: pd.DataFrame) -> tuple[str, str]:
    """A side-by-side job's training seconds and mean sampled load, as table cells."""
    if record is None:
        return "-", "-"
    return f"{record['training']['seconds']:.0f}", load_cell(samples, record)


def train_ratio(base: dict[str, Any] | None, new: dict[str, Any] | None) -> str:
    """cpu-v2's training seconds over cpu-converged's (the issue's target: at most 0.5)."""
    return f"{new['training']['seconds'] / base['training']['seconds']:.2f}" if base and new else "-"


V2_ARM = "study-cosine-2x"  # cpu-v2's training: the 2x arm (cpu-v2 only validates fewer epochs of it)
BENCHMARKS = ("EgoSim-ETH-Hotel-v1", "EgoSim-Crowd-v1")


def before_after_table(found: list[dict[str, Any]], timed: list[dict[str, Any]], samples: pd.DataFrame) -> pd.DataFrame:
    """The issue's before/after table, one row per family: test minADE@20 mean ± seed std
    (seeds 0-2) of the committed cpu-converged arm and of cpu-v2's runs (the 2x arm) per
    benchmark, cpu-v2 against the long reference where it has run (mean over the seeds both
    have), and the side-by-side wall time (walltime.toml, Hotel seed 0: training seconds and
    the mean sampled load of each job). `v2 seed 0 = 2x seed 0`: whether the side-by-side
    cpu-v2 job, trained again under today's code with its validation window, gave the 2x
    arm's test number (yes: the same weights were kept)."""
    groups: dict[tuple[str, str, str], dict[int, float]] = defaultdict(dict)
    for record in test_records(found):
        if record["seed"] in BASE_SEEDS:
            groups[(record["predictor"], record["benchmark"], record["budget"])][record["seed"]] = float(
                record["metrics"][METRIC])
    clock = {(r["predictor"], r["budget"]): r for r in test_records(timed)}
    rows = []
    for predictor in sorted({p for p, b, arm in groups if arm == V2_ARM}):
        row: dict[str, Any] = {"family": predictor}
        for benchmark in BENCHMARKS:
            short = benchmark.removeprefix("EgoSim-").removeprefix("ETH-").removesuffix("-v1")
            before, after = groups.get((predictor, benchmark, BASELINE), {}), groups.get((predictor, benchmark, V2_ARM), {})
            ref = groups.get((predictor, benchmark, REFERENCE), {})
            row[f"{short} before"] = mean_std(list(before.values())) if before else "-"
            row[f"{short} cpu-v2"] = mean_std(list(after.values())) if after else "-"
            row[f"{short} change"] = (f"{100 * (statistics.mean(after.values()) / statistics.mean(before.values()) - 1):+.1f}%"
                                      if before and after else "-")
            row[f"{short} std ratio"] = (f"{statistics.stdev(after.values()) / statistics.stdev(before.values()):.2f}"
                                         if len(before) > 1 and len(after) > 1 else "-")
            both = sorted(set(ref) & set(after))
            row[f"{short} vs long ref"] = (f"{100 * (statistics.mean(after[s] for s in both) / statistics.mean(ref[s] for s in both) - 1):+.1f}% "
                                           f"({len(both)})" if both else "-")
        base, new = clock.get((predictor, "cpu-converged")), clock.get((predictor, "cpu-v2"))
        for label, record in (("before", base), ("cpu-v2", new)):
            seconds, load = timed_cells(record, samples)
            row[f"train s {label} (load)"] = seconds if load == "-" else f"{seconds} ({load})"
        row["wall ratio"] = train_ratio(base, new)
        seed0 = groups.get((predictor, BENCHMARKS[0], V2_ARM), {}).get(0)
        row["v2 seed 0 = 2x seed 0"] = ("-" if new is None or seed0 is None else "yes" if
                                        abs(float(new["metrics"][METRIC]) - seed0) < 1e-6
                                        else f"no ({float(new['metrics'][METRIC]):.3f} vs {seed0:.3f})")
        rows.append(row)
    return pd.DataFrame(rows)


CURVES = ROOT / "experiments" / "schedule-curves.png"
CURVE_BUDGETS = {BASELINE: ("#4d4d4d", "-"), "study-cosine": ("#1f77b4", "-"), "study-cosine-2x": ("#2ca02c", "-"),
                 "study-cosine-ema": ("#1f77b4", ":"), "study-long": ("#d62728", "-")}


def draw_curves(found: list[dict[str, Any]], path: Path = CURVES) -> Path | None:
    """Validation curves against training steps, one panel per family and benchmark, every seed
    of each budget (the trainer's val minADE@20 on the fixed subset, comparable across these
    budgets; fullval's is on every val scene and left out): where a schedule stops improving."""
    from egotraj_bench.leaderboard.figures import WIDTH_IN, _pyplot, _save

    curves = [r for r in test_records(found) if r["budget"] in CURVE_BUDGETS and (r.get("training") or {}).get("val_curve")]
    panels = sorted({(r["predictor"], r["benchmark"]) for r in curves})
    if not panels:
        return None
    plt = _pyplot()
    columns = 4
    rows = -(-len(panels) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(WIDTH_IN, 2.4 * rows + 0.8), squeeze=False)
    for ax, (predictor, benchmark) in zip(axes.flat, panels, strict=False):
        for budget, (color, style) in CURVE_BUDGETS.items():
            mine = [r for r in curves if (r["predictor"], r["benchmark"], r["budget"]) == (predictor, benchmark, budget)]
            for i, record in enumerate(sorted(mine, key=lambda r: r["seed"])):
                training = record["training"]
                per_epoch = training["steps"] / max(training["epochs_run"], 1)
                steps = [per_epoch * (e + 1) for e in range(len(training["val_curve"]))]
                ax.plot(steps, training["val_curve"], color=color, linestyle=style, linewidth=0.9, alpha=0.8,
                        label=budget if i == 0 else None)
                best = training.get("best_epoch")
                if best:
                    ax.plot(steps[best - 1], training["val_curve"][best - 1], marker="o", color=color, markersize=3)
        ax.set_title(f"{predictor}, {benchmark.replace('EgoSim-', '')}", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    handles, labels = [], []
    for ax in axes.flat:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            if label not in labels:
                handles.append(handle)
                labels.append(label)
    fig.legend(handles, labels, fontsize=7, loc="lower center", ncol=len(labels), bbox_to_anchor=(0.5, -0.01))
    fig.suptitle("Validation minADE@20 (fixed subset) against training steps, every seed; dot = the epoch kept",
                 fontsize=9)
    fig.tight_layout(rect=(0, 0.04, 1, 0.96))
    return _save(fig, path)


BEGIN, END = "<!-- study table: rendered by experiments/schedule_study.py -->", "<!-- end of study table -->"


def write(table: pd.DataFrame, out: Path, targets: pd.DataFrame | None = None,
          walltime: pd.DataFrame | None = None, choice: pd.DataFrame | None = None,
          before_after: pd.DataFrame | None = None) -> None:
    """The tables between the markers of `out` (the notes around it are kept), or a new file."""
    block = f"{BEGIN}\n{render(table, targets, walltime, choice, before_after)}{END}\n\n"
    text = out.read_text(encoding="utf-8") if out.is_file() else ""
    if BEGIN in text and END in text:
        head, rest = text.split(BEGIN, 1)
        text = head + block + rest.split(END, 1)[1].lstrip("\n")
    else:
        text = "# The schedule study (issue 40)\n\n" + block
    out.write_text(text, encoding="utf-8")


def render(table: pd.DataFrame, targets: pd.DataFrame | None = None, walltime: pd.DataFrame | None = None,
           choice: pd.DataFrame | None = None, before_after: pd.DataFrame | None = None) -> str:
    lines = ["Rendered by `python experiments/schedule_study.py` from the records in "
             "leaderboard/studies/schedule/results and, for the rows marked (committed), the leaderboard's "
             "records of the same jobs in leaderboard/results (budgets: egotraj_bench/budget_table.py). "
             "val = the validation minADE@20 of the epoch the trainer kept; mean ± seed std (ddof 1) where "
             "there are several seeds; epochs (best), steps, training seconds, job seconds and the 1-minute "
             "load during each job (sampled mean, or start-end) are per seed.", ""]
    if table.empty:
        lines.append("No study records yet.")
    else:
        lines.append(table.to_markdown(index=False))
    if targets is not None and not targets.empty:
        lines += ["", "**Targets** (seeds 0-2; base = cpu-converged (committed), long ref = study-long; "
                  "vs ref: test minADE@20 over the long reference's, target within +3%; std / base std: target "
                  "at most 0.5 for VRNN/AC-VRNN; val vs base: the trainer's validation on the same subset "
                  "(biased low by selection, the more the more epochs are validated); full-val: every kept model "
                  "on the whole val split, the selection criterion across budgets; steps / base and train s / base: the compute, target at most 0.5 in wall time):", "",
                  targets.to_markdown(index=False)]
    if choice is not None and not choice.empty:
        lines += ["", "**The choice of cpu-v2** (the rule of \"How cpu-v2 is chosen\"; whole-val minADE@20, mean "
                  "of seeds 0-2, per arm and benchmark; length 1x if within 3% of 2x on both, EMA if below the "
                  "raw weights on both, val_last_frac the smallest window keeping every run within 1% of its "
                  "curve's best):", "", choice.to_markdown(index=False)]
    lines += ["", "**Wall time side by side** (leaderboard/studies/schedule/walltime.toml: seed 0 on "
              "EgoSim-ETH-Hotel-v1 under today's code, the seven cpu-converged jobs then the seven cpu-v2 "
              "ones, on 2 workers; load = the sampled 1-minute load over each job; train s: the trainer's "
              "training and validation seconds, job s: the whole job, data and test prediction included):", ""]
    lines.append(walltime.to_markdown(index=False) if walltime is not None and not walltime.empty
                 else "Not run yet (it waits for `cpu-v2` to be chosen).")
    if before_after is not None and not before_after.empty:
        lines += ["", "**Before / after** (issue 40's table; before = cpu-converged (committed), cpu-v2 = its "
                  "training, the 2x arm's runs; test minADE@20 mean ± seed std over seeds 0-2; change and std "
                  "ratio: cpu-v2 over before (target for the std: at most 0.5 for VRNN/AC-VRNN); vs long ref: "
                  "cpu-v2 over study-long on the seeds both have (n), target within +3%; train s (load): the "
                  "side-by-side run's training + validation seconds, Hotel seed 0, and its mean load; wall ratio "
                  "target at most 0.5):", "", before_after.to_markdown(index=False)]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--estimate", action="store_true", help="print the run file's job-time estimate instead")
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args(argv)
    if args.estimate:
        print(estimate().to_string(index=False))
        return 0
    found = with_training_time(records(STUDY / "results"), records(STUDY / "results", superseded=True)) + committed_arm()
    table = study_table(found, loads(STUDY / "loads.csv"), load_samples(STUDY / "load-samples.csv"))
    targets = targets_table(found)
    samples = load_samples(STUDY / "load-samples.csv")
    walltime = walltime_table(records(STUDY / "walltime"), samples) if (STUDY / "walltime").is_dir() else None
    choice = choice_table(found)
    before_after = before_after_table(found, records(STUDY / "walltime") if (STUDY / "walltime").is_dir() else [],
                                      samples)
    write(table, args.out, targets, walltime, choice, before_after)
    figure = draw_curves(found)
    if figure is not None:
        print(f"wrote {figure}")
    print(table.to_string(index=False) if not table.empty else "no study records yet")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
