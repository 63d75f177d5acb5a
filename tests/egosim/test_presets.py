"""Presets: named, versioned, overridable by dotted keys."""

from __future__ import annotations

import pytest

from egotraj_bench.egosim.presets import PRESETS, get_preset


def test_presets_are_named_and_versioned():
    folds = ("eth", "hotel", "univ", "zara1", "zara2")
    assert set(PRESETS) == {"tbd-like", "t2fpv-like", "t2fpv-v2", "tbd-like-v2", *(f"t2fpv-v2-{f}" for f in folds)}
    assert all(p.tag == f"{name}-v{p.version}" for name, p in PRESETS.items())
    tbd, t2fpv = PRESETS["tbd-like"], PRESETS["t2fpv-like"]
    assert tbd.version >= 1 and tbd.tag == f"tbd-like-v{tbd.version}"
    assert abs(tbd.camera.mount_height - 1.2) < 0.2 and abs(tbd.camera.hfov_deg - 90) <= 10
    assert abs(t2fpv.camera.mount_height - 1.7) < 0.2 and t2fpv.camera.hfov_deg < tbd.camera.hfov_deg
    assert t2fpv.observer.mode == "every-agent"


def test_overrides_parse_strings_keep_types_and_change_the_tag():
    base = get_preset("tbd-like")
    changed = base.with_overrides(**{"detector.pixel_noise": "2.5", "tracker__n_init": "3",
                                     "matching.max_speed": "none"})
    assert changed.detector.pixel_noise == 2.5 and changed.tracker.n_init == 3
    assert changed.matching.max_speed is None
    assert changed.tag != base.tag and changed.tag.startswith(base.tag + "+")
    assert base.detector.pixel_noise != 2.5  # the original is untouched
    again = get_preset("tbd-like", **{"detector.pixel_noise": 2.5, "tracker.n_init": 3, "matching.max_speed": None})
    assert again.tag == changed.tag


def test_unknown_keys_and_bad_values_are_refused():
    with pytest.raises(KeyError):
        get_preset("tbd-like", **{"detector.nonsense": 1})
    with pytest.raises(KeyError):
        get_preset("tbd-like", **{"nonsense.x": 1})
    with pytest.raises(TypeError):
        get_preset("tbd-like", **{"tracker.n_init": "many"})
    with pytest.raises(KeyError):
        get_preset("nope")
