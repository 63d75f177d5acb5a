"""Every example runs, as a user would run it, on small data."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.fixtures import write_tbd

REPO_ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = REPO_ROOT / "examples"


def run_example(name: str, *args: str, cwd: Path) -> subprocess.CompletedProcess:
    """`python examples/<name> ...` in a fresh interpreter with a private cache."""
    env = dict(os.environ)
    env["EGOTRAJ_BENCH_CACHE"] = str(cwd / "cache")
    env["MPLBACKEND"] = "Agg"
    done = subprocess.run([sys.executable, str(EXAMPLES / name), *args], capture_output=True, text=True,
                          timeout=300, env=env, cwd=cwd)
    assert done.returncode == 0, f"{name} failed:\n{done.stdout}\n{done.stderr}"
    return done


@pytest.fixture
def tbd_dir(tmp_path) -> Path:
    return write_tbd(tmp_path / "egotraj", num_scenes=20)


def test_custom_predictor_example_writes_a_leaderboard(tbd_dir, tmp_path):
    out = tmp_path / "custom"
    done = run_example("custom_predictor.py", "--benchmark", "EgoTraj-TBD-v0", "--data-dir", str(tbd_dir),
                       "--out", str(out), cwd=tmp_path)
    board = (out / "LEADERBOARD.md").read_text()
    assert "damped-cv" in board and "kalman" in board and "damped-cv" in done.stdout
    assert len(list((out / "results").rglob("*.json"))) == 4


def test_gym_loop_example_agrees_with_evaluate(tbd_dir, tmp_path):
    picture = tmp_path / "scene.png"
    done = run_example("gym_loop.py", "--benchmark", "EgoTraj-TBD-v0", "--data-dir", str(tbd_dir),
                       "--predictor", "cv", "--seed", "3", "--compare", "--render", str(picture), cwd=tmp_path)
    assert "identical to the last digit" in done.stdout
    assert "minADE@20" in done.stdout and picture.stat().st_size > 0


def test_noise_study_example_saves_a_plot(tmp_path):
    out = tmp_path / "study"
    done = run_example("noise_study.py", "--steps", "120", "--values", "0", "8", "--predictor", "cv",
                       "--out", str(out), cwd=tmp_path)
    assert (out / "noise_study.png").stat().st_size > 0
    lines = (out / "noise_study.csv").read_text().splitlines()
    assert len(lines) == 3 and lines[0].startswith("value,")
    assert "detector.pixel_noise=0" in done.stdout
