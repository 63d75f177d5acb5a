"""The `egotraj-bench` command line: list, download, evaluate, leaderboard, check, ...

User errors (unknown ids, missing data, malformed files) print one line starting with
`error:` and exit with code 2; no traceback. Code 1 means a check found problems.
"""

from __future__ import annotations

import argparse
import errno
import os
import re
import signal
import sys
import threading
import traceback
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import NoReturn

from egotraj_bench.data.scenes import SPLITS
from egotraj_bench.errors import EgoTrajError

DEFAULT_BENCHMARKS = ["EgoSim-Crowd-v0"]
DEFAULT_PREDICTORS = ["cv", "interp-cv", "kalman"]
DEFAULT_RESULTS = Path("results")
COMMITTED_RESULTS = Path("leaderboard") / "results"
DEVICES = ("cpu", "cuda", "auto")  # --device; torch_base.DEVICES (not imported: the CLI loads without torch)
PRECISIONS = ("fp32", "bf16", "auto")  # --precision; torch_base.PRECISIONS
TIME_LIMIT_HELP = ("start only jobs whose estimate (from earlier records) ends within this time, e.g. 2h30m "
                   "or the rest of a batch allocation, so none is cut off half-trained; a rerun runs the others")

EPILOG = """\
examples:
  egotraj-bench list                              every benchmark and predictor
  egotraj-bench download ETH-UCY-v0               fetch the clean ETH-UCY files (checksummed)
  egotraj-bench evaluate                          classical predictors on the default benchmark
  egotraj-bench evaluate -b ETH-UCY-Hotel-v0 -p cv kalman --seeds 0 1
  egotraj-bench train biflow EgoSim-ETH-Hotel-v0 --budget cpu
  egotraj-bench leaderboard                       the leaderboard of ./results (results/LEADERBOARD.md)
  egotraj-bench check my_split.npz                validate an L2 file
  egotraj-bench check --predictor my-model        run the predictor checks
  egotraj-bench simulate EgoSim-Crowd-v0 --stats  generate a simulated benchmark, print its noise
  egotraj-bench show EgoSim-Crowd-v0 --scene 3 --out scene.png
  egotraj-bench completion bash > ~/.local/share/bash-completion/completions/egotraj-bench

data: ETH-UCY and downloaded files live under $EGOTRAJ_BENCH_DATA (default
~/.cache/egotraj-bench/data); generated data and checkpoints under $EGOTRAJ_BENCH_CACHE.
"""


# ------------------------------------------------------------------------------ commands
def cmd_list(args: argparse.Namespace) -> int:
    from egotraj_bench import benchmarks
    from egotraj_bench.registry import predictor_registry

    if getattr(args, "sweeps", False):
        return _list_sweeps()
    if args.what in ("all", "benchmarks"):
        print("benchmarks:")
        for bench_id in benchmarks.list_benchmarks():
            bench = benchmarks.get(bench_id)
            kind = f"suite of {len(bench.members)}" if bench.is_suite else bench.source
            print(f"  {bench_id:<24} {kind:<12} {bench.description}{_size_text(bench)}")
            print(f"  {'':<24} {'':<12} data: {bench.availability()}")
    if args.what in ("all", "predictors"):
        print("predictors:")
        for name in sorted(predictor_registry.ids()):
            print(f"  {name:<24} {_predictor_summary(predictor_registry.spec(name))}")
    return 0


BUDGET_COLUMNS = ("epochs", "max_steps_per_epoch", "batch_size", "lr", "min_lr", "warmup_frac", "patience",
                  "ema_decay", "eval_ema", "val_max_scenes")


def cmd_budgets(args: argparse.Namespace) -> int:
    """Every training budget of the learned predictors: where it is defined and its main settings."""
    import pandas as pd

    from egotraj_bench.budget_table import NAMES
    from egotraj_bench.registry import make_predictor, predictor_registry

    names = args.predictors or [n for n in sorted(predictor_registry.ids()) if "+" not in n
                                and getattr(predictor_registry.spec(n).load(), "learned", False)]
    rows = []
    for name in names:
        predictor = make_predictor(name)
        budgets = getattr(predictor, "budgets", None)
        if not predictor.learned or not isinstance(budgets, dict):
            raise EgoTrajError(f"{name!r} learns nothing, so it has no training budgets")
        for budget, settings in budgets.items():
            rows.append({"predictor": name, "budget": budget,
                         "defined in": "budget_table" if budget in NAMES else type(predictor).__module__.split(".")[-1],
                         **{k: "" if settings.get(k) is None else settings[k] for k in BUDGET_COLUMNS}})
    print(pd.DataFrame(rows, dtype=object).to_string(index=False))
    print("budget_table: egotraj_bench/budget_table.py (a budget's settings and the sha256 of its rows are part of its jobs' keys)")
    return 0


def _list_sweeps() -> int:
    """The severity sweep levels, by base benchmark and stage (what each stage's 0 means)."""
    from egotraj_bench import benchmarks
    from egotraj_bench.egosim import sweeps

    print("severity sweeps (<base>.<stage>.x<level>-v0; level 1 is the base's test split):")
    for base in sweeps.STAND_INS:
        print(f"  {base}:")
        for stage, spec in sweeps.STAGES.items():
            ids = sweeps.listed(sweeps.sweep_id(base, stage, level) for level in sweeps.LEVELS)
            if not ids:
                print(f"    {stage:<16} off in this preset (nothing to sweep)")
                continue
            ready = sum(benchmarks.get(i).availability() == "ready" for i in ids)
            print(f"    {stage:<16} {' '.join(ids)}")
            print(f"    {'':<16} 0: {spec.off}; 2: {spec.double} ({ready} of {len(ids)} generated)")
    return 0


def _predictor_summary(entry) -> str:
    """The registered summary, else the first line of the class's docstring (a user's
    `--import`ed predictor), else where it comes from; never a class repr."""
    import inspect

    plugin = entry.metadata.get("plugin")
    if entry.metadata.get("summary"):
        return str(entry.metadata["summary"])
    if plugin:
        return f"plugin from {plugin}"
    target = entry.target
    doc = inspect.getdoc(target) if not isinstance(target, str) else None
    if doc:
        return doc.strip().splitlines()[0]
    where = target if isinstance(target, str) else f"{target.__module__}:{target.__qualname__}"
    return f"{where} (no docstring)"


def _size_text(bench) -> str:
    """` [test 181 scenes / 206 rows]` where the benchmark knows its size without loading data."""
    sizes = None if bench.is_suite else bench.size()
    test = (sizes or {}).get("test")
    return f" [test {test['scenes']:,} scenes / {test['rows']:,} rows]" if test else ""


