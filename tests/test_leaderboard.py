"""Leaderboard against hand-computed values: cells, suite AVG, settings, seeds, duplicates,
bin order, significance, exports and table width."""

from __future__ import annotations

import io
import json
import re

import numpy as np
import pandas as pd
import pytest
from egotraj_bench.leaderboard import (
    AggregationError,
    export_main,
    long_frame,
    main_table,
    render,
    write,
)
from egotraj_bench.leaderboard.aggregate import bin_key, suite_members
from egotraj_bench.leaderboard.export import parse_latex_cells
from egotraj_bench.leaderboard.significance import CompareError, compare, fold_average_interval

from egotraj_bench.jobs import identity_key
from egotraj_bench.records import RECORD_SCHEMA, write_per_agent, write_record

SUITE = "ETH-UCY-v0"
FOLDS = ["ETH-UCY-ETH-v0", "ETH-UCY-Hotel-v0", "ETH-UCY-Univ-v0", "ETH-UCY-Zara1-v0", "ETH-UCY-Zara2-v0"]
LEARNED = ["vrnn", "vrnn+cofe", "vrnn+cofe-fv", "ac-vrnn", "ac-vrnn+cofe", "ac-vrnn+cofe-fv", "sgnet",
           "sgnet+cofe", "sgnet+cofe-fv", "tutr", "tutr+cofe", "tutr+cofe-fv", "moflow", "moflow+cofe", "biflow",
           "biflow+cofe"]


def make_record(predictor: str, benchmark: str, ade: float, fde: float | None = None, seed: int = 0,
                budget: str | None = None, config: dict | None = None, agents: int = 40, code: str = "c0",
                strata: dict | None = None, data: str = "aa", **metrics: float) -> dict:
    suite = SUITE if benchmark in FOLDS else None
    job = {"predictor": predictor, "config": config or {}, "budget": budget, "code_sha256": code,
           "benchmark": benchmark, "benchmark_version": 0, "benchmark_options": {},
           "data_sha256": {"test": {f"{benchmark}.npz": data}}, "split": "test", "seed": seed,
           "k_list": [1, 20], "stratify": bool(strata), "package_version": "0.1.0"}
    values = {"minADE@20": ade, "minFDE@20": 2 * ade if fde is None else fde, **metrics}
    return {"schema": RECORD_SCHEMA, "job": job, "job_key": identity_key(job), "predictor": predictor,
            "benchmark": benchmark, "suite": suite, "split": "test", "seed": seed, "budget": budget,
            "num_agents": agents, "metrics": values, "strata": strata or {},
            "provenance": {"git_revision": "abcdef1234567"}, "created": "2026-12-12T10:00:00Z", "elapsed_s": 1.5}


def parse_tables(text: str) -> list[tuple[list[str], list[list[str]]]]:
    """Every markdown table of a text as (header, body rows), shapes checked."""
    found, lines = [], []
    for line in [*text.splitlines(), ""]:
        if line.startswith("|"):
            lines.append(line)
            continue
        if lines:
            cells = [[c.strip() for c in row.strip().strip("|").split("|")] for row in lines]
            assert all(set(c) <= {":", "-"} for c in cells[1]) and all(len(r) == len(cells[0]) for r in cells)
            found.append((cells[0], cells[2:]))
            lines = []
    return found


def body(table: tuple[list[str], list[list[str]]]) -> dict[str, list[str]]:
    return {row[0]: row[1:] for row in table[1]}


def unmarked(cell: str) -> str:
    return cell.replace("*", "")


def test_a_partial_suite_has_no_avg_and_a_full_one_is_the_mean_of_fold_means():
    records = [make_record("cv", fold, 0.1 * (i + 1), agents=10 * (i + 1)) for i, fold in enumerate(FOLDS)]
    records += [make_record("kalman", fold, 0.5, agents=10 * (i + 2)) for i, fold in enumerate(FOLDS[1:3])]  # 2 folds
    header, rows = parse_tables(main_table(records))[0]
    assert header == ["Predictor", "ETH (n=10)", "Hotel (n=20)", "Univ (n=30)", "Zara1 (n=40)", "Zara2 (n=50)", "AVG"]
    cells = {row[0]: row[1:] for row in rows}
    assert unmarked(cells["cv"][-1]) == "0.30/0.60"  # (0.1+0.2+0.3+0.4+0.5)/5
    assert cells["kalman"][-1] == "–" and cells["kalman"][0] == "–"
    pooled = body(parse_tables(main_table(records))[1])
    assert pooled["cv"] == ["0.30/0.60", f"{(1 + 4 + 9 + 16 + 25) / 150:.2f}/{2 * 55 / 150:.2f}", "150"]
    assert "kalman" not in pooled
    assert suite_members(SUITE, []) == tuple(FOLDS)  # from the registry, not from the records


