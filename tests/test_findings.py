"""The findings section (`leaderboard/findings.py`): each verdict against hand-made records
whose per-agent errors (and row kinds) make the right answer obvious."""

from __future__ import annotations

import numpy as np
import pytest
from egotraj_bench.leaderboard import findings, long_frame, render

from egotraj_bench import rows
from egotraj_bench.records import write_per_agent, write_record
from tests.test_leaderboard import make_record

EGO = "EgoSim-ETH-v1"
CROWD = "EgoSim-Crowd-v1"
FOLD_NAMES = ("ETH", "Hotel", "Univ", "Zara1", "Zara2")
FOLDS = [f"EgoSim-ETH-{fold}-v1" for fold in FOLD_NAMES]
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


def put_kinds(folder, benchmark, kinds):
    """The row kinds of a hand-made benchmark (0 ego, 1 non-ego complete, 2 incomplete), named
    by the checksum `make_record` gives its test data."""
    rows.write_rows(np.asarray(kinds), rows.rows_file(folder / benchmark, "test", rows.checksum_of(
        {f"{benchmark}.npz": "aa"})))


def errors(offset: float, fold: int, n: int = AGENTS) -> np.ndarray:
    return np.linspace(0.5, 1.5, n) + 0.1 * fold + offset


def by_key(folder, sections=()) -> dict[str, findings.Finding]:
    return {f.claim.key: f for f in findings.findings(long_frame(folder), sections)}


# ------------------------------------------------------------------- the seed test
def test_the_seed_test_is_welchs_t_test():
    """For A - B the seed test is scipy's Welch two-sample t-test: estimate, p and interval."""
    from egotraj_bench.leaderboard.significance import difference_seed_test
    from scipy import stats

    a, b = np.array([0.80, 0.86, 0.95]), np.array([0.91, 0.93, 1.02, 0.97])
    found = difference_seed_test(a, b)
    theirs = stats.ttest_ind(a, b, equal_var=False)
    interval = theirs.confidence_interval()
    assert found.estimate == pytest.approx(a.mean() - b.mean())
    assert found.p == pytest.approx(theirs.pvalue)
    assert (found.low, found.high) == pytest.approx((interval.low, interval.high))
    assert difference_seed_test(a, [0.9]) is None or difference_seed_test(a, [0.9]).df == pytest.approx(2)
    # two deterministic rows (every seed alike): the difference is exact
    exact = difference_seed_test([1.0, 1.0, 1.0], [1.2, 1.2, 1.2])
    assert (exact.low, exact.high, exact.p) == pytest.approx((-0.2, -0.2, 0.0))


def test_the_seed_test_of_a_ratio_is_welch_on_its_linearisation():
    """1 - B/M with M fixed (deterministic): the test is the one-sample t on -B/M's seeds."""
    from egotraj_bench.leaderboard.significance import seed_test
    from scipy import stats

    b, m = np.array([0.70, 0.74, 0.80]), np.array([1.0, 1.0, 1.0])
    found = seed_test([(b, np.array([-1 / m.mean()])), (m, np.array([b.mean() / m.mean() ** 2]))], 1 - b.mean())
    reference = stats.ttest_1samp(1 - b, 0.0)
    assert found.p == pytest.approx(reference.pvalue)
    assert (found.low, found.high) == pytest.approx(tuple(reference.confidence_interval()))