def cmd_download(args: argparse.Namespace) -> int:
    from egotraj_bench.data import download

    for target in args.ids:
        folder = download.download(target, force=args.force, progress=not args.quiet)
        print(f"{target}: files in {folder}")
    return 0


def cmd_evaluate(args: argparse.Namespace) -> int:
    from egotraj_bench import leaderboard
    from egotraj_bench.evaluate import (
        MAX_TRAINING_JOBS,
        EvaluationError,
        JobFailedWarning,
        evaluate,
    )

    options = benchmark_options(args)
    if args.sweeps is not None:  # extra test sets for one fit: every level of the named stages
        from egotraj_bench.egosim.sweeps import with_sweeps

        args.benchmarks = with_sweeps(args.benchmarks, args.sweeps)
    selection = dict(
        benchmarks=args.benchmarks if args.benchmarks != ["all"] else "all",
        predictors=args.predictors if args.predictors != ["all"] else "all",
        seeds=args.seeds, k_list=args.k, split=args.split, budget=args.budget,
        benchmark_options=options, stratify=args.stratify,
        predictor_config=with_runtime(checked_settings(args.set, args.predictors), args.predictors, args.device,
                                      args.precision,
                                      isolate=bool(args.isolate) or (args.isolate is None and args.executor == "ray")),
        shard=args.shard, scene_limit=args.limit,
    )
    if args.limit is not None and args.leaderboard:
        raise EgoTrajError("--leaderboard with --limit: a smoke run's numbers (the first scenes only) never go "
                           "into a leaderboard; drop one of the two")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        warnings.simplefilter("ignore", JobFailedWarning)  # listed below, once
        try:
            if args.dry_run:
                print(_plan_text(evaluate(**selection, results_dir=args.results_dir, force=args.force,
                                          progress=not args.quiet, dry_run=True)))
                return 0
            results = evaluate(**selection, results_dir=args.results_dir, executor=args.executor,
                               force=args.force, on_error="skip" if args.keep_going else "raise",
                               timeout=args.timeout, save_predictions=args.save_predictions,
                               progress=not args.quiet, workers=args.workers,
                               threads_per_worker=args.threads_per_worker, ray_address=args.ray_address,
                               stop_by=_stop_by(args.time_limit),
                               max_training_jobs=None if args.yes else MAX_TRAINING_JOBS,
                               isolate=args.isolate)
        except EvaluationError as exc:
            print(f"error: {exc}", file=sys.stderr)
            print(f"finished records are in {args.results_dir}; tracebacks in {args.results_dir / 'failed'}",
                  file=sys.stderr)
            return 1
        finally:
            for warning in dict.fromkeys(str(w.message) for w in caught):
                print(f"warning: {warning}", file=sys.stderr)
    not_started = results.attrs.get("not_started") or []
    _say_not_started(not_started)
    if results.empty:
        if not_started:
            return 0
        print("no results: no benchmark had data here (see `egotraj-bench list` and `download`)")
        return 1
    if args.limit is not None:
        print(f"smoke run: the first {args.limit} scene(s) of each split (--limit); these records have their own "
              "job keys and `leaderboard` refuses them\n")
        results = leaderboard.long_frame(results, smoke_runs=True)
    print(leaderboard.main_table(results, k=max(args.k), k_in_headings=True))
    if args.leaderboard:
        path = leaderboard.write(results, args.leaderboard)
        print(f"\nleaderboard written to {path}")
    print(f"result records in {args.results_dir}")
    failed = results.attrs.get("failures") or {}
    if failed:
        print(f"{len(failed)} job(s) failed (tracebacks in {args.results_dir / 'failed'}):", file=sys.stderr)
        for job, message in failed.items():
            print(f"  {job}: {message}", file=sys.stderr)
        return 1
    return 0


def _plan_text(plan) -> str:
    from tabulate import tabulate

    run = plan[plan["status"] != "skip (record exists)"]
    known = run["estimate_s"].dropna()
    shown = plan.assign(estimate_s=[("-" if v is None or v != v else f"{v:.0f} s") for v in plan["estimate_s"]])
    unknown = len(run) - len(known)
    total = (f"about {known.sum() / 3600:.1f} h ({known.sum():.0f} s) of job time for {len(known)} job(s) with "
             "earlier records" if len(known) else "no estimate")
    sources = run["estimate from"].dropna()
    committed = int(sources.str.contains("committed").sum())
    pending = int(run["status"].str.contains("first use").sum())
    return (tabulate(shown, headers="keys", tablefmt="github", showindex=False, missingval="-")
            + f"\n\n{len(plan)} job(s) planned: {len(run)} to run, {len(plan) - len(run)} skipped; {total}"
            + (f" ({committed} of them from the committed leaderboard records)" if committed else "")
            + (f"; {unknown} job(s) without an earlier record to estimate from" if unknown else "")
            + (f"\n{pending} job(s) on data generated on first use (EgoSim, seconds to minutes per benchmark): "
               "keyed once generated, so whether a record exists is known then" if pending else ""))


