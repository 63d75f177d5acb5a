"""The findings section (`leaderboard/findings.py`): each verdict against hand-made records
whose per-agent errors make the right answer obvious."""

from __future__ import annotations

import numpy as np
import pytest
from egotraj_bench.leaderboard import findings, long_frame, render

from egotraj_bench.records import write_per_agent, write_record
from tests.test_leaderboard import make_record

EGO = "EgoSim-ETH-v1"
FOLDS = [f"EgoSim-ETH-{fold}-v1" for fold in ("ETH", "Hotel", "Univ", "Zara1", "Zara2")]
AGENTS = 30


def put(folder, predictor, benchmark, ade20, ade1=None, seed=0, suite=EGO, budget=None, training=None):
    """A record with per-agent minADE@1/@20 (arrays, one value per agent) beside it."""
    ade20 = np.asarray(ade20, dtype=np.float64)
    ade1 = ade20 * 2 if ade1 is None else np.asarray(ade1, dtype=np.float64)
    record = make_record(predictor, benchmark, float(ade20.mean()), seed=seed, agents=len(ade20), budget=budget,
                         **{"minADE@1": float(ade1.mean())})
    record["suite"] = suite
    if training is not None:
        record["training"] = training
    path = folder / benchmark / predictor / f"test-seed{seed}.json"
    record["per_agent"] = write_per_agent({"minADE@20": ade20, "minFDE@20": 2 * ade20, "minADE@1": ade1,
                                           "minFDE@1": 2 * ade1}, path)
    write_record(record, path)


def errors(offset: float, fold: int) -> np.ndarray:
    return np.linspace(0.5, 1.5, AGENTS) + 0.1 * fold + offset


def verdicts(folder) -> dict[str, str]:
    return {f.claim.split(" (")[0].split(":")[0]: f.verdict for f in findings.findings(long_frame(folder))}


def test_a_uniform_gain_is_confirmed_and_a_uniform_loss_refuted(tmp_path):
    for i, bench in enumerate(FOLDS):
        put(tmp_path, "moflow", bench, errors(0.0, i))
        put(tmp_path, "biflow", bench, errors(-0.1, i))       # 0.1 m better on every agent
        put(tmp_path, "vrnn", bench, errors(0.5, i))
        put(tmp_path, "vrnn+cofe", bench, errors(0.7, i))     # CoFE 0.2 m worse on every agent
    found = verdicts(tmp_path)
    assert found["BiFlow beats MoFlow on average"] == "confirmed"
    assert found["BiFlow is the best method on average"] == "confirmed"
    assert found["CoFE helps vrnn"] == "refuted"
    assert found["CoFE helps sgnet"] == "not measured"
    text = {f.claim: f.ours for f in findings.findings(long_frame(tmp_path))}
    assert "BiFlow is the best method on average (EgoSim-ETH-v1 AVG minADE@20)" in text  # all 4 ranked: no scope
    best = next(ours for claim, ours in text.items() if claim.startswith("BiFlow is the best"))
    assert best.startswith("BiFlow ranks 1 of 4 with 1.100 (1); runner-up: moflow 1.200 (1); BiFlow - moflow")
    assert any(f"paired, fold average over {AGENTS * 5} agents and 1/1 seed (agents resampled, one training "
               "run per side) -0.100 [-0.100, -0.100]" in ours
               for ours in text.values())


def test_the_best_method_claim_says_how_many_methods_it_ranks(tmp_path):
    """SGNet has two folds only: no AVG, so BiFlow ranks first of the two with one; the
    claim says that two of the three methods on the suite were ranked."""
    for i, bench in enumerate(FOLDS):
        put(tmp_path, "moflow", bench, errors(0.0, i))
        put(tmp_path, "biflow", bench, errors(-0.1, i))
    for i, bench in enumerate(FOLDS[:2]):
        put(tmp_path, "sgnet", bench, errors(-0.5, i))  # better, but not on every fold yet
    claims = [f.claim for f in findings.findings(long_frame(tmp_path)) if f.claim.startswith("BiFlow is the best")]
    assert claims == ["BiFlow is the best method on average (EgoSim-ETH-v1 AVG minADE@20; 2 of 3 methods with a full AVG)"]