# ------------------------------------------------------------------- the cases
def test_a_fold_whose_effect_lives_on_ego_rows_does_not_confirm_cofe(tmp_path):
    """TUTR + CoFE is 0.4 m better than TUTR on the ego rows of the ETH fold only (rows CoFE
    cannot change: their histories are complete) and equal on every incomplete row. On all
    rows the AVG gain is significant; on the rows CoFE acts on it is nothing. The old
    findings confirmed it on all rows."""
    kinds = np.array([0] * 20 + [2] * 10)  # 20 ego rows, 10 incomplete rows per fold
    for i, bench in enumerate(FOLDS):
        put_kinds(tmp_path, bench, kinds)
        for seed in range(3):
            base = errors(0.0, i)
            put(tmp_path, "tutr", bench, base, seed=seed)
            gain = np.where(kinds == 0, 0.4, 0.0) if i == 0 else 0.0
            put(tmp_path, "tutr+cofe", bench, base - gain, seed=seed)
    found = by_key(tmp_path)["cofe-tutr"]
    eth = found.tests[0]
    assert eth.suite == EGO and eth.rows == "incomplete" and eth.verdict == "not significant"
    assert eth.bootstrap == "+0.00 [+0.00, +0.00]"
    assert "on ETH 100% of the all-rows effect sits on rows the method cannot change (ego and non-ego complete)" \
        in eth.evidence
    assert "ETH carries 100% of the all-rows AVG effect" in eth.evidence
    assert "ETH -0.267 = -0.400 (n=20) / – / +0.000 (n=10)" in eth.evidence  # the row breakdown


def test_two_suites_that_disagree_are_mixed(tmp_path):
    """CoFE helps VRNN by 0.2 m on every incomplete row of EgoSim-ETH and hurts it by 0.2 m on
    EgoSim-Crowd: each suite's verdict is its own, the claim's is mixed."""
    for i, bench in enumerate(FOLDS + [CROWD]):
        put_kinds(tmp_path, bench, np.full(AGENTS, 2))
        sign = -1 if bench in FOLDS else 1
        for seed in range(3):
            base = errors(0.02 * seed, i)
            put(tmp_path, "vrnn", bench, base, seed=seed, suite=EGO if bench in FOLDS else None)
            put(tmp_path, "vrnn+cofe", bench, base + sign * 0.2, seed=seed, suite=EGO if bench in FOLDS else None)
    found = by_key(tmp_path)["cofe-vrnn"]
    assert [(t.suite, t.verdict) for t in found.tests] == [(EGO, "confirmed"), (CROWD, "refuted")]
    assert found.verdict == "mixed"
    table = findings.findings_table(long_frame(tmp_path)).split("\n\nEvidence")[0]
    line = next(row for row in table.splitlines() if "CoFE helps VRNN" in row)
    assert "ETH + Crowd" in line and line.rstrip(" |").endswith("**mixed**")
    number = line.split("|")[1].strip()
    assert any(row.startswith(f"| {number}a ") and "| confirmed " in row for row in table.splitlines())
    assert any(row.startswith(f"| {number}b ") and "| refuted " in row for row in table.splitlines())


def test_bootstrap_significant_but_seed_insignificant_is_not_significant(tmp_path):
    """SGNet + CoFE's three runs are 0.2, 0.1 and 0.0 m better than SGNet's (alike) on every row:
    per fold the bootstrap draws seeds afresh and five folds average them, so its interval is
    about -0.10 +- 0.04 and excludes 0; the Welch test over the three per-seed AVGs
    (-0.2, -0.1, 0.0: se 0.058, t(2) 4.30) gives [-0.35, +0.15]. The old findings confirmed it."""
    for i, bench in enumerate(FOLDS):
        put_kinds(tmp_path, bench, np.full(AGENTS, 2))
        for seed, shift in enumerate((-0.2, -0.1, 0.0)):
            put(tmp_path, "sgnet", bench, errors(0.0, i), seed=seed)
            put(tmp_path, "sgnet+cofe", bench, errors(shift, i), seed=seed)
    test = by_key(tmp_path)["cofe-sgnet"].tests[0]
    low, high = (float(x) for x in test.bootstrap.split("[")[1].rstrip("]").split(", "))
    assert high < 0 and test.verdict == "not significant"
    from scipy import stats

    reference = stats.ttest_1samp([-0.2, -0.1, 0.0], 0.0)  # SGNet's runs alike: Welch is the one-sample t
    low_t, high_t = reference.confidence_interval()
    assert f"Welch over per-seed AVGs (3+3 seeds) -0.100 [{low_t:+.3f}, {high_t:+.3f}], p {reference.pvalue:.3f}" \
        in test.evidence
    assert "decided by the seed count" in test.evidence


