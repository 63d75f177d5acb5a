"""The schedule study's table (issue 40), rendered from its records into experiments/schedule-study.md.

    python experiments/schedule_study.py              # write experiments/schedule-study.md
    python experiments/schedule_study.py --estimate   # job-time estimate of the whole run file

Records: leaderboard/studies/schedule/results (run file beside them; budgets in
egotraj_bench/budget_table.py). Per family, benchmark and budget: the best validation minADE@20
(the epoch the trainer kept) and the test minADE@20, mean and seed std (ddof 1) over the seeds
there, epochs and steps trained, training wall time (training + validation, the trainer's clock)
and job wall time (`elapsed_s`), and the 1-minute load at the start and end of each job from
`loads.csv` (written by the pilot's driver; a job missing there shows no load).

The estimate: for every job of the run file, the median `elapsed_s` of the committed
`cpu-converged` records of its predictor and benchmark (leaderboard/results), scaled by the
budget's steps over the median steps those records trained (the study's budgets run a fixed
number of steps; cpu-converged's own jobs are not scaled).
"""

from __future__ import annotations

import argparse
import json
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
BUDGET_ORDER = ("cpu-converged", "study-cosine", "study-cosine-ema", "study-cosine-fullval", "study-long", "cpu-v2")
METRIC = "minADE@20"


def records(folder: Path) -> list[dict[str, Any]]:
    """The result records under a folder (superseded ones left out)."""
    found = []
    for path in sorted(folder.rglob("*.json")):
        if "superseded" in path.parts:
            continue
        record = json.loads(path.read_text())
        if isinstance(record, dict) and "metrics" in record:
            found.append(record)
    return found


def loads(path: Path) -> dict[tuple[str, str, str, int], tuple[float, float]]:
    """(predictor, benchmark, budget, seed) -> (load at start, load at end), the last run of each."""
    if not path.is_file():
        return {}
    frame = pd.read_csv(path)
    return {(r.predictor, r.benchmark, r.budget, int(r.seed)): (float(r.load1_start), float(r.load1_end))
            for r in frame.itertuples()}


def best_val(training: dict[str, Any]) -> float | None:
    curve, best = training.get("val_curve") or [], training.get("best_epoch")
    return curve[best - 1] if best and len(curve) >= best and curve[best - 1] is not None else None


def mean_std(values: list[float]) -> str:
    if not values:
        return "-"
    if len(values) == 1:
        return f"{values[0]:.3f}"
    return f"{statistics.mean(values):.3f} ± {statistics.stdev(values):.3f}"


def study_table(found: list[dict[str, Any]], load_of: dict) -> pd.DataFrame:
    groups: dict[tuple[str, str, str], list[dict[str, Any]]] = defaultdict(list)
    for record in found:
        groups[(record["predictor"], record["benchmark"], record["budget"])].append(record)
    rows = []
    order = {b: i for i, b in enumerate(BUDGET_ORDER)}
    for (predictor, benchmark, budget), group in sorted(groups.items(),
                                                        key=lambda kv: (kv[0][0], kv[0][1], order.get(kv[0][2], 99))):
        group.sort(key=lambda r: r["seed"])
        training = [r["training"] for r in group]
        vals = [v for v in (best_val(t) for t in training) if v is not None]
        job_loads = [load_of[(predictor, benchmark, budget, r["seed"])] for r in group
                     if (predictor, benchmark, budget, r["seed"]) in load_of]
        rows.append({
            "predictor": predictor, "benchmark": benchmark, "budget": budget,
            "seeds": ",".join(str(r["seed"]) for r in group),
            f"val {METRIC}": mean_std(vals),
            f"test {METRIC}": mean_std([float(r["metrics"][METRIC]) for r in group]),
            "epochs (best)": " ".join(f"{t['epochs_run']}({t['best_epoch']})" for t in training),
            "steps": " ".join(str(t["steps"]) for t in training),
            "train s": " ".join(f"{t['seconds']:.0f}" for t in training),
            "job s": " ".join(f"{r['elapsed_s']:.0f}" for r in group),
            "load start-end": " ".join(f"{a:.1f}-{b:.1f}" for a, b in job_loads) or "-",
        })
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


BEGIN, END = "<!-- study table: rendered by experiments/schedule_study.py -->", "<!-- end of study table -->"


def write(table: pd.DataFrame, out: Path) -> None:
    """The table between the markers of `out` (the notes around it are kept), or a new file."""
    block = f"{BEGIN}\n{render(table)}{END}\n\n"
    text = out.read_text(encoding="utf-8") if out.is_file() else ""
    if BEGIN in text and END in text:
        head, rest = text.split(BEGIN, 1)
        text = head + block + rest.split(END, 1)[1].lstrip("\n")
    else:
        text = "# The schedule study (issue 40)\n\n" + block
    out.write_text(text, encoding="utf-8")


def render(table: pd.DataFrame) -> str:
    lines = ["Rendered by `python experiments/schedule_study.py` from the records in "
             "leaderboard/studies/schedule/results (budgets: egotraj_bench/budget_table.py). val = the "
             "validation minADE@20 of the epoch the trainer kept; mean ± seed std (ddof 1) where there are "
             "several seeds; epochs (best), steps, training seconds, job seconds and the 1-minute load at the "
             "start and end of each job are per seed.", ""]
    if table.empty:
        lines.append("No study records yet.")
    else:
        lines.append(table.to_markdown(index=False))
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--estimate", action="store_true", help="print the run file's job-time estimate instead")
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args(argv)
    if args.estimate:
        print(estimate().to_string(index=False))
        return 0
    table = study_table(records(STUDY / "results"), loads(STUDY / "loads.csv"))
    write(table, args.out)
    print(table.to_string(index=False) if not table.empty else "no study records yet")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
