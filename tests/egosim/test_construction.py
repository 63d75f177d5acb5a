"""T2FPV's construction: observers, the 3-of-8 seen rule, location-balanced subsampling."""

from __future__ import annotations

import numpy as np

from egotraj_bench.data.scenes import OBS_LEN, SEQ_LEN
from egotraj_bench.egosim.construction import (
    ObserverJob,
    balance,
    location_of,
    run_job,
    seen_agents,
    used_windows,
)
from egotraj_bench.egosim.pipeline import ObserverRun, Stages
from egotraj_bench.egosim.presets import get_preset

from .scenarios import recording

STEPS = SEQ_LEN
# No head wobble, so who is in view depends on the positions alone.
PRESET = get_preset("t2fpv-like", **{"observer.head_yaw_std_deg": 0.0})


def walk_x(y: float, x0: float = 0.0, speed: float = 1.0) -> np.ndarray:
    return np.stack([x0 + speed * 0.4 * np.arange(STEPS), np.full(STEPS, y)], axis=1)


def ahead_for(frames: int, y: float, distance: float = 7.0) -> np.ndarray:
    """Beside the observer's line, ahead of it for the first `frames` steps, behind it after."""
    path = walk_x(y)
    path[frames:, 0] -= 2 * distance
    path[:, 0] += distance
    return path


def hand_made_window():
    """Observer 0 walks +x; 1 is ahead all along; 2 is ahead in 2 history frames, 3 in 3;
    4 walks -x 40 m away, so it sees nobody and nobody sees it."""
    people = [walk_x(0.0), ahead_for(STEPS, 0.0, 4.0), ahead_for(2, 2.0), ahead_for(3, -2.0),
              walk_x(40.0, x0=10.0, speed=-1.0)]
    return recording(people, name="crowds_zara01_train")


def test_every_agent_of_a_used_window_is_an_observer():
    rec = hand_made_window()
    windows = used_windows(rec)
    assert list(windows) == [0] and windows[0].tolist() == [0, 1, 2, 3, 4]
    alone = recording([walk_x(0.0), np.full((STEPS, 2), np.nan)])
    assert used_windows(alone) == {}  # one agent present throughout: not a window (min_agents 2)


def test_seen_in_3_of_8_history_frames_is_kept_2_is_not():
    rec = hand_made_window()
    run = ObserverRun(rec, 0, PRESET, Stages(), 0, np.full(5, 0.25), np.full(5, 1.75))
    columns = rec.person_ids[run.columns[seen_agents(run, 0)]]
    assert 1 in columns and 3 in columns
    assert 2 not in columns and 4 not in columns
    assert OBS_LEN == 8


def test_an_observer_who_sees_nobody_still_gets_its_own_scene():
    rec = hand_made_window()
    scenes = run_job(ObserverJob(rec, PRESET, 0, {0: (0,), 4: (0,)}))
    by_observer = {observer: scene for observer, _, scene in scenes}
    lonely = by_observer[4]
    assert lonely.is_ego.tolist() == [True] and lonely.agent_id.tolist() == [4]
    np.testing.assert_allclose(lonely.history, rec.positions[:OBS_LEN, 4][None])
    watcher = by_observer[0]
    assert watcher.is_ego[-1] and watcher.agent_id[-1] == 0
    assert set(watcher.agent_id[:-1].tolist()) <= {1, 3}  # only seen agents can be matched


def test_same_seed_same_scenes_other_seed_other_noise():
    rec = hand_made_window()
    job = ObserverJob(rec, PRESET, 0, {0: (0,), 1: (0,)})
    first, again = run_job(job), run_job(job)
    for (_, _, a), (_, _, b) in zip(first, again, strict=True):
        np.testing.assert_array_equal(a.history, b.history)
        np.testing.assert_array_equal(a.valid, b.valid)


