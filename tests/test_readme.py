"""The README runs as written: every fenced shell and Python snippet, in a fresh folder.

Each ```bash / ```python block of README.md is run as it stands (bash with `set -euo pipefail`,
Python as a script) in an empty temporary folder with the test session's data root and cache,
and must exit 0 without a traceback. A snippet that installs or trains is marked `slow` (run by
hand: `python -m pytest -m slow tests/test_readme.py`); one that reads the ETH-UCY files skips
without them. A new snippet is picked up by itself, so the README cannot drift from the code.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.conftest import REPO_ROOT, shared_data_root

README = REPO_ROOT / "README.md"
FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.MULTILINE | re.DOTALL)
LANGUAGES = {"bash": "shell", "sh": "shell", "shell": "shell", "python": "python", "py": "python"}
# What makes a snippet slow (installs, trains or runs the whole suite), by a word it holds.
SLOW = {"pip install": "installs the package into a fresh venv and runs the whole test suite"}
NEEDS_DATA = ("$EGOTRAJ_BENCH_DATA",)


@dataclass
class Snippet:
    line: int
    kind: str
    code: str

    @property
    def slow(self) -> str | None:
        return next((why for word, why in SLOW.items() if word in self.code), None)

    @property
    def needs_data(self) -> bool:
        return any(word in self.code for word in NEEDS_DATA)


def snippets() -> list[Snippet]:
    text = README.read_text(encoding="utf-8")
    found = []
    for match in FENCE.finditer(text):
        kind = LANGUAGES.get(match.group(1))
        if kind is not None:
            found.append(Snippet(text.count("\n", 0, match.start()) + 1, kind, match.group(2)))
    return found


def params() -> list:
    out = []
    for snippet in snippets():
        marks = [pytest.mark.slow] if snippet.slow else []
        out.append(pytest.param(snippet, id=f"README.md:{snippet.line}", marks=marks))
    return out


def test_the_readme_has_the_snippets_this_test_runs():
    kinds = [s.kind for s in snippets()]
    assert kinds.count("python") >= 2 and kinds.count("shell") >= 3  # quick start, gym; set-up, simulate, score


@pytest.mark.parametrize("snippet", params())
def test_a_readme_snippet_runs_as_written(snippet: Snippet, tmp_path):
    if snippet.needs_data and shared_data_root() is None:
        pytest.skip("the snippet reads the real ETH-UCY files (set EGOTRAJ_BENCH_DATA to a folder holding eth_ucy/)")
    folder = tmp_path / "user"
    if snippet.slow:  # the set-up command runs in a fresh clone, as a new user's would
        subprocess.run(["git", "clone", "--quiet", str(REPO_ROOT), str(folder)], check=True, timeout=300)
    else:
        folder.mkdir()
    # the interpreter running the tests, first on PATH: `egotraj-bench` and `python` are this install's
    env = {**os.environ, "PATH": os.pathsep.join([str(Path(sys.executable).parent), os.environ.get("PATH", "")])}
    if snippet.kind == "shell":
        command = ["bash", "-euo", "pipefail", "-c", snippet.code]
    else:
        (folder / "snippet.py").write_text(snippet.code)
        command = [sys.executable, "snippet.py"]
    done = subprocess.run(command, cwd=folder, env=env, capture_output=True, text=True,
                          timeout=3600 if snippet.slow else 600)
    assert done.returncode == 0, f"README.md line {snippet.line}:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    assert "Traceback" not in done.stderr, done.stderr[-3000:]
    if not snippet.slow:
        shutil.rmtree(folder)