def test_noise_around_zero_is_not_significant_and_missing_files_are_never_confirmed(tmp_path):
    rng = np.random.default_rng(0)
    for i, bench in enumerate(FOLDS):
        base = errors(0.0, i)
        put(tmp_path, "moflow", bench, base)
        put(tmp_path, "biflow", bench, base + rng.normal(0, 0.2, AGENTS) - 0.001)
    assert verdicts(tmp_path)["BiFlow beats MoFlow on average"] == "not significant"
    # without per-agent files: an AVG gap alone is never enough for a verdict
    bare = tmp_path / "bare"
    for i, bench in enumerate(FOLDS):
        for name, offset in (("moflow", 0.0), ("biflow", -0.3)):
            record = make_record(name, bench, float(errors(offset, i).mean()), agents=AGENTS)
            record["suite"] = EGO
            write_record(record, bare / bench / name / "test-seed0.json")
    assert verdicts(bare)["BiFlow beats MoFlow on average"] == "not significant"


def test_the_small_k_gain_is_the_difference_of_relative_gains():
    """Hand-computed: MoFlow 2.0 -> BiFlow 1.0 at K = 1 (50%), 1.0 -> 0.9 at K = 20 (10%)."""
    ones = np.ones(20)
    diff, low, high = findings.gain_difference([2 * ones], [ones], [ones], [0.9 * ones])
    assert (diff, low, high) == pytest.approx((0.4, 0.4, 0.4))


def test_the_small_k_gain_is_taken_on_the_fold_average_like_its_claim():
    """Fold 1 (10 agents): MoFlow 2.0 -> BiFlow 1.0 at K = 1; fold 2 (1000 agents): 2.0 -> 2.0.
    K = 20 is 1.0 -> 1.0 everywhere. The AVG the claim states: MoFlow 2.0, BiFlow 1.5 at K = 1,
    a 25% gain; pooled over agents it would be (2.0 - 1.99) / 2.0 = 0.5%."""
    few, many = np.ones(10), np.ones(1000)
    diff, low, high = findings.gain_difference([2 * few, 2 * many], [few, 2 * many], [few, many], [few, many])
    assert (diff, low, high) == pytest.approx((0.25, 0.25, 0.25))


def test_the_small_k_gain_draws_each_predictors_seeds_once_for_both_k():
    """BiFlow's two runs: one 50% better than MoFlow at both K, one no better. The gain gap
    (K=1 minus K=20) is 0 in every draw when a run's K = 1 and K = 20 errors are drawn
    together, as they must be (they are one trained model); drawn apart it would spread."""
    ones = np.ones(50)
    runs_1, runs_20 = np.stack([ones, 2 * ones]), np.stack([0.5 * ones, ones])
    diff, low, high = findings.gain_difference([2 * ones], [runs_1], [ones], [runs_20])
    assert (diff, low, high) == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    from egotraj_bench.leaderboard.significance import CompareError

    with pytest.raises(CompareError, match="share one seed draw"):  # one set of runs cannot hold 2 and 3 seeds
        findings.gain_difference([2 * ones], [runs_1], [ones], [np.stack([ones, ones, ones])])


def test_small_k_verdict_follows_the_interval(tmp_path):
    for i, bench in enumerate(FOLDS):
        m20 = errors(0.0, i)
        put(tmp_path, "moflow", bench, m20, ade1=3 * m20)
        put(tmp_path, "biflow", bench, 0.95 * m20, ade1=2 * m20)   # 5% at K=20, 33% at K=1
    assert verdicts(tmp_path)["BiFlow's gain over MoFlow is largest at small K"] == "confirmed"


