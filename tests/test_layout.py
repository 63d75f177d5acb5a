"""Package layout: core <- predictors, core <- leaderboard, and installed names that do not shadow.

The repo keeps `predictors/` and `leaderboard/` as top-level folders, but they install as
`egotraj_bench.predictors` and `egotraj_bench.leaderboard`. The import graph is read from the
source (ast), so a new import in the wrong direction fails here before it makes a cycle.
"""

from __future__ import annotations

import ast
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from tests.fixtures import write_tbd

REPO_ROOT = Path(__file__).resolve().parents[1]
# source folder -> installed package name
PACKAGES = {"egotraj_bench": "egotraj_bench", "predictors": "egotraj_bench.predictors",
            "leaderboard": "egotraj_bench.leaderboard"}
# Imports from the core into the models or the leaderboard, inside functions only: the command
# line wires them together. Anything else the core needs of them goes through a lazy
# "module:attr" target string (egotraj_bench/builtin.py).
ALLOWED_LAZY = {
    ("egotraj_bench.cli", "egotraj_bench.leaderboard"),
    ("egotraj_bench.cli", "egotraj_bench.leaderboard.significance"),
    ("egotraj_bench.cli", "egotraj_bench.leaderboard.tables"),
    ("egotraj_bench.cli", "egotraj_bench.leaderboard.runfile"),
    ("egotraj_bench.cli", "egotraj_bench.leaderboard.site"),  # `site`: the web site of a results folder
    ("egotraj_bench.cli", "egotraj_bench.predictors.torch_base"),  # --device: resolve it once torch is needed
    ("egotraj_bench.cli", "egotraj_bench.predictors.perf"),  # `perf`: measures the torch models
    ("egotraj_bench.cli", "egotraj_bench.predictors.job_profile"),  # `perf --profile-job`: one training job
    ("egotraj_bench.cli", "egotraj_bench.predictors.training"),
}


def package_modules() -> dict[str, Path]:
    """Installed module name -> source file, for every module of the three packages."""
    modules = {}
    for folder, package in PACKAGES.items():
        root = REPO_ROOT / folder
        # leaderboard/ also holds result folders and runner scripts: only its own files are installed
        files = root.glob("*.py") if folder == "leaderboard" else root.rglob("*.py")
        for path in files:
            parts = path.relative_to(root).with_suffix("").parts
            parts = parts[:-1] if parts[-1] == "__init__" else parts
            modules[".".join((package, *parts))] = path
    return modules


def group(module: str) -> str:
    for name in ("predictors", "leaderboard"):
        if module == f"egotraj_bench.{name}" or module.startswith(f"egotraj_bench.{name}."):
            return name
    return "core" if module.split(".")[0] == "egotraj_bench" else "outside"


