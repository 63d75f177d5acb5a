"""The `simulate` and `show` sub-commands."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from egotraj_bench.data.l2 import read_l2, write_l2
from egotraj_bench.egosim.cli import add_show_parser, add_simulate_parser, load_candidates
from egotraj_bench.egosim.pipeline import simulate

from .scenarios import walkers


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="egotraj-bench")
    sub = parser.add_subparsers(dest="command", required=True)
    add_simulate_parser(sub)
    add_show_parser(sub)
    args = parser.parse_args(argv)
    return args.func(args)


def write_table(path, rec) -> None:
    """A recording as a Social-GAN text file (frame ped x y)."""
    rows = []
    for t in range(rec.num_steps):
        for p in range(rec.num_people):
            if np.isfinite(rec.positions[t, p, 0]):
                rows.append(f"{10 * t}\t{p}.0\t{rec.positions[t, p, 0]:.4f}\t{rec.positions[t, p, 1]:.4f}")
    path.write_text("\n".join(rows) + "\n")


def test_simulate_a_text_file_with_overrides_and_stats(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("EGOTRAJ_BENCH_CACHE", str(tmp_path / "cache"))
    source = tmp_path / "hall.txt"
    write_table(source, walkers(20, 70, seed=1))
    out = tmp_path / "out"
    code = main(["simulate", str(source), "--preset", "t2fpv-like", "--seed", "3", "--set",
                 "detector.pixel_noise=2", "--out", str(out), "--stats"])
    assert code == 0
    scenes = read_l2(out / "hall.npz")
    assert scenes.num_scenes > 0
    text = capsys.readouterr().out
    assert "FPV noisy rate" in text and "history error" in text


def test_simulate_the_clean_part_of_an_l2_file(tmp_path, monkeypatch):
    monkeypatch.setenv("EGOTRAJ_BENCH_CACHE", str(tmp_path / "cache"))
    clean = simulate(walkers(20, 60, seed=2), "tbd-like", 0)
    write_l2(tmp_path / "in.npz", clean)
    assert main(["simulate", str(tmp_path / "in.npz"), "--out", str(tmp_path / "o")]) == 0
    assert read_l2(tmp_path / "o" / "in.npz").num_scenes > 0


def test_simulate_an_egosim_benchmark_writes_its_own_construction(tmp_path, monkeypatch):
    """An EgoSim benchmark id (v0 or v1) writes the splits its factory builds, with the seed,
    preset and overrides given; its clean part is not simulated again (what `simulate
    EgoSim-Crowd-v1` did, which wrote about a third fewer rows than the benchmark has)."""
    from egotraj_bench.benchmarks import Benchmark
    from egotraj_bench.egosim.presets import get_preset
    from egotraj_bench.registry import benchmark_registry

    built = {split: simulate(walkers(8, 40, seed=i), "tbd-like", 0) for i, split in enumerate(("train", "val", "test"))}
    calls = []

    def factory(seed=0, preset=None, overrides=None):
        calls.append((seed, preset, dict(overrides or {})))
        chosen = get_preset(preset or "tbd-like", **(overrides or {}))
        return Benchmark(id="EgoSim-Fake-v1", description="fake", source="egosim", loader=built.__getitem__,
                         options={"seed": seed, "preset": chosen.name, "overrides": dict(chosen.overrides)})

    benchmark_registry.register("EgoSim-Fake-v1", factory, replace=True)
    try:
        code = main(["simulate", "EgoSim-Fake-v1", "--seed", "4", "--preset", "t2fpv-like", "--set",
                     "detector.pixel_noise=2", "--out", str(tmp_path / "o")])
    finally:
        benchmark_registry.unregister("EgoSim-Fake-v1")
    assert code == 0 and calls[-1] == (4, "t2fpv-like", {"detector.pixel_noise": "2"})
    for split, scenes in built.items():
        written = read_l2(tmp_path / "o" / f"{split}.npz")
        np.testing.assert_array_equal(written.all_obs, scenes.all_obs)
        np.testing.assert_array_equal(written.all_pred, scenes.all_pred)


def test_bad_overrides_exit_with_code_2(tmp_path, capsys):
    source = tmp_path / "hall.txt"
    write_table(source, walkers(5, 30, seed=1))
    assert main(["simulate", str(source), "--set", "detector.nothing=1", "--out", str(tmp_path)]) == 2
    assert "unknown preset key" in capsys.readouterr().err


def test_show_writes_a_png_with_candidates(tmp_path, monkeypatch):
    monkeypatch.setenv("EGOTRAJ_BENCH_CACHE", str(tmp_path / "cache"))
    scenes = simulate(walkers(20, 60, seed=2), "tbd-like", 0)
    write_l2(tmp_path / "split.npz", scenes)
    np.savez(tmp_path / "pred.npz", trajectories=np.repeat(scenes.future[:, None], 3, axis=1))
    out = tmp_path / "scene.png"
    assert main(["show", str(tmp_path / "split.npz"), "--scene", "1", "--result", str(tmp_path / "pred.npz"),
                 "--out", str(out), "--size", "640", "480"]) == 0
    from matplotlib.image import imread

    assert imread(out).shape[:2] == (480, 640)
    assert main(["show", str(tmp_path / "split.npz"), "--scene", "99999", "--out", str(out)]) == 2


def test_candidates_from_json(tmp_path):
    path = tmp_path / "p.json"
    path.write_text('{"predictions": {"trajectories": [[[[0, 0]]]]}}')
    assert load_candidates(path).shape == (1, 1, 1, 2)
    path.write_text('{"metrics": {}}')
    with pytest.raises(ValueError):
        load_candidates(path)


def test_compare_paper_prints_each_split_beside_table_i(tmp_path, monkeypatch, capsys):
    """`simulate ID --compare-paper`: the non-ego rows of each split against the fold's Table I
    row (Hotel: 0.51, 4.55 m), both readings of History MSE, a pass/fail per band."""
    from egotraj_bench.benchmarks import Benchmark
    from egotraj_bench.registry import benchmark_registry

    from .test_paper import two_scenes

    built = {"train": two_scenes(4.55, 4), "val": two_scenes(4.55, 6), "test": two_scenes(4.55 * 1.3, 4)}

    def factory(seed=0, preset=None, overrides=None):
        return Benchmark(id="EgoSim-ETH-Hotel-v9", description="fake", source="egosim", loader=built.__getitem__,
                         options={"seed": seed, "preset": "t2fpv-like", "overrides": {}})

    benchmark_registry.register("EgoSim-ETH-Hotel-v9", factory, replace=True)
    try:
        code = main(["simulate", "EgoSim-ETH-Hotel-v9", "--compare-paper", "--out", str(tmp_path / "o")])
    finally:
        benchmark_registry.unregister("EgoSim-ETH-Hotel-v9")
    assert code == 0
    lines = {line.split()[1]: line for line in capsys.readouterr().out.splitlines()
             if line.startswith("EgoSim-ETH-Hotel-v9")}
    assert lines["train"].endswith("pass") and " 0.500 " in lines["train"] and " 4.55 " in lines["train"]
    assert lines["val"].endswith("FAIL")  # noisy rate 0.75
    assert lines["test"].endswith("FAIL") and " 5.91 " in lines["test"]  # 30% over
    assert " 20.70 " in lines["train"]  # the mean squared distance, 4.55^2


def test_compare_paper_refuses_what_has_no_table_i_row(tmp_path, capsys):
    source = tmp_path / "hall.txt"
    write_table(source, walkers(5, 30, seed=1))
    assert main(["simulate", str(source), "--compare-paper", "--out", str(tmp_path / "o")]) == 2
    assert capsys.readouterr().err.startswith("error: --compare-paper needs an EgoSim benchmark id")
    assert not (tmp_path / "o").exists()  # refused before simulating
    assert main(["simulate", "ETH-UCY-v0", "--compare-paper", "--out", str(tmp_path / "o")]) == 2
    assert "no counterpart in the paper's Table I" in capsys.readouterr().err
