"""Mutation testing of the core with mutmut 3, one source file at a time against its own tests.

Not part of CI (minutes per file on 2 cores). Run from the repository root:

    python experiments/mutation.py                 # every file below
    python experiments/mutation.py metrics l2      # some of them
    python experiments/mutation.py --survivors metrics   # also print the surviving mutants

Why a per-file staging tree: the repo installs `predictors/` as `egotraj_bench.predictors`
(setuptools package-dir), while mutmut names a mutant's module after its file path and puts
its copy first on sys.path. Mutating `predictors/cofe.py` in place would give mutants named
`predictors.cofe` that the tests (importing `egotraj_bench.predictors.cofe`) never reach, or
worse, the tests would import the unmutated editable install. So each file gets a stage
`.mutation/<name>/` laid out as installed (`egotraj_bench/predictors/...`), mutmut runs
there, and the stage's `mutants/egotraj_bench` is what the tests import: the harness checks
that before trusting a score (a run where no mutant is reached by any test is an error).

Prints `file  killed/total  score` per file; exit status 1 when a file scores below 80%.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STAGES = ROOT / ".mutation"
GOAL = 0.80

# name: (file in the repo, path inside the staged package, focused test files)
TARGETS: dict[str, tuple[str, str, list[str]]] = {
    "metrics": ("egotraj_bench/metrics.py", "egotraj_bench/metrics.py",
                ["tests/test_metrics.py", "tests/test_core_pins.py::test_metrics_pins"]),
    "l2": ("egotraj_bench/data/l2.py", "egotraj_bench/data/l2.py", ["tests/data/test_l2.py"]),
    "evaluate": ("egotraj_bench/evaluate.py", "egotraj_bench/evaluate.py",
                 ["tests/test_core_pins.py", "tests/test_evaluate.py", "tests/test_records.py"]),
    "records": ("egotraj_bench/records.py", "egotraj_bench/records.py",
                ["tests/test_records.py", "tests/test_core_pins.py"]),
    "jobs": ("egotraj_bench/jobs.py", "egotraj_bench/jobs.py",
             ["tests/test_core_pins.py", "tests/test_evaluate.py"]),
    "cofe": ("predictors/cofe.py", "egotraj_bench/predictors/cofe.py",
             ["tests/predictors/test_cofe.py", "tests/predictors/test_cofe_pins.py"]),
    "transform": ("predictors/transform.py", "egotraj_bench/predictors/transform.py",
                  ["tests/predictors/test_flow.py"]),
}
# mutmut's exit-code classes (mutmut.stats.status_by_exit_code) that count in the score.
COUNTED = ("killed", "survived", "timeout", "suspicious", "segfault")


def stage(name: str) -> Path:
    """A copy of the repo laid out as installed, configured to mutate one file."""
    _, inside, tests = TARGETS[name]
    where = STAGES / name
    shutil.rmtree(where, ignore_errors=True)
    ignore = shutil.ignore_patterns("__pycache__", "*.png", "*.pyc")
    shutil.copytree(ROOT / "egotraj_bench", where / "egotraj_bench", ignore=ignore)
    shutil.copytree(ROOT / "predictors", where / "egotraj_bench" / "predictors", ignore=ignore)
    shutil.copytree(ROOT / "leaderboard", where / "egotraj_bench" / "leaderboard", ignore=ignore)
    shutil.copytree(ROOT / "tests", where / "tests", ignore=ignore)
    for extra in ("docs", "README.md", "examples"):
        source = ROOT / extra
        if source.is_dir():
            shutil.copytree(source, where / extra, ignore=ignore)
        elif source.exists():
            shutil.copy2(source, where / extra)
    config = {
        "source_paths": ["egotraj_bench"],
        "only_mutate": [inside],
        "pytest_add_cli_args_test_selection": tests,
        "pytest_add_cli_args": ["-p", "no:cacheprovider", "-m", "not slow"],
        "also_copy": ["docs", "README.md", "examples"],
        "use_git_change_detection": False,
    }
    lines = ["[tool.pytest.ini_options]", 'testpaths = ["tests"]',
             'markers = ["slow: long benchmarks"]', "", "[tool.mutmut]"]
    lines += [f"{key} = {json.dumps(value)}" for key, value in config.items()]
    (where / "pyproject.toml").write_text("\n".join(lines) + "\n")
    return where


def statuses(where: Path) -> dict[str, str]:
    """Mutant name -> status, from `mutmut results --all true`."""
    out = subprocess.run([sys.executable, "-m", "mutmut", "results", "--all", "true"], cwd=where,
                         capture_output=True, text=True, check=True).stdout
    found = {}
    for line in out.splitlines():
        key, sep, status = line.strip().rpartition(": ")
        if sep and "__mutmut_" in key:
            found[key] = status
    return found


def run(name: str, children: int, survivors: bool) -> float:
    where = stage(name)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONDONTWRITEBYTECODE": "1"}
    proc = subprocess.run([sys.executable, "-m", "mutmut", "run", "--max-children", str(children)], cwd=where,
                          env=env, capture_output=True, text=True)
    (where / "run.log").write_text(proc.stdout + proc.stderr)
    if proc.returncode != 0:
        raise SystemExit(f"{name}: mutmut failed (see {where / 'run.log'}):\n{(proc.stdout + proc.stderr)[-3000:]}")
    found = statuses(where)
    if not found or all(s == "no tests" for s in found.values()):
        raise SystemExit(f"{name}: no mutant was reached by a test: the tests do not import the mutated copy")
    counted = {k: s for k, s in found.items() if s in COUNTED}
    killed = sum(s != "survived" for s in counted.values())
    score = killed / len(counted) if counted else float("nan")
    others = {s: sum(v == s for v in found.values()) for s in set(found.values()) - set(COUNTED)}
    print(f"{TARGETS[name][0]:32s} {killed:4d}/{len(counted):<4d} {100 * score:5.1f}%"
          + (f"  (not counted: {others})" if others else ""), flush=True)
    if survivors:
        for key, status in sorted(found.items()):
            if status == "survived":
                print(f"    survived: {key}")
    return score


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", help=f"files to mutate, of {', '.join(TARGETS)} (default: all)")
    parser.add_argument("--max-children", type=int, default=2)
    parser.add_argument("--survivors", action="store_true", help="list surviving mutants")
    args = parser.parse_args()
    unknown = sorted(set(args.names) - set(TARGETS))
    if unknown:
        parser.error(f"unknown file(s) {unknown}; choose from {list(TARGETS)}")
    scores = {name: run(name, args.max_children, args.survivors) for name in args.names or TARGETS}
    low = [name for name, score in scores.items() if not score >= GOAL]
    if low:
        print(f"below {GOAL:.0%}: {', '.join(low)}")
    return 1 if low else 0


if __name__ == "__main__":
    raise SystemExit(main())