def test_degradation_compares_the_same_fold_name_clean_and_ego(tmp_path):
    for i, fold in enumerate(("ETH", "Hotel", "Univ", "Zara1", "Zara2")):
        put(tmp_path, "cv", f"ETH-UCY-{fold}-v0", errors(0.0, i), suite="ETH-UCY-v0")
        put(tmp_path, "cv", f"EgoSim-ETH-{fold}-v1", errors(0.4, i))
        put(tmp_path, "biflow", f"EgoSim-ETH-{fold}-v1", errors(0.1, i))
    put(tmp_path, "biflow", "ETH-UCY-Hotel-v0", errors(0.5, 1), suite="ETH-UCY-v0")  # better under noise
    found = {f.claim.split(" (")[0]: f for f in findings.findings(long_frame(tmp_path))}
    claim = found["Ego-view noise degrades every predictor"]
    assert claim.verdict == "not significant"  # cv worse on 5/5, biflow better on its 1 fold
    assert "cv x" in claim.ours and "(5/5 folds worse)" in claim.ours and "(0/1 folds worse)" in claim.ours
    assert "predictors compared" not in claim.claim  # both of the ego-view predictors have a clean row


def test_degradation_compares_a_learned_predictor_only_at_one_budget(tmp_path):
    """BiFlow clean with the short `cpu` schedule, ego-view with the converged one: a ratio
    would blend the schedule into the noise, so it is left out and said."""
    for i, fold in enumerate(("ETH", "Hotel", "Univ", "Zara1", "Zara2")):
        put(tmp_path, "cv", f"ETH-UCY-{fold}-v0", errors(0.0, i), suite="ETH-UCY-v0")
        put(tmp_path, "cv", f"EgoSim-ETH-{fold}-v1", errors(0.4, i))
        put(tmp_path, "biflow", f"EgoSim-ETH-{fold}-v1", errors(0.5, i), budget="cpu-converged")
    put(tmp_path, "biflow", "ETH-UCY-Hotel-v0", errors(0.0, 1), suite="ETH-UCY-v0", budget="cpu")
    found = {f.claim.split(" (")[0]: f for f in findings.findings(long_frame(tmp_path))}
    claim = found["Ego-view noise degrades every predictor"]
    assert claim.verdict == "confirmed" and "cv x" in claim.ours and "biflow x" not in claim.ours
    assert claim.ours.endswith("not compared, trained with another budget on one side: biflow")
    assert claim.claim.endswith("; 1 of 2 predictors compared)")  # the confirmation is cv's alone, and says so


def test_degradation_takes_the_clean_setting_that_matches_the_ego_view_budget(tmp_path):
    """Part-way through the run, BiFlow has two clean records of the old `cpu` schedule (Hotel,
    Zara1) and one of the converged one (ETH). The comparison must use the converged one, the
    ego-view side's budget, not the setting with more records (and call BiFlow incomparable)."""
    for i, fold in enumerate(("ETH", "Hotel", "Univ", "Zara1", "Zara2")):
        put(tmp_path, "biflow", f"EgoSim-ETH-{fold}-v1", errors(0.5, i), budget="cpu-converged")
    put(tmp_path, "biflow", "ETH-UCY-Hotel-v0", errors(0.9, 1), suite="ETH-UCY-v0", budget="cpu")
    put(tmp_path, "biflow", "ETH-UCY-Zara1-v0", errors(0.9, 3), suite="ETH-UCY-v0", budget="cpu")
    put(tmp_path, "biflow", "ETH-UCY-ETH-v0", errors(0.0, 0), suite="ETH-UCY-v0", budget="cpu-converged")
    found = {f.claim.split(" (")[0]: f for f in findings.findings(long_frame(tmp_path))}
    claim = found["Ego-view noise degrades every predictor"]
    assert "not compared" not in claim.ours
    ratio = (errors(0.5, 0).mean()) / errors(0.0, 0).mean()          # ETH only: 1.5 / 1.0
    assert f"biflow x{ratio:.2f} (1/1 folds worse)" in claim.ours
    assert claim.verdict == "confirmed"