def test_a_suite_avg_averages_only_the_seeds_that_have_every_fold():
    """A run part-way: seed 0 on every fold, seed 1 on all but Zara2. The AVG is seed 0's mean of
    fold means (0.30), as the README and the site compute it, not the mean of per-fold seed means
    (0.34), which would mix two training runs on four folds with one on the fifth."""
    records = [make_record("cv", fold, 0.1 * (i + 1)) for i, fold in enumerate(FOLDS)]
    records += [make_record("cv", fold, 0.1 * (i + 1) + 0.1, seed=1) for i, fold in enumerate(FOLDS[:-1])]
    cells = body(parse_tables(main_table(records))[0])
    assert unmarked(cells["cv"][-1]) == "0.30/0.60"
    assert unmarked(cells["cv"][0]) == "0.15/0.30"  # a fold cell still means over its seeds


def test_best_and_second_are_marked_per_metric_and_empty_rows_and_columns_are_dropped():
    records = [make_record("cv", "EgoTraj-TBD-v0", 0.30, 0.90), make_record("kalman", "EgoTraj-TBD-v0", 0.20, 1.00),
               make_record("biflow", "EgoTraj-TBD-v0", 0.25, 0.80, budget="cpu"),
               make_record("ghost", "EgoTraj-TBD-v0", float("nan"), float("nan"))]
    header, rows = parse_tables(main_table(records))[0]
    assert header == ["Predictor", "EgoTraj-TBD-v0 (n=40)"]
    assert rows == [["cv", "0.30/*0.90*"], ["kalman", "**0.20**/1.00"], ["biflow", "*0.25*/**0.80**"]]


def test_the_budget_note_explains_the_budgets_the_table_shows_and_only_those():
    records = [make_record("cv", "EgoTraj-TBD-v0", 0.3), make_record("biflow", "EgoTraj-TBD-v0", 0.2, budget="cpu-v2")]
    note = next(line for line in main_table(records).splitlines() if line.startswith("Learned predictors:"))
    assert note.startswith("Learned predictors: cpu-v2 training budget (cpu-v2 = a fixed-length cosine schedule")
    assert "cpu =" not in note and "paper =" not in note and "`egotraj-bench budgets`" in note
    records.append(make_record("vrnn", "EgoTraj-TBD-v0", 0.4, budget="cpu"))
    note = next(line for line in main_table(records).splitlines() if line.startswith("Learned predictors:"))
    assert note.startswith("Learned predictors: cpu/cpu-v2 training budget (cpu = a short schedule for 2 CPU cores; "
                           "cpu-v2 = ")


def test_two_settings_of_one_predictor_are_two_labelled_rows_never_blended():
    records = [make_record("biflow", "EgoTraj-TBD-v0", 0.5, budget="cpu"),
               make_record("biflow", "EgoTraj-TBD-v0", 0.2, budget="paper"),
               make_record("cv", "EgoTraj-TBD-v0", 0.9, config={"window": 2}),
               make_record("cv", "EgoTraj-TBD-v0", 0.8, config={"window": 3})]
    cells = body(parse_tables(main_table(records))[0])
    assert {k: unmarked(v[0]) for k, v in cells.items()} == {
        "cv (window=2)": "0.90/1.80", "cv (window=3)": "0.80/1.60",
        "biflow (cpu)": "0.50/1.00", "biflow (paper)": "0.20/0.40"}


def test_a_label_too_long_leaves_out_the_newest_budget_in_every_row():
    """`ac-vrnn+cofe (cpu-converged)` would not fit: the newest budget goes unsaid everywhere
    (the notes name it) and the older one is still said, instead of an opaque hash."""
    records = [make_record("ac-vrnn+cofe", "EgoTraj-TBD-v0", 0.5, budget="cpu"),
               make_record("ac-vrnn+cofe", "EgoTraj-TBD-v0", 0.4, budget="cpu-converged"),
               make_record("vrnn", "EgoTraj-TBD-v0", 0.7, budget="cpu"),
               make_record("vrnn", "EgoTraj-TBD-v0", 0.6, budget="cpu-converged")]
    for i, record in enumerate(records):
        record["created"] = f"2026-12-1{i // 2 + 1}T00:00:00"  # the converged records are newer
    cells = body(parse_tables(main_table(records))[0])
    assert {k: unmarked(v[0])[:4] for k, v in cells.items()} == {
        "ac-vrnn+cofe (cpu)": "0.50", "ac-vrnn+cofe": "0.40", "vrnn (cpu)": "0.70", "vrnn": "0.60"}