def cmd_run(args: argparse.Namespace) -> int:
    """`run FILE`: plan a run file (--dry-run: what is done, what is left, how long), run the
    rest resumably and regenerate its leaderboard."""
    from tabulate import tabulate

    from egotraj_bench.leaderboard import runfile

    run_file = runfile.load(args.file)
    if args.render_only:
        if run_file.leaderboard is None:
            raise EgoTrajError(f"{args.file} names no leaderboard (`leaderboard = ...` in [defaults]): nothing to render")
        print(f"leaderboard written to {runfile.write_leaderboard(run_file)}")
        return 0
    args.dry_run = args.dry_run or args.list
    summary = runfile.run(run_file, dry_run=args.dry_run, executor=args.executor, shard=args.shard,
                          workers=args.workers, threads_per_worker=args.threads_per_worker,
                          keep_going=args.keep_going, timeout=args.timeout, progress=not args.quiet,
                          stop_by=_stop_by(args.time_limit), isolate=args.isolate, only=args.entry,
                          benchmarks=args.benchmark, predictors=args.predictor, seeds=args.seed)
    plan, planned_file = summary["plan"], summary["run_file"]  # the slice planned (--benchmark/--predictor/--seed)
    if not args.dry_run:  # printed after the run: the left-to-run counts are those it started from
        print("\nthe plan this run started from:")
    print(tabulate(plan, headers="keys", tablefmt="github", showindex=False, missingval="-"))
    total = plan["estimate_h"].dropna().sum()
    # estimates are the job times of earlier records, each measured beside its parallel peers
    workers = (args.workers or os.cpu_count() or 1) if args.executor in ("process", "ray") else 1
    replay = runfile.simulate(summary["planned"], planned_file, workers) if args.dry_run else None
    wall = f"{total / workers:.1f}" if replay is None else f"{replay['wall_s'] / 3600:.1f}"
    wall = f" (about {wall} h on {workers} workers{', batch after batch' if replay else ''})" if workers > 1 else ""
    print(f"\n{int(plan['jobs'].sum())} job(s) planned, {int(plan['done'].sum())} done, "
          f"{int(plan['to run'].sum())} to run ({int(plan['stale'].sum())} stale); about {total:.1f} h "
          f"of job time{wall} for those with an estimate, {int(plan['unestimated'].sum())} without")
    if summary["frozen"]:
        print(f"frozen (history: rendered, never run): {', '.join(summary['frozen'])}")
    if replay is not None and args.time_limit is not None:
        within = runfile.simulate(summary["planned"], planned_file, workers, args.time_limit)
        print(f"within --time-limit ({args.time_limit / 3600:.2f} h): {within['started']} job(s) would start, "
              f"{within['not_started']} would be left for a rerun (by the estimates)")
    if args.list:
        todo = runfile.todo_table(summary["planned"], planned_file)
        print("\n" + (tabulate(todo, headers="keys", tablefmt="github", showindex=False, missingval="-")
                      if len(todo) else "nothing left to run"))
    if args.dry_run:
        return 0
    if summary["superseded"]:
        print(f"{len(summary['superseded'])} stale record(s) moved to superseded/")
    if "leaderboard" in summary:
        print(f"leaderboard written to {summary['leaderboard']}")
    _say_not_started(summary["not_started"])
    failed = summary["failures"]
    for job, message in failed.items():
        print(f"failed: {job}: {message}", file=sys.stderr)
    table = runfile.progress(run_file)
    print(f"this run: {summary['saved']} record(s) saved, {len(failed)} failed, "
          f"{len(summary['not_started'])} not started; now {runfile.progress_parts(table)}"
          + (" (the matrix is complete)" if runfile.complete(table) else ""))
    return 1 if failed else 0


def folder(text: str) -> Path:
    """A folder argument (an argparse type): an empty one would silently mean the current folder."""
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty folder name; name a folder (e.g. results), or '.' for the "
                                         "current one")
    return Path(text)


DURATION = re.compile(r"(?:(\d+(?:\.\d+)?)h)?(?:(\d+(?:\.\d+)?)m)?(?:(\d+(?:\.\d+)?)s)?")


def duration(text: str) -> float:
    """Seconds in `90m`, `2h`, `1h30m`, `45s` or `3600` (a bare number: seconds): an argparse type."""
    text = text.strip().lower()
    match = DURATION.fullmatch(text)
    if re.fullmatch(r"\d+(?:\.\d+)?", text):
        total = float(text)
    elif text and match is not None and any(match.groups()):
        hours, minutes, seconds = (float(g) if g else 0.0 for g in match.groups())
        total = 3600 * hours + 60 * minutes + seconds
    else:
        raise argparse.ArgumentTypeError(f"{text!r} is not a duration; write e.g. 90m, 2h, 1h30m or 3600 (seconds)")
    if total <= 0:
        raise argparse.ArgumentTypeError(f"the time limit must be more than 0, got {text!r}")
    return total


def _say_not_started(jobs: Sequence[str]) -> None:
    if jobs:
        print(f"{len(jobs)} job(s) not started: they would not have ended within --time-limit; "
              "run the same command again to run them")


def _stop_by(limit: float | None) -> float | None:
    """The deadline of a `--time-limit`, counted from now (on evaluation's clock)."""
    from egotraj_bench.evaluate import now

    return None if limit is None else now() + limit


def cmd_score(args: argparse.Namespace) -> int:
    from egotraj_bench import leaderboard
    from egotraj_bench.predictions import score

    results = score(args.benchmark, args.predictions, args.name, split=args.split, results_dir=args.results_dir,
                    benchmark_options=benchmark_options(args), k_list=tuple(args.k), stratify=args.stratify,
                    force=args.force)
    print(leaderboard.main_table(results, k=int(results.attrs["records"][0]["k_list"][-1]), k_in_headings=True))
    print(f"result record in {args.results_dir}")
    return 0


def cmd_migrate(args: argparse.Namespace) -> int:
    from egotraj_bench.records import migrate_folder

    moved = migrate_folder(args.results_dir)
    print(f"{len(moved)} record(s) upgraded to the current schema in {args.results_dir}")
    return 0


def cmd_leaderboard(args: argparse.Namespace) -> int:
    """`leaderboard`: the document from a results folder (default ./results, beside its records).
    The leaderboard a run file declares (leaderboard/LEADERBOARD.md) is rendered through that
    run file, so it keeps its own sections and progress note, and only from its own records."""
    from egotraj_bench import leaderboard
    from egotraj_bench.leaderboard import runfile

    folder = _results_folder(args.results_dir)
    if getattr(args, "format", None):
        return cmd_leaderboard_export(args)
    owner = runfile.owning(folder)
    out = args.out or (owner.leaderboard if owner is not None and owner.leaderboard else folder / "LEADERBOARD.md")
    declared = runfile.declaring(out)
    if declared is not None:
        if declared.results_dirs()[0] != folder.resolve():
            raise EgoTrajError(f"{out} is the leaderboard of {declared.path}, made from "
                               f"{declared.results_dirs()[0]}, not from {folder}: it is not rewritten; "
                               f"choose another --out, or `egotraj-bench run {declared.path} --render-only`")
        if args.readme is not None:
            raise EgoTrajError(f"{out} is rendered through {declared.path}, which names its README itself; drop --readme")
        print(f"rendering {out} through {declared.path} (as `egotraj-bench run {declared.path} --render-only`)",
              file=sys.stderr)
        print(f"leaderboard written to {runfile.write_leaderboard(declared)} with RUNS.md and the figures beside it"
              + (f"; results section of {declared.readme} rewritten" if declared.readme else ""))
        return 0
    long = leaderboard.long_frame(folder)
    path = leaderboard.write(long, out)
    if args.readme is not None:
        print(f"results section of {leaderboard.update_readme(args.readme, long)} rewritten")
    print(leaderboard.main_table(long))
    print(f"\nwritten to {path} with RUNS.md and the figures beside it ({len(long)} records from {folder})")
    return 0