def test_degradation_marks_clean_records_kept_from_their_first_patience_window(tmp_path):
    """VRNN's clean Hotel run kept epoch 2 of 8: its clean error is likely too high and its
    ratio too low. The finding and the table say so for that cell only."""
    from egotraj_bench.leaderboard.tables import degradation_table

    early, late = ({"stopped_early": True, "epochs_run": 8, "best_epoch": 2},
                   {"stopped_early": True, "epochs_run": 20, "best_epoch": 14})
    for i, fold in enumerate(("ETH", "Hotel")):
        put(tmp_path, "vrnn", f"ETH-UCY-{fold}-v0", errors(0.0, i), suite="ETH-UCY-v0", budget="cpu-converged",
            training=early if fold == "Hotel" else late)
        put(tmp_path, "vrnn", f"EgoSim-ETH-{fold}-v1", errors(0.4, i), budget="cpu-converged", training=late)
    long = long_frame(tmp_path)
    claim = {f.claim.split(" (")[0]: f for f in findings.findings(long)}["Ego-view noise degrades every predictor"]
    assert claim.ours.endswith("paired test; the clean record kept one of its first 6 epochs, so the ratio may be "
                               "low: vrnn Hotel")
    table = degradation_table(long)
    row = next(line for line in table.splitlines() if line.startswith("| vrnn"))
    assert "| 1.00 → 1.40 ×1.4" in row and "| 1.10† → 1.50 ×1.4" in row  # ETH unmarked, Hotel marked
    assert table.endswith("†: the clean record kept one of its first 6 epochs (stopped at the first chance "
                          "patience gave, RUNS.md), so its error may be high and the ratio low.")


def test_the_leaderboard_has_the_findings_section(tmp_path):
    for i, bench in enumerate(FOLDS):
        put(tmp_path, "moflow", bench, errors(0.0, i))
        put(tmp_path, "biflow", bench, errors(-0.1, i))
    text = render(long_frame(tmp_path))
    assert "## Findings: the paper's claims, measured here" in text
    assert "| BiFlow beats MoFlow on average" in text and "**confirmed**" in text


def test_an_avg_claim_is_tested_on_the_fold_average_not_on_agents_pooled(tmp_path):
    """CoFE 0.3 m better on four small folds and 0.05 m worse on one huge fold: the AVG the
    tables print is better (mean over folds -0.23 m) while a mean pooled over agents would be
    worse. The verdict follows the AVG, the claim's own number."""
    sizes = [AGENTS, AGENTS, 3000, AGENTS, AGENTS]
    for i, (bench, n) in enumerate(zip(FOLDS, sizes, strict=True)):
        base = np.linspace(0.5, 1.5, n) + 0.1 * i
        put(tmp_path, "tutr", bench, base)
        put(tmp_path, "tutr+cofe", bench, base + (0.05 if n > AGENTS else -0.3))
    pooled = (4 * AGENTS * -0.3 + 3000 * 0.05) / (4 * AGENTS + 3000)
    assert pooled > 0  # the other estimand would say CoFE hurts
    found = {f.claim.split(":")[0]: f for f in findings.findings(long_frame(tmp_path))}["CoFE helps tutr (end-to-end baseline)"]
    assert found.verdict == "confirmed"
    assert "fold average over 3120 agents and 1/1 seed (agents resampled, one training run per side) " \
        "-0.230 [-0.230, -0.230]" in found.ours


def _scipy_paired_interval(a, b):
    """The plain paired percentile bootstrap of mean(a - b), as scipy computes it."""
    from scipy.stats import bootstrap

    result = bootstrap((a, b), lambda x, y, axis=-1: np.mean(x - y, axis=axis), paired=True, vectorized=True,
                       n_resamples=2000, method="percentile", random_state=np.random.default_rng(0))
    return float(np.mean(a - b)), float(result.confidence_interval.low), float(result.confidence_interval.high)