def test_a_tie_in_the_degradation_is_a_tie(tmp_path):
    """cv (deterministic) is worse with ego-view histories on every fold. VRNN is worse on four
    folds; on ETH its three runs (1.140, 1.146, 1.149 against a clean 1.143) straddle the clean
    value: a tie, not a loss. The old findings counted it worse (5/5 folds)."""
    clean_vrnn = {name: errors(0.0, i) for i, name in enumerate(FOLD_NAMES)}
    for i, name in enumerate(FOLD_NAMES):
        put(tmp_path, "cv", f"ETH-UCY-{name}-v0", errors(0.0, i), suite="ETH-UCY-v0")
        put(tmp_path, "vrnn", f"ETH-UCY-{name}-v0", clean_vrnn[name], suite="ETH-UCY-v0")
        for seed, shift in enumerate((-0.003, 0.003, 0.006)):
            put(tmp_path, "cv", f"EgoSim-ETH-{name}-v1", errors(0.4, i), seed=seed)
            ego = clean_vrnn[name] + (shift if name == "ETH" else 0.3 + shift)
            put(tmp_path, "vrnn", f"EgoSim-ETH-{name}-v1", ego, seed=seed)
    test = by_key(tmp_path)["degradation"].tests[0]
    assert "per fold 9 of 10 worse, 1 tie (vrnn ETH)" in test.evidence
    assert test.verdict == "confirmed" and test.seeds == "2/2 worse"  # both worse on their AVG


def test_a_predictor_whose_avg_is_a_tie_leaves_the_degradation_unconfirmed(tmp_path):
    """VRNN's three ego-view runs are 0.1 m better, 0.0 and 0.4 m worse than its clean run on
    every fold: the mean is worse (ratio > 1, which the old findings counted as a loss), but
    the runs' interval holds the clean value."""
    for i, name in enumerate(FOLD_NAMES):
        put(tmp_path, "vrnn", f"ETH-UCY-{name}-v0", errors(0.0, i), suite="ETH-UCY-v0")
        for seed, shift in enumerate((-0.1, 0.0, 0.4)):
            put(tmp_path, "vrnn", f"EgoSim-ETH-{name}-v1", errors(shift, i), seed=seed)
    test = by_key(tmp_path)["degradation"].tests[0]
    assert test.verdict == "not significant" and "vrnn tie x1.0" in test.evidence
    assert "per fold 0 of 5 worse, 5 ties" in test.evidence


def test_the_crowd_small_k_reversal_is_refuted(tmp_path):
    """The small-K claim comes from Table III (EgoTraj-TBD): it is tested on EgoSim-Crowd. There
    BiFlow gains 5% over MoFlow at K = 1 and 20% at K = 20 on every agent and run: the
    opposite of the claim. The old findings tested it on EgoSim-ETH only."""
    for seed in range(3):
        m20 = errors(0.0, 0, 200)
        put(tmp_path, "moflow", CROWD, m20, ade1=3 * m20, seed=seed, suite=None)
        put(tmp_path, "biflow", CROWD, 0.8 * m20, ade1=0.95 * 3 * m20, seed=seed, suite=None)
        put(tmp_path, "kalman", CROWD, 1.5 * m20, ade1=2.5 * errors(0.0, 0, 200), seed=seed, suite=None)
    found = by_key(tmp_path)["small-k"]
    assert [t.suite for t in found.tests] == [CROWD] and found.verdict == "refuted"
    test = found.tests[0]
    estimate, low, high = (float(x) for x in test.bootstrap.replace("%", "").replace("[", "").replace("]", "")
                           .replace(",", "").split())
    assert estimate == pytest.approx(-15.0, abs=0.05) and -15.2 < low <= high < -14.8  # cm rounding only
    assert "+5.0% at K = 1, +20.0% at K = 20" in test.evidence
    assert "the gain is largest at K = 20 here, the opposite of the claim" in test.evidence
    # K = 1 in context: kalman (2.5 x) beats MoFlow (3 x) and BiFlow (2.85 x) with one candidate
    assert "K = 1 in context: best classical kalman 2.50, biflow 2.85 (does not beat it" in test.evidence


