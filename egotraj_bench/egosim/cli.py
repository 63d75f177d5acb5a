"""The `simulate` and `show` sub-commands (wired into `egotraj-bench` by the main CLI).

    egotraj-bench simulate <benchmark-id | file.txt | folder | file.npz> [--preset NAME]
                           [--seed N] [--set section.field=value ...] [--out DIR] [--stats]
                           [--compare-paper]
    egotraj-bench show <benchmark> [--split test] [--scene N] [--result FILE] --out scene.png

`simulate` writes L2 files: an EgoSim benchmark id writes its three splits; another
benchmark id uses the clean part (`all_pred`) of each split; a Social-GAN `.txt` file or
a folder of them is simulated as continuous tracks; an L2 `.npz` file uses its clean
part, each scene a short recording of its own. `--compare-paper` (an EgoSim benchmark id)
prints each split's non-ego noisy rate and history error (mean distance and mean squared
distance) beside the paper's Table I, with a pass/fail per band (`egosim.paper`).
Handlers return an exit code.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from egotraj_bench.data.l2 import read_l2, write_l2
from egotraj_bench.data.scenes import SPLITS, SceneSet
from egotraj_bench.egosim.presets import PRESETS, Preset, get_preset
from egotraj_bench.egosim.stats import format_statistics, noise_statistics


def add_simulate_parser(subparsers: Any) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "simulate", help="simulate ego-view noise on clean trajectories (EgoSim) and write L2 files",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("source", help="an EgoSim/other benchmark id, a Social-GAN .txt file or folder, or an L2 .npz")
    parser.add_argument("--preset", choices=sorted(PRESETS), default=None,
                        help="parameter set (default: the benchmark's own; tbd-like for files)")
    parser.add_argument("--seed", type=int, default=0, help="simulation seed (default: 0)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override one preset value, e.g. detector.pixel_noise=2.0 (repeatable)")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default: ./egosim-<name>)")
    parser.add_argument("--stats", action="store_true", help="print the noise statistics of every file written")
    parser.add_argument("--compare-paper", action="store_true",
                        help="an EgoSim benchmark id: print each split's noise statistics beside the paper's Table I "
                             "with a pass/fail per band")
    parser.set_defaults(func=simulate_command)
    return parser


def add_show_parser(subparsers: Any) -> argparse.ArgumentParser:
    parser = subparsers.add_parser("show", help="draw one scene of a benchmark split as a PNG")
    parser.add_argument("benchmark", help="benchmark id, or an L2 .npz file")
    parser.add_argument("--split", default="test", choices=SPLITS, help="the split drawn from (default: test)")
    parser.add_argument("--scene", type=int, default=0, help="index of the scene in the split (default: 0)")
    parser.add_argument("--result", type=Path, default=None,
                        help="predictions: .npz with `trajectories` [N, K, 12, 2], or .json with that key")
    parser.add_argument("--out", type=Path, default=Path("scene.png"), help="PNG to write (default: scene.png)")
    parser.add_argument("--size", type=int, nargs=2, default=(800, 800), metavar=("WIDTH", "HEIGHT"),
                        help="picture size in pixels (default: 800 800)")
    parser.set_defaults(func=show_command)
    return parser


def parse_overrides(pairs: list[str]) -> dict[str, str]:
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise ValueError(f"--set wants KEY=VALUE, got {pair!r}")
        out[key.strip()] = value.strip()
    return out


def simulate_command(args: argparse.Namespace) -> int:
    try:
        overrides = parse_overrides(args.overrides)
        try:  # every preset has the same sections and fields: check --set before any work
            get_preset(args.preset or "tbd-like", **overrides)
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"--set {' '.join(args.overrides)}: {message_of(exc)}") from exc
        if getattr(args, "compare_paper", False):
            paper_rows(args.source)  # refuse before simulating anything
        written = run_simulation(args.source, args.preset, args.seed, overrides, args.out)
    except (KeyError, TypeError, ValueError) as exc:
        print(f"error: {message_of(exc)}", file=sys.stderr)
        return 2
    for path, scenes in written:
        print(f"wrote {path} ({scenes.num_scenes} scenes, {scenes.num_agents} rows)")
        if args.stats:
            print(format_statistics(noise_statistics(scenes), title=f"-- {path.name}"))
    if getattr(args, "compare_paper", False):
        from egotraj_bench.egosim.paper import compare, format_comparisons

        rows = paper_rows(args.source)
        entries = []
        for path, scenes in written:
            member = path.parent.name if path.parent.name in rows else args.source
            entries.append((member, path.stem, compare(scenes, rows[member])))
        print(format_comparisons(entries))
    return 0


def message_of(exc: BaseException) -> str:
    """The text of an error; a KeyError's without the quotes its str() adds."""
    if type(exc) is KeyError and exc.args:
        return str(exc.args[0])
    return str(exc)


FILE_SUFFIXES = (".txt", ".npz")


