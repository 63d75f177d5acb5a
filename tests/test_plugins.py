"""A third-party predictor package, installed with pip, is found through its entry point.

The plugin is installed with `pip install --target` into a temporary folder that only the
subprocesses below put on their path: a real wheel with real entry-point metadata, but the
shared virtual environment is never changed, so tests running beside this one (which loop
over every registered predictor) never see it, and nothing is left behind if a run is killed.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]

PYPROJECT = """\
[build-system]
requires = ["setuptools>=61"]
build-backend = "setuptools.build_meta"

[project]
name = "egotraj-tiny-plugin"
version = "0.0.1"
description = "A test plugin for egotraj-bench"

[project.entry-points."egotraj_bench.predictors"]
tiny = "tiny_plugin:Tiny"

[tool.setuptools]
py-modules = ["tiny_plugin"]
"""

MODULE = '''\
"""Stand still: every candidate repeats the last history position (a valid, tiny predictor)."""

import numpy as np

from egotraj_bench.predictor import Prediction, Predictor


class Tiny(Predictor):
    name = "tiny"

    def predict(self, obs, k):
        last = np.asarray(obs.history, dtype=np.float64)[:, -1]
        trajectories = np.repeat(last[:, None, None, :], 12, axis=2)
        trajectories = np.repeat(trajectories, k, axis=1)
        return Prediction(trajectories=trajectories, scores=-np.arange(k, dtype=np.float64)[None].repeat(len(last), 0))
'''


def _pip_works() -> bool:
    try:
        done = subprocess.run([sys.executable, "-m", "pip", "--version"], capture_output=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return False
    return done.returncode == 0


@pytest.fixture(scope="module")
def plugin_path(tmp_path_factory) -> Path:
    """The plugin, built and installed with pip into a private folder."""
    if not _pip_works():
        pytest.skip("pip is not available in this interpreter, so a plugin package cannot be installed")
    root = tmp_path_factory.mktemp("plugin")
    source, target = root / "tiny-plugin", root / "site"
    source.mkdir()
    (source / "pyproject.toml").write_text(PYPROJECT)
    (source / "tiny_plugin.py").write_text(textwrap.dedent(MODULE))
    base = [sys.executable, "-m", "pip", "install", "--no-deps", "--no-input", "--disable-pip-version-check",
            "--quiet", "--target", str(target), str(source)]
    done = subprocess.run(base[:4] + ["--no-build-isolation"] + base[4:], capture_output=True, text=True, timeout=120)
    if done.returncode != 0:  # no setuptools here: let pip fetch the build backend
        done = subprocess.run(base, capture_output=True, text=True, timeout=120)
    if done.returncode != 0:
        pytest.skip(f"could not install the test plugin with pip: {done.stderr.strip()[-500:]}")
    return target


def run_cli(plugin_path: Path, *args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(plugin_path), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return subprocess.run([sys.executable, "-m", "egotraj_bench.cli", *args], capture_output=True, text=True,
                          timeout=120, env=env, cwd=plugin_path.parent)


def test_installed_plugin_appears_in_list(plugin_path):
    done = run_cli(plugin_path, "list", "predictors")
    assert done.returncode == 0, done.stderr
    names = {line.split()[0]: line for line in done.stdout.splitlines()[1:] if line.strip()}
    assert "tiny" in names, done.stdout
    assert "egotraj-tiny-plugin" in names["tiny"]  # `list` names the package a plugin comes from
    assert "kalman" in names  # the built-ins are still there


def test_installed_plugin_passes_the_predictor_checks(plugin_path):
    done = run_cli(plugin_path, "check", "--predictor", "tiny")
    assert done.returncode == 0, done.stdout + done.stderr
    assert "tiny: OK" in done.stdout


def test_plugin_is_not_visible_without_its_folder():
    done = subprocess.run([sys.executable, "-m", "egotraj_bench.cli", "list", "predictors"], capture_output=True,
                          text=True, timeout=120, cwd=REPO_ROOT)
    assert done.returncode == 0, done.stderr
    assert not any(line.split()[:1] == ["tiny"] for line in done.stdout.splitlines())