def test_a_key_older_records_lack_is_said_only_when_nothing_else_tells_the_rows_apart():
    old = make_record("moflow+cofe", "EgoTraj-TBD-v0", 0.5, budget="cpu")
    new = make_record("moflow+cofe", "EgoTraj-TBD-v0", 0.4, budget="cpu-converged")
    new["job"]["batch_size"] = 256  # keyed for samplers whose draws depend on the batch
    new["created"] = "2026-12-14T00:00:00Z"
    cells = body(parse_tables(main_table([old, new]))[0])
    assert sorted(cells) == ["moflow+cofe", "moflow+cofe (cpu)"]  # the budgets differ: that says it
    same = make_record("moflow+cofe", "EgoTraj-TBD-v0", 0.5, budget="cpu-converged")
    same["created"] = "2026-12-13T00:00:00Z"
    cells = body(parse_tables(main_table([same, new]))[0])
    assert sorted(cells) == ["moflow+cofe", "moflow+cofe (batch 256)"]  # only the batch differs


def test_the_training_note_counts_patience_stops_and_the_epochs():
    from egotraj_bench.leaderboard.tables import training_note

    records = [make_record("vrnn", "EgoTraj-TBD-v0", 0.5, seed=seed, budget="cpu-converged") for seed in range(4)]
    for record, (early, epochs) in zip(records, [(True, 8), (True, 12), (True, 9), (False, 40)], strict=True):
        record["training"] = {"stopped_early": early, "epochs_run": epochs}
    records.append(make_record("cv", "EgoTraj-TBD-v0", 0.9))  # no training: not counted
    note = training_note(long_frame(records))
    assert note.startswith("Training: 3 of 4 (75%; the others reached the epoch cap) learned records")
    assert note.endswith("after 8-40 epochs (median 10.5).")
    assert "all 3 learned" in training_note(long_frame(records[:3]))
    assert training_note(long_frame(records[4:])) == ""


def test_a_fixed_length_budget_is_not_counted_as_stopping_by_patience():
    """cpu-v2 trains 20 epochs and never stops early: its records are told apart (not "0 of 3
    stopped by patience, the others reached the epoch cap"), with where their kept epoch lies."""
    from egotraj_bench.leaderboard.tables import training_note

    def trained(seed, best, budget="cpu-v2", early=False, epochs=20):
        record = make_record("vrnn", "EgoTraj-TBD-v0", 0.5, seed=seed, budget=budget)
        if budget == "cpu-v2":
            record["job"]["budget_settings"] = {"settings": {"epochs": 20, "patience": None}}
        record["training"] = {"stopped_early": early, "epochs_run": epochs, "best_epoch": best}
        return record

    fixed = [trained(0, 20), trained(1, 15), trained(2, 8)]
    assert training_note(long_frame(fixed)) == (
        "Training: 3 learned records trained their budget's fixed length (20 epochs, no early stopping) and kept "
        "their best validated epoch: the last one in 1 of them, and 2 kept one of their last 6 epochs.")
    mixed = training_note(long_frame([*fixed, trained(3, 4, "cpu-converged", True, 10)]))
    assert mixed.endswith("of their last 6 epochs. Of the others, all 1 learned records with a training summary "
                          "stopped by patience (validation minADE@20 stopped improving), after 10-10 epochs (median 10)."
                          " 1 of them stopped at the first chance patience gave, keeping one of their first 6 epochs "
                          "(listed in RUNS.md).")


def test_the_runs_note_names_the_records_at_the_cap_and_their_late_gain():
    from egotraj_bench.leaderboard.tables import training_note

    curve = [2.0, 1.5, 1.2, 1.0, 1.02, 0.99, 1.01, 0.98, 0.95, 0.97, 0.96]  # best 1.0 before the last 6, 0.95 in them
    capped = make_record("biflow", "EgoSim-ETH-Hotel-v1", 0.5, seed=2, budget="cpu-converged")
    capped["training"] = {"stopped_early": False, "epochs_run": 11, "val_curve": curve}
    flat = make_record("moflow", "EgoSim-ETH-Univ-v1", 0.5, seed=0, budget="cpu-converged")
    flat["training"] = {"stopped_early": False, "epochs_run": 8, "val_curve": [1.0, 0.9, 0.95, 0.91, 0.92, 0.93, 0.94, 0.9]}
    short = make_record("tutr", "EgoSim-ETH-ETH-v1", 0.5, budget="cpu-converged")
    short["training"] = {"stopped_early": False, "epochs_run": 3, "val_curve": [1.0, 0.9, 0.8]}
    early = make_record("vrnn", "EgoSim-ETH-ETH-v1", 0.5, budget="cpu-converged")
    early["training"] = {"stopped_early": True, "epochs_run": 9, "val_curve": curve[:9]}
    long = long_frame([capped, flat, short, early])
    note = training_note(long, capped=True)
    assert note.startswith("Training: 1 of 4 (25%")
    assert note.endswith("biflow on EgoSim-ETH-Hotel-v1 seed 2 (5.0%), moflow on EgoSim-ETH-Univ-v1 seed 0 (0.0%), "
                         "tutr on EgoSim-ETH-ETH-v1 seed 0.")  # 1 - 0.95 / 1.0; none below 0.9; curve too short
    assert "vrnn" not in note  # stopped by patience: not listed
    assert "Reached the cap" not in training_note(long)  # the README's short form