def _results_folder(folder: Path) -> Path:
    """A results folder that holds records, or one `error:` line saying where records come from."""
    from egotraj_bench.records import record_files

    if folder.exists() and not folder.is_dir():
        raise EgoTrajError(f"--results-dir {folder} is a file, not a folder of result records")
    if not folder.is_dir() or not record_files(folder):
        raise EgoTrajError(f"no result records under {folder}: `egotraj-bench evaluate` writes them there"
                           + (f" (the committed leaderboard's are in {COMMITTED_RESULTS}: --results-dir "
                              f"{COMMITTED_RESULTS})" if folder == DEFAULT_RESULTS else ""))
    return folder


def cmd_site(args: argparse.Namespace) -> int:
    """`site --out DIR`: the leaderboard of a results folder as a static web site."""
    from egotraj_bench.leaderboard import site

    if args.out.exists() and not args.out.is_dir():
        raise EgoTrajError(f"--out {args.out} is a file; give a folder for the site (it is created)")
    if not args.results_dir.is_dir():
        raise EgoTrajError(f"results folder {args.results_dir} does not exist; give --results-dir, a folder of "
                           "result records (`egotraj-bench evaluate` writes them)")
    index = site.build_from_folder(args.results_dir, args.out)
    print(f"site written to {index.parent}: open {index.resolve().as_uri()}")
    return 0


def cmd_leaderboard_export(args: argparse.Namespace) -> int:
    """`leaderboard --format md|csv|latex|json`: the main tables to stdout, or to --out."""
    from egotraj_bench import leaderboard
    from egotraj_bench.fileio import atomic_write_text

    text = leaderboard.export_main(args.results_dir, args.format, k=args.k)
    if args.out is None:
        sys.stdout.write(text)
    else:
        print(f"written to {atomic_write_text(args.out, text)}")
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    """Paired bootstrap of per-agent minADE/minFDE of two predictors on the same agents."""
    from egotraj_bench import leaderboard
    from egotraj_bench.leaderboard import significance, tables

    long = leaderboard.long_frame(_results_folder(args.results_dir))
    found = significance.compare(long, args.a, args.b, args.benchmark, k=args.k)
    print(tables.markdown(significance.COMPARISON_HEADER, significance.comparison_rows(found)))
    print(f"\nA − B per agent, seed means per agent; {significance.CONFIDENCE:.0%} paired percentile bootstrap "
          f"over agents and, where a row has several, its seeds ({significance.RESAMPLES} resamples, seed "
          f"{significance.BOOTSTRAP_SEED}); an interval containing 0 is a tie.")
    return 0


def add_board_options(leaderboard_parser: argparse.ArgumentParser, sub) -> None:
    """`leaderboard --format/--k` and the `compare` command."""
    leaderboard_parser.add_argument("--format", choices=("md", "csv", "latex", "json"), default=None,
                                    help="print only the main tables in this format (to stdout, or to --out "
                                         "when given) instead of rewriting the leaderboard")
    leaderboard_parser.add_argument("--k", type=int, default=20, help="K of the exported tables (default: 20)")
    p = sub.add_parser("compare", help="is A better than B? paired bootstrap over the same test agents",
                       description="Paired difference of per-agent minADE/minFDE (A - B) with a 95%% bootstrap "
                                   "interval; needs records with per-agent files on the same test data.")
    p.add_argument("a", metavar="A", help="predictor name or leaderboard row label, e.g. 'biflow (paper)'")
    p.add_argument("b", metavar="B", help="the predictor compared with A")
    p.add_argument("-b", "--benchmark", default=None, help="one benchmark id (default: every one both have)")
    p.add_argument("--results-dir", type=folder, default=DEFAULT_RESULTS,
                   help=f"records to compare (default: ./{DEFAULT_RESULTS}; the committed ones: {COMMITTED_RESULTS})")
    p.add_argument("--k", type=int, default=20, help="K of the per-agent minADE/minFDE compared (default: 20)")
    p.set_defaults(func=cmd_compare)


def add_isolate_option(parser: argparse.ArgumentParser) -> None:
    """`--isolate` / `--no-isolate` (default: on for --executor ray only)."""
    parser.add_argument("--isolate", action=argparse.BooleanOptionalAction, default=None,
                        help="build, train and run each predictor in a worker process that is sent observations "
                             "only (never the test future or clean past), for untrusted predictors; costs a "
                             "process start per job (docs/protocol.md#isolated-mode); default: on for "
                             "--executor ray, off otherwise")


def cmd_train(args: argparse.Namespace) -> int:
    from egotraj_bench.custom import resolve_benchmark_ids
    from egotraj_bench.predictors.training import train
    from egotraj_bench.registry import make_predictor

    config = predictor_settings(args.set) or {}
    unknown = sorted(set(config) - {args.predictor})
    if unknown:
        raise EgoTrajError(f"--set names {', '.join(unknown)}, but this command trains {args.predictor}")
    config = checked_settings(args.set, [args.predictor]) or {}
    benchmark = resolve_benchmark_ids([args.benchmark])[0]
    config = with_runtime(config, [args.predictor], args.device, args.precision) or {}
    model = make_predictor(args.predictor, **config.get(args.predictor, {}))
    predictor, log = train(model, benchmark, budget=args.budget, seed=args.seed,
                           benchmark_options=benchmark_options(args), out_dir=args.out, progress=not args.quiet)
    if log:
        best = min(log, key=lambda row: row.get("val_minADE@20", float("inf")))
        print(f"{args.predictor} on {benchmark} ({args.budget} budget, seed {args.seed}): "
              f"{len(log)} epochs, best val minADE@20 {best.get('val_minADE@20', float('nan')):.3f} "
              f"at epoch {best.get('epoch')}")
    print("checkpoint cached; `egotraj-bench evaluate` with the same predictor, budget and seed reuses it")
    return 0


def cmd_perf(args: argparse.Namespace) -> int:
    if args.profile_job:
        from egotraj_bench.predictors import job_profile

        return job_profile.main(args)
    from egotraj_bench.predictors import perf

    return perf.main(args)


def cmd_check(args: argparse.Namespace) -> int:
    if not args.files and not args.predictor:
        raise EgoTrajError("give an L2 .npz file to validate, or --predictor NAME")
    problems = 0
    for file in args.files:
        problems += _check_file(Path(file))
    if args.predictor:
        from egotraj_bench.checker import run_checks

        results = run_checks(args.predictor)
        for result in results:
            print(f"{args.predictor}: {result.name:<18} {result.status}")
            for line in result.problems:
                print(f"{args.predictor}:   {line}")
        found = sum(len(result.problems) for result in results)
        print(f"{args.predictor}: {'OK' if not found else f'{found} problem(s)'}")
        problems += found
    return 1 if problems else 0


