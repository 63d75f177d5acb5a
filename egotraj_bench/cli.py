"""The `egotraj-bench` command line: list, download, evaluate, leaderboard, check, ...

User errors (unknown ids, missing data, malformed files) print one line starting with
`error:` and exit with code 2; no traceback. Code 1 means a check found problems.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path

from egotraj_bench.data.scenes import SPLITS
from egotraj_bench.errors import EgoTrajError

DEFAULT_BENCHMARKS = ["EgoSim-Crowd-v0"]
DEFAULT_PREDICTORS = ["cv", "interp-cv", "kalman"]
DEFAULT_RESULTS = Path("leaderboard") / "results"
DEFAULT_LEADERBOARD = Path("leaderboard") / "LEADERBOARD.md"

EPILOG = """\
examples:
  egotraj-bench list                              every benchmark and predictor
  egotraj-bench download ETH-UCY-v0               fetch the clean ETH-UCY files (checksummed)
  egotraj-bench evaluate                          classical predictors on the default benchmark
  egotraj-bench evaluate -b ETH-UCY-Hotel-v0 -p cv kalman --seeds 0 1
  egotraj-bench train biflow EgoSim-ETH-Hotel-v0 --budget cpu
  egotraj-bench leaderboard                       rewrite leaderboard/LEADERBOARD.md
  egotraj-bench check my_split.npz                validate an L2 file
  egotraj-bench check --predictor my-model        run the predictor checks
  egotraj-bench simulate EgoSim-Crowd-v0 --stats  generate a simulated benchmark, print its noise
  egotraj-bench show EgoSim-Crowd-v0 --scene 3 --out scene.png