def test_the_runs_note_names_the_records_kept_from_their_first_patience_window():
    from egotraj_bench.leaderboard.tables import training_note

    def trained(predictor, benchmark, best, run, early=True):
        record = make_record(predictor, benchmark, 0.5, budget="cpu-converged")
        record["training"] = {"stopped_early": early, "epochs_run": run, "best_epoch": best}
        return record

    long = long_frame([trained("vrnn", "ETH-UCY-Hotel-v0", 2, 8), trained("ac-vrnn", "EgoSim-Crowd-v1", 6, 12),
                       trained("tutr", "EgoSim-Crowd-v1", 7, 13), trained("biflow", "EgoSim-Crowd-v1", 5, 40, False)])
    note = training_note(long, capped=True)
    assert note.endswith("the stopping rule's more than the model's): ac-vrnn on EgoSim-Crowd-v1 seed 0 (epoch 6 of 12), "
                         "vrnn on ETH-UCY-Hotel-v0 seed 0 (epoch 2 of 8).")  # epoch 7 is past the window
    assert "tutr on" not in note and "biflow on EgoSim-Crowd-v1 seed 0 (epoch" not in note  # later; at the cap
    assert training_note(long).endswith(" 2 of them stopped at the first chance patience gave, keeping one of "
                                        "their first 6 epochs (listed in RUNS.md).")  # the README's short form


def test_three_seeds_give_mean_std_and_count():
    records = [make_record("cv", "EgoTraj-TBD-v0", ade, 2 * ade, seed=seed)
               for seed, ade in enumerate([0.5, 0.6, 0.7])]
    records.append(make_record("kalman", "EgoTraj-TBD-v0", 0.4))
    text = render(records)
    spread = text.split("## Seeds and spread")[1].split("##")[0]
    assert body(parse_tables(spread)[0]) == {"cv": ["EgoTraj-TBD-v0", "0.60 ± 0.10 (3)", "1.20 ± 0.20 (3)"]}
    assert body(parse_tables(main_table(records))[0])["cv"] == ["*0.60/1.20*"]


def test_two_tied_bests_leave_no_second_best():
    """Competition ranking (1, 1, 3): with a tie for best the next value is third, unmarked;
    a unique best marks the next value (and all tied with it) second."""
    from egotraj_bench.leaderboard.tables import marks

    assert marks([0.50, 0.501, 3.0]) == ["best", "best", ""]
    assert marks([0.5, 0.6, 0.6, 0.9]) == ["best", "second", "second", ""]
    records = [make_record(name, "EgoTraj-TBD-v0", ade)
               for name, ade in (("cv", 0.5), ("kalman", 0.5), ("interp-cv", 3.0))]
    assert body(parse_tables(main_table(records))[0])["interp-cv"] == ["3.00/6.00"]
    assert r"\underline" not in export_main(records, "latex").split(r"\midrule", 1)[1]


def test_the_data_checksum_of_a_migrated_record_hashes_only_its_test_files():
    """A migrated ETH-UCY record lists train/val/test files flat; its checksum must equal that
    of a current record of the same test file."""
    from egotraj_bench.leaderboard.aggregate import test_checksum

    test = {"splits/hotel/test/biwi_hotel.txt": "aa"}
    flat = {**test, "splits/hotel/train/students001_train.txt": "bb", "splits/hotel/val/uni_examples_val.txt": "cc"}
    current = {"split": "test", "job": {"data_sha256": {"test": test, "train": {"x": "bb"}}}}
    migrated = {"split": "test", "job": {"data_sha256": flat}}
    assert test_checksum(migrated) == test_checksum(current)
    npz = {"split": "test", "job": {"data_sha256": {"test.npz": "aa", "train.npz": "bb", "val.npz": "cc"}}}
    assert test_checksum(npz) == test_checksum({"split": "test", "job": {"data_sha256": {"test": {"test.npz": "aa"}}}})


def test_duplicate_records_of_one_job_are_refused_naming_both(tmp_path):
    first = make_record("cv", "EgoTraj-TBD-v0", 0.5, code="old")
    second = make_record("cv", "EgoTraj-TBD-v0", 0.6, code="new")  # same setting and seed, other code
    for name, rec in (("a.json", first), ("b.json", second)):
        write_record(rec, tmp_path / "EgoTraj-TBD-v0" / "cv" / name)
    with pytest.raises(AggregationError, match=r"cv on EgoTraj-TBD-v0 seed 0: 2 records of one setting") as info:
        long_frame(tmp_path)
    assert "a.json" in str(info.value) and "b.json" in str(info.value)
    with pytest.raises(AggregationError, match=first["job_key"]):
        long_frame([first, second])