def imports(path: Path, module: str, known: set[str]) -> list[tuple[str, bool]]:
    """(imported module, lazy) for every import of a file; lazy = inside a function or TYPE_CHECKING."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found: list[tuple[str, bool]] = []

    def visit(node: ast.AST, lazy: bool) -> None:
        for child in ast.iter_child_nodes(node):
            inner = lazy or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)) or (
                isinstance(child, ast.If) and "TYPE_CHECKING" in ast.unparse(child.test))
            if isinstance(child, ast.Import):
                found.extend((alias.name, lazy) for alias in child.names)
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:
                    anchor = package.split(".")[: len(package.split(".")) - (child.level - 1)]
                    base = ".".join([*anchor, base] if base else anchor)
                for alias in child.names:  # `from pkg import submodule` imports the submodule
                    name = f"{base}.{alias.name}"
                    found.append((name if name in known else base, lazy))
            visit(child, inner)

    visit(tree, False)
    return found


def edges() -> list[tuple[str, str, bool]]:
    modules = package_modules()
    known = set(modules)
    return [(module, target, lazy) for module, path in modules.items()
            for target, lazy in imports(path, module, known)]


def test_the_import_graph_reads_the_source():
    found = edges()
    assert ("egotraj_bench.predictors.moflow", "egotraj_bench.predictors.flow_common", False) in found
    assert ("egotraj_bench.leaderboard.render", "egotraj_bench.fileio", False) in found
    assert ("egotraj_bench.cli", "egotraj_bench.checker", True) in found


def test_core_does_not_depend_on_models_or_leaderboard():
    wrong = [(a, b) for a, b, lazy in edges() if group(a) == "core" and group(b) in ("predictors", "leaderboard")
             and (not lazy or (a, b) not in ALLOWED_LAZY)]
    assert not wrong, f"core imports models/leaderboard (use a lazy 'module:attr' target): {wrong}"
    lazy = {(a, b) for a, b, is_lazy in edges() if is_lazy}
    assert ALLOWED_LAZY <= lazy, f"stale entries in ALLOWED_LAZY: {ALLOWED_LAZY - lazy}"


def test_models_and_leaderboard_do_not_import_each_other():
    wrong = [(a, b) for a, b, _ in edges() if {group(a), group(b)} == {"predictors", "leaderboard"}]
    assert not wrong, wrong


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """A cycle of the directed graph as a list of nodes, or None."""
    state: dict[str, str] = {}

    def walk(node: str, path: list[str]) -> list[str] | None:
        state[node] = "open"
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == "open":
                return path[path.index(nxt):] + [nxt] if nxt in path else [node, nxt]
            if nxt not in state and (cycle := walk(nxt, [*path, nxt])):
                return cycle
        state[node] = "done"
        return None

    for start in sorted(graph):
        if start not in state and (cycle := walk(start, [start])):
            return cycle
    return None


def test_find_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}}) is None
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]


def test_no_cycle_between_core_models_and_leaderboard():
    """Between the three groups, counting every import but the allowed lazy ones of the command line."""
    graph: dict[str, set[str]] = {}
    for a, b, _ in edges():
        if group(b) != "outside" and group(a) != group(b) and (a, b) not in ALLOWED_LAZY:
            graph.setdefault(group(a), set()).add(group(b))
    assert find_cycle(graph) is None, graph
    assert graph == {"predictors": {"core"}, "leaderboard": {"core"}}


def test_no_code_uses_the_top_level_names():
    """Neither `import predictors` / `import leaderboard` nor a "predictors.x:Y" target anywhere."""
    pattern = re.compile(r"^(predictors|leaderboard)(\.[A-Za-z_.]+)?(:[A-Za-z_]+)?$")
    offenders = []
    for folder in ("egotraj_bench", "predictors", "leaderboard", "tests", "examples"):
        for path in (REPO_ROOT / folder).rglob("*.py"):
            tree = ast.parse(path.read_text(), filename=str(path))
            for node in ast.walk(tree):
                names = []
                if isinstance(node, ast.Import):
                    names = [alias.name for alias in node.names]
                elif isinstance(node, ast.ImportFrom) and not node.level:
                    names = [node.module or ""]
                elif isinstance(node, ast.Constant) and isinstance(node.value, str) and ":" in node.value:
                    names = [node.value]
                offenders += [f"{path.relative_to(REPO_ROOT)}:{node.lineno}: {name}" for name in names
                              if pattern.match(name)]
    assert not offenders, offenders


QUICK_START = '''\
import numpy as np
import egotraj_bench as eb

@eb.register_predictor("stand-still")
class StandStill(eb.Predictor):
    """Every agent stays where it was last seen."""

    def predict(self, obs, k):                      # obs: eb.Observation, no future in it
        last = obs.history[:, -1]                   # [N, 2] world metres
        paths = np.repeat(last[:, None, None], 12, axis=2)      # [N, 1, 12, 2]
        return eb.Prediction(trajectories=np.repeat(paths, k, axis=1))  # [N, K, 12, 2]

results = eb.evaluate(benchmarks="EgoTraj-TBD-v0", predictors=["stand-still", "cv", "kalman"],
                      results_dir="my_results", benchmark_options={"data_dir": DATA_DIR}, progress=False)
eb.leaderboard.write(results, "my_results/LEADERBOARD.md")

import leaderboard, predictors  # the user's own packages, untouched by egotraj_bench
assert predictors.MINE and leaderboard.MINE
import egotraj_bench.leaderboard, egotraj_bench.predictors
assert "user-project" not in egotraj_bench.predictors.__file__ + egotraj_bench.leaderboard.__file__
print(sorted(set(results["predictor"])))
'''


def test_a_user_project_with_its_own_predictors_and_leaderboard_runs_the_quick_start(tmp_path):
    project = tmp_path / "user-project"
    for name in ("predictors", "leaderboard"):
        (project / name).mkdir(parents=True)
        (project / name / "__init__.py").write_text("MINE = True\n")
        (project / name / "base.py").write_text("raise ImportError('the user package was imported')\n")
        (project / name / "render.py").write_text("raise ImportError('the user package was imported')\n")
    data = write_tbd(tmp_path / "egotraj", num_scenes=8)
    (project / "quick_start.py").write_text(f"DATA_DIR = {str(data)!r}\n" + textwrap.dedent(QUICK_START))
    env = dict(os.environ, PYTHONPATH=str(project), EGOTRAJ_BENCH_CACHE=str(tmp_path / "cache"))
    done = subprocess.run([sys.executable, "quick_start.py"], cwd=project, env=env, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "['cv', 'kalman', 'stand-still']" in done.stdout
    assert (project / "my_results" / "LEADERBOARD.md").is_file()


@pytest.mark.parametrize("name", ["predictors", "leaderboard"])
def test_the_installed_package_maps_the_folder(name):
    import importlib

    module = importlib.import_module(f"egotraj_bench.{name}")
    assert Path(module.__file__).resolve() == REPO_ROOT / name / "__init__.py"