def _check_file(path: Path) -> int:
    from egotraj_bench.data.l2 import read_l2

    scenes = read_l2(path)
    valid = scenes.valid
    print(f"{path}: OK, L2 format")
    print(f"  scenes {scenes.num_scenes}, agent rows {scenes.num_agents}, max agents per scene {scenes.max_agents}")
    print(f"  ego rows {int(scenes.is_ego.sum())} ({scenes.provenance['ego_source']}), "
          f"invalid history steps {1 - valid.mean():.3f}")
    if scenes.strata:
        print(f"  noise labels: {', '.join(sorted(scenes.strata))}")
    print(f"  sha256 {scenes.provenance['sha256']}")
    return 0


# ------------------------------------------------------------------------- user code
def import_user_code(targets: Sequence[str]) -> None:
    """Import modules or .py files that register predictors or benchmarks (`--import`)."""
    import importlib
    import importlib.util

    for target in targets:
        path = Path(target)
        try:
            if target.endswith(".py") or path.is_file():
                if not path.is_file():
                    raise EgoTrajError(f"--import {target}: no such file")
                name = user_module_name(path)
                folder = str(path.resolve().parent)
                if folder not in sys.path:  # its sibling modules import as they do for `python FILE.py`
                    sys.path.append(folder)
                spec = importlib.util.spec_from_file_location(name, path)
                module = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
                sys.modules[name] = module
                spec.loader.exec_module(module)  # type: ignore[union-attr]
            else:  # `--import my_model` finds my_model.py in the current folder, as `python -c` would
                if "" not in sys.path and os.getcwd() not in sys.path:
                    sys.path.insert(0, os.getcwd())
                importlib.import_module(target)
        except EgoTrajError:
            raise
        except ImportError as exc:
            raise EgoTrajError(f"--import {target}: cannot import it ({exc})") from exc
        except SyntaxError as exc:
            raise EgoTrajError(f"--import {target}: {type(exc).__name__} in {exc.filename}, line {exc.lineno}: "
                               f"{exc.msg}; fix the file and run again") from exc
        except Exception as exc:  # noqa: BLE001 - user code that raises while it is imported
            where = traceback.extract_tb(exc.__traceback__)[-1]
            raise EgoTrajError(f"--import {target}: importing it raised {type(exc).__name__}: {exc} "
                               f"({where.filename}, line {where.lineno})") from exc


def user_module_name(path: Path) -> str:
    """The module name of an `--import FILE.py`: its stem, as `import my_model` names it (the
    name enters the code fingerprint, so both ways give one job key, in every process). Where
    the stem is taken by another module (a file named like a library), the stem plus a digest
    of the file's path, which is as stable."""
    import hashlib
    import importlib.util

    real = path.resolve()
    stem = path.stem
    if stem.isidentifier():
        loaded = sys.modules.get(stem)
        if loaded is not None:
            if getattr(loaded, "__file__", None) and Path(loaded.__file__).resolve() == real:
                return stem
        else:
            try:
                spec = importlib.util.find_spec(stem)
            except (ImportError, ValueError):
                spec = None
            if spec is None or (spec.origin and Path(spec.origin).resolve() == real):
                return stem
    safe = "".join(c if c.isalnum() or c == "_" else "_" for c in stem)
    return f"egotraj_user_{safe}_{hashlib.sha256(str(real).encode()).hexdigest()[:12]}"


def parse_setting(text: str, flag: str) -> tuple[str, object]:
    """`KEY=VALUE` with VALUE read as JSON (`3`, `0.5`, `true`, `[1, 2]`), else as a string."""
    import json

    key, sep, value = text.partition("=")
    if not sep or not key:
        raise EgoTrajError(f"{flag} {text!r}: expected KEY=VALUE")
    try:
        return key, json.loads(value)
    except ValueError:
        return key, value


def checked_settings(items: Sequence[str] | None, predictors: Sequence[str]) -> dict[str, dict[str, object]] | None:
    """`--set` values checked before any planning, each error naming the `--set` item: the
    predictor must be among `-p`, and each value must build it (a number where the default
    is one; the predictor's own checks after that)."""
    from egotraj_bench.registry import list_predictors, make_predictor, predictor_registry

    config = predictor_settings(items)
    names = list_predictors() if list(predictors) == ["all"] else list(predictors)
    for name, fields in (config or {}).items():
        given = " ".join(f"--set {name}.{key}={value}" for key, value in fields.items())
        if name not in names:
            raise EgoTrajError(f"{given}: {name!r} is not among the predictors run (-p {' '.join(predictors)}); "
                               f"add it to -p or drop the --set")
        defaults = config_defaults(predictor_registry.spec(name).load())
        for key, value in fields.items():
            default = defaults.get(key)
            numeric = isinstance(default, (int, float)) and not isinstance(default, bool)
            if numeric and (isinstance(value, bool) or not isinstance(value, (int, float))):
                raise EgoTrajError(f"--set {name}.{key}={value}: {key} takes a number (default {default}), "
                                   f"e.g. --set {name}.{key}={default}")
            if isinstance(default, bool) and not isinstance(value, bool):
                raise EgoTrajError(f"--set {name}.{key}={value}: {key} takes true or false (default "
                                   f"{str(default).lower()})")
        try:
            make_predictor(name, **fields)
        except (TypeError, ValueError) as exc:  # the predictor's own check; its hint for subclass authors left out
            raise EgoTrajError(f"{given}: " + str(exc).replace(" (a subclass names its own keys in `own_keys`)", "")) \
                from exc
    return config


def config_defaults(cls: type) -> dict[str, object]:
    """A predictor class's config keys with their defaults: `default_config` (learned ones)
    and the keyword defaults of every `__init__` up its class tree (classical ones)."""
    import inspect

    defaults: dict[str, object] = {}
    for klass in reversed(cls.__mro__):
        init = klass.__dict__.get("__init__")
        if init is not None:
            try:
                parameters = inspect.signature(init).parameters.values()
            except (TypeError, ValueError):
                continue
            defaults.update({p.name: p.default for p in parameters if p.default is not p.empty})
    defaults.update(getattr(cls, "default_config", None) or {})
    return defaults


def predictor_settings(items: Sequence[str] | None) -> dict[str, dict[str, object]] | None:
    """`--set kalman.q=1.0` -> {"kalman": {"q": 1.0}}."""
    out: dict[str, dict[str, object]] = {}
    for item in items or ():
        key, value = parse_setting(item, "--set")
        name, dot, field = key.rpartition(".")
        if not dot or not name or not field:
            raise EgoTrajError(f"--set {item!r}: expected PREDICTOR.KEY=VALUE, e.g. kalman.q=1.0")
        out.setdefault(name, {})[field] = value
    return out or None