def test_seeds_of_older_code_are_left_out_of_the_cell_and_listed_in_runs(tmp_path):
    """Seed 0 rerun after a code change, seeds 1-2 not yet: the cell is the new seed alone."""
    older = [{**make_record("cv", "EgoTraj-TBD-v0", ade, seed=seed, code="old"), "created": "2026-12-12T10:00:00Z"}
             for seed, ade in ((1, 0.9), (2, 1.1))]
    fresh = {**make_record("cv", "EgoTraj-TBD-v0", 0.5, seed=0, code="new"), "created": "2026-12-13T10:00:00Z"}
    other = make_record("kalman", "EgoTraj-TBD-v0", 0.7, seed=1, code="k")  # one revision: untouched
    long = long_frame([*older, fresh, other])
    assert sorted(zip(long["predictor"], long["seed"], strict=True)) == [("cv", 0), ("kalman", 1)]
    assert body(parse_tables(main_table(long))[0])["cv"] == ["**0.50/1.00**"]  # not the 0.83 of three seeds
    assert [o["seed"] for o in long.attrs["older_code"]] == [1, 2]
    write(long, tmp_path / "BOARD.md", pictures=False)
    runs = (tmp_path / "RUNS.md").read_text()
    assert "Left out of every table: 2 record(s) made by older code" in runs
    assert f"cv on EgoTraj-TBD-v0 seed 1 (key {older[0]['job_key'][:10]})" in runs
    assert "2 record(s) made by older code" in (tmp_path / "BOARD.md").read_text()
    newest_is_old = [*older, {**fresh, "created": "2026-12-11T10:00:00Z"}]  # the newest record decides
    assert sorted(long_frame(newest_is_old)["seed"]) == [1, 2]
    assert "older code" not in render([fresh, other]) and long_frame([fresh]).attrs["older_code"] == []


def test_runs_names_the_checkpoint_each_learned_record_scored(tmp_path):
    """Issue 42: the sweeps and rescorings reuse the leaderboard's checkpoints, so RUNS.md says
    which record came from which folder; records without the field (v1, classical) add nothing."""
    folder = "tutr/EgoTraj-TBD-v0/cpu-v2-seed1-0123456789ab"
    learned = {**make_record("tutr", "EgoTraj-TBD-v0", 0.4, seed=1, budget="cpu-v2"),
               "training": {"checkpoint": folder, "epochs_run": 20}}
    classical = make_record("cv", "EgoTraj-TBD-v0", 0.5)
    write([learned, classical], tmp_path / "BOARD.md", pictures=False)
    runs = (tmp_path / "RUNS.md").read_text()
    tables = parse_tables(runs.split("## Checkpoints")[1])
    assert tables[0] == (["Predictor", "Seed", "Key", "Checkpoint"], [["tutr", "1", learned["job_key"][:10], f"`{folder}`"]])
    write([classical], tmp_path / "old" / "BOARD.md", pictures=False)
    assert "## Checkpoints" not in (tmp_path / "old" / "RUNS.md").read_text()


def test_other_data_under_one_row_is_refused():
    records = [make_record("cv", "EgoTraj-TBD-v0", 0.5, data="aa"),
               make_record("cv", "EgoTraj-TBD-v0", 0.6, data="bb", seed=1)]
    with pytest.raises(AggregationError, match="different benchmark data"):
        long_frame(records)


def test_bins_sort_numerically():
    labels = ["10-15m", "0-3m", "6+", "3-6m", "yes", "1-2", "no", "0", "2m+", "0.25-0.5m"]
    assert sorted(["10-15m", "0-3m", "3-6m"], key=bin_key) == ["0-3m", "3-6m", "10-15m"]
    assert sorted(["6+", "1-2", "0", "3-5"], key=bin_key) == ["0", "1-2", "3-5", "6+"]
    assert sorted(["yes", "no"], key=bin_key) == ["no", "yes"]
    assert sorted(["2m+", "0.25-0.5m", "1-2m"], key=bin_key) == ["0.25-0.5m", "1-2m", "2m+"]
    assert len(sorted(labels, key=bin_key)) == len(labels)
    strata = {f"range={b}": {"minADE@20": 1.0, "minFDE@20": 2.0, "num_agents": 5} for b in ["10-15m", "0-3m", "3-6m"]}
    text = render([make_record("cv", "EgoTraj-TBD-v0", 0.5, strata=strata)])
    section = text.split("## Noise strata")[1].split("\n## ")[0]
    assert parse_tables(section)[0][0] == ["Predictor", "0-3m (n=5, few)", "3-6m (n=5, few)", "10-15m (n=5, few)"]


