"""Severity sweeps: level 1 is the base, and a level changes only its own stage.

The observer-run tests compare what the pipeline perceives (detections and their ground
points) between the base preset and one stage at another level, on a hall of walkers:
the shared random stream must give every other stage the same draws.
"""

from __future__ import annotations

import numpy as np
import pytest

import egotraj_bench as eb
from egotraj_bench.egosim import sweeps
from egotraj_bench.egosim.camera import body_sizes
from egotraj_bench.egosim.pipeline import ROBOT, ObserverRun, Stages, identity_vectors, stream
from egotraj_bench.egosim.presets import get_preset
from egotraj_bench.errors import EgoTrajError

from .scenarios import walkers

# the crowd stand-in's preset (no range noise) and an ETH fold's (correlated range noise)
PRESETS = ["tbd-like-v2", "t2fpv-v2-zara2"]


@pytest.fixture(scope="module")
def hall():
    return walkers(30, 120, seed=5)


def observe(recording, preset, reference=None):
    """The robot's run of `recording` under `preset` (streams kept from `reference`)."""
    bodies = stream(0, recording.name, 0)
    radius, height = body_sizes(recording.num_people, preset.body, bodies)
    looks = identity_vectors(recording.num_people, preset.detector.appearance_dim, bodies)
    # every-agent presets still see the hall from the robot's path here
    return ObserverRun(recording, ROBOT, preset, Stages(), 0, radius, height, looks, reference=reference)


def real(run) -> dict[tuple[int, int], int]:
    """(step, person) -> index of every detection of a true person."""
    det = run.detections
    return {(int(t), int(p)): i for i, (t, p) in enumerate(zip(det.step, det.person, strict=True)) if p >= 0}


def ground(run) -> np.ndarray:
    """[D, 2] the believed ground point of every detection (its track position)."""
    det = run.detections
    out = np.full((len(det), 2), np.nan)
    for i, (t, p) in enumerate(zip(det.step, det.person, strict=True)):
        hits = np.flatnonzero(run.track_source[:, t] == p) if p >= 0 else []
        if len(hits) == 1:
            out[i] = run.track_pos[hits[0], t]
    return out


def localised(run) -> dict[tuple[int, int], np.ndarray]:
    """(step, person) -> the ground point of each true person's detection that a track holds."""
    det, points = run.detections, ground(run)
    return {(int(t), int(p)): points[i] for i, (t, p) in enumerate(zip(det.step, det.person, strict=True))
            if p >= 0 and np.isfinite(points[i]).all()}


@pytest.mark.parametrize("name", PRESETS)
def test_level_one_values_are_the_presets_and_level_zero_turns_the_stage_off(name):
    preset = get_preset(name)
    for stage, spec in sweeps.STAGES.items():
        same = sweeps.level_preset(preset, stage, 1.0).to_dict()
        assert same.pop("overrides")  # the level's values are recorded, and they are the preset's
        assert same == {k: v for k, v in preset.to_dict().items() if k != "overrides"}, stage
        off = sweeps.level_preset(preset, stage, 0.0)
        for key in spec.parameters:
            section, _, field = key.partition(".")
            expected = 1.0 if key == "detector.max_detection_rate" else 0.0
            assert getattr(getattr(off, section), field) == expected, key
    doubled = sweeps.level_preset(preset, "miss", 2.0).detector.max_detection_rate
    assert doubled == pytest.approx(max(0.0, 1.0 - 2.0 * (1.0 - preset.detector.max_detection_rate)))
    assert sweeps.level_preset(preset, "box_noise", 2.0).detector.pixel_noise == 2.0 * preset.detector.pixel_noise


@pytest.mark.parametrize("name", PRESETS)
def test_the_base_as_its_own_reference_changes_nothing(hall, name):
    preset = get_preset(name)
    plain, kept = observe(hall, preset), observe(hall, preset, reference=preset)
    np.testing.assert_array_equal(plain.detections.box, kept.detections.box)
    np.testing.assert_array_equal(plain.track_pos, kept.track_pos)
    np.testing.assert_array_equal(plain.track_source, kept.track_source)


