"""What a plain `pip install egotraj-bench` (no extras) can do: torch is the `[torch]` extra.

`import egotraj_bench`, the classical predictors, `evaluate`, `score`, `list` and the leaderboard
work without torch; a learned predictor says which extra to install, in one line. Each check runs
in a fresh interpreter whose `sitecustomize` makes importing the blocked modules fail, as on a
machine where they are not installed.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

from tests.fixtures import write_tbd

REPO_ROOT = Path(__file__).resolve().parents[1]
BLOCKER = """
import sys

BLOCKED = {blocked!r}


class Blocked:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {{name!r}} (blocked by the test)", name=name)
        return None


sys.meta_path.insert(0, Blocked())
"""


def run_without(blocked: list[str], code: str, tmp_path: Path) -> subprocess.CompletedProcess:
    site = tmp_path / "site"
    site.mkdir(exist_ok=True)
    (site / "sitecustomize.py").write_text(BLOCKER.format(blocked=blocked))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), str(REPO_ROOT)])}
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=300)


def test_torch_is_an_extra_and_dev_still_installs_everything_the_tests_need():
    project = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())["project"]
    names = lambda specs: {spec.split(">")[0].split("=")[0].split(";")[0].strip() for spec in specs}  # noqa: E731
    assert "torch" not in names(project["dependencies"])
    assert "matplotlib" in names(project["dependencies"])  # figures of a plain install's leaderboard
    extras = project["optional-dependencies"]
    assert "torch" in names(extras["torch"]) and {"torch", "pytest", "hypothesis", "ruff"} <= names(extras["dev"])
    assert {"torch", "ray"} <= names(extras["all"])


def test_without_torch_the_classical_path_works_and_a_learned_predictor_names_the_extra(tmp_path):
    data = write_tbd(tmp_path / "egotraj", num_scenes=12)
    done = run_without(["torch"], f"""
        import json, sys
        import egotraj_bench as eb
        from egotraj_bench.cli import main

        assert "torch" not in sys.modules
        data = {str(data)!r}
        out = {{}}
        out["evaluate"] = main(["evaluate", "-b", "EgoTraj-TBD-v0", "-p", "cv", "kalman", "--data-dir", data,
                                "--save-predictions", "--quiet"])
        preds = next(__import__("pathlib").Path("results").rglob("*.predictions.npz"))
        out["score"] = main(["score", str(preds), "-b", "EgoTraj-TBD-v0", "--data-dir", data, "--name", "mine",
                             "--results-dir", "scored"])
        out["leaderboard"] = main(["leaderboard"])
        out["list"] = main(["list", "predictors"])
        out["learned"] = main(["evaluate", "-b", "EgoTraj-TBD-v0", "-p", "biflow", "--data-dir", data])
        out["all"] = main(["evaluate", "-b", "EgoTraj-TBD-v0", "-p", "all", "--data-dir", data, "--quiet",
                           "--results-dir", "every"])
        try:
            eb.make_predictor("vrnn")
        except eb.EgoTrajError as error:
            out["python"] = str(error)
        print(json.dumps(out))
    """, tmp_path)
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert {key: out[key] for key in ("evaluate", "score", "leaderboard", "list", "all")} == \
        {"evaluate": 0, "score": 0, "leaderboard": 0, "list": 0, "all": 0}
    assert (tmp_path / "results" / "LEADERBOARD.md").is_file()
    assert out["learned"] == 2 and "pip install 'egotraj-bench[torch]'" in out["python"]
    errors = [line for line in done.stderr.splitlines() if line.startswith("error:")]
    assert errors == ["error: 'biflow' needs torch, which is not installed here: pip install 'egotraj-bench[torch]' "
                      "(or first the CPU or CUDA build of torch you want, from pytorch.org)"]
    assert "Traceback" not in done.stderr
    left_out = [line for line in done.stderr.splitlines() if "leaving out" in line]
    assert len(left_out) == 1 and "predictor(s)" in left_out[0]  # -p all: the classical ones ran
    every = {path.parent.name for path in (tmp_path / "every").rglob("*.json")}
    assert every == {"cv", "interp-cv", "kalman"}


def test_without_matplotlib_the_leaderboard_leaves_the_figures_out_in_one_line(tmp_path):
    data = write_tbd(tmp_path / "egotraj", num_scenes=12)
    done = run_without(["matplotlib"], f"""
        import egotraj_bench as eb
        from egotraj_bench.cli import main

        frame = eb.evaluate("EgoTraj-TBD-v0", ["cv", "kalman"], benchmark_options={{"data_dir": {str(data)!r}}},
                            results_dir="results", progress=False)
        eb.leaderboard.write(frame, "board/LEADERBOARD.md", progress=False)
        print("show", main(["show", {str(data / "egotraj_tbd_test.npz")!r}, "--scene", "0", "--out", "s.png"]))
    """, tmp_path)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "board" / "LEADERBOARD.md").is_file() and not list((tmp_path / "board").glob("*.png"))
    lines = [line for line in done.stderr.splitlines() if "matplotlib" in line]
    assert lines[0] == "leaderboard: figures left out: matplotlib is not installed (pip install matplotlib)"
    assert done.stdout.strip().splitlines()[-1] == "show 2" and lines[-1].startswith("error: ")
    assert "Traceback" not in done.stderr