def test_each_claim_names_its_source_and_is_tested_on_its_stand_in(tmp_path):
    """T2FPV-ETH claims on EgoSim-ETH, EgoTraj-TBD ones on EgoSim-Crowd, both on both."""
    for i, bench in enumerate(FOLDS + [CROWD]):
        suite = EGO if bench in FOLDS else None
        for name, offset in (("moflow", 0.0), ("biflow", -0.1)):
            put(tmp_path, name, bench, errors(offset, i), suite=suite)
    found = by_key(tmp_path)
    assert [t.suite for t in found["biflow-best"].tests] == [EGO, CROWD]   # both
    assert [t.suite for t in found["biflow-margin"].tests] == [EGO]         # T2FPV-ETH
    assert [t.suite for t in found["small-k"].tests] == [CROWD]             # Table III
    assert found["joint-denoising"].claim.rows == "nonego"
    assert all(found[f"cofe-{b}"].claim.rows == "incomplete" for b in ("vrnn", "ac-vrnn", "tutr", "sgnet"))
    assert found["cofe-vrnn"].verdict == "not measured"
    # one run per side: the seed test cannot be made, so nothing is confirmed
    assert found["biflow-best"].tests[0].verdict == "not significant"
    assert found["biflow-best"].tests[0].seeds == "1 seed"


def test_a_magnitude_is_refuted_when_both_intervals_lie_below_it(tmp_path):
    """BiFlow 5% better than MoFlow on every agent and run: the direction holds, the paper's
    'over 11% / 15%' does not."""
    for i, bench in enumerate(FOLDS):
        for seed in range(3):
            base = errors(0.01 * seed, i)
            put(tmp_path, "moflow", bench, base, seed=seed)
            put(tmp_path, "biflow", bench, 0.95 * base, seed=seed)
    test = by_key(tmp_path)["biflow-margin"].tests[0]
    assert test.verdict == "refuted" and test.bootstrap == "+5.0% / +5.0%"
    assert findings.magnitude_verdict(0.12, 0.05, 0.2, findings.SeedTest(0.12, 0.02, 0.2, 0.01, 3, (3, 3)), 0.11) \
        == "confirmed"


def test_the_verdict_table_stays_narrow_and_the_evidence_is_numbered(tmp_path):
    for i, bench in enumerate(FOLDS + [CROWD]):
        suite = EGO if bench in FOLDS else None
        for seed in range(3):
            for name, offset in (("moflow", 0.0), ("biflow", -0.1), ("tutr", 0.2), ("tutr+cofe", 0.1)):
                put(tmp_path, name, bench, errors(offset + 0.01 * seed, i), seed=seed, suite=suite)
    text = findings.findings_table(long_frame(tmp_path))
    table, evidence = text.split("\n\nEvidence, numbered as the table:\n\n")
    assert max(len(line) for line in table.splitlines()) <= 140
    assert [cell.strip() for cell in table.splitlines()[0].split("|")[1:-1]] == findings.VERDICT_HEADER
    first = evidence.splitlines()[0]
    assert first.startswith("1. **Noise degrades every method** (") and "Across architectures" in first
    assert "| **mixed**" in table or "| **confirmed**" in table