def paper_rows(source: str) -> dict[str, str]:
    """Benchmark id -> Table I row of every member of an EgoSim benchmark (or suite); refuses others."""
    from egotraj_bench.benchmarks import get
    from egotraj_bench.egosim.paper import paper_row

    if Path(source).exists():
        raise ValueError("--compare-paper needs an EgoSim benchmark id (e.g. EgoSim-ETH-v2), not a file")
    rows = {member.id: paper_row(member.id) for member in get(source).folds()}
    missing = sorted(name for name, row in rows.items() if row is None)
    if missing:
        raise ValueError(f"--compare-paper: {', '.join(missing)} has no counterpart in the paper's Table I; "
                         "use an EgoSim-ETH-<fold>-v* or EgoSim-Crowd-v* benchmark")
    return {name: row for name, row in rows.items() if row is not None}


def run_simulation(source: str, preset_name: str | None, seed: int, overrides: dict[str, str],
                   out: Path | None) -> list[tuple[Path, SceneSet]]:
    """Simulate `source` (see the module docstring); the files written and their scenes."""
    path = Path(source)
    if path.exists():
        preset = get_preset(preset_name or "tbd-like", **overrides)
        scenes = simulate_path(path, preset, seed)
        folder = out or Path(f"egosim-{path.stem}")
        target = folder / f"{path.stem}.npz"
        write_l2(target, scenes)
        return [(target, scenes)]
    if path.suffix in FILE_SUFFIXES or len(path.parts) > 1:
        raise ValueError(f"{source}: no such file or folder; simulate takes a Social-GAN .txt file or a folder "
                         "of them, an L2 .npz, or a benchmark id (`egotraj-bench list benchmarks`)")
    from egotraj_bench.benchmarks import get

    bench = get(source)
    preset = get_preset(preset_name or "tbd-like", **overrides)
    folder = out or Path(f"egosim-{source}")
    written = []
    for member in bench.folds():
        # An EgoSim benchmark (built with a preset) is written as its own construction builds
        # it (v1: T2FPV's observers, the 14 crowd recordings); any other has its clean part simulated.
        built = "preset" in member.options
        if built:
            member = get(member.id, seed=seed, preset=preset_name, overrides=overrides)
        for split in SPLITS:
            scenes = member.load(split) if built else simulate_scenes(member.load(split), f"{member.id}/{split}",
                                                                        preset, seed)
            target = (folder / member.id if bench.is_suite else folder) / f"{split}.npz"
            write_l2(target, scenes)
            written.append((target, scenes))
    return written


def simulate_path(path: Path, preset: Preset, seed: int) -> SceneSet:
    """A `.txt` file, a folder of them, or the clean part of an L2 `.npz`."""
    from egotraj_bench.egosim.pipeline import simulate
    from egotraj_bench.egosim.recording import recording_from_file

    if path.is_dir():
        files = sorted(path.glob("*.txt"))
        if not files:
            raise ValueError(f"{path}: no Social-GAN .txt files here")
        return simulate([recording_from_file(f) for f in files], preset, seed)
    if path.suffix == ".npz":
        return simulate_scenes(read_l2(path), path.stem, preset, seed)
    if path.suffix == ".txt":
        return simulate(recording_from_file(path), preset, seed)
    raise ValueError(f"{path}: expected a .txt file, a folder of them, or an L2 .npz")


def simulate_scenes(scenes: SceneSet, name: str, preset: Preset, seed: int) -> SceneSet:
    """The clean windows of a SceneSet, each scene simulated as a 20-step recording."""
    from egotraj_bench.egosim.pipeline import simulate
    from egotraj_bench.egosim.recording import recordings_from_scenes

    return simulate(recordings_from_scenes(scenes, name), preset, seed)


def load_for_show(benchmark: str, split: str) -> SceneSet:
    path = Path(benchmark)
    if path.suffix == ".npz" and path.is_file():
        return read_l2(path)
    from egotraj_bench.benchmarks import get

    return get(benchmark).load(split)


def load_candidates(path: Path) -> np.ndarray:
    """Predicted futures from an npz (`trajectories` or `candidates`) or a JSON record."""
    if path.suffix == ".npz":
        with np.load(path, allow_pickle=False) as npz:
            for key in ("trajectories", "candidates", "predictions"):
                if key in npz.files:
                    return np.asarray(npz[key], dtype=np.float64)
            raise ValueError(f"{path}: no `trajectories` array (found {sorted(npz.files)})")
    payload = json.loads(path.read_text())
    if isinstance(payload, dict) and "predictions_file" in payload:  # a record saved with --save-predictions
        return load_candidates(path.with_name(payload["predictions_file"]["file"]))
    if isinstance(payload, dict):
        payload = payload.get("predictions", payload)
        if isinstance(payload, dict):
            payload = payload.get("trajectories")
    if payload is None:
        raise ValueError(f"{path}: a result record without predictions; rerun it with `evaluate --save-predictions "
                         "--force`, or pass an npz with `trajectories`")
    return np.asarray(payload, dtype=np.float64)


def show_command(args: argparse.Namespace) -> int:
    from egotraj_bench.egosim.render import render_scene

    try:
        scenes = load_for_show(args.benchmark, args.split)
        candidates = load_candidates(args.result) if args.result is not None else None
        render_scene(scenes, args.scene, candidates=candidates, out=args.out, size=tuple(args.size))
    except (IndexError, ValueError, KeyError) as exc:
        print(f"error: {message_of(exc)}", file=sys.stderr)
        return 2
    print(f"wrote {args.out}")
    return 0
