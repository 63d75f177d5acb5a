"""How gymnasium meets the benchmarks' ids: found without importing the package first, no
"out of date" warning between two data sets that share a name, spaces that print in a line."""

from __future__ import annotations

import re
import subprocess
import sys
import warnings

import gymnasium
import pytest

import egotraj_bench as eb
from egotraj_bench.custom import register_l2_benchmark
from egotraj_bench.registry import benchmark_registry
from tests.fixtures import write_tbd


@pytest.fixture
def two_versions(tmp_path):
    """`Gymids-v0` and `Gymids-v1`: two data sets under one name, registered with gymnasium."""
    folder = write_tbd(tmp_path / "tbd", num_scenes=4)
    ids = [register_l2_benchmark(f"Gymids-v{n}", {"test": folder / "egotraj_tbd_test.npz"}) for n in (0, 1)]
    eb.register_gym_envs()
    yield ids
    for benchmark_id in ids:
        benchmark_registry.unregister(benchmark_id)
        gymnasium.registry.pop(f"egotraj_bench/{benchmark_id}", None)


def test_making_v0_beside_a_v1_gives_no_out_of_date_warning_and_others_keep_theirs(two_versions):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        eb.register_gym_envs()  # the filter it installs sits above "always", as after an import
        gymnasium.make("egotraj_bench/Gymids-v0").close()
        gymnasium.make("CartPole-v0").close()  # gymnasium's own revisions: still warned about
    messages = [str(w.message) for w in caught]
    assert not [m for m in messages if "Gymids-v0 is out of date" in m], messages
    assert [m for m in messages if "CartPole-v0 is out of date" in m], messages


def test_spaces_print_in_one_short_line(two_versions):
    env = gymnasium.make("egotraj_bench/Gymids-v0")
    for space in (env.observation_space, env.action_space, eb.make_vec("Gymids-v0", num_envs=2).observation_space):
        text = repr(space)
        assert "\n" not in text and len(text) < 300, text
    assert re.fullmatch(r"Box\(x -?\d+ y -?\d+, x -?\d+ y -?\d+, \(\d+, 8, 2\), float32\)",
                        repr(env.observation_space["history"]))


def test_the_module_prefix_finds_the_ids_without_importing_the_package(tmp_path):
    folder = write_tbd(tmp_path / "tbd", num_scenes=4)
    code = ("import gymnasium, sys\n"
            "try:\n    gymnasium.make('egotraj_bench/EgoTraj-TBD-v0')\n"
            "except gymnasium.error.NamespaceNotFound:\n    print('namespace not found')\n"
            f"env = gymnasium.make('egotraj_bench:egotraj_bench/EgoTraj-TBD-v0', data_dir={str(folder)!r})\n"
            "print(env.spec.id, 'egotraj_bench' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=tmp_path).stdout
    assert out.splitlines() == ["namespace not found", "egotraj_bench/EgoTraj-TBD-v0 True"]


def test_the_readme_gives_the_form_that_needs_no_import():
    from pathlib import Path

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    assert 'gymnasium.make("egotraj_bench:egotraj_bench/' in readme