def test_the_leaderboard_has_the_findings_section(tmp_path):
    for i, bench in enumerate(FOLDS):
        put(tmp_path, "moflow", bench, errors(0.0, i))
        put(tmp_path, "biflow", bench, errors(-0.1, i))
    text = render(long_frame(tmp_path))
    assert "## Findings: the paper's claims, measured here" in text
    assert "| BiFlow is the best method" in text and "Evidence, numbered as the table:" in text


# ------------------------------------------------------------- kept from before
def test_the_small_k_gain_is_the_difference_of_relative_gains():
    """Hand-computed: MoFlow 2.0 -> BiFlow 1.0 at K = 1 (50%), 1.0 -> 0.9 at K = 20 (10%)."""
    ones = np.ones(20)
    diff, low, high = findings.gain_difference([2 * ones], [ones], [ones], [0.9 * ones])
    assert (diff, low, high) == pytest.approx((0.4, 0.4, 0.4))


def test_the_small_k_gain_is_taken_on_the_fold_average_like_its_claim():
    """Fold 1 (10 agents): MoFlow 2.0 -> BiFlow 1.0 at K = 1; fold 2 (1000 agents): 2.0 -> 2.0.
    K = 20 is 1.0 -> 1.0 everywhere: a 25% gain on the AVG, 0.5% pooled over agents."""
    few, many = np.ones(10), np.ones(1000)
    diff, low, high = findings.gain_difference([2 * few, 2 * many], [few, 2 * many], [few, many], [few, many])
    assert (diff, low, high) == pytest.approx((0.25, 0.25, 0.25))


def test_the_small_k_gain_draws_each_predictors_seeds_once_for_both_k():
    ones = np.ones(50)
    runs_1, runs_20 = np.stack([ones, 2 * ones]), np.stack([0.5 * ones, ones])
    diff, low, high = findings.gain_difference([2 * ones], [runs_1], [ones], [runs_20])
    assert (diff, low, high) == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    from egotraj_bench.leaderboard.significance import CompareError

    with pytest.raises(CompareError, match="share one seed draw"):
        findings.gain_difference([2 * ones], [runs_1], [ones], [np.stack([ones, ones, ones])])


def test_an_avg_claim_is_tested_on_the_fold_average_not_on_agents_pooled(tmp_path):
    """CoFE 0.3 m better on four small folds and 0.05 m worse on one huge fold: the AVG is
    better (mean over folds -0.23 m) while a mean pooled over agents would be worse."""
    sizes = [AGENTS, AGENTS, 3000, AGENTS, AGENTS]
    for i, (bench, n) in enumerate(zip(FOLDS, sizes, strict=True)):
        put_kinds(tmp_path, bench, np.full(n, 2))
        for seed in range(3):
            base = np.linspace(0.5, 1.5, n) + 0.1 * i
            put(tmp_path, "tutr", bench, base, seed=seed)
            put(tmp_path, "tutr+cofe", bench, base + (0.05 if n > AGENTS else -0.3), seed=seed)
    test = by_key(tmp_path)["cofe-tutr"].tests[0]
    assert test.bootstrap == "-0.23 [-0.23, -0.23]" and test.verdict == "confirmed"


def _scipy_paired_interval(a, b):
    from scipy.stats import bootstrap

    result = bootstrap((a, b), lambda x, y, axis=-1: np.mean(x - y, axis=axis), paired=True, vectorized=True,
                       n_resamples=2000, method="percentile", random_state=np.random.default_rng(0))
    return float(np.mean(a - b)), float(result.confidence_interval.low), float(result.confidence_interval.high)