def test_bootstrap_of_identical_predictions_is_zero_and_of_a_one_metre_shift_is_one():
    rng = np.random.default_rng(1)
    errors = np.round(rng.uniform(0, 3, size=500), 2)
    assert fold_average_interval([errors], [errors]) == (0.0, 0.0, 0.0)
    shifted = errors + 1.0
    diff, low, high = fold_average_interval([shifted], [errors])
    assert diff == pytest.approx(1.0, abs=1e-12) and (low, high) == pytest.approx((1.0, 1.0), abs=1e-12)
    noisy = errors + rng.normal(0.3, 0.5, size=500)
    diff, low, high = fold_average_interval([noisy], [errors])
    assert low < diff < high and 0 < low and high < 0.5


def _with_agents(folder, rec, errors):
    path = folder / rec["benchmark"] / rec["predictor"] / f"test-seed{rec['seed']}.json"
    rec = {**rec, "per_agent": write_per_agent({"minADE@20": errors, "minFDE@20": 2 * errors}, path)}
    write_record(rec, path)


def test_compare_pairs_the_same_agents_and_refuses_other_data(tmp_path):
    errors = np.linspace(0.1, 2.0, 50)
    _with_agents(tmp_path, make_record("kalman", "EgoTraj-TBD-v0", float(errors.mean())), errors)
    _with_agents(tmp_path, make_record("cv", "EgoTraj-TBD-v0", float(errors.mean()) + 1), errors + 1)
    _with_agents(tmp_path, make_record("cv", "EgoTraj-TBD-v0", float(errors.mean()) + 1, seed=1), errors + 1)
    [ade, fde] = compare(long_frame(tmp_path), "cv", "kalman", "EgoTraj-TBD-v0")
    assert (ade.metric, ade.agents, ade.seeds_a, ade.seeds_b) == ("minADE@20", 50, 2, 1)
    assert (ade.diff, ade.low, ade.high) == pytest.approx((1.0, 1.0, 1.0), abs=1e-9)
    assert ade.verdict == "kalman lower" and fde.diff == pytest.approx(2.0, abs=1e-9)
    _with_agents(tmp_path, make_record("interp-cv", "EgoTraj-TBD-v0", float(errors.mean()), data="other"), errors)
    with pytest.raises(CompareError, match="different test data"):
        compare(long_frame(tmp_path), "interp-cv", "kalman")


def _board_records() -> list[dict]:
    records = []
    for i, name in enumerate(["cv", "interp-cv", "kalman", *LEARNED]):
        for j, fold in enumerate(FOLDS):
            records.append(make_record(name, fold, 0.3 + 0.07 * i + 0.01 * j, agents=24334 + j,
                                       budget=None if i < 3 else "cpu"))
    records += [make_record(name, "EgoTraj-TBD-v0", 0.2 + 0.01 * i) for i, name in enumerate(["cv", "kalman"])]
    records.append(make_record("biflow", FOLDS[1], 0.11, budget="paper", agents=24335))
    records.append(make_record("ac-vrnn+cofe-fv", FOLDS[1], 0.11, budget="paper", agents=24335))
    return records


def test_main_tables_fit_in_140_characters():
    text = main_table(_board_records())
    widths = [len(line) for line in text.splitlines() if line.startswith("|")]
    assert widths and max(widths) <= 140, max(widths)
    header, rows = parse_tables(text)[0]
    assert len(header) == 7 and len(rows) == 21  # 19 predictors + two paper-budget rows


def test_csv_and_latex_exports_round_trip_the_main_table():
    records = _board_records()
    shown = {}
    for header, rows in parse_tables(main_table(records)):
        if header[-1] in ("Agents",):
            continue
        for row in rows:
            for name, cell in zip(header[1:], row[1:], strict=True):
                if cell != "–":
                    shown[(row[0], name)] = unmarked(cell)
    csv = pd.read_csv(io.StringIO(export_main(records, "csv")))
    from_csv = {(r.row, r.header): f"{r.minADE:.2f}/{r.minFDE:.2f}" for r in csv.itertuples()}
    assert from_csv == shown
    assert {(r["row"], r["header"]) for r in json.loads(export_main(records, "json"))} == set(shown)
    latex = export_main(records, "latex")
    assert r"\toprule" in latex and r"\textbf{" in latex and r"\underline{" in latex
    rows = parse_latex_cells(latex)
    from_latex = {}
    for header in [r for r in rows if r[0] == "Predictor"]:
        start = rows.index(header)
        for row in rows[start + 1:]:
            if row[0] == "Predictor":
                break
            for name, cell in zip(header[1:], row[1:], strict=True):
                if cell != "--":
                    from_latex[(row[0], name)] = cell
    assert from_latex == shown