data: ETH-UCY and downloaded files live under $EGOTRAJ_BENCH_DATA (default
~/.cache/egotraj-bench/data); generated data and checkpoints under $EGOTRAJ_BENCH_CACHE.
"""


# ------------------------------------------------------------------------------ commands
def cmd_list(args: argparse.Namespace) -> int:
    from egotraj_bench import benchmarks
    from egotraj_bench.registry import predictor_registry

    if args.what in ("all", "benchmarks"):
        print("benchmarks:")
        for bench_id in benchmarks.list_benchmarks():
            bench = benchmarks.get(bench_id)
            kind = f"suite of {len(bench.members)}" if bench.is_suite else bench.source
            print(f"  {bench_id:<24} {kind:<12} {bench.description}")
    if args.what in ("all", "predictors"):
        print("predictors:")
        for name in sorted(predictor_registry.ids()):
            entry = predictor_registry.spec(name)
            plugin = entry.metadata.get("plugin")
            summary = entry.metadata.get("summary") or (f"plugin from {plugin}" if plugin else str(entry.target))
            print(f"  {name:<24} {summary}")
    return 0


def cmd_download(args: argparse.Namespace) -> int:
    from egotraj_bench.data import download

    for target in args.ids:
        folder = download.download(target, force=args.force, progress=not args.quiet)
        print(f"{target}: files in {folder}")
    return 0


def cmd_evaluate(args: argparse.Namespace) -> int:
    from egotraj_bench import leaderboard
    from egotraj_bench.evaluate import evaluate

    options = {"data_dir": args.data_dir} if args.data_dir else None
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        results = evaluate(
            benchmarks=args.benchmarks if args.benchmarks != ["all"] else "all",
            predictors=args.predictors if args.predictors != ["all"] else "all",
            seeds=args.seeds, k_list=args.k, results_dir=args.results_dir, split=args.split,
            budget=args.budget, benchmark_options=options, stratify=args.stratify,
            executor=args.executor, force=args.force, on_error="skip" if args.keep_going else "raise",
            progress=not args.quiet,
        )
    if results.empty:
        print("no results: no benchmark had data here (see `egotraj-bench list` and `download`)")
        return 1
    print(leaderboard.main_table(results, k=max(args.k)))
    if args.leaderboard:
        path = leaderboard.write(results, args.leaderboard)
        print(f"\nleaderboard written to {path}")
    if args.results_dir:
        print(f"result records in {args.results_dir}")
    return 0


def cmd_leaderboard(args: argparse.Namespace) -> int:
    from egotraj_bench import leaderboard

    results = leaderboard.load_results(args.results_dir)
    if results.empty:
        raise EgoTrajError(f"no result records under {args.results_dir}; run `egotraj-bench evaluate` first")
    path = leaderboard.write(results, args.out)
    print(leaderboard.main_table(results))
    print(f"\nwritten to {path} ({len(results)} records)")
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    from egotraj_bench.predictors.training import train

    options = {"data_dir": args.data_dir} if args.data_dir else None
    predictor, log = train(args.predictor, args.benchmark, budget=args.budget, seed=args.seed,
                           benchmark_options=options, out_dir=args.out, progress=not args.quiet)
    if log:
        best = min(log, key=lambda row: row.get("val_minADE@20", float("inf")))
        print(f"{args.predictor} on {args.benchmark} ({args.budget} budget, seed {args.seed}): "
              f"{len(log)} epochs, best val minADE@20 {best.get('val_minADE@20', float('nan')):.3f} "
              f"at epoch {best.get('epoch')}")
    print("checkpoint cached; `egotraj-bench evaluate` with the same predictor, budget and seed reuses it")
    return 0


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


# -------------------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="egotraj-bench",
        description="Evaluate pedestrian trajectory predictors under ego-view observation noise.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("list", help="list benchmarks and predictors")
    p.add_argument("what", nargs="?", choices=("all", "benchmarks", "predictors"), default="all")
    p.set_defaults(func=cmd_list)

    p = sub.add_parser("download", help="download benchmark data (checksummed)",
                       description="Download data for benchmark ids or sources (eth_ucy, egotraj, t2fpv).")
    p.add_argument("ids", nargs="+", metavar="ID", help="benchmark id (e.g. EgoTraj-TBD-v0) or source name")
    p.add_argument("--force", action="store_true", help="download again even if the files verify")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_download)

    p = sub.add_parser("evaluate", help="evaluate predictors on benchmarks, print the table",
                       description="Run every (predictor, benchmark, seed) job; finished jobs are skipped on rerun.")
    p.add_argument("-b", "--benchmarks", nargs="+", default=DEFAULT_BENCHMARKS, metavar="ID",
                   help=f"benchmark or suite ids, or 'all' (default: {' '.join(DEFAULT_BENCHMARKS)})")
    p.add_argument("-p", "--predictors", nargs="+", default=DEFAULT_PREDICTORS, metavar="NAME",
                   help=f"predictor names, or 'all' (default: {' '.join(DEFAULT_PREDICTORS)})")
    p.add_argument("--seeds", nargs="+", type=int, default=[0], help="seeds (default: 0)")
    p.add_argument("--k", nargs="+", type=int, default=[1, 3, 5, 20], help="K values (default: 1 3 5 20)")
    p.add_argument("--split", default="test", choices=SPLITS)
    p.add_argument("--budget", default="cpu", help="training budget of learned predictors (cpu or paper)")
    p.add_argument("--results-dir", type=Path, default=DEFAULT_RESULTS,
                   help=f"where result records go (default: {DEFAULT_RESULTS})")
    p.add_argument("--leaderboard", type=Path, default=None, metavar="PATH",
                   help="also write the markdown leaderboard here")
    p.add_argument("--data-dir", default=None, help="folder of this benchmark's data (overrides the data root)")
    p.add_argument("--executor", default="sequential", choices=("sequential", "process"))
    p.add_argument("--stratify", action="store_true", help="also report metrics per noise label")
    p.add_argument("--force", action="store_true", help="rerun jobs that already have a record")
    p.add_argument("--keep-going", action="store_true", help="warn about failed jobs instead of stopping")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("train", help="train a learned predictor on a benchmark (resumable, cached)",
                       description="Train with the shared trainer; a killed run continues from its last epoch.")
    p.add_argument("predictor", help="a learned predictor, e.g. biflow, moflow, vrnn")
    p.add_argument("benchmark", help="benchmark id whose train/val splits are used")
    p.add_argument("--budget", default="cpu", help="cpu (minutes on 2 cores) or paper (published schedule)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--data-dir", default=None, help="folder of this benchmark's data")
    p.add_argument("--out", type=Path, default=None, help="checkpoint folder (default: the shared cache)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("leaderboard", help="rewrite the markdown leaderboard from result records")
    p.add_argument("--results-dir", type=Path, default=DEFAULT_RESULTS)
    p.add_argument("--out", type=Path, default=DEFAULT_LEADERBOARD)
    p.set_defaults(func=cmd_leaderboard)

    p = sub.add_parser("check", help="validate an L2 npz file or a predictor")
    p.add_argument("files", nargs="*", metavar="FILE.npz")
    p.add_argument("--predictor", metavar="NAME", help="run the shared checks on a registered predictor")
    p.set_defaults(func=cmd_check)

    from egotraj_bench.egosim.cli import add_show_parser, add_simulate_parser

    add_simulate_parser(sub)
    add_show_parser(sub)
    return parser


def _version() -> str:
    from egotraj_bench import __version__

    return __version__


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        return int(args.func(args) or 0)
    except EgoTrajError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except (FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted; finished jobs are saved and will be skipped on rerun", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