def with_runtime(config: dict[str, dict[str, object]] | None, names: Sequence[str],
                 device: str | None, precision: str | None = None,
                 isolate: bool = False) -> dict[str, dict[str, object]] | None:
    """`--device` / `--precision` as the `device` / `precision` config of the learned
    predictors among `names` (others have none); `isolate`: which are learned is asked of an
    isolated worker, so no predictor's module is imported here."""
    settings = {key: value for key, value in (("device", device), ("precision", precision)) if value is not None}
    if not settings:
        return config
    from egotraj_bench.predictors.torch_base import resolve_device
    from egotraj_bench.registry import list_predictors, predictor_registry

    if device is not None:
        resolve_device(device)  # `cuda` without CUDA: one clear error line, before any planning
    config = dict(config or {})
    names = list_predictors() if list(names) == ["all"] else list(names)
    if isolate:
        from egotraj_bench.isolation import learned_isolated

        learned = learned_isolated(names)
    else:
        learned = {name: bool(getattr(predictor_registry.spec(name).load(), "learned", False)) for name in names}
    for name in names:
        if learned[name]:
            config[name] = {**config.get(name, {}), **settings}
    return config or None


def benchmark_options(args: argparse.Namespace) -> dict[str, object] | None:
    options: dict[str, object] = dict(parse_setting(item, "--benchmark-option") for item in args.benchmark_option or ())
    if args.data_dir:
        options["data_dir"] = args.data_dir
    return options or None