@pytest.mark.parametrize("name", [*PRESETS, "uncorrelated"])
@pytest.mark.parametrize("stage", ["miss", "false_positives", "occlusion"])
def test_a_detector_stage_at_zero_keeps_every_other_stages_draws(hall, name, stage):
    """Level 0 of a stage that changes what is detected: the detections both runs share
    have the same boxes and are localised to the same ground points (same calibration,
    drift and range noise draws), and the level only adds or removes detections.
    "uncorrelated": range noise drawn per detection, not per person series."""
    preset = get_preset("t2fpv-v2-zara2", **{"backproject.range_noise_correlation": 0.0}) \
        if name == "uncorrelated" else get_preset(name)
    base = observe(hall, preset, reference=preset)
    level = observe(hall, sweeps.level_preset(preset, stage, 0.0), reference=preset)
    shared = set(real(base)) & set(real(level))
    assert len(shared) > 20
    if stage == "miss":  # nobody fully visible is missed now: a superset of the base's hits
        assert set(real(base)) <= set(real(level)) and len(real(level)) > len(real(base))
    if stage == "false_positives":
        assert (level.detections.person < 0).sum() == 0 < (base.detections.person < 0).sum()
        assert set(real(base)) == set(real(level))
    base_points, level_points = localised(base), localised(level)
    same_box = [key for key in shared
                if np.array_equal(base.detections.box[real(base)[key]], level.detections.box[real(level)[key]])]
    assert len(same_box) > 20
    compared = [key for key in same_box if key in base_points and key in level_points]
    assert compared
    for key in compared:
        np.testing.assert_array_equal(base_points[key], level_points[key])


@pytest.mark.parametrize("name", PRESETS)
@pytest.mark.parametrize("stage", ["box_noise", "perspective", "odometry"])
def test_a_scaled_stage_keeps_the_detections_and_moves_only_the_points(hall, name, stage):
    preset = get_preset(name)
    if not sweeps.is_active(preset, stage):
        pytest.skip(f"{stage} is off in {name}")
    low = observe(hall, sweeps.level_preset(preset, stage, 0.5), reference=preset)
    high = observe(hall, sweeps.level_preset(preset, stage, 2.0), reference=preset)
    assert set(real(low)) == set(real(high))
    np.testing.assert_array_equal(low.detections.step, high.detections.step)
    if stage != "box_noise":
        np.testing.assert_array_equal(low.detections.box, high.detections.box)
    assert not np.array_equal(ground(low), ground(high), equal_nan=True)


def test_sweep_ids_name_their_base_stage_and_level():
    assert sweeps.sweep_id("EgoSim-Crowd-v2", "occlusion", 1.5) == "EgoSim-Crowd-v2.occlusion.x1.5-v0"
    assert sweeps.parse_sweep_id("EgoSim-Crowd-v2.occlusion.x1.5-v0") == ("EgoSim-Crowd-v2", "occlusion", 1.5)
    assert sweeps.parse_sweep_id("EgoSim-ETH-Zara2-v2.miss.x0-v0") == ("EgoSim-ETH-Zara2-v2", "miss", 0.0)
    assert sweeps.parse_sweep_id("EgoSim-Crowd-v2") is None
    assert sweeps.parse_sweep_id("EgoSim-Crowd-v2.blur.x1-v0") is None


def test_sweeps_are_registered_but_listed_apart():
    plain, every = eb.list_benchmarks(), eb.list_benchmarks(sweeps=True)
    assert not any(sweeps.is_sweep(i) for i in plain)
    extra = set(every) - set(plain)
    assert extra == {sweeps.sweep_id(base, stage, level) for base in sweeps.STAND_INS for stage in sweeps.STAGES
                     for level in sweeps.LEVELS}
    for base in sweeps.STAND_INS:  # a stage whose values are all 0 in the preset lists no levels
        preset = sweeps.base_preset(base)
        for stage in sweeps.STAGES:
            ids = sweeps.listed(sweeps.sweep_id(base, stage, level) for level in sweeps.LEVELS)
            assert len(ids) == (len(sweeps.LEVELS) if sweeps.is_active(preset, stage) else 0)
    assert not sweeps.is_active(get_preset("tbd-like-v2"), "range_noise")


def test_with_sweeps_puts_each_base_before_its_levels_and_refuses_what_cannot_be_swept():
    ids = sweeps.with_sweeps(["EgoSim-Crowd-v2"], ["occlusion", "range_noise"])
    assert ids == ["EgoSim-Crowd-v2"] + [sweeps.sweep_id("EgoSim-Crowd-v2", "occlusion", level)
                                         for level in sweeps.LEVELS if level != 1.0]  # level 1 is the base
    with pytest.raises(EgoTrajError, match="unknown sweep stage blur"):
        sweeps.with_sweeps(["EgoSim-Crowd-v2"], ["blur"])
    with pytest.raises(EgoTrajError, match="EgoSim-Crowd-v2"):
        sweeps.with_sweeps(["ETH-UCY-Hotel-v0"], [])