def test_the_fold_average_interval_weighs_folds_equally_and_covers_its_estimate():
    from egotraj_bench.leaderboard.significance import CompareError, fold_average_interval

    rng = np.random.default_rng(1)
    small, big = rng.normal(-1.0, 0.5, 50), rng.normal(1.0, 0.5, 5000)
    diff, low, high = fold_average_interval([small, big], [np.zeros(50), np.zeros(5000)])
    assert diff == pytest.approx((small.mean() + big.mean()) / 2)  # not the pooled mean (~ +0.98)
    # the small fold dominates the spread: its mean's std is 0.5 / sqrt(50) / 2 per fold weight
    assert low < diff < high and (high - low) == pytest.approx(2 * 1.96 * 0.5 / np.sqrt(50) / 2, rel=0.15)
    one = rng.normal(0.2, 1.0, 400)  # one fold: the plain paired bootstrap's estimand
    ours, theirs = fold_average_interval([one], [np.zeros(400)]), _scipy_paired_interval(one, np.zeros(400))
    assert ours[0] == pytest.approx(theirs[0]) and np.allclose(ours[1:], theirs[1:], atol=0.02)
    with pytest.raises(CompareError):
        fold_average_interval([one], [np.zeros(399)])


def test_seeds_are_resampled_so_one_lucky_run_cannot_carry_a_verdict():
    """A's two training runs are 1 m better and 1 m worse than B on every agent: their mean
    ties B exactly, so agents alone give the zero-width interval [0, 0]. Drawing A's seeds
    with replacement gives a seed mean of -1, 0 or +1 m with probability 1/4, 1/2, 1/4, so the
    95% interval is exactly [-1, +1]: a tie that admits either sign."""
    from egotraj_bench.leaderboard.significance import fold_average_interval

    base = np.linspace(0.5, 1.5, 200)
    a = np.stack([base - 1.0, base + 1.0])
    assert fold_average_interval([a.mean(axis=0)], [base]) == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    assert fold_average_interval([a], [base]) == pytest.approx((0.0, -1.0, 1.0), abs=1e-12)
    # the same on B's side, and with B's seeds identical nothing changes
    assert fold_average_interval([base], [a]) == pytest.approx((0.0, -1.0, 1.0), abs=1e-12)
    assert fold_average_interval([a], [np.stack([base, base, base])]) == pytest.approx((0.0, -1.0, 1.0), abs=1e-12)


def test_a_finding_on_three_seeds_says_so_and_widens_with_their_spread(tmp_path):
    """BiFlow 0.1 m better than MoFlow on every agent in seed mean, but its three runs spread
    by +-0.3 m: agents alone would confirm; with the seeds resampled it is not significant."""
    for i, bench in enumerate(FOLDS):
        for seed, shift in enumerate((-0.4, -0.1, 0.2)):
            put(tmp_path, "biflow", bench, errors(shift, i), seed=seed)
            put(tmp_path, "moflow", bench, errors(0.0, i), seed=seed)
    found = {f.claim.split(" (")[0]: f for f in findings.findings(long_frame(tmp_path))}
    claim = found["BiFlow beats MoFlow on average"]
    # per-seed AVGs 0.8, 1.1, 1.4 (mean 1.1, sample std 0.3); MoFlow's three runs are alike at 1.2
    assert claim.ours.startswith("AVG 1.100 ± 0.300 (3) vs 1.200 ± 0.000 (3) (-8.3%)")
    assert "3/3 seeds (seeds and agents resampled) -0.100 [" in claim.ours
    low, high = (float(x) for x in claim.ours.split("[")[1].split("]")[0].split(", "))
    # five folds, each drawing its own three seeds: the AVG's seed part has std 0.245/sqrt(3)/sqrt(5)
    assert low < -0.1 < high and low < -0.15 and high > 0 and claim.verdict == "not significant"


PAPER_AVG = {"vrnn": 1.51, "vrnn+cofe": 1.31, "ac-vrnn": 1.49, "ac-vrnn+cofe": 1.30, "sgnet": 1.00,
             "sgnet+cofe": 0.82, "tutr": 0.98, "tutr+cofe": 0.85, "moflow": 0.67, "moflow+cofe": 0.69,
             "biflow": 0.60}  # Table II, T2FPV-ETH AVG minADE@20


def ranking_finding(folder, ours: dict[str, float]):
    for predictor, value in ours.items():
        for bench in FOLDS:
            put(folder, predictor, bench, np.full(AGENTS, value))
    return next(f for f in findings.findings(long_frame(folder)) if f.claim.startswith("Methods rank"))


