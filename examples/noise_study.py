"""How one predictor degrades as one EgoSim noise stage is turned up, with a plot.

    python examples/noise_study.py                                   # kalman vs detector pixel noise
    python examples/noise_study.py --knob backproject.odometry_position_std --values 0 0.02 0.05 0.1

A synthetic crowd (EgoSim's social-force hall with a robot walking through it) is seen
through the robot's camera by EgoSim with the `tbd-like` preset; one preset value (any
`section.field` of `egotraj_bench.egosim.presets.Preset`) is swept while everything else,
the crowd and the seed included, stays fixed. Each simulated split is registered as a
benchmark and evaluated with `egotraj_bench.evaluate`, so every point is an ordinary result
record. The plot shows the prediction error and, beside it, how noisy the input became.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import egotraj_bench as eb
from egotraj_bench.egosim.crowd import CrowdConfig, generate_crowd
from egotraj_bench.egosim.pipeline import simulate
from egotraj_bench.egosim.presets import get_preset
from egotraj_bench.egosim.recording import Recording, recording_from_crowd, recording_from_file


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--predictor", default="kalman", help="a registered predictor")
    parser.add_argument("--preset", default="tbd-like", help="EgoSim preset the sweep starts from")
    parser.add_argument("--knob", default="detector.pixel_noise", help="preset value to sweep, as section.field")
    parser.add_argument("--values", type=float, nargs="+", default=[0.0, 1.5, 3.0, 6.0, 12.0])
    parser.add_argument("--steps", type=int, default=750, help="length of the synthetic crowd in 0.4 s steps")
    parser.add_argument("--recording", type=Path, help="a Social-GAN .txt file to use instead of the crowd")
    parser.add_argument("--seed", type=int, default=0, help="seed of the crowd, the noise and the predictor")
    parser.add_argument("--k", type=int, default=20)
    parser.add_argument("--out", type=Path, default=Path("runs/noise_study"), help="output folder")
    return parser.parse_args(argv)


def clean_recording(args: argparse.Namespace) -> Recording:
    if args.recording is not None:
        return recording_from_file(args.recording)
    crowd = generate_crowd(seed=args.seed, config=CrowdConfig(n_steps=args.steps))
    return recording_from_crowd(crowd, f"noise-study-crowd-{args.seed}")


def register_point(index: int, scenes: eb.SceneSet, description: str) -> str:
    """One simulated split as a benchmark (the same scenes for every split: classical predictors don't train)."""
    benchmark_id = f"NoiseStudy-{index}-v0"

    def factory() -> eb.Benchmark:
        return eb.Benchmark(id=benchmark_id, description=description, source="egosim", loader=lambda split: scenes)

    eb.register_benchmark(benchmark_id, factory, replace=True)
    return benchmark_id


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    recording = clean_recording(args)
    preset = get_preset(args.preset)
    rows = []
    for index, value in enumerate(args.values):
        scenes = simulate(recording, preset.with_overrides(**{args.knob: value}), seed=args.seed)
        if scenes.num_scenes == 0:
            print(f"{args.knob}={value:g}: no scene survived the validity rules; skipped")
            continue
        benchmark_id = register_point(index, scenes, f"{args.preset} with {args.knob}={value:g}")
        frame = eb.evaluate(benchmark_id, [args.predictor], seeds=[args.seed], k_list=(1, args.k),
                            results_dir=args.out / "results", force=True, progress=False)
        metrics = frame.attrs["records"][0]["metrics"]
        row = {
            "value": value, "scenes": scenes.num_scenes, "agents": scenes.num_agents,
            "invalid_rate": float(1.0 - scenes.valid.mean()),
            "history_error": metrics["history_error"],
            f"minADE@{args.k}": metrics[f"minADE@{args.k}"], f"minFDE@{args.k}": metrics[f"minFDE@{args.k}"],
            "minADE@1": metrics["minADE@1"],
        }
        rows.append(row)
        print(f"{args.knob}={value:<8g} scenes {row['scenes']:>5}  invalid {row['invalid_rate']:.3f}  "
              f"history error {row['history_error']:.3f} m  minADE@{args.k} {row[f'minADE@{args.k}']:.3f} m")
    if not rows:
        print("nothing to plot")
        return 1
    table = args.out / "noise_study.csv"
    with open(table, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    figure = plot(rows, args)
    print(f"table in {table}, plot in {figure}")
    return 0


def plot(rows: list[dict[str, float]], args: argparse.Namespace) -> Path:
    """Prediction error (left) and input noise (right) against the swept value, as a PNG."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    values = [row["value"] for row in rows]
    figure = Figure(figsize=(10, 4), dpi=100)
    FigureCanvasAgg(figure)
    left, right = figure.subplots(1, 2)
    for name in (f"minADE@{args.k}", f"minFDE@{args.k}", "minADE@1"):
        left.plot(values, [row[name] for row in rows], marker="o", label=name)
    left.set_xlabel(args.knob)
    left.set_ylabel("error (m)")
    left.set_title(f"{args.predictor} on EgoSim ({args.preset})")
    left.legend()
    right.plot(values, [row["history_error"] for row in rows], marker="o", color="tab:red", label="history error (m)")
    right.set_xlabel(args.knob)
    right.set_ylabel("history error (m)", color="tab:red")
    twin = right.twinx()
    twin.plot(values, [row["invalid_rate"] for row in rows], marker="s", color="tab:gray", label="invalid steps")
    twin.set_ylabel("share of invalid history steps", color="tab:gray")
    right.set_title("input noise")
    figure.tight_layout()
    path = args.out / "noise_study.png"
    figure.savefig(path)
    return path


if __name__ == "__main__":
    raise SystemExit(main())
