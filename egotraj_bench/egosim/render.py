"""One scene as a picture: clean past, noisy history, future, the observer and its view.

Drawn with matplotlib's Agg canvas (imported only when a picture is made), returned as an
RGB array so the gym environment can use it as a frame, and written as a PNG on request.
Per agent: the clean past (thin grey), the noisy history (coloured, invalid steps as open
circles), the clean future (dashed), and optional predictor candidates (faint). The ego row
is drawn in black with its field-of-view wedge, from the heading of its last history step
(`view_heading`) and the camera of the provenance (90 degrees and 12 m when unknown). A
legend says what each mark is.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from egotraj_bench.data.scenes import COL_YAW, OBS_LEN, SceneSet

DEFAULT_FOV_DEG = 90.0
DEFAULT_RANGE = 12.0


def render_scene(scenes: SceneSet, index: int, candidates: np.ndarray | None = None,
                 out: str | os.PathLike | None = None, size: tuple[int, int] = (800, 800)) -> np.ndarray:
    """RGB image [height, width, 3] uint8 of scene `index` (`size` is (width, height) px).

    `candidates` are predicted futures [A, K, 12, 2] of this scene's rows, or [N, K, 12, 2]
    of every row of the split.
    """
    fig = scene_figure(scenes, index, candidates, size)
    fig.canvas.draw()
    image = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    if out is not None:
        from matplotlib.image import imsave

        Path(out).parent.mkdir(parents=True, exist_ok=True)
        imsave(str(out), image, format="png")
    return image


def view_heading(history: np.ndarray, yaw: float) -> float:
    """Where the observer faces at its last history step (radians). The yaw column, unless
    it stood still at the end and the column says 0: EgoSim v0/v1 write 0 for a standing
    path (`writer.heading_of`), which is no direction, so the heading it last moved with is
    used (0 if it never moved)."""
    from egotraj_bench.egosim.writer import STANDING, heading_of

    step = np.asarray(history[-1], dtype=np.float64) - np.asarray(history[-2], dtype=np.float64)
    if yaw != 0.0 or float(np.hypot(*step)) > STANDING:
        return float(yaw)
    return float(heading_of(np.asarray(history, dtype=np.float64), hold=True)[-1])


def legend_handles(with_candidates: bool) -> list:
    """What each mark means, for the figure's legend."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles = [
        Line2D([], [], color="0.6", lw=1.0, label="clean past"),
        Line2D([], [], color="C0", lw=1.8, marker="o", ms=4, label="noisy history (observed)"),
        Line2D([], [], color="C0", lw=0, marker="o", ms=5, markerfacecolor="white", label="invalid step"),
        Line2D([], [], color="C0", lw=1.2, ls="--", label="clean future"),
        Line2D([], [], color="black", lw=0, marker="^", ms=7, label="observer (ego)"),
        Patch(color="gold", alpha=0.3, label="observer's field of view"),
    ]
    if with_candidates:
        handles.insert(4, Line2D([], [], color="C0", lw=0.6, alpha=0.4, label="predicted candidates"))
    return handles


def scene_figure(scenes: SceneSet, index: int, candidates: np.ndarray | None = None,
                 size: tuple[int, int] = (800, 800)):
    """The matplotlib Figure (Agg canvas) that `render_scene` rasterises."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Wedge

    if not 0 <= index < scenes.num_scenes:
        raise IndexError(f"scene {index} out of range: the split has {scenes.num_scenes} scenes")
    rows = scenes.scene_rows(index)
    history = scenes.history[rows].astype(np.float64)
    valid = scenes.valid[rows]
    past, future = scenes.past[rows].astype(np.float64), scenes.future[rows].astype(np.float64)
    ego = np.asarray(scenes.is_ego[rows], dtype=bool)
    if candidates is not None:
        candidates = np.asarray(candidates, dtype=np.float64)
        if candidates.shape[0] == scenes.num_agents:
            candidates = candidates[rows]
        if candidates.shape[0] != len(ego) or candidates.ndim != 4:
            raise ValueError(f"candidates must be [A, K, 12, 2] for the scene's {len(ego)} rows "
                             f"or [N, K, 12, 2] for all {scenes.num_agents}; got {list(candidates.shape)}")

    width, height = size
    fig = Figure(figsize=(width / 100.0, height / 100.0), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.08, 0.07, 0.9, 0.88))
    colours = ["C0", "C1", "C2", "C3", "C4", "C5", "C6", "C8", "C9"]
    camera = scenes.provenance.get("camera", {}) if isinstance(scenes.provenance, dict) else {}
    fov = math.radians(float(camera.get("hfov_deg", DEFAULT_FOV_DEG)))
    reach = float(camera.get("max_range", DEFAULT_RANGE))
    for a in range(len(ego)):
        colour = "black" if ego[a] else colours[a % len(colours)]
        ax.plot(past[a, :, 0], past[a, :, 1], color="0.6", lw=1.0, zorder=1)
        ax.plot(future[a, :, 0], future[a, :, 1], color=colour, lw=1.2, ls="--", zorder=2)
        if candidates is not None:
            for k in range(candidates.shape[1]):
                path = np.concatenate([history[a, -1:], candidates[a, k]], axis=0)
                ax.plot(path[:, 0], path[:, 1], color=colour, lw=0.6, alpha=0.25, zorder=1)
        ax.plot(history[a, :, 0], history[a, :, 1], color=colour, lw=1.8, zorder=3)
        ax.scatter(history[a, valid[a], 0], history[a, valid[a], 1], s=14, color=colour, zorder=4)
        ax.scatter(history[a, ~valid[a], 0], history[a, ~valid[a], 1], s=22, facecolors="white",
                   edgecolors=colour, linewidths=1.0, zorder=4)
        if ego[a]:
            yaw = view_heading(history[a], float(scenes.all_obs[rows][a, OBS_LEN - 1, COL_YAW]))
            centre = history[a, -1]
            ax.add_patch(Wedge(tuple(centre), reach, math.degrees(yaw - fov / 2), math.degrees(yaw + fov / 2),
                               color="gold", alpha=0.15, zorder=0))
            ax.scatter([centre[0]], [centre[1]], marker="^", s=60, color="black", zorder=5)
    everything = [past.reshape(-1, 2), future.reshape(-1, 2), history.reshape(-1, 2)]
    points = np.concatenate(everything)
    points = points[np.isfinite(points).all(axis=1)]
    low, high = points.min(axis=0), points.max(axis=0)
    centre, span = (low + high) / 2, max(float((high - low).max()), 2.0) * 0.6 + 0.5
    ax.set_xlim(centre[0] - span, centre[0] + span)
    ax.set_ylim(centre[1] - span, centre[1] + span)
    ax.set_aspect("equal", adjustable="box")
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    name = scenes.provenance.get("benchmark", "") if isinstance(scenes.provenance, dict) else ""
    ax.set_title(f"{name} scene {index}: {len(ego)} agents (one colour per agent)", fontsize=9)
    ax.legend(handles=legend_handles(candidates is not None), loc="upper right", fontsize=7, framealpha=0.85)
    return fig