def test_the_ranking_agrees_when_our_order_is_the_papers(tmp_path):
    found = ranking_finding(tmp_path, {name: value + 0.5 for name, value in PAPER_AVG.items()})
    assert found.verdict == "confirmed"
    assert found.ours.startswith("tau 1.00 (p < 0.001) over 11 methods")  # exact p: 2 / 11! = 5e-8, not "p 0.000"


def test_the_ranking_names_the_method_that_moved_most(tmp_path):
    """vrnn, last in the paper, first here: 10 of the 55 pairs turn, tau = (45 - 10) / 55 = 0.64."""
    found = ranking_finding(tmp_path, {**PAPER_AVG, "vrnn": 0.10})
    assert found.verdict == "confirmed"
    assert found.ours.startswith("tau 0.64 (p ") and "largest disagreement: vrnn, rank 1 here vs 11 in the paper" \
        in found.ours


def test_a_reversed_ranking_is_refuted_and_three_methods_decide_nothing(tmp_path):
    assert ranking_finding(tmp_path / "reversed", {name: 3 - value for name, value in PAPER_AVG.items()}).verdict \
        == "refuted"
    three = ranking_finding(tmp_path / "three", {name: PAPER_AVG[name] for name in ("biflow", "moflow", "vrnn")})
    assert three.verdict == "not significant" and three.ours.startswith("tau 1.00 (p 0.333) over 3 methods")


def test_each_ablation_step_is_paired_with_the_one_before_it_at_k_1(tmp_path):
    """Table III on EgoSim-Crowd-v1: social interaction 0.2 m better on every agent (confirmed),
    EgoAnchor 0.1 m worse (refuted), the shared encoder noise with mean 0 (not significant)."""
    crowd, base = "EgoSim-Crowd-v1", np.linspace(1.0, 3.0, AGENTS)
    noise = np.random.default_rng(0).normal(0, 0.2, AGENTS)
    for name, ade1 in (("moflow", base + 0.3), ("biflow-si", base + 0.1), ("biflow-si-ea", base + 0.2),
                       ("biflow", base + 0.2 + noise - noise.mean())):
        put(tmp_path / "ablation", name, crowd, ade1 / 2, ade1=ade1, suite=None)
    main = tmp_path / "main"
    put(main, "cv", crowd, base, suite=None)  # the main folder: no ablation rows, so no ablation claims
    assert findings.findings(long_frame(main)) == []
    found = findings.findings(long_frame(main), [long_frame(tmp_path / "ablation")])
    assert [(f.claim, f.verdict) for f in found] == [
        ("Adding social interaction helps (Table III: biflow-si < moflow, EgoSim-Crowd-v1 minADE@1)", "confirmed"),
        ("Adding EgoAnchor helps (Table III: biflow-si-ea < biflow-si, EgoSim-Crowd-v1 minADE@1)", "refuted"),
        ("Adding the shared encoder helps (Table III: biflow < biflow-si-ea, EgoSim-Crowd-v1 minADE@1)",
         "not significant")]
    mean = base.mean()
    assert found[0].ours == (f"EgoSim-Crowd-v1: {mean + 0.1:.3f} vs {mean + 0.3:.3f} "
                             f"({((mean + 0.1) / (mean + 0.3) - 1) * 100:+.1f}%); paired, fold average over "
                             f"{AGENTS} agents and 1/1 seed (agents resampled, one training run per side) "
                             "-0.200 [-0.200, -0.200] m")
    assert found[0].paper == "EgoTraj-TBD minADE@1 0.76 vs 0.84 (-10%)"  # Table III, K = 1
    assert found[2].paper == "EgoTraj-TBD minADE@1 0.70 vs 0.73 (-4%)"
    both = long_frame(tmp_path / "ablation")  # rows in the main records and a section: each claim once
    assert [f.claim for f in findings.findings(both, [both])] == [f.claim for f in found]
    # one of the four rows missing: no ablation claim rather than a step over a gap
    (tmp_path / "ablation" / crowd / "biflow-si" / "test-seed0.json").unlink()
    assert findings.findings(long_frame(main), [long_frame(tmp_path / "ablation")]) == []