def test_the_fold_average_interval_weighs_folds_equally_and_covers_its_estimate():
    from egotraj_bench.leaderboard.significance import CompareError, fold_average_interval

    rng = np.random.default_rng(1)
    small, big = rng.normal(-1.0, 0.5, 50), rng.normal(1.0, 0.5, 5000)
    diff, low, high = fold_average_interval([small, big], [np.zeros(50), np.zeros(5000)])
    assert diff == pytest.approx((small.mean() + big.mean()) / 2)
    assert low < diff < high and (high - low) == pytest.approx(2 * 1.96 * 0.5 / np.sqrt(50) / 2, rel=0.15)
    one = rng.normal(0.2, 1.0, 400)
    ours, theirs = fold_average_interval([one], [np.zeros(400)]), _scipy_paired_interval(one, np.zeros(400))
    assert ours[0] == pytest.approx(theirs[0]) and np.allclose(ours[1:], theirs[1:], atol=0.02)
    with pytest.raises(CompareError):
        fold_average_interval([one], [np.zeros(399)])


def test_seeds_are_resampled_so_one_lucky_run_cannot_carry_a_verdict():
    from egotraj_bench.leaderboard.significance import fold_average_interval

    base = np.linspace(0.5, 1.5, 200)
    a = np.stack([base - 1.0, base + 1.0])
    assert fold_average_interval([a.mean(axis=0)], [base]) == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    assert fold_average_interval([a], [base]) == pytest.approx((0.0, -1.0, 1.0), abs=1e-12)


PAPER_AVG = {"vrnn": 1.51, "vrnn+cofe": 1.31, "ac-vrnn": 1.49, "ac-vrnn+cofe": 1.30, "sgnet": 1.00,
             "sgnet+cofe": 0.82, "tutr": 0.98, "tutr+cofe": 0.85, "moflow": 0.67, "moflow+cofe": 0.69,
             "biflow": 0.60}  # Table II, T2FPV-ETH AVG minADE@20


def ranking_test(folder, ours: dict[str, float]):
    for predictor, value in ours.items():
        for bench in FOLDS:
            put(folder, predictor, bench, np.full(AGENTS, value))
    return by_key(folder)["ranking"].tests[0]


def test_the_ranking_agrees_when_our_order_is_the_papers(tmp_path):
    found = ranking_test(tmp_path, {name: value + 0.5 for name, value in PAPER_AVG.items()})
    assert found.verdict == "confirmed" and found.evidence.startswith("Kendall tau 1.00 (p < 0.001) over 11 methods")


def test_the_ranking_names_the_method_that_moved_most(tmp_path):
    """vrnn, last in the paper, first here: 10 of the 55 pairs turn, tau = (45 - 10) / 55 = 0.64."""
    found = ranking_test(tmp_path, {**PAPER_AVG, "vrnn": 0.10})
    assert found.verdict == "confirmed" and found.seeds == "tau 0.64"
    assert "largest disagreement: vrnn, rank 1 here vs 11 in the paper" in found.evidence


def test_a_reversed_ranking_is_refuted_and_three_methods_decide_nothing(tmp_path):
    assert ranking_test(tmp_path / "reversed", {n: 3 - v for n, v in PAPER_AVG.items()}).verdict == "refuted"
    three = ranking_test(tmp_path / "three", {name: PAPER_AVG[name] for name in ("biflow", "moflow", "vrnn")})
    assert three.verdict == "not significant" and three.evidence.startswith("Kendall tau 1.00 (p 0.333) over 3")


def test_each_ablation_step_is_paired_with_the_one_before_it_at_k_1(tmp_path):
    """Table III on EgoSim-Crowd-v1: social interaction 0.2 m better on every agent and run
    (confirmed), EgoAnchor 0.1 m worse (refuted), the shared encoder noise with mean 0."""
    base = np.linspace(1.0, 3.0, AGENTS)
    noise = np.random.default_rng(0).normal(0, 0.2, AGENTS)
    for seed in range(3):
        for name, ade1 in (("moflow", base + 0.3), ("biflow-si", base + 0.1), ("biflow-si-ea", base + 0.2),
                           ("biflow", base + 0.2 + noise - noise.mean())):
            put(tmp_path / "ablation", name, CROWD, ade1 / 2, ade1=ade1, seed=seed, suite=None)
    main = tmp_path / "main"
    put(main, "cv", CROWD, base, suite=None)  # no learned rows: no claims from the main folder
    assert findings.findings(long_frame(main)) == []
    found = findings.findings(long_frame(main), [long_frame(tmp_path / "ablation")])
    assert [(f.claim.key, f.verdict) for f in found] == [
        ("ablation-si", "confirmed"), ("ablation-ea", "refuted"), ("ablation-se", "not significant")]
    assert found[0].tests[0].bootstrap == "-0.20 [-0.20, -0.20]"
    assert found[0].claim.numbers == "Table III minADE@1 0.76 vs 0.84"
    import shutil

    shutil.rmtree(tmp_path / "ablation" / CROWD / "biflow-si")
    assert findings.findings(long_frame(main), [long_frame(tmp_path / "ablation")]) == []


