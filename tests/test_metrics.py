"""Metrics against hand-computed cases, independent loops, and properties (hypothesis)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from egotraj_bench import metrics as M
from tests import metric_tester


def straight(n_steps: int = 12, dx: float = 1.0, y: float = 0.0) -> np.ndarray:
    return np.stack([dx * np.arange(1, n_steps + 1), np.full(n_steps, y)], axis=-1)


def test_hand_computed_min_ade_fde_with_scores():
    truth = straight()[None]  # [1, 12, 2]
    # candidate 0: offset by 1 m everywhere (ADE 1, FDE 1); candidate 1: exact; candidate 2: 3 m off
    cands = np.stack([truth[0] + [0, 1], truth[0], truth[0] + [3, 0]])[None]
    assert M.min_ade(cands, truth).tolist() == [0.0]
    # K=1 takes the top-scored candidate: scores favour candidate 2 (error 3 m)
    scores = np.array([[0.5, 0.1, 0.9]])
    assert M.min_ade(cands, truth, scores, k=1).tolist() == [3.0]
    # K=2 takes candidates 2 and 0: min is 1 m
    assert M.min_ade(cands, truth, scores, k=2).tolist() == [1.0]
    assert M.min_fde(cands, truth, scores, k=2).tolist() == [1.0]
    # without scores, the first K
    assert M.min_ade(cands, truth, None, k=1).tolist() == [1.0]


def test_fde_is_the_last_step_only():
    truth = straight()[None]
    cand = truth.copy()
    cand[0, -1] += [0, 2.0]
    ade, fde = M.ade_fde(cand[:, None], truth)
    assert fde[0, 0] == pytest.approx(2.0)
    assert ade[0, 0] == pytest.approx(2.0 / 12)


def test_joint_metrics_pair_rank_positions_per_scene():
    # Scene of 2 agents, K = 2. Agent a: rank-0 error 0, rank-1 error 2. Agent b: rank-0 4, rank-1 0.
    truth = np.zeros((2, 12, 2))
    cands = np.zeros((2, 2, 12, 2))
    cands[0, 1] += [2, 0]
    cands[1, 0] += [4, 0]
    sse = np.array([[0, 2]])
    # joint over ranks: rank 0 -> (0 + 4)/2 = 2, rank 1 -> (2 + 0)/2 = 1; JADE = 1
    assert M.jade(cands, truth, sse).tolist() == [1.0]
    # per-agent minADE pooled = (0 + 0) / 2 = 0: joint is never below marginal
    assert M.min_ade(cands, truth).mean() == 0.0


def test_official_joint_takes_the_min_after_summing_a_batch():
    joint = np.array([[1.0, 3.0], [3.0, 1.0], [2.0, 2.0]])
    # per-scene min: (1 + 1 + 2) / 3
    assert joint.min(axis=1).mean() == pytest.approx(4 / 3)
    # one batch: sums [6, 6] -> min 6 -> 6 / 3 = 2
    assert M.official_joint(joint, batch_size=512) == pytest.approx(2.0)
    # batches of 2: [4, 4] -> 4, then [2, 2] -> 2; (4 + 2) / 3
    assert M.official_joint(joint, batch_size=2) == pytest.approx(2.0)
    assert M.official_joint(joint, batch_size=1) == pytest.approx(4 / 3)


def test_miss_and_collisions():
    truth = np.zeros((2, 12, 2))
    cands = np.zeros((2, 1, 12, 2))
    cands[1, 0, -1] = [2.5, 0]
    assert M.miss(cands, truth).tolist() == [False, True]
    paths = np.zeros((3, 12, 2))
    paths[1] += [0.1, 0]  # within 0.2 m of agent 0 at every step
    paths[2] += [5, 0]
    sse = np.array([[0, 2], [2, 3]])
    assert M.collisions(paths, sse).tolist() == [True, True, False]
    sse_apart = np.array([[0, 1], [1, 3]])  # agents 0 and 1 in different scenes never collide
    assert M.collisions(paths, sse_apart).tolist() == [False, False, False]


def test_history_error_all_steps_and_valid_steps():
    past = np.zeros((2, 8, 2))
    noisy = np.zeros((2, 8, 2))
    noisy[0, :4] = [3, 4]  # 5 m off at 4 of 8 steps
    valid = np.ones((2, 8), bool)
    valid[0, :4] = False
    valid[1] = False
    assert M.history_error(noisy, past).tolist() == [2.5, 0.0]
    out = M.history_error(noisy, past, valid)
    assert out[0] == 0.0 and np.isnan(out[1])


def test_accumulator_pools_over_agents_not_scenes_and_merges():
    rng = np.random.default_rng(0)
    counts = np.array([1, 3, 2])
    n = counts.sum()
    ends = np.cumsum(counts)
    sse = np.stack([ends - counts, ends], 1)
    cands, truth = rng.normal(size=(n, 20, 12, 2)), rng.normal(size=(n, 12, 2))
    scores = rng.normal(size=(n, 20))
    hist = rng.normal(size=(n, 8, 2))
    valid = np.ones((n, 8), bool)
    valid[[1, 4], 0] = False  # rows 1 and 4 have one invalid step: the incomplete rows
    kw = dict(is_ego=np.array([0, 0, 0, 1, 0, 1], bool), history=hist, past=hist, valid=valid)
    whole = M.MetricAccumulator()
    whole.update(cands, scores, truth, sse, **kw)
    out = whole.compute()
    per_agent = M.min_ade(cands, truth, scores, k=5)
    assert out["minADE@5"] == pytest.approx(per_agent.mean())
    assert out["scene/minADE@5"] == pytest.approx(np.mean([per_agent[0], per_agent[1:4].mean(), per_agent[4:].mean()]))
    assert out["nonego/minADE@5"] == pytest.approx(per_agent[[0, 1, 2, 4]].mean())
    assert out["incomplete/minADE@5"] == pytest.approx(per_agent[[1, 4]].mean())
    assert out["JADE@20"] == pytest.approx(M.jade(cands, truth, sse, scores, 20).mean())
    assert out["history_error"] == 0.0
    # the same data in two batches, merged, gives the same numbers
    first, second = M.MetricAccumulator(), M.MetricAccumulator()
    first.update(cands[:1], scores[:1], truth[:1], sse[:1], **{k: v[:1] for k, v in kw.items()})
    second.update(cands[1:], scores[1:], truth[1:], sse[1:] - 1, **{k: v[1:] for k, v in kw.items()})
    merged = first.merge(second).compute()
    for key, value in out.items():
        assert merged[key] == pytest.approx(value, nan_ok=True), key


def test_strata_pool_rows_per_label():
    acc = M.MetricAccumulator((1,))
    truth = np.zeros((3, 12, 2))
    cands = np.zeros((3, 1, 12, 2))
    cands[:, 0] += np.array([[1, 0], [2, 0], [4, 0]])[:, None]
    hist = np.zeros((3, 8, 2))
    acc.update(cands, None, truth, np.array([[0, 3]]), is_ego=np.zeros(3, bool), history=hist, past=hist,
               valid=np.ones((3, 8), bool))
    strata = acc.compute_strata({"occluded": np.array([True, False, True])})
    assert strata["occluded=yes"] == {"minADE@1": 2.5, "minFDE@1": 2.5, "num_agents": 2}
    assert strata["occluded=no"]["minADE@1"] == 2.0


def test_strata_bins():
    assert M.bin_labels("occluded", np.array([0, 1, 2, 3, 5, 6, 8])).tolist() == ["0", "1-2", "1-2", "3-5", "3-5", "6+", "6+"]
    assert M.bin_labels("loc_error", np.array([0.1, 0.3, 0.99, 1.0, 7.0])).tolist() == [
        "0-0.25m", "0.25-0.5m", "0.5-1m", "1-2m", "2m+"]
    assert M.bin_labels("id_switch", np.array([True, False])).tolist() == ["yes", "no"]


# ------------------------------------------------------------------------ properties
finite = st.floats(-50, 50, allow_nan=False, width=32)


@st.composite
def problems(draw):
    n = draw(st.integers(1, 5))
    k = draw(st.integers(1, 6))
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, k, 12, 2)) * 3, rng.normal(size=(n, 12, 2)) * 3, rng.normal(size=(n, k))


@settings(max_examples=60, deadline=None)
@given(problems(), st.floats(0, 2 * np.pi), finite, finite)
def test_invariant_to_common_rotation_and_translation(problem, angle, tx, ty):
    cands, truth, scores = problem
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    shift = np.array([tx, ty])
    moved_c, moved_t = cands @ rot.T + shift, truth @ rot.T + shift
    k = cands.shape[1]
    np.testing.assert_allclose(M.min_ade(moved_c, moved_t, scores, k), M.min_ade(cands, truth, scores, k), atol=1e-6)
    np.testing.assert_allclose(M.min_fde(moved_c, moved_t, scores, 1), M.min_fde(cands, truth, scores, 1), atol=1e-6)


@settings(max_examples=60, deadline=None)
@given(problems())
def test_min_ade_non_increasing_in_k(problem):
    cands, truth, scores = problem
    values = [M.min_ade(cands, truth, scores, k) for k in range(1, cands.shape[1] + 1)]
    for smaller, larger in zip(values, values[1:], strict=False):
        assert (larger <= smaller + 1e-12).all()


@settings(max_examples=40, deadline=None)
@given(problems())
def test_k1_with_one_candidate_is_ade(problem):
    cands, truth, _ = problem
    one = cands[:, :1]
    ade = np.array([np.mean([np.hypot(*(one[i, 0, t] - truth[i, t])) for t in range(12)]) for i in range(len(truth))])
    np.testing.assert_allclose(M.min_ade(one, truth, None, 1), ade, rtol=1e-9)


@settings(max_examples=40, deadline=None)
@given(problems())
def test_rank_candidates_matches_a_sort_loop(problem):
    cands, _, scores = problem
    k = cands.shape[1]
    ranked = M.rank_candidates(cands, scores, k)
    for i in range(len(cands)):
        order = sorted(range(k), key=lambda j: -scores[i, j])
        np.testing.assert_array_equal(ranked[i], cands[i, order])


# --------------------------------------------------- shared metric test (metric_tester.py)
@pytest.mark.parametrize("options", [
    {"seed": 0},
    {"seed": 1, "scores": False},
    {"seed": 2, "tied_scores": True, "predicted_history": True},
    {"seed": 3, "num_scenes": 1, "k": 3},
])
@pytest.mark.parametrize("k_list", [(1, 3, 5), (2,)])
def test_every_metric_matches_its_reference_loop(options, k_list):
    split = metric_tester.random_split(**options)
    if max(k_list) <= split.trajectories.shape[1]:
        metric_tester.check_against_reference(split, k_list)


@pytest.mark.parametrize("cuts", [(1,), (2, 3), (1, 2, 3, 4, 5, 6)])
def test_metrics_do_not_depend_on_how_the_split_is_batched(cuts):
    split = metric_tester.random_split(seed=4, predicted_history=True)
    metric_tester.check_batch_split_invariance(split, (1, 3, 5), cuts)


def test_a_metric_without_a_reference_fails_the_shared_test(monkeypatch):
    compute = M.MetricAccumulator.compute
    monkeypatch.setattr(M.MetricAccumulator, "compute", lambda self: {**compute(self), "new_metric": 0.0})
    with pytest.raises(AssertionError, match="without a reference loop.*new_metric"):
        metric_tester.check_against_reference(metric_tester.random_split(seed=0), (1,))


# ------------------------------------------------------------ boundaries and edge cases
def test_miss_is_strictly_beyond_the_threshold_of_the_best_scored_k():
    """2.0 m exactly is a hit (> not >=); `miss` ranks by the scores and keeps K of them."""
    truth = np.zeros((1, 12, 2))
    cands = np.zeros((1, 3, 12, 2))
    cands[0, 0, -1] = [2.0, 0]  # exactly at the threshold
    cands[0, 1, -1] = [9.0, 0]
    cands[0, 2, -1] = [0.5, 0]
    assert M.miss(cands[:, :1], truth).tolist() == [False]
    scores = np.array([[0.0, 2.0, 1.0]])  # best-scored first: candidates 1 (9 m), 2, 0
    assert M.miss(cands, truth, scores, k=1).tolist() == [True]
    assert M.miss(cands, truth, scores, k=2).tolist() == [False]
    assert M.miss(cands, truth, None, k=2).tolist() == [False]
    assert M.miss(cands[:, 1:2], truth).tolist() == [True]
    acc = M.MetricAccumulator((1,))
    hist = np.zeros((1, 8, 2))
    acc.update(cands[:, :1], None, truth, np.array([[0, 1]]), is_ego=np.zeros(1, bool), history=hist,
               past=hist, valid=np.ones((1, 8), bool))
    assert acc.compute()["MR@1"] == 0.0


def test_collisions_are_strictly_closer_than_the_radius_and_boolean():
    paths = np.zeros((3, 12, 2))
    paths[1] += [M.COLLISION_RADIUS, 0]  # exactly 0.2 m apart: not a collision
    paths[2] += [0.0, 0.19]  # 0.19 m from agent 0
    sse = np.array([[0, 2], [2, 3]])
    hit = M.collisions(paths, sse)
    assert hit.dtype == bool and hit.tolist() == [False, False, False]
    assert M.collisions(paths, np.array([[0, 3]])).tolist() == [True, False, True]


def test_history_error_over_one_valid_step():
    past = np.zeros((2, 8, 2))
    noisy = np.zeros((2, 8, 2))
    noisy[:, 3] = [3, 4]
    valid = np.zeros((2, 8), bool)
    valid[0, 3] = True  # the only valid step is 5 m off
    valid[1, 3:5] = True  # 5 m and 0 m
    assert M.history_error(noisy, past, valid).tolist() == [5.0, 2.5]


def test_undefined_metrics_are_nan_without_warnings():
    """All rows ego, no valid step, no scene: NaN where a metric has no rows, and no
    numpy 'mean of empty slice' warning on the way."""
    import warnings

    acc = M.MetricAccumulator((1,))
    hist = np.zeros((2, 8, 2))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        acc.update(np.zeros((2, 1, 12, 2)), None, np.zeros((2, 12, 2)), np.array([[0, 2]]),
                   is_ego=np.ones(2, bool), history=hist, past=hist, valid=np.zeros((2, 8), bool))
        out = acc.compute()
        assert np.isnan(M.official_joint(np.zeros((0, 3))))
    assert np.isnan(out["nonego/minADE@1"]) and np.isnan(out["nonego/history_error"])
    assert np.isnan(out["history_error_valid"]) and out["minADE@1"] == 0.0


def test_is_ego_given_as_zero_one_integers_counts_as_flags():
    acc = M.MetricAccumulator((1,))
    cands = np.zeros((3, 1, 12, 2))
    cands[:, 0] += np.array([[1, 0], [2, 0], [4, 0]])[:, None]
    hist = np.zeros((3, 8, 2))
    acc.update(cands, None, np.zeros((3, 12, 2)), np.array([[0, 3]]), is_ego=np.array([0, 1, 0]),
               history=hist, past=hist, valid=np.ones((3, 8), bool))
    assert acc.compute()["nonego/minADE@1"] == 2.5  # rows 0 and 2


def test_unsigned_scores_rank_like_their_values():
    """uint8 scores negated without the float cast would wrap around (-1 -> 255)."""
    cands = np.arange(3, dtype=float)[None, :, None, None] * np.ones((1, 3, 12, 2))
    ranked = M.rank_candidates(cands, np.array([[1, 3, 2]], dtype=np.uint8), 2)
    assert ranked[0, :, 0, 0].tolist() == [1.0, 2.0]
    with pytest.raises(ValueError, match="asked for K=4 but the prediction has only 3 candidates"):
        M.rank_candidates(cands, None, 4)


def test_strata_labels_named_default_string_and_below_the_first_edge():
    # `loc_error` has its own edges; an unknown float label the default ones
    assert M.bin_labels("loc_error", np.array([0.3])).tolist() == ["0.25-0.5m"]
    assert M.bin_labels("other", np.array([0.3, 1.5, 9.0])).tolist() == ["0-0.5m", "1-2m", "5m+"]
    assert M.bin_labels("other", np.array([-0.1])).tolist() == ["0-0.5m"]  # clipped into the first bin
    assert M.bin_labels("who", np.array(["a", "b"])).tolist() == ["a", "b"]
    acc = M.MetricAccumulator((1,))
    hist = np.zeros((2, 8, 2))
    acc.update(np.zeros((2, 1, 12, 2)), None, np.zeros((2, 12, 2)), np.array([[0, 2]]), is_ego=np.zeros(2, bool),
               history=hist, past=hist, valid=np.ones((2, 8), bool))
    assert set(acc.compute_strata({"loc_error": np.array([0.3, 0.1])})) == {"loc_error=0.25-0.5m",
                                                                             "loc_error=0-0.25m"}
    with pytest.raises(ValueError, match=r"^stratum 'loc_error' has 3 rows, the split has 2$"):
        acc.compute_strata({"loc_error": np.array([0.3, 0.1, 0.2])})


def test_merge_into_an_empty_accumulator_and_refuses_other_k_lists():
    hist = np.zeros((2, 8, 2))
    cands = np.random.default_rng(1).normal(size=(2, 2, 12, 2))
    one = M.MetricAccumulator((1, 2))
    one.update(cands, None, np.zeros((2, 12, 2)), np.array([[0, 1], [1, 2]]), is_ego=np.zeros(2, bool),
               history=hist, past=hist, valid=np.tile(np.arange(8) > 0, (2, 1)))  # one invalid step per row: no NaN to compare
    assert M.MetricAccumulator((1, 2)).merge(one).compute() == one.compute()
    with pytest.raises(ValueError, match=r"^cannot merge accumulators with different K lists$"):
        one.merge(M.MetricAccumulator((1,)))


def test_scene_groups_with_gaps_average_only_present_groups():
    assert M._group_mean(np.array([1.0, 3.0, 5.0]), np.array([0, 0, 2])).tolist() == [2.0, 5.0]


def test_rows_without_a_noise_label_are_in_no_stratum():
    """Issue 38.5: a NaN `loc_error` is unknown, not "2m+" (searchsorted sorts NaN last)."""
    acc = M.MetricAccumulator((1,))
    hist = np.zeros((3, 8, 2))
    future = np.zeros((3, 12, 2))
    future[:, :, 0] = np.array([1.0, 2.0, 4.0])[:, None]  # minADE@1 of each row: 1, 2 and 4 m
    acc.update(np.zeros((3, 1, 12, 2)), None, future, np.array([[0, 3]]), is_ego=np.zeros(3, bool),
               history=hist, past=hist, valid=np.ones((3, 8), bool))
    strata = acc.compute_strata({"loc_error": np.array([0.1, np.nan, 3.0])})
    assert strata == {"loc_error=0-0.25m": {"minADE@1": 1.0, "minFDE@1": 1.0, "num_agents": 1},
                      "loc_error=2m+": {"minADE@1": 4.0, "minFDE@1": 4.0, "num_agents": 1}}
    assert acc.compute_strata({"loc_error": np.full(3, np.nan)}) == {}
