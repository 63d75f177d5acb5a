"""Named, versioned parameter sets of the whole simulator.

- `tbd-like` (EgoTraj-TBD style): a robot in a dense indoor crowd, one front camera at
  1.2 m with a wide (90 degree) lens and noticeable barrel distortion, a YOLO-like
  detector, wheel-odometry drift, the EgoTraj validity rules (mask > 100 px, speed < 2 m/s,
  3 of 8 valid) and the position/velocity/acceleration matching cost. Targets (table I of
  the paper): FPV noisy rate 0.37, history error 0.66 m.
- `t2fpv-like` (T2FPV-ETH style): every pedestrian in turn carries a camera at eye height
  (1.7 m) with a narrower field of view; the 3D of its detector is much noisier (the
  depth error of a monocular 3D detector on rendered video), there is no speed rule and
  matching uses positions only, as in T2FPV. Targets: noisy rate 0.28-0.51 and history
  error 1.2-5.7 m, by fold.

Bump `version` whenever a value changes: the version is part of every cache path and of
the benchmark data a result was computed on.

`with_overrides` changes single values by dotted (or double-underscore) names, e.g.
`preset.with_overrides(**{"detector.pixel_noise": 2.0})` or `detector__pixel_noise=2.0`;
strings are parsed as Python literals, so command-line `--set` values work unchanged.
"""

from __future__ import annotations

import ast
import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from typing import Any

from egotraj_bench.egosim.backproject import BackprojectConfig
from egotraj_bench.egosim.camera import BodyConfig, CameraConfig
from egotraj_bench.egosim.detector import DetectorConfig
from egotraj_bench.egosim.matching import MatchingConfig
from egotraj_bench.egosim.observer import ObserverConfig
from egotraj_bench.egosim.tracker import TrackerConfig
from egotraj_bench.egosim.visibility import VisibilityConfig
from egotraj_bench.egosim.writer import SceneConfig

SECTIONS = ("observer", "camera", "body", "visibility", "detector", "backproject", "tracker", "matching", "scenes")