def test_an_inactive_stage_is_refused_with_the_reason():
    with pytest.raises(ValueError, match="range_noise is off"):
        eb.get("EgoSim-Crowd-v2.range_noise.x2-v0")


def test_a_level_trains_on_the_base_benchmarks_own_splits(monkeypatch):
    """train/val of a level are the base's SceneSets (same provenance: the same checkpoint key)."""
    level = eb.get("EgoSim-Crowd-v2.occlusion.x2-v0")
    base = eb.get("EgoSim-Crowd-v2")
    calls = []
    monkeypatch.setattr(type(level), "load", type(level).load)
    monkeypatch.setattr(level.base, "loader", lambda split: calls.append(split) or base_split(split))
    scenes = level.load("train")
    assert calls == ["train"] and scenes.provenance["benchmark"] == base.id
    assert level.training_benchmark == base.id


def base_split(split):
    from egotraj_bench.egosim.writer import empty_scene_set

    scenes = empty_scene_set()
    scenes.provenance["sha256"] = {f"{split}.npz": "0" * 64}
    return scenes


def test_level_one_of_the_crowd_stand_in_is_its_test_split_byte_for_byte(data_root, tmp_path):
    """The test-only path (its windows, reference streams, scene building) against the base's
    generation of all three splits, on one UCY recording; level 0 is other bytes."""
    from egotraj_bench.data.l2 import sha256_of, write_l2
    from egotraj_bench.egosim.benchmarks_v2 import simulate_crowd_v2

    preset, files = get_preset("tbd-like-v2"), ("crowds_zara01",)
    base = simulate_crowd_v2(data_root / "eth_ucy", preset, 0, 1, files=files)["test"]
    one = sweeps._crowd_v2_test(data_root / "eth_ucy", sweeps.level_preset(preset, "false_positives", 1.0), preset,
                                0, 1, files=files)
    off = sweeps._crowd_v2_test(data_root / "eth_ucy", sweeps.level_preset(preset, "box_noise", 0.0), preset,
                                0, 1, files=files)
    paths = [write_l2(tmp_path / f"{name}.npz", scenes) for name, scenes in (("base", base), ("one", one), ("off", off))]
    assert base.num_scenes > 10
    assert sha256_of(paths[0]) == sha256_of(paths[1]) != sha256_of(paths[2])


def test_level_one_of_an_eth_fold_is_its_test_split_byte_for_byte(data_root, tmp_path):
    from egotraj_bench.data.l2 import sha256_of, write_l2
    from egotraj_bench.egosim.benchmarks_v1 import simulate_eth_fold_v1

    preset, fractions = get_preset("t2fpv-v2-eth"), {"train": 0.15, "val": 0.15, "test": 1.0}
    root = data_root / "eth_ucy"
    base = simulate_eth_fold_v1(root, "eth", preset, 0, fractions, 1, splits=("test",))["test"]
    one = simulate_eth_fold_v1(root, "eth", sweeps.level_preset(preset, "miss", 1.0), 0, fractions, 1,
                               splits=("test",), reference=preset)["test"]
    half = simulate_eth_fold_v1(root, "eth", sweeps.level_preset(preset, "miss", 0.5), 0, fractions, 1,
                                splits=("test",), reference=preset)["test"]
    paths = [write_l2(tmp_path / f"{n}.npz", s) for n, s in (("base", base), ("one", one), ("half", half))]
    assert sha256_of(paths[0]) == sha256_of(paths[1]) != sha256_of(paths[2])
    # the T2FPV construction keeps every observer scene: same scenes, clean futures, ego rows
    assert half.num_scenes == base.num_scenes


def test_list_shows_the_sweeps_only_when_asked(capsys):
    from egotraj_bench.cli import main

    assert main(["list", "benchmarks"]) == 0
    assert ".x1.5-v0" not in capsys.readouterr().out
    assert main(["list", "--sweeps"]) == 0
    out = capsys.readouterr().out
    assert "EgoSim-Crowd-v2.occlusion.x0-v0" in out and "EgoSim-ETH-Zara2-v2.range_noise.x2-v0" in out
    crowd = out.split("EgoSim-ETH-ETH-v2:")[0]
    assert "range_noise      off in this preset (nothing to sweep)" in crowd
    assert "0: nearer people and obstacles hide nobody" in crowd