def test_exports_at_k5_label_k5_and_give_k_std_stderr_and_seeds():
    """K = 5 numbers are labelled @5 everywhere; CSV/JSON carry K, std and stderr over seeds
    (hand-computed: seeds 0.5/0.6/0.7 -> std 0.1, stderr 0.1/sqrt(3)); a K no record has is refused."""
    records = [make_record("cv", "EgoTraj-TBD-v0", 9.0, seed=seed, **{"minADE@5": ade, "minFDE@5": 2 * ade})
               for seed, ade in enumerate([0.5, 0.6, 0.7])]
    records.append(make_record("kalman", "EgoTraj-TBD-v0", 9.0, **{"minADE@5": 0.4, "minFDE@5": 0.8}))
    latex = export_main(records, "latex", k=5)
    assert "minADE@5/minFDE@5" in latex and "@20" not in latex
    md = export_main(records, "md", k=5)
    assert [line for line in md.splitlines() if line.startswith("###")] == [
        "### EgoTraj-TBD-v0 (minADE@5 / minFDE@5, m)"]
    csv = pd.read_csv(io.StringIO(export_main(records, "csv", k=5))).set_index("row")
    assert list(csv["K"]) == [5, 5]
    assert csv.loc["cv", "minADE"] == pytest.approx(0.6) and csv.loc["cv", "seeds"] == 3
    assert csv.loc["cv", "minADE_std"] == pytest.approx(0.1) and csv.loc["cv", "minFDE_std"] == pytest.approx(0.2)
    assert csv.loc["cv", "minADE_stderr"] == pytest.approx(0.1 / np.sqrt(3))
    assert pd.isna(csv.loc["kalman", "minADE_std"])  # one seed: no spread claimed
    rows = {r["row"]: r for r in json.loads(export_main(records, "json", k=5))}
    assert rows["cv"]["K"] == 5 and rows["cv"]["minFDE_stderr"] == pytest.approx(0.2 / np.sqrt(3))
    with pytest.raises(ValueError, match=r"no record has minADE@7: the records here have K = 5, 20"):
        export_main(records, "csv", k=7)


def test_the_suite_avg_export_spread_is_over_per_seed_avgs():
    records = [make_record("cv", fold, 0.5 + 0.1 * seed + 0.01 * j, seed=seed)
               for seed in (0, 1) for j, fold in enumerate(FOLDS)]
    csv = pd.read_csv(io.StringIO(export_main(records, "csv"))).set_index("header")
    assert csv.loc["AVG", "minADE"] == pytest.approx(0.57) and csv.loc["AVG", "seeds"] == 2
    assert csv.loc["AVG", "minADE_std"] == pytest.approx(np.std([0.52, 0.62], ddof=1))


def test_write_makes_the_document_runs_and_pictures(tmp_path):
    records = _board_records()[:20]
    path = write(records, tmp_path / "board" / "LEADERBOARD.md")
    text = path.read_text()
    assert text.startswith("# EgoTraj-Bench leaderboard") and "## Paper reference" in text
    runs = (tmp_path / "board" / "RUNS.md").read_text()
    assert max(len(line) for line in runs.splitlines() if line.startswith("|")) <= 140
    pictures = re.findall(r"!\[[^]]*\]\(([^)]+)\)", text)
    assert pictures and all((tmp_path / "board" / p).stat().st_size > 0 for p in pictures)


def test_the_committed_leaderboard_main_tables_fit_in_140_characters():
    from pathlib import Path

    board = Path(__file__).resolve().parents[1] / "leaderboard"
    checked = 0
    for folder in (board, board / "history"):  # the live board and its history
        text = (folder / "LEADERBOARD.md").read_text()
        if "## Main tables" not in text:
            continue  # a board before its first records has no tables yet
        main = text.split("## Main tables")[1].split("\n## ")[0]
        widths = [len(line) for line in main.splitlines() if line.startswith("|")]
        assert widths and max(widths) <= 140, folder
        runs = (folder / "RUNS.md").read_text()
        assert max(len(line) for line in runs.splitlines() if line.startswith("|")) <= 140, folder
        checked += 1
    assert checked


def test_the_typed_paper_table_matches_its_own_avg_row():
    from egotraj_bench.leaderboard.paper import KNOWN_AVG_MISMATCH, TABLE_II

    for model, row in TABLE_II.items():
        for index, metric in enumerate(("minADE@20", "minFDE@20")):
            mean = sum(cell[index] for cell in row[:5]) / 5
            if (model, metric) not in KNOWN_AVG_MISMATCH:
                assert abs(mean - row[5][index]) <= 0.01 + 1e-9, (model, metric, mean)