# -------------------------------------------------------------------------------- parser
class Parser(argparse.ArgumentParser):
    """argparse with one `error:` line for a bad option (not its multi-line usage first)."""

    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"error: {message} (`{self.prog} --help` lists the options)\n")
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="egotraj-bench",
        description="Evaluate pedestrian trajectory predictors under ego-view observation noise.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    user = argparse.ArgumentParser(add_help=False)
    user.add_argument("--import", dest="imports", action="append", default=[], metavar="MODULE_OR_FILE",
                      help="import user code that registers predictors or benchmarks first (repeatable)")
    settings = argparse.ArgumentParser(add_help=False)
    settings.add_argument("--set", action="append", default=[], metavar="PREDICTOR.KEY=VALUE",
                          help="predictor config, VALUE as JSON (repeatable; part of the job identity)")
    options = argparse.ArgumentParser(add_help=False)
    options.add_argument("--benchmark-option", action="append", default=[], metavar="KEY=VALUE",
                         help="benchmark option, e.g. seed=1 for EgoSim (repeatable; part of the job identity)")

    p = sub.add_parser("list", help="list benchmarks and predictors", parents=[user])
    p.add_argument("what", nargs="?", choices=("all", "benchmarks", "predictors"), default="all",
                   help="what to list (default: all)")
    p.add_argument("--sweeps", action="store_true",
                   help="list the severity sweep levels of the EgoSim v2 stand-ins instead")
    p.set_defaults(func=cmd_list)

    p = sub.add_parser("budgets", help="list the training budgets of the learned predictors", parents=[user])
    p.add_argument("predictors", nargs="*", metavar="PREDICTOR", help="learned predictors (default: every base model)")
    p.set_defaults(func=cmd_budgets)

    p = sub.add_parser("download", help="download benchmark data (checksummed)",
                       description="Download data for benchmark ids or sources (eth_ucy, egotraj, t2fpv).")
    p.add_argument("ids", nargs="+", metavar="ID", help="benchmark id (e.g. EgoTraj-TBD-v0) or source name")
    p.add_argument("--force", action="store_true", help="download again even if the files verify")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_download)

    p = sub.add_parser("evaluate", help="evaluate predictors on benchmarks, print the table", parents=[user, settings, options],
                       description="Run every (predictor, benchmark, seed) job; finished jobs are skipped on rerun.")
    p.add_argument("-b", "--benchmarks", nargs="+", default=DEFAULT_BENCHMARKS, metavar="ID",
                   help=f"benchmark or suite ids, an L2 .npz file or a folder of train/val/test L2 files, or 'all' "
                        f"(default: {' '.join(DEFAULT_BENCHMARKS)})")
    p.add_argument("-p", "--predictors", nargs="+", default=DEFAULT_PREDICTORS, metavar="NAME",
                   help=f"predictor names, or 'all' (default: {' '.join(DEFAULT_PREDICTORS)})")
    p.add_argument("--sweeps", nargs="*", default=None, metavar="STAGE",
                   help="also score every severity level of these noise stages (none named: all) of each "
                        "benchmark, from the same fit: a level's train/val are the base's (`list --sweeps`)")
    p.add_argument("--seeds", nargs="+", type=int, default=[0], help="seeds (default: 0)")
    p.add_argument("--k", nargs="+", type=int, default=[1, 3, 5, 20], help="K values (default: 1 3 5 20)")
    p.add_argument("--split", default="test", choices=SPLITS, help="the split scored (default: test)")
    p.add_argument("--budget", default="cpu", help="training budget of learned predictors (cpu or paper)")
    p.add_argument("--results-dir", type=folder, default=DEFAULT_RESULTS,
                   help=f"where result records go (default: ./{DEFAULT_RESULTS}; the committed records are "
                        f"in {COMMITTED_RESULTS})")
    p.add_argument("--leaderboard", type=Path, default=None, metavar="PATH",
                   help="also write the markdown leaderboard here")
    p.add_argument("--data-dir", default=None, help="folder of this benchmark's data (overrides the data root)")
    p.add_argument("--executor", default="sequential", choices=("sequential", "process", "ray"),
                   help="how jobs run: one after another, in local worker processes, or as Ray tasks "
                        "(pip install 'egotraj-bench[ray]')")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="process: worker processes (default: one per core); ray: tasks at a time on the "
                        "local cluster it starts (default: one per core)")
    p.add_argument("--threads-per-worker", type=int, default=None, metavar="T",
                   help="torch/BLAS threads per worker, i.e. CPUs per Ray task (default: cores // workers "
                        "for process, 1 for ray)")
    p.add_argument("--ray-address", default=None, metavar="ADDR",
                   help="Ray cluster to connect to (default: $RAY_ADDRESS, else start a local one)")
    p.add_argument("--shard", default=None, metavar="I/N",
                   help="run only the I-th of N disjoint slices of the jobs (0-based: 0/N .. N-1/N; "
                        "assigned by job key, so every machine agrees)")
    p.add_argument("--stratify", action="store_true", help="also report metrics per noise label")
    p.add_argument("--device", default=None, choices=DEVICES,
                   help="where learned predictors run: cpu, cuda or auto (default: cpu; not part of the job key)")
    p.add_argument("--precision", default=None, choices=PRECISIONS,
                   help="learned predictors' arithmetic: fp32, bf16 (autocast) or auto (bf16 on CUDA or a CPU "
                        "with AMX/AVX512-BF16, else fp32); default fp32; bf16 is part of the job key")
    p.add_argument("--force", action="store_true", help="rerun jobs that already have a record")
    p.add_argument("--keep-going", action="store_true",
                   help="run every other job when one fails, report the failures at the end")
    p.add_argument("--timeout", type=float, default=None, metavar="SECONDS",
                   help="stop any job that runs longer than this (it runs in a child process)")
    p.add_argument("--time-limit", type=duration, default=None, metavar="DURATION", help=TIME_LIMIT_HELP)
    p.add_argument("--dry-run", action="store_true",
                   help="list the planned jobs (run or skip, estimated time) and exit; generates no data")
    p.add_argument("--yes", action="store_true",
                   help="run a plan that trains more than 20 models (refused without it: hours to days of CPU)")
    p.add_argument("--save-predictions", action="store_true",
                   help="also write each job's predictions beside its record (<record>.predictions.npz)")
    add_isolate_option(p)
    p.add_argument("--limit", type=int, default=None, metavar="N",
                   help="smoke run: only the first N scenes of each split (train and val too); part of the "
                        "job key, and `leaderboard` refuses these records")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("train", help="train a learned predictor on a benchmark (resumable, cached)",
                       parents=[user, settings, options],
                       description="Train with the shared trainer; a killed run continues from its last epoch.")
    p.add_argument("predictor", help="a learned predictor, e.g. biflow, moflow, vrnn")
    p.add_argument("benchmark", help="benchmark id whose train/val splits are used")
    p.add_argument("--budget", default="cpu", help="cpu (minutes on 2 cores) or paper (published schedule)")
    p.add_argument("--seed", type=int, default=0, help="training seed (default: 0)")
    p.add_argument("--data-dir", default=None, help="folder of this benchmark's data")
    p.add_argument("--out", type=Path, default=None, help="checkpoint folder (default: the shared cache)")
    p.add_argument("--device", default=None, choices=DEVICES,
                   help="cpu, cuda or auto (default: cpu); the checkpoint does not depend on it")
    p.add_argument("--precision", default=None, choices=PRECISIONS,
                   help="fp32, bf16 (autocast) or auto (bf16 on CUDA or a CPU with AMX/AVX512-BF16, else fp32); "
                        "default fp32; bf16 is part of the checkpoint key")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("leaderboard", help="write the markdown leaderboard of a results folder")
    p.add_argument("--results-dir", type=folder, default=DEFAULT_RESULTS,
                   help=f"records to read (default: ./{DEFAULT_RESULTS}, where evaluate writes; the committed "
                        f"ones: {COMMITTED_RESULTS}, rendered through leaderboard/runs.toml)")
    p.add_argument("--out", type=Path, default=None, help="where to write (default: LEADERBOARD.md in the results "
                                                          "folder, or the leaderboard its run file declares; with "
                                                          "--format: stdout)")
    p.add_argument("--readme", type=Path, default=None,
                   help="also rewrite the results section of this README (between its results markers)")
    p.set_defaults(func=cmd_leaderboard)
    add_board_options(p, sub)

    p = sub.add_parser("site", help="write the leaderboard as a static web site (sortable tables, records, figures)",
                       description="A self-contained folder (no network): index.html with the main tables (sort, "
                                   "filter, click a cell for its records), records.html, report.html, the figures.")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="folder to write the site into")
    p.add_argument("--results-dir", type=folder, default=DEFAULT_RESULTS,
                   help=f"folder of result records (default: ./{DEFAULT_RESULTS}, where evaluate writes; the "
                        f"committed ones: {COMMITTED_RESULTS})")
    p.set_defaults(func=cmd_site)

    p = sub.add_parser("run", help="plan, run and render a leaderboard run file (leaderboard/runs.toml)",
                       parents=[user])
    p.add_argument("file", type=Path, metavar="FILE.toml", help="the run file, e.g. leaderboard/runs.toml")
    p.add_argument("--dry-run", action="store_true", help="print the plan per entry with a time estimate; run nothing")
    p.add_argument("--list", action="store_true",
                   help="with the plan, one row per job left in run order: why it runs, its estimate (implies --dry-run)")
    p.add_argument("--render-only", action="store_true",
                   help="rewrite the leaderboard (and README section) from the records there; run nothing")
    p.add_argument("--executor", default="sequential", choices=("sequential", "process", "ray"),
                   help="how jobs run (as for evaluate)")
    p.add_argument("--workers", type=int, default=None, metavar="N", help="worker processes or Ray tasks at a time")
    p.add_argument("--threads-per-worker", type=int, default=None, metavar="T", help="torch/BLAS threads per worker")
    p.add_argument("--entry", action="append", default=None, metavar="NAME",
                   help="plan and run only this entry (repeatable), e.g. the main table before a study "
                        "that reuses its models; the leaderboard is still rendered whole")
    p.add_argument("--benchmark", action="append", default=None, metavar="ID",
                   help="plan and run only this benchmark of the entries (repeatable): a member, a suite or a "
                        "sweep base with its levels, e.g. the fits a sweep reuses in the session that runs it")
    p.add_argument("--predictor", action="append", default=None, metavar="NAME",
                   help="plan and run only this predictor of the entries (repeatable)")
    p.add_argument("--seed", action="append", type=int, default=None, metavar="N",
                   help="plan and run only this seed of the entries (repeatable)")
    p.add_argument("--shard", default=None, metavar="I/N", help="run only slice I of N of every entry")
    p.add_argument("--keep-going", action="store_true", help="run the other jobs after a failure")
    p.add_argument("--timeout", type=float, default=None, metavar="SECONDS", help="stop a job that runs longer")
    p.add_argument("--time-limit", type=duration, default=None, metavar="DURATION", help=TIME_LIMIT_HELP)
    add_isolate_option(p)
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("score", help="score a predictions file into a result record (no model imported)",
                       parents=[options],
                       description="Score an npz of trajectories [N, K, 12, 2] (+ scores [N, K]) made for one split.")
    p.add_argument("predictions", type=Path, metavar="PREDS.npz", help="the predictions file to score")
    p.add_argument("-b", "--benchmark", required=True, help="benchmark id, an L2 file or a folder")
    p.add_argument("--name", required=True, help="the predictor name the record is filed under")
    p.add_argument("--split", default=None, help="default: the split the file names")
    p.add_argument("--k", nargs="+", type=int, default=[1, 3, 5, 20], help="K values (default: 1 3 5 20)")
    p.add_argument("--data-dir", default=None, help="folder of this benchmark's data (overrides the data root)")
    p.add_argument("--results-dir", type=folder, default=DEFAULT_RESULTS,
                   help=f"where the record goes (default: ./{DEFAULT_RESULTS})")
    p.add_argument("--stratify", action="store_true", help="also report metrics per noise label")
    p.add_argument("--force", action="store_true", help="replace an existing record of the same job key")
    p.set_defaults(func=cmd_score)

    p = sub.add_parser("migrate-records", help="upgrade result records of an older schema in place",
                       description="Rewrite schema-1 records in the current schema and layout (numbers kept).")
    p.add_argument("results_dir", type=folder, help="the folder of records to upgrade")
    p.set_defaults(func=cmd_migrate)

    p = sub.add_parser("perf", help="speed of this machine for the learned predictors (fp32 and bf16)",
                       parents=[user],
                       description="Matmul GFLOP/s per dtype, then sampling and training agent rows/s of each "
                                   "learned predictor at paper size (a few minutes on 2 cores).")
    p.add_argument("--models", nargs="+", default=None, metavar="NAME",
                   help="learned predictors to measure (default: biflow moflow vrnn ac-vrnn sgnet tutr)")
    p.add_argument("--precisions", nargs="+", default=["fp32", "bf16"], choices=["fp32", "bf16"],
                   help="arithmetic to measure (default: fp32 bf16)")
    p.add_argument("--seconds", type=float, default=3.0, help="time per figure, after one warm-up run (default 3)")
    p.add_argument("--real", default="EgoSim-ETH-Hotel-v0", metavar="BENCHMARK",
                   help="benchmark whose train split gives the real training batches ('none' to skip)")
    p.add_argument("--size", default="paper", choices=["paper", "test"],
                   help="model size: the paper budget's (default) or the tiny test budget's")
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    p.add_argument("--profile-job", nargs=2, default=None, metavar=("PREDICTOR", "BENCHMARK"),
                   help="instead: run one real training job (fresh temporary checkpoints) and print where its "
                        "wall time went (data, forward, backward, optimizer, validation, checkpoints, ...)")
    p.add_argument("--budget", default="cpu-converged", help="with --profile-job: the training budget")
    p.add_argument("--epochs", type=int, default=None, metavar="N", help="with --profile-job: train N epochs")
    p.add_argument("--max-steps", type=int, default=None, metavar="N",
                   help="with --profile-job: at most N steps per epoch")
    p.add_argument("--seed", type=int, default=0, help="with --profile-job: the job's seed (default 0)")
    p.set_defaults(func=cmd_perf)

    p = sub.add_parser("check", help="validate an L2 npz file or a predictor", parents=[user])
    p.add_argument("files", nargs="*", metavar="FILE.npz", help="L2 files to validate")
    p.add_argument("--predictor", metavar="NAME", help="run the shared checks on a registered predictor")
    p.set_defaults(func=cmd_check)

    from egotraj_bench.egosim.cli import add_show_parser, add_simulate_parser

    add_simulate_parser(sub)
    add_show_parser(sub)

    p = sub.add_parser("completion", help="print a shell completion script (bash or zsh)",
                       description="Print a tab-completion script for egotraj-bench's commands and options.",
                       epilog="bash: egotraj-bench completion bash > ~/.local/share/bash-completion/completions/"
                              "egotraj-bench\nzsh:  egotraj-bench completion zsh > \"${fpath[1]}/_egotraj-bench\"",
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("shell", choices=("bash", "zsh"), help="the shell to complete in")
    p.set_defaults(func=cmd_completion)
    return parser


def cmd_completion(args: argparse.Namespace) -> int:
    """Print the shell's completion script for every command and option (shtab reads the
    parser, so the script never lags behind it)."""
    import shtab

    sys.stdout.write(shtab.complete(build_parser(), shell=args.shell))
    return 0


def _version() -> str:
    from egotraj_bench import __version__

    return __version__


class Terminated(KeyboardInterrupt):
    """SIGTERM (`kill`, a job scheduler, the end of a session) raised like Ctrl-C, so that
    `finally` blocks run: a leaderboard run still moves the records it superseded aside."""


def _terminate(signum: int, frame: object) -> None:
    raise Terminated()


def os_error_text(exc: OSError) -> str:
    """An operating-system error as one line that says what to do."""
    from egotraj_bench.settings import CACHE_ENV, cache_root

    where = f" ({exc.filename})" if exc.filename else ""
    text = f"{exc.strerror or exc}{where}"
    if exc.errno == errno.ENOSPC:
        return f"{text}: free some space and run again (finished records are saved; a rerun skips them)"
    if exc.errno == errno.ENAMETOOLONG:
        return f"{exc.strerror}: a name given is longer than a file name may be (255 bytes); use a shorter one"
    if exc.errno in (errno.EROFS, errno.EACCES, errno.EPERM):
        under_cache = exc.filename is not None and str(exc.filename).startswith(str(cache_root()))
        hint = (f"set {CACHE_ENV} to a writable folder" if under_cache
                else "choose a writable folder (e.g. --results-dir)")
        return f"{text}: cannot write there; {hint}"
    return text


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    in_main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _terminate) if in_main_thread else None
    try:
        import_user_code(getattr(args, "imports", None) or [])
        return int(args.func(args) or 0)
    except EgoTrajError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except (FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except ImportError as exc:  # an optional dependency (torch, ray) that is not installed
        from egotraj_bench.extras import missing_extra

        clear = missing_extra(exc, f"`egotraj-bench {args.command}`")
        if clear is None:
            raise
        print(f"error: {clear}", file=sys.stderr)
        return 2
    except OSError as exc:  # the machine's fault, not a bug: a full disk, a read-only folder, a long name
        print(f"error: {os_error_text(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        how = "terminated" if isinstance(exc, Terminated) else "interrupted"
        print(f"{how}; finished jobs are saved and will be skipped on rerun", file=sys.stderr)
        return 143 if isinstance(exc, Terminated) else 130
    finally:
        if in_main_thread:
            signal.signal(signal.SIGTERM, previous if previous is not None else signal.SIG_DFL)


if __name__ == "__main__":
    sys.exit(main())