@dataclass(frozen=True)
class Preset:
    """Every parameter of the simulator, one dataclass per stage."""

    name: str
    version: int
    description: str = ""
    observer: ObserverConfig = field(default_factory=ObserverConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    body: BodyConfig = field(default_factory=BodyConfig)
    visibility: VisibilityConfig = field(default_factory=VisibilityConfig)
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    backproject: BackprojectConfig = field(default_factory=BackprojectConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    matching: MatchingConfig = field(default_factory=MatchingConfig)
    scenes: SceneConfig = field(default_factory=SceneConfig)
    overrides: tuple[tuple[str, Any], ...] = ()

    @property
    def tag(self) -> str:
        """`<name>-v<version>`, plus a short hash of the overrides when there are any."""
        base = f"{self.name}-v{self.version}"
        if not self.overrides:
            return base
        digest = hashlib.sha256(json.dumps(self.overrides, sort_keys=True, default=str).encode()).hexdigest()
        return f"{base}+{digest[:8]}"

    def with_overrides(self, **overrides: Any) -> Preset:
        """A copy with some values changed (`section.field=value`); unknown names raise."""
        preset = self
        applied = dict(self.overrides)
        for key, value in overrides.items():
            section, _, name = key.replace("__", ".").partition(".")
            if section not in SECTIONS or not name:
                raise KeyError(f"unknown preset key {key!r}; use <section>.<field> with section in {', '.join(SECTIONS)}")
            part = getattr(preset, section)
            names = {f.name for f in dataclasses.fields(part)}
            if name not in names:
                raise KeyError(f"unknown preset key {key!r}; {section} has {', '.join(sorted(names))}")
            parsed = _coerce(_parse(value), getattr(part, name), key)
            preset = dataclasses.replace(preset, **{section: dataclasses.replace(part, **{name: parsed})})
            applied[f"{section}.{name}"] = parsed
        return dataclasses.replace(preset, overrides=tuple(sorted(applied.items())))

    def to_dict(self) -> dict[str, Any]:
        """Every value, JSON-friendly (for provenance and `--stats` output)."""
        return dataclasses.asdict(self)


def _parse(value: Any) -> Any:
    if not isinstance(value, str):
        return value
    if value.lower() in ("none", "null"):
        return None
    if value.lower() in ("true", "false"):
        return value.lower() == "true"
    try:
        return ast.literal_eval(value)
    except (ValueError, SyntaxError):
        return value


def _coerce(value: Any, current: Any, key: str) -> Any:
    """Match the type of the current value (int stays int, tuples stay tuples)."""
    if value is None or current is None:
        return value
    if isinstance(current, bool):
        if not isinstance(value, bool):
            raise TypeError(f"{key} takes true or false, got {value!r}")
        return value
    if isinstance(current, int) and not isinstance(current, bool):
        if isinstance(value, float) and value.is_integer():
            return int(value)
        if not isinstance(value, int):
            raise TypeError(f"{key} takes an integer, got {value!r}")
        return value
    if isinstance(current, float):
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            raise TypeError(f"{key} takes a number, got {value!r}")
        return float(value)
    if isinstance(current, tuple):
        if not isinstance(value, (list, tuple)) or len(value) != len(current):
            raise TypeError(f"{key} takes {len(current)} values, got {value!r}")
        return tuple(type(c)(v) for c, v in zip(current, value, strict=True))
    return value


TBD_LIKE = Preset(
    name="tbd-like", version=1,
    description="robot in a dense indoor crowd (EgoTraj-TBD style)",
    observer=ObserverConfig(mode="auto", smoothing_steps=1.0, standing_speed=0.15),
    camera=CameraConfig(width=1280, height=720, hfov_deg=90.0, mount_height=1.2, pitch_deg=5.0,
                        distortion=(-0.08, 0.02, 0.0, 0.0, 0.0)),
    body=BodyConfig(radius=0.25, height=1.7, radius_jitter=0.03, height_jitter=0.08),
    visibility=VisibilityConfig(max_range=12.0),
    detector=DetectorConfig(pixel_noise=3.0, miss_half_fraction=0.5, miss_slope=0.08, max_detection_rate=0.8,
                            false_positive_rate=0.05, appearance_noise=0.4, appearance_noise_hidden=1.5),
    backproject=BackprojectConfig(focal_error=0.02, principal_error_px=4.0, distortion_error=0.02,
                                  height_error=0.05, pitch_error_deg=0.6, pitch_jitter_deg=1.0,
                                  pitch_wander_deg=1.0, pitch_wander_s=5.0, odometry_position_std=0.04,
                                  odometry_heading_std_deg=0.3, drift_time_constant_s=20.0),
    tracker=TrackerConfig(max_gate_distance=1.5, n_init=2, max_age=5, appearance_weight=0.4, appearance_gate=0.7),
    matching=MatchingConfig(position_weight=1.0, velocity_weight=0.5, acceleration_weight=0.1,
                            max_distance=2.0, min_visible_px=100.0, max_speed=2.0, min_valid=3),
    scenes=SceneConfig(stride=1, max_agents=16, min_agents=2),
)

T2FPV_LIKE = Preset(
    name="t2fpv-like", version=1,
    description="every pedestrian an observer, eye-level camera, noisy monocular 3D (T2FPV style)",
    observer=ObserverConfig(mode="every-agent", smoothing_steps=1.0, standing_speed=0.2,
                            head_yaw_std_deg=15.0, head_yaw_correlation=0.85),
    camera=CameraConfig(width=1280, height=720, hfov_deg=70.0, mount_height=1.7, pitch_deg=8.0,
                        distortion=(0.0, 0.0, 0.0, 0.0, 0.0)),
    body=BodyConfig(radius=0.25, height=1.75, radius_jitter=0.03, height_jitter=0.08),
    visibility=VisibilityConfig(max_range=15.0),
    detector=DetectorConfig(pixel_noise=3.0, miss_half_fraction=0.55, miss_slope=0.1, max_detection_rate=0.65,
                            false_positive_rate=0.1),
    backproject=BackprojectConfig(focal_error=0.03, principal_error_px=8.0, distortion_error=0.0,
                                  height_error=0.05, pitch_error_deg=1.5, pitch_jitter_deg=1.5,
                                  yaw_jitter_deg=1.0, odometry_position_std=0.0, odometry_heading_std_deg=0.0,
                                  height_prior_weight=0.6, assumed_height=1.75, range_noise=0.4,
                                  range_noise_correlation=0.9),
    tracker=TrackerConfig(measurement_std=0.2, measurement_std_per_m=0.05, max_gate_distance=1.5,
                          n_init=2, max_age=2, appearance_weight=0.0),
    matching=MatchingConfig(position_weight=1.0, velocity_weight=0.0, acceleration_weight=0.0,
                            max_distance=5.0, min_visible_px=100.0, max_speed=None, min_valid=3),
    scenes=SceneConfig(stride=1, max_agents=32, min_agents=1),
)

def _with_values(preset: Preset, values: dict[str, float]) -> Preset:
    """A copy with some `section.field` values replaced (fitted values frozen into a preset)."""
    for key, value in values.items():
        section, _, name = key.partition(".")
        preset = dataclasses.replace(preset, **{section: dataclasses.replace(getattr(preset, section), **{name: value})})
    return preset


# EgoSim v2, T2FPV-ETH as T2FPV's code builds it (`fpv_dataset.py`, `_get_detections`):
# tracks are matched to the kept agents by Hungarian assignment on the mean distance with
# no gate at all, so a far-off track is matched when nothing better is left; a step is
# valid when its track has a detection there (the 100 px rule picks the agents, not the
# steps). The tracker keeps far, noisy detections (wide gate, range-proportional
# measurement noise) and the back-projection keeps points out to 100 m, with a range error
# that is nearly constant along a track (a per-person depth bias, AR(1) 0.99). The per-fold
# detector rate and range noise are fitted (experiments/egosim_v2_fit.py), see T2FPV_V2_FITTED.
T2FPV_V2 = dataclasses.replace(
    T2FPV_LIKE, name="t2fpv-v2", version=1,
    description="T2FPV-ETH as its code builds it: ungated Hungarian matching, validity = detected",
    backproject=dataclasses.replace(T2FPV_LIKE.backproject, max_range=100.0, range_noise_correlation=0.99),
    tracker=dataclasses.replace(T2FPV_LIKE.tracker, max_gate_distance=6.0, measurement_std_per_m=0.3),
    matching=dataclasses.replace(T2FPV_LIKE.matching, max_distance=1000.0, min_visible_px=0.0),
)

# Fitted per fold on the fold's train and val splits only (experiments/egosim_v2_fit.py), to
# the fold's Table I noisy rate and History MSE (a mean distance, non-ego rows); frozen here.
# Each fold keeps the best of its evaluations (the larger deviation, in band widths, smallest):
# logs of `experiments/egosim_v2_fit.py --fraction 0.03 --max-evals 4` (start 0.6, 1.6) and of
# a second pass from (0.9, 2.5) for eth and hotel, quoted in docs/egosim.md.
T2FPV_V2_FITTED: dict[str, dict[str, float]] = {
    "eth": {"detector.max_detection_rate": 0.6, "backproject.range_noise": 2.0},
    "hotel": {"detector.max_detection_rate": 0.2, "backproject.range_noise": 1.0781},
    "univ": {"detector.max_detection_rate": 0.2629, "backproject.range_noise": 0.0},
    # Zara1 (version 2 of its preset): range noise 0 still left the error at 2.08 m against
    # Table I's 1.23, a floor set by association, not localisation; its last search (same
    # script, --knobs gate, train+val only) tightened the tracker gate, which fragments tracks,
    # and widened the camera to the tbd-like 90 degrees, which keeps people in view longer.
    "zara1": {"detector.max_detection_rate": 0.98, "backproject.range_noise": 0.0,
              "tracker.max_gate_distance": 1.8, "camera.hfov_deg": 90.0},
    "zara2": {"detector.max_detection_rate": 0.7752, "backproject.range_noise": 0.4702},
}


# A fold's preset version, bumped when its fitted values change (a new cache folder, new data).
T2FPV_V2_FOLD_VERSION: dict[str, int] = {"zara1": 2}


def t2fpv_v2_fold(fold: str) -> Preset:
    """The frozen v2 preset of one EgoSim-ETH fold (`t2fpv-v2-<fold>`)."""
    preset = _with_values(T2FPV_V2, T2FPV_V2_FITTED[fold])
    return dataclasses.replace(preset, name=f"t2fpv-v2-{fold}", version=T2FPV_V2_FOLD_VERSION.get(fold, T2FPV_V2.version),
                               description=f"{T2FPV_V2.description}; fitted to Table I's {fold} fold")


# EgoSim-Crowd-v2: the `tbd-like` camera, detector, odometry and validity rules on real
# pedestrian motion, the camera carried by pedestrians in turn (no robot path in ETH-UCY);
# the detector rate and pixel noise are fitted to EgoTraj-TBD's Table I row on train+val.
TBD_V2_FITTED: dict[str, float] = {"detector.max_detection_rate": 0.92, "backproject.pitch_jitter_deg": 0.5}


TBD_LIKE_V2 = _with_values(dataclasses.replace(
    TBD_LIKE, name="tbd-like-v2", version=1,
    description="EgoTraj-TBD style camera and rules on real pedestrian motion, noise fitted to EgoTraj-TBD",
    observer=dataclasses.replace(TBD_LIKE.observer, mode="every-agent"),
), TBD_V2_FITTED)

PRESETS: dict[str, Preset] = {p.name: p for p in (TBD_LIKE, T2FPV_LIKE, T2FPV_V2, TBD_LIKE_V2,
                                                  *(t2fpv_v2_fold(f) for f in T2FPV_V2_FITTED))}


def get_preset(preset: str | Preset, **overrides: Any) -> Preset:
    """A preset by name (or as given), with overrides applied."""
    if isinstance(preset, Preset):
        base = preset
    else:
        if preset not in PRESETS:
            raise KeyError(f"unknown EgoSim preset {preset!r}; presets are {', '.join(sorted(PRESETS))}")
        base = PRESETS[preset]
    return base.with_overrides(**overrides) if overrides else base