def test_versions_of_a_benchmark_are_never_shown_under_one_name():
    records = [make_record("cv", "EgoSim-Crowd-v0", 0.30, 0.90), make_record("cv", "EgoSim-Crowd-v1", 0.50, 1.10)]
    header, rows = parse_tables(main_table(records))[0]
    assert header == ["Predictor", "EgoSim-Crowd-v1 (n=40)", "EgoSim-Crowd-v0 (n=40)"]  # the current one first
    assert rows[0][1:] == ["0.50/1.10", "0.30/0.90"]  # one predictor: nothing to mark
    assert "EgoSim versions here: v1, v0, newest first" in render(records)
    assert "EgoSim versions here" not in render(records[1:])  # one version: nothing to warn of


def test_the_k_spread_table_gives_mean_std_and_seeds_per_k():
    """Two seeds of minADE@1 1.0 and 1.2 -> 1.10 ± 0.14 (sample std 0.1414); one seed has no ±."""
    from egotraj_bench.leaderboard.tables import k_spread_table

    records = [make_record("biflow", "EgoSim-Crowd-v1", 0.5 + 0.1 * s, seed=s, **{"minADE@1": 1.0 + 0.2 * s,
                                                                                 "minFDE@1": 2.0})
               for s in (0, 1)]
    records.append(make_record("moflow", "EgoSim-Crowd-v1", 0.6, **{"minADE@1": 1.5, "minFDE@1": 3.0}))
    text = k_spread_table(long_frame(records), (1, 10, 20))
    assert text.startswith("### EgoSim-Crowd-v1")
    header, rows = parse_tables(text)[0]
    assert header == ["Predictor", "K=1", "K=20"]  # nobody has K=10: no empty column
    cells = {row[0]: row[1:] for row in rows}
    assert cells["biflow"] == ["1.10 ± 0.14 / 2.00 ± 0.00 (2)", "0.55 ± 0.07 / 1.10 ± 0.14 (2)"]
    assert cells["moflow"] == ["1.50 / 3.00 (1)", "0.60 / 1.20 (1)"]


def test_a_leaderboard_written_from_evaluate_tests_the_pairs_and_your_own_predictor(tmp_path):
    """`leaderboard.write(evaluate(...))`: the records' per-agent files are found (the main pairs
    are tested), and a predictor that is not built in is paired with the best other row."""
    from egotraj_bench.predictors.classical import ConstantVelocity

    import egotraj_bench as eb
    from egotraj_bench.registry import predictor_registry
    from tests.fixtures import write_tbd

    # a user's class: the same numbers as cv, but defined outside the package
    mine = type("Mine", (ConstantVelocity,), {"__module__": "my_package.model"})
    predictor_registry.register("mine", mine, replace=True)
    try:
        options = {"data_dir": str(write_tbd(tmp_path / "egotraj", num_scenes=25))}
        frame = eb.evaluate("EgoTraj-TBD-v0", ["cv", "kalman", "mine"], benchmark_options=options,
                            results_dir=tmp_path / "r", progress=False)
        text = (write(frame, tmp_path / "board" / "LEADERBOARD.md", pictures=False, progress=False)).read_text()
    finally:
        predictor_registry.unregister("mine")
    assert "no test yet" not in text
    significance = text.split("## Significance")[1].split("\n## ")[0]
    assert "| kalman | cv | EgoTraj-TBD-v0 | minADE@20 |" in significance.replace("  ", " ")
    best = frame.set_index("predictor").loc[["cv", "kalman"], "minADE@20"].idxmin()
    own = significance.split("not built in")[1]
    assert f"| mine | {best} | EgoTraj-TBD-v0 | minADE@20 |" in re.sub(r" +", " ", own)


def test_seeds_that_all_gave_one_result_say_deterministic_not_plus_minus_zero():
    from egotraj_bench.leaderboard import tables

    records = [make_record("cv", "EgoTraj-TBD-v0", 1.0, seed=s) for s in (0, 1, 2)]
    records += [make_record("vrnn", "EgoTraj-TBD-v0", 1.0 + s / 10, seed=s, budget="cpu") for s in (0, 1, 2)]
    rows = body(parse_tables(tables.spread_table(long_frame(records), "minADE@20", "minFDE@20"))[0])
    assert rows["cv"] == ["EgoTraj-TBD-v0", "1.00 (3, deterministic)", "2.00 (3, deterministic)"]
    assert rows["vrnn"] == ["EgoTraj-TBD-v0", "1.10 ± 0.10 (3)", "2.20 ± 0.20 (3)"]
    assert tables.plus_minus(1.0, 0.0, 1) == "1.00" and tables.seed_count(1, 0.0) == "(1)"