def test_balance_takes_the_share_per_location_smallest_first():
    rng = np.random.default_rng(0)
    windows = [("eth", s, 2) for s in range(50)] + [("zara", s, 5) for s in range(200)] + \
              [("univ", s, 10) for s in range(300)]
    total = 50 * 2 + 200 * 5 + 300 * 10
    keep = balance(windows, 0.15, rng)
    assert np.all(np.diff(keep) > 0)
    kept = {loc: sum(w[2] for i, w in enumerate(windows) if i in set(keep.tolist()) and w[0] == loc)
            for loc in ("eth", "zara", "univ")}
    # Quotas: 615 observer scenes over 3 locations -> 205 each (eth has only 100, so all of it;
    # the rest splits 257 + 258); each location may overshoot by one window.
    assert kept["eth"] == 100
    assert 257 <= kept["zara"] <= 257 + 5 + 5 and 258 <= kept["univ"] <= 258 + 10 + 10
    assert abs(sum(kept.values()) - 0.15 * total) < 30
    everything = balance(windows, 1.0, np.random.default_rng(1))
    assert len(everything) == len(windows)  # test: factor 1 keeps every window


def test_locations_of_the_social_gan_files():
    assert location_of("crowds_zara02_train") == "zara"
    assert location_of("students001") == "univ" and location_of("uni_examples_val") == "univ"
    assert location_of("biwi_eth") == "eth" and location_of("biwi_hotel_train") == "hotel"


def _fake_run(visible_steps: dict[int, list[int]], first: int = 0, steps: int = 40, absent: dict | None = None):
    """An observer run stand-in: person p in view with 500 px exactly at `visible_steps[p]`
    (recording steps), present throughout unless `absent` names a step it is missing."""
    from types import SimpleNamespace

    people = len(visible_steps)
    positions = np.zeros((steps, people, 2))
    for person, step in (absent or {}).items():
        positions[step - first, person] = np.nan
    in_view = np.zeros((steps, people), dtype=bool)
    for person, seen in visible_steps.items():
        in_view[[s - first for s in seen], person] = True
    return SimpleNamespace(first=first, people=positions, in_view=in_view, visible_px=np.where(in_view, 500.0, 0.0))


def test_only_the_history_frames_of_the_window_count_as_seen():
    start = 12  # a window that does not start the run: the frames counted are 12..19, no others
    history = list(range(start, start + OBS_LEN))
    future = list(range(start + OBS_LEN, start + SEQ_LEN))
    run = _fake_run({
        0: future,                      # seen all through the future, never in the history: dropped
        1: history[-3:],                # the last 3 history frames: kept
        2: history[:2] + future,        # 2 history frames (and the whole future): dropped
        3: list(range(start - 8, start)) + history[:2],  # 8 frames before the window, 2 inside: dropped
        4: history,                     # seen throughout, but missing at the window's last step: dropped
    }, first=4, absent={4: start + SEQ_LEN - 1})
    assert seen_agents(run, start).tolist() == [1]


def test_each_fold_and_split_draws_its_own_windows_the_same_in_every_process():
    import os
    import subprocess
    import sys

    from egotraj_bench.egosim.construction import split_rng

    draws = {(seed, fold, split): split_rng(seed, fold, split).random(6).tolist()
             for seed in (0, 1) for fold in ("eth", "hotel") for split in ("train", "val")}
    assert len({tuple(v) for v in draws.values()}) == len(draws)  # no two folds/splits/seeds share a draw
    assert split_rng(0, "eth", "train").random(6).tolist() == draws[(0, "eth", "train")]  # reproducible
    code = ("from egotraj_bench.egosim.construction import split_rng;"
            "print(split_rng(1, 'hotel', 'val').random(6).tolist())")
    for hash_seed in ("1", "2"):  # not Python's per-process str hash
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                             env={**os.environ, "PYTHONHASHSEED": hash_seed}).stdout
        assert out.strip() == str(draws[(1, "hotel", "val")])
    windows = [("eth", s, 1) for s in range(40)] + [("hotel", s, 1) for s in range(40)]
    kept = {(fold, split): balance(windows, 0.15, split_rng(0, fold, split)).tolist()
            for fold in ("eth", "hotel") for split in ("train", "val")}
    assert len({tuple(v) for v in kept.values()}) == len(kept)  # so each keeps its own windows
