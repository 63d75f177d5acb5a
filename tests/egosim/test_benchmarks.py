"""The EgoSim benchmarks: generated on first use, cached, reproducible, registered."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from egotraj_bench.data.l2 import read_l2, sha256_of
from egotraj_bench.egosim import benchmarks as egobench
from egotraj_bench.errors import DataNotFoundError

from .scenarios import fake_crowd

REPO_ROOT = Path(__file__).resolve().parents[2]


def eth_ucy_root() -> Path | None:
    import os

    candidates = [Path(os.environ["EGOTRAJ_BENCH_DATA"]) / "eth_ucy"] if os.environ.get("EGOTRAJ_BENCH_DATA") else []
    candidates.append(REPO_ROOT.parent / "shared" / "data" / "eth_ucy")
    for root in candidates:
        if (root / "splits").is_dir():
            return root
    return None


@pytest.fixture
def stand_in_crowd(monkeypatch):
    """Until the crowd module is the point of a test, a small crowd keeps the test fast."""
    monkeypatch.setattr(egobench, "dense_crowd", lambda seed: fake_crowd(seed, steps=300, num_people=70))


def test_crowd_benchmark_is_generated_cached_and_reproducible(tmp_path, monkeypatch, stand_in_crowd):
    monkeypatch.setenv("EGOTRAJ_BENCH_CACHE", str(tmp_path / "cache"))
    bench = egobench.egosim_crowd(seed=0)
    splits = {split: bench.load(split) for split in egobench.SPLITS}
    folder = tmp_path / "cache" / "egosim" / "EgoSim-Crowd-v0" / "tbd-like-v1-seed0"
    for split, scenes in splits.items():
        path = folder / f"{split}.npz"
        assert path.is_file()
        assert scenes.provenance["sha256"] == {f"{split}.npz": sha256_of(path)}
        assert scenes.provenance["benchmark"] == "EgoSim-Crowd-v0" and scenes.provenance["split"] == split
    assert splits["train"].num_scenes > splits["val"].num_scenes
    assert splits["test"].num_scenes > 0
    first = {split: (folder / f"{split}.npz").read_bytes() for split in egobench.SPLITS}
    shutil.rmtree(folder)
    again = egobench.egosim_crowd(seed=0)
    for split in egobench.SPLITS:
        again.load(split)
        assert (folder / f"{split}.npz").read_bytes() == first[split]
    other = egobench.egosim_crowd(seed=1).load("test")
    assert other.provenance["sha256"] != splits["test"].provenance["sha256"]


def test_chronological_split_drops_windows_across_boundaries():
    starts = np.arange(0, 981)
    parts = egobench.split_by_time(starts, 1000, (0.7, 0.1, 0.2))
    assert parts["train"].max() + 20 <= 700 and parts["val"].min() >= 700 and parts["val"].max() + 20 <= 800
    assert parts["test"].min() >= 800 and len(parts["test"]) == 181
    assert len(set(parts["train"]) & set(parts["test"])) == 0


def test_overrides_and_presets_change_the_cache_folder(tmp_path, monkeypatch, stand_in_crowd):
    monkeypatch.setenv("EGOTRAJ_BENCH_CACHE", str(tmp_path))
    bench = egobench.egosim_crowd(seed=2, overrides={"detector.pixel_noise": 4.0})
    scenes = bench.load("val")
    assert "+" in Path(scenes.provenance["cache_file"]).parent.name
    assert scenes.provenance["overrides"] == {"detector.pixel_noise": 4.0}


def test_registered_ids_and_suite():
    import egotraj_bench.benchmarks as core

    ids = core.list_benchmarks()
    for fold in ("ETH", "Hotel", "Univ", "Zara1", "Zara2"):
        assert f"EgoSim-ETH-{fold}-v0" in ids
    suite = core.get("EgoSim-ETH-v0")
    assert suite.is_suite and [b.id for b in suite.folds()][0] == "EgoSim-ETH-ETH-v0"
    assert core.get("EgoSim-ETH-Zara1-v0").suite == "EgoSim-ETH-v0"
    assert core.get("EgoSim-Crowd-v0", seed=3).options["seed"] == 3


def test_missing_eth_ucy_names_the_download(tmp_path, monkeypatch):
    monkeypatch.setenv("EGOTRAJ_BENCH_CACHE", str(tmp_path))
    bench = egobench.egosim_eth_fold("zara1", data_dir=tmp_path / "nothing")
    with pytest.raises(DataNotFoundError, match="egotraj-bench download ETH-UCY-v0"):
        bench.load("test")


def test_eth_fold_from_small_copies_of_the_real_files(tmp_path, monkeypatch):
    root = eth_ucy_root()
    if root is None:
        pytest.skip("real ETH-UCY data not found")
    monkeypatch.setenv("EGOTRAJ_BENCH_CACHE", str(tmp_path / "cache"))
    data = tmp_path / "eth_ucy"
    for split in egobench.SPLITS:
        (data / "splits" / "zara1" / split).mkdir(parents=True)
    # The first frames of a few real files, so tracking runs over real continuous tracks.
    for split, name in (("train", "crowds_zara02_train.txt"), ("val", "crowds_zara02_val.txt"),
                        ("test", "crowds_zara01.txt")):
        lines = (root / "splits" / "zara1" / split / name).read_text().splitlines()
        frames = sorted({float(line.split()[0]) for line in lines})[:60]
        keep = [line for line in lines if float(line.split()[0]) in set(frames)]
        (data / "splits" / "zara1" / split / name).write_text("\n".join(keep) + "\n")
    bench = egobench.egosim_eth_fold("zara1", data_dir=data, seed=0)
    test = bench.load("test")
    train = bench.load("train")
    assert test.num_scenes > 0 and test.max_agents <= 32
    assert test.provenance["suite"] == "EgoSim-ETH-v0"
    assert list(test.provenance["sources"]) == ["splits/zara1/test/crowds_zara01.txt"]
    full = egobench.egosim_eth_fold("zara1", data_dir=data, seed=0, train_fraction=1.0)
    assert train.num_scenes < full.load("train").num_scenes  # train keeps 15% of the windows
    assert read_l2(test.provenance["cache_file"]).num_agents == test.num_agents


# ------------------------------------------------------------------ cache integrity
def _crowd_cache(tmp_path, monkeypatch):
    """A generated EgoSim-Crowd-v0 cache: (folder, scene count and bytes of each split)."""
    monkeypatch.setenv("EGOTRAJ_BENCH_CACHE", str(tmp_path / "cache"))
    bench = egobench.egosim_crowd(seed=0)
    counts = {split: bench.load(split).num_scenes for split in egobench.SPLITS}
    folder = tmp_path / "cache" / "egosim" / "EgoSim-Crowd-v0" / "tbd-like-v1-seed0"
    original = {split: (folder / f"{split}.npz").read_bytes() for split in egobench.SPLITS}
    return folder, counts, original


def _load_warning(split):
    """Load a split again; return it and the cache warnings (exactly one must name the file)."""
    import warnings

    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        scenes = egobench.egosim_crowd(seed=0).load(split)
    messages = [str(w.message) for w in record if "regenerating the cached" in str(w.message)]
    return scenes, messages


def _substitute_other_l2(path):
    from egotraj_bench.checker import synthetic_scenes
    from egotraj_bench.data.l2 import write_l2

    write_l2(path, synthetic_scenes(5))


@pytest.mark.parametrize("damage, why", [
    (lambda f: f.joinpath("test.npz").write_bytes(f.joinpath("test.npz").read_bytes()[:500]), "sha256"),
    (lambda f: _substitute_other_l2(f / "test.npz"), "substituted"),
    (lambda f: f.joinpath("test.npz").write_bytes(b""), "differs from the"),
    (lambda f: f.joinpath("test.json").write_text("{broken"), "sidecar test.json cannot be read"),
    (lambda f: f.joinpath("test.json").unlink(), "sidecar test.json is missing"),
], ids=["truncated", "substituted-valid-l2", "empty", "unreadable-sidecar", "missing-sidecar"])
def test_damaged_cached_files_are_regenerated_with_one_warning(tmp_path, monkeypatch, stand_in_crowd, damage, why):
    folder, counts, original = _crowd_cache(tmp_path, monkeypatch)
    damage(folder)
    scenes, messages = _load_warning("test")
    path = folder / "test.npz"
    assert len(messages) == 1 and str(path) in messages[0] and why in messages[0], messages
    assert scenes.num_scenes == counts["test"]
    assert path.read_bytes() == original["test"]  # the same bytes as before, for the seed
    assert scenes.provenance["sha256"] == {"test.npz": sha256_of(path)}
    again, messages = _load_warning("test")
    assert messages == [] and again.num_scenes == counts["test"]  # healthy again: used as it is


def test_a_cached_file_matching_its_sidecar_but_unreadable_is_regenerated(tmp_path, monkeypatch, stand_in_crowd):
    import json

    folder, counts, original = _crowd_cache(tmp_path, monkeypatch)
    path, sidecar = folder / "val.npz", folder / "val.json"
    path.write_bytes(original["val"][:300])
    meta = json.loads(sidecar.read_text())
    sidecar.write_text(json.dumps({**meta, "sha256": sha256_of(path)}))  # a sidecar that vouches for it
    scenes, messages = _load_warning("val")
    assert len(messages) == 1 and str(path) in messages[0] and "cannot be read" in messages[0], messages
    assert scenes.num_scenes == counts["val"] and path.read_bytes() == original["val"]


def test_an_old_sidecar_without_the_file_sha256_counts_as_stale(tmp_path, monkeypatch, stand_in_crowd):
    import json

    folder, counts, _ = _crowd_cache(tmp_path, monkeypatch)
    sidecar = folder / "train.json"
    meta = json.loads(sidecar.read_text())
    assert meta["sha256"] == sha256_of(folder / "train.npz") and meta["file"] == "train.npz"
    del meta["sha256"]
    sidecar.write_text(json.dumps(meta))
    scenes, messages = _load_warning("train")
    assert len(messages) == 1 and str(folder / "train.npz") in messages[0] and "older version" in messages[0]
    assert scenes.num_scenes == counts["train"]
    assert "sha256" in json.loads(sidecar.read_text())


def test_a_cache_written_by_other_simulator_code_is_regenerated(tmp_path, monkeypatch, stand_in_crowd):
    """A cache from before the crowd's state grid (its sidecar names no simulator source) or
    from an edited simulator holds another crowd: it is regenerated, never read."""
    import json

    folder, counts, _ = _crowd_cache(tmp_path, monkeypatch)
    sidecar = folder / "test.json"
    meta = json.loads(sidecar.read_text())
    assert meta["source_sha256"] == egobench.crowd_sources() == {
        "egosim/crowd.py": sha256_of(Path(egobench.__file__).with_name("crowd.py"))}
    for recorded in ({}, {"egosim/crowd.py": "0" * 64}):
        sidecar.write_text(json.dumps({**meta, "source_sha256": recorded}))
        scenes, messages = _load_warning("test")
        assert len(messages) == 1 and "source files changed" in messages[0], messages
        assert scenes.num_scenes == counts["test"]
        assert json.loads(sidecar.read_text())["source_sha256"] == egobench.crowd_sources()


def test_a_healthy_cache_is_used_without_warnings(tmp_path, monkeypatch, stand_in_crowd):
    folder, counts, _ = _crowd_cache(tmp_path, monkeypatch)

    def no_regeneration(seed):
        raise AssertionError("a healthy cache was regenerated")

    monkeypatch.setattr(egobench, "dense_crowd", no_regeneration)
    for split in egobench.SPLITS:
        scenes, messages = _load_warning(split)
        assert messages == [] and scenes.num_scenes == counts[split]


# ---------------------------------------------------------------- v0 pinned, v1 added
V0_SHA256 = {  # seed 0, the stand-in crowd of `stand_in_crowd`: v0 files must never change
    "train": "6f480e438d612d6bcd4cbdbdb3b9a8ae5d0152a32b921f4d743030b5019e9d1f",
    "test": "395fb92ba09fa497d239c1b3b3bee849a4b5596b7841985fec1bddb62f1dfa24",
}


def test_v0_crowd_files_are_unchanged(tmp_path, monkeypatch, stand_in_crowd):
    monkeypatch.setenv("EGOTRAJ_BENCH_CACHE", str(tmp_path))
    bench = egobench.egosim_crowd(seed=0)
    for split, sha in V0_SHA256.items():
        assert sha256_of(bench.load(split).provenance["cache_file"]) == sha


def write_social_gan(path: Path, seed: int, people: int = 14, steps: int = 60) -> None:
    """A synthetic Social-GAN text file (frame ped x y, frames 10 apart)."""
    from .scenarios import walkers

    positions = walkers(people, steps, seed).positions
    lines = [f"{10 * t}\t{p + 1}\t{positions[t, p, 0]:.3f}\t{positions[t, p, 1]:.3f}"
             for t in range(steps) for p in range(people) if np.isfinite(positions[t, p, 0])]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")


@pytest.fixture
def tiny_eth(tmp_path) -> Path:
    root = tmp_path / "eth_ucy"
    write_social_gan(root / "splits" / "eth" / "test" / "biwi_eth.txt", 1)
    write_social_gan(root / "splits" / "eth" / "train" / "crowds_zara01_train.txt", 2)
    write_social_gan(root / "splits" / "eth" / "train" / "students001_train.txt", 3)
    write_social_gan(root / "splits" / "eth" / "val" / "crowds_zara01_val.txt", 4)
    return root


def test_v1_registered_and_loadable(tmp_path, monkeypatch, tiny_eth):
    import egotraj_bench.benchmarks as core
    from egotraj_bench.egosim.construction import used_windows
    from egotraj_bench.egosim.recording import recording_from_file

    monkeypatch.setenv("EGOTRAJ_BENCH_CACHE", str(tmp_path / "cache"))
    ids = core.list_benchmarks()
    assert {f"EgoSim-ETH-{fold}-v1" for fold in ("ETH", "Hotel", "Univ", "Zara1", "Zara2")} <= set(ids)
    assert "EgoSim-Crowd-v1" in ids and "EgoSim-Crowd-v0" in ids
    suite = core.get("EgoSim-ETH-v1")
    assert [b.id for b in suite.folds()][0] == "EgoSim-ETH-ETH-v1"
    bench = core.get("EgoSim-ETH-ETH-v1", data_dir=tiny_eth, workers=1)
    assert bench.size() is None  # not generated yet
    test = bench.load("test")
    assert test.provenance["suite"] == "EgoSim-ETH-v1" and test.provenance["construction"] == "t2fpv"
    # Every observer of every used window has its scene, seen or not: the Social-GAN count.
    windows = used_windows(recording_from_file(tiny_eth / "splits" / "eth" / "test" / "biwi_eth.txt"))
    assert int(test.is_ego.sum()) == test.num_scenes == sum(len(v) for v in windows.values())
    train = bench.load("train")
    assert 0 < train.num_scenes < 0.5 * sum(len(v) for f in (tiny_eth / "splits" / "eth" / "train").glob("*.txt")
                                            for v in used_windows(recording_from_file(f)).values())
    size = bench.size()
    assert size["test"] == {"scenes": test.num_scenes, "rows": test.num_agents,
                            "non_ego_rows": int((~test.is_ego).sum())}


def test_v1_same_seed_same_bytes_on_one_or_two_processes(tmp_path, monkeypatch, tiny_eth):
    from egotraj_bench.egosim import benchmarks_v1

    files = {}
    for workers in (1, 2):
        monkeypatch.setenv("EGOTRAJ_BENCH_CACHE", str(tmp_path / f"cache{workers}"))
        bench = benchmarks_v1.egosim_eth_fold_v1("eth", data_dir=tiny_eth, seed=0, workers=workers)
        files[workers] = {split: Path(bench.load(split).provenance["cache_file"]).read_bytes()
                          for split in egobench.SPLITS}
    assert files[1] == files[2]


def test_crowd_v1_concatenates_recordings_split_in_time(tmp_path, monkeypatch):
    from egotraj_bench.egosim import benchmarks_v1

    monkeypatch.setenv("EGOTRAJ_BENCH_CACHE", str(tmp_path))
    # Two short recordings in two layouts, with a short warm-up, keep the test fast.
    quick = {"warmup_s": 4.0}
    two = ((benchmarks_v1.CrowdLayout("hall", quick), 12, 1.0),
           (benchmarks_v1.CrowdLayout("lobby", {**benchmarks_v1.LOBBY.fields, **quick}), 10, 1.2))
    monkeypatch.setattr(benchmarks_v1, "CROWD_RECORDINGS", two)
    jobs = benchmarks_v1.crowd_jobs(egobench.resolve_preset(None, "tbd-like", None), 0, 0, steps=120)
    assert [job.config.width for job in jobs] == [20.0, 16.0] and jobs[0].world_seed != jobs[1].world_seed
    bench = benchmarks_v1.egosim_crowd_v1(seed=0, steps=120, workers=2)
    train = bench.load("train")
    parts = [benchmarks_v1.crowd_job(job)["train"] for job in jobs]
    assert train.num_agents == sum(p.num_agents for p in parts) > 0
    np.testing.assert_array_equal(train.all_obs[: parts[0].num_agents], parts[0].all_obs)
    assert bench.size()["test"]["scenes"] == bench.load("test").num_scenes


def test_first_use_generation_says_what_it_does_and_a_dry_run_generates_nothing(tmp_path, monkeypatch,
                                                                                stand_in_crowd, capsys):
    monkeypatch.setenv("EGOTRAJ_BENCH_CACHE", str(tmp_path / "cache"))
    bench = egobench.egosim_crowd(seed=0)
    with egobench.generation(False), pytest.raises(egobench.NotGeneratedError, match="generated on first use"):
        bench.load("test")
    assert not (tmp_path / "cache" / "egosim").exists()
    capsys.readouterr()
    bench.load("test")
    err = capsys.readouterr().err.splitlines()
    assert err[0].startswith("EgoSim: generating EgoSim-Crowd-v0 (first use; cached in ")
    assert re.fullmatch(r"EgoSim: EgoSim-Crowd-v0 generated in \d+\.\d s", err[1]) and len(err) == 2
    bench.load("val")  # cached: silent, and within generation(False) too
    with egobench.generation(False):
        bench.load("train")
    assert capsys.readouterr().err == ""


# sha256 of the v1 splits of `tiny_eth` (seed 0), written by the code of 2026-12-24 before v2
# was added: v1's files must stay these bytes (its records checksum the real folds' files).
V1_TINY_SHA256 = {
    "train": "94c4849fe3bd041d3ab7a4c97d04f3d33d551500961bf3f50033f393682ac4b7",
    "val": "17e07e1389d0cc9d414a4068bca6b2468358cf89ee62d12c25c43a7c0f347ba0",
    "test": "39e3ee0978cb3f487868e6a1c7eb7a1b4b3b2d55a3ebc9a9309ab1275142636f",
}


def test_v1_eth_files_are_unchanged(tmp_path, monkeypatch, tiny_eth):
    from egotraj_bench.egosim import benchmarks_v1

    monkeypatch.setenv("EGOTRAJ_BENCH_CACHE", str(tmp_path / "cache"))
    bench = benchmarks_v1.egosim_eth_fold_v1("eth", data_dir=tiny_eth, seed=0, workers=1)
    assert {split: sha256_of(bench.load(split).provenance["cache_file"]) for split in egobench.SPLITS} == V1_TINY_SHA256


def test_v2_registered_with_a_fitted_preset_per_fold(tmp_path, monkeypatch, tiny_eth):
    import egotraj_bench.benchmarks as core
    from egotraj_bench.egosim.construction import used_windows
    from egotraj_bench.egosim.presets import T2FPV_V2, T2FPV_V2_FITTED, get_preset
    from egotraj_bench.egosim.recording import recording_from_file

    monkeypatch.setenv("EGOTRAJ_BENCH_CACHE", str(tmp_path / "cache"))
    ids = core.list_benchmarks()
    folds = ("ETH", "Hotel", "Univ", "Zara1", "Zara2")
    assert {f"EgoSim-ETH-{fold}-v2" for fold in folds} | {"EgoSim-ETH-v2", "EgoSim-Crowd-v2"} <= set(ids)
    assert [b.id for b in core.get("EgoSim-ETH-v2").folds()] == [f"EgoSim-ETH-{fold}-v2" for fold in folds]
    assert sorted(T2FPV_V2_FITTED) == ["eth", "hotel", "univ", "zara1", "zara2"]
    for fold, values in T2FPV_V2_FITTED.items():
        preset = get_preset(f"t2fpv-v2-{fold}")
        assert preset.matching.max_distance >= 1000.0 and preset.matching.min_visible_px == 0.0  # T2FPV: no gate
        for key, value in values.items():
            section, _, name = key.partition(".")
            assert getattr(getattr(preset, section), name) == value != getattr(getattr(T2FPV_V2, section), name)
    bench = core.get("EgoSim-ETH-ETH-v2", data_dir=tiny_eth, workers=1)
    test = bench.load("test")
    assert test.provenance["preset"] == "t2fpv-v2-eth" and test.provenance["suite"] == "EgoSim-ETH-v2"
    windows = used_windows(recording_from_file(tiny_eth / "splits" / "eth" / "test" / "biwi_eth.txt"))
    assert int(test.is_ego.sum()) == test.num_scenes == sum(len(v) for v in windows.values())
    assert bench.size()["test"]["rows"] == test.num_agents


def test_v2_matching_has_no_gate_as_t2fpv(tmp_path, monkeypatch, tiny_eth):
    """With v1's 5 m gate, no kept row's detections (its valid steps: v2's validity is 'detected')
    lie more than 5 m RMS from its person; v2 (T2FPV's code) matches far-off tracks too, so it
    keeps at least as many rows and some lie farther."""
    from egotraj_bench.egosim import benchmarks_v1
    from egotraj_bench.egosim.presets import T2FPV_V2, get_preset

    monkeypatch.setenv("EGOTRAJ_BENCH_CACHE", str(tmp_path / "cache"))
    noisy = {"backproject.range_noise": 1.5, "detector.max_detection_rate": 0.5}
    rows = {}
    for name, preset in (("gated", get_preset(T2FPV_V2, **{"matching.max_distance": 5.0}, **noisy)),
                         ("t2fpv", get_preset(T2FPV_V2, **noisy))):
        parts = benchmarks_v1.simulate_eth_fold_v1(tiny_eth, "eth", preset, 0, {"test": 1.0}, 1, splits=("test",))
        scenes = parts["test"]
        seen = ~scenes.is_ego
        squared = (np.linalg.norm(scenes.history[seen] - scenes.past[seen], axis=-1) ** 2) * scenes.valid[seen]
        rms = np.sqrt(squared.sum(axis=1) / scenes.valid[seen].sum(axis=1))
        rows[name] = (int(seen.sum()), float(rms.max()))
    assert rows["t2fpv"][0] >= rows["gated"][0] > 0
    assert rows["gated"][1] <= 5.0 + 1e-4 < rows["t2fpv"][1]


def test_crowd_v2_is_real_motion_split_in_time(tmp_path, monkeypatch):
    from egotraj_bench.egosim import benchmarks_v2

    root = tmp_path / "eth_ucy"
    for i, name in enumerate(benchmarks_v2.CROWD_FILES):
        write_social_gan(root / "raw" / f"{name}.txt", 20 + i, people=30, steps=200)
    monkeypatch.setenv("EGOTRAJ_BENCH_CACHE", str(tmp_path / "cache"))
    bench = benchmarks_v2.egosim_crowd_v2(data_dir=root, workers=2)
    parts = {split: bench.load(split) for split in egobench.SPLITS}
    assert parts["test"].provenance["preset"] == "tbd-like-v2"
    assert parts["train"].num_scenes > 0 and sum(p.num_scenes for p in parts.values()) == bench.size()["train"]["scenes"] + bench.size()["val"]["scenes"] + bench.size()["test"]["scenes"]
    # The clean futures are the recorded tracks: every clean row is a piece of some file's track.
    from egotraj_bench.egosim.recording import recording_from_file

    tracks = np.concatenate([recording_from_file(root / "raw" / f"{n}.txt").positions.reshape(-1, 2)
                             for n in benchmarks_v2.CROWD_FILES])
    tracks = tracks[np.isfinite(tracks[:, 0])]
    sample = parts["train"].all_pred[~parts["train"].is_ego, 0, :2][:20].astype(np.float64)
    nearest = np.min(np.linalg.norm(tracks[None] - sample[:, None], axis=-1), axis=1)
    assert nearest.max() < 1e-3
    # Observers: every OBSERVER_EVERY-th eligible pedestrian only.
    rec = benchmarks_v2.crowd_recording(root, benchmarks_v2.CROWD_FILES[0])
    assert len(rec.observers) > 0 and np.all(np.diff(rec.observers) > 0)
    assert bench.size()["val"]["scenes"] == parts["val"].num_scenes


def test_a_refitted_fold_gets_a_new_preset_version_and_cache_folder():
    """Zara1's preset was refitted (three values changed): a cache generated with the old
    values must never be read as the new data, so its version (part of the cache path) moved."""
    from egotraj_bench.egosim.benchmarks import cache_folder
    from egotraj_bench.egosim.presets import (
        T2FPV_V2,
        T2FPV_V2_FITTED,
        T2FPV_V2_FOLD_VERSION,
        get_preset,
    )

    assert T2FPV_V2_FOLD_VERSION == {"zara1": 2}
    for fold in T2FPV_V2_FITTED:
        preset = get_preset(f"t2fpv-v2-{fold}")
        assert preset.tag == f"t2fpv-v2-{fold}-v{T2FPV_V2_FOLD_VERSION.get(fold, T2FPV_V2.version)}"
    zara1 = get_preset("t2fpv-v2-zara1")
    assert (zara1.tracker.max_gate_distance, zara1.camera.hfov_deg, zara1.detector.max_detection_rate) == (1.8, 90.0, 0.98)
    assert cache_folder("EgoSim-ETH-Zara1-v2", zara1, 0).name == "t2fpv-v2-zara1-v2-seed0"