def test_the_significance_section_breaks_each_fold_down_by_row_type(tmp_path):
    """TUTR + CoFE vs TUTR on one fold: 0.3 m better on its 4 ego rows, 0.1 m worse on its 2
    non-ego complete rows, equal on its 4 incomplete rows (hand-computed means per type)."""
    from egotraj_bench.leaderboard import significance

    kinds = np.array([0, 0, 0, 0, 1, 1, 2, 2, 2, 2])
    put_kinds(tmp_path, FOLDS[0], kinds)
    base = np.linspace(1.0, 2.0, 10)
    put(tmp_path, "tutr", FOLDS[0], base)
    put(tmp_path, "tutr+cofe", FOLDS[0], base + np.select([kinds == 0, kinds == 1], [-0.3, 0.1], 0.0))
    long = long_frame(tmp_path)
    found, _ = significance.main_pairs(long)
    rows_ = significance.row_type_rows(long, found)
    assert rows_ == [["tutr+cofe", "tutr", FOLDS[0], "minADE@20", "-0.100", "-0.300 (4)", "+0.100 (2)", "+0.000 (4)"]]
    text = render(long)
    assert "| Ego (n)" in text and "-0.300 (4)" in text


def test_the_k_table_shows_the_best_classical_predictor_at_k_1(tmp_path):
    """Kalman 1.8 at K = 1; TUTR 1.7 is below it, BiFlow 1.9 (best at K = 20) is not."""
    from egotraj_bench.leaderboard import tables

    for name, ade1, ade20 in (("cv", 2.5, 1.6), ("kalman", 1.8, 1.5), ("tutr", 1.7, 0.9), ("biflow", 1.9, 0.8)):
        put(tmp_path, name, CROWD, np.full(AGENTS, ade20), ade1=np.full(AGENTS, ade1), suite=None)
    text = tables.k_tables(long_frame(tmp_path))
    assert text.endswith("K = 1 in context: the best classical predictor is kalman (1.80); 1 of 2 learned rows are "
                         "below it: tutr 1.70.")


def test_the_seed_cell_gives_one_p_per_metric_and_says_a_seed_count_once():
    assert findings.p_cells(["p 0.016", "p < 0.001"]) == "p 0.016/<.001"
    assert findings.p_cells(["1 seed", "1 seed"]) == "1 seed"  # one training run a side: no p to give


def test_the_committed_findings_table_fits_140_characters():
    """Issue 43: the committed Findings section is a narrow verdict table, the evidence a list."""
    from pathlib import Path

    board = Path(__file__).resolve().parents[1] / "leaderboard"
    checked = 0
    for path in (board / "LEADERBOARD.md", board / "history" / "LEADERBOARD.md"):  # the live board and its history
        text = path.read_text()
        if "## Findings: the paper's claims, measured here" not in text:
            continue  # a board before its first records has no findings yet
        section = text.split("## Findings: the paper's claims, measured here")[1].split("\n## ")[0]
        lines = [line for line in section.splitlines() if line.startswith("|")]
        assert lines and max(map(len, lines)) <= 140, path
        assert "Evidence, numbered as the table:" in section, path
        checked += 1
    assert checked
