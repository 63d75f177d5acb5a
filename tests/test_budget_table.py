"""Budgets defined outside the model modules (egotraj_bench/budget_table.py): every learned family
has them, their jobs' identity holds their settings and the sha256 of their budget's rows (so an
edit of a row re-keys that budget, and adding a budget re-keys nothing), the modules' own budgets and every committed record keep their keys, bad budgets are refused."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest

from egotraj_bench import budget_table, jobs
from egotraj_bench.budget_table import BudgetRow, BudgetTableError
from egotraj_bench.cli import main
from egotraj_bench.jobs import Job, PlanError, describe_predictor, resolve
from egotraj_bench.registry import make_predictor, predictor_registry
from tests.fixtures import write_tbd

pytest.importorskip("torch")

TBD = "EgoTraj-TBD-v0"
BOARD = Path(__file__).resolve().parents[1] / "leaderboard"
LEARNED_BASES = ("vrnn", "ac-vrnn", "sgnet", "tutr", "moflow", "biflow")


@pytest.fixture
def tbd(tmp_path):
    return {"data_dir": str(write_tbd(tmp_path / "egotraj", num_scenes=4))}


def rows_sha(budget: str) -> str:
    """The sha256 of a budget's rows, computed here from the table's rows as plain JSON."""
    rows = [{"family": r.family, "base": r.base, "changes": r.changes} for r in budget_table.BUDGETS if r.budget == budget]
    return hashlib.sha256(json.dumps(rows, sort_keys=True).encode()).hexdigest()


@pytest.mark.parametrize("name", [*LEARNED_BASES, "tutr+cofe", "moflow+cofe"])
def test_every_learned_family_has_every_table_budget_as_its_base_with_the_rows_changes(name):
    budgets = make_predictor(name).budgets
    base = budgets["cpu-converged"]
    for budget in ("study-cosine", "study-cosine-ema", "study-cosine-fullval", "study-long", "study-cosine-2x", "cpu-v2"):
        got = budgets[budget]
        assert got["patience"] is None and got["plateau_patience"] is None and got["min_improvement"] == 0.0
        assert got["warmup_frac"] == 0.05 and got["min_lr"] == pytest.approx(base["lr"] / 100)
        # what is not changed is the base's: batch, LR, steps per epoch, the model entry
        for key in ("batch_size", "lr", "max_steps_per_epoch", "model", "clip_norm", "weight_decay"):
            assert got.get(key) == base.get(key), (budget, key)
    assert budgets["study-long"]["epochs"] == 4 * budgets["study-cosine"]["epochs"]
    assert budgets["study-cosine-2x"]["epochs"] == 2 * budgets["study-cosine"]["epochs"]
    assert budgets["study-cosine-ema"]["eval_ema"] is True and budgets["study-cosine-ema"]["ema_decay"] == 0.995
    assert budgets["study-cosine-fullval"]["val_max_scenes"] is None
    assert budgets["study-cosine"]["val_max_scenes"] == base["val_max_scenes"]
    # cpu-v2: the study's choice, 2x with the family's validation window (none for VRNN and TUTR)
    assert budgets["cpu-v2"]["epochs"] == budgets["study-cosine-2x"]["epochs"]
    family = name.split("+")[0]  # a +cofe wrapper trains its base's schedule
    window = {"vrnn": None, "ac-vrnn": 0.5, "sgnet": 0.2, "tutr": None, "moflow": 0.2, "biflow": 0.2}[family]
    assert budgets["cpu-v2"].get("val_last_frac") == window
    assert {k: v for k, v in budgets["cpu-v2"].items() if k != "val_last_frac"} == budgets["study-cosine-2x"]


def test_the_cofe_stage_of_the_pre_mode_keeps_todays_schedule_under_a_table_budget():
    make_predictor("moflow+cofe")
    from egotraj_bench.predictors.cofe import CoFEModule

    assert CoFEModule.budgets["study-cosine"] == CoFEModule.budgets["cpu-converged"]  # not the paper fallback


def test_a_table_budget_puts_its_settings_and_its_rows_sha256_into_the_job_identity(tbd):
    job = resolve(Job("moflow", TBD, budget="study-cosine", benchmark_options=tbd))
    settings = json.loads(json.dumps(make_predictor("moflow").budgets["study-cosine"], sort_keys=True))
    assert job.identity["budget"] == "study-cosine"
    assert job.identity["budget_settings"] == {"settings": settings, "rows_sha256": rows_sha("study-cosine")}
    assert rows_sha("study-cosine") != rows_sha("study-cosine-ema")
    assert job.key != resolve(Job("moflow", TBD, budget="cpu-converged", benchmark_options=tbd)).key


@pytest.mark.parametrize("budget", ["paper", "cpu", "cpu-converged", "test"])
def test_the_modules_own_budgets_add_nothing_to_the_identity(tbd, budget):
    identity = resolve(Job("moflow", TBD, budget=budget, benchmark_options=tbd)).identity
    assert "budget_settings" not in identity and identity["budget"] == budget


def test_editing_a_budgets_rows_changes_its_job_key_and_nothing_else_does(tbd, monkeypatch):
    before = resolve(Job("tutr", TBD, budget="study-cosine", benchmark_options=tbd)).key
    budgets = make_predictor("tutr").budgets
    monkeypatch.setitem(budgets, "study-cosine", {**budgets["study-cosine"], "epochs": 11})
    edited = resolve(Job("tutr", TBD, budget="study-cosine", benchmark_options=tbd)).key
    assert edited != before
    monkeypatch.undo()
    assert resolve(Job("tutr", TBD, budget="study-cosine", benchmark_options=tbd)).key == before
    # another family's row of the same budget (its settings are not tutr's): still a new key
    rows = tuple(BudgetRow(r.budget, r.family, r.base, {**r.changes, "epochs": 99})
                 if (r.budget, r.family) == ("study-cosine", "sgnet") else r for r in budget_table.BUDGETS)
    monkeypatch.setattr(budget_table, "BUDGETS", rows)
    assert resolve(Job("tutr", TBD, budget="study-cosine", benchmark_options=tbd)).key != before
    monkeypatch.undo()
    # a new budget, or an edit of another budget's rows: the same key
    rows = (*(BudgetRow(r.budget, r.family, r.base, {**r.changes, "epochs": 99}) if r.budget == "study-long" else r
              for r in budget_table.BUDGETS), BudgetRow("study-new", "tutr", "cpu-converged", {"epochs": 3}))
    monkeypatch.setattr(budget_table, "BUDGETS", rows)
    assert resolve(Job("tutr", TBD, budget="study-cosine", benchmark_options=tbd)).key == before


def test_an_isolated_plan_gives_a_table_budget_the_same_identity(tbd):
    here = jobs.plan_jobs(TBD, ["tutr"], budget="study-cosine-ema", benchmark_options=tbd)[0]
    isolated = jobs.plan_jobs(TBD, ["tutr"], budget="study-cosine-ema", benchmark_options=tbd, isolate=True)[0]
    assert isolated.identity == here.identity and "budget_settings" in here.identity


def test_an_unknown_budget_is_refused_when_the_run_is_planned(tbd, tmp_path, capsys):
    with pytest.raises(PlanError, match=r"predictor 'tutr' has no budget 'nosuch'; its budgets: cpu, .*study-cosine"):
        resolve(Job("tutr", TBD, budget="nosuch", benchmark_options=tbd))
    assert resolve(Job("cv", TBD, budget="nosuch", benchmark_options=tbd)).budget is None  # learns nothing
    code = main(["evaluate", "-b", TBD, "-p", "tutr", "--budget", "nosuch", "--data-dir", tbd["data_dir"],
                 "--results-dir", str(tmp_path / "r"), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("error: ") and "no budget 'nosuch'" in err[0]
    assert not (tmp_path / "r").exists() or not list((tmp_path / "r").rglob("*.json"))


def test_a_row_that_clashes_with_a_modules_budget_or_names_no_base_is_refused(monkeypatch):
    from egotraj_bench.predictors.tutr import TUTR

    monkeypatch.setattr(budget_table, "BUDGETS", (BudgetRow("cpu", "tutr", "cpu-converged", {"epochs": 1}),))
    with pytest.raises(BudgetTableError, match="tutr already has a budget 'cpu' with other settings"):
        budget_table.install(TUTR)
    monkeypatch.setattr(budget_table, "BUDGETS", (BudgetRow("x-new", "tutr", "nosuch", {}),))
    with pytest.raises(BudgetTableError, match="derives from 'nosuch', which tutr does not define"):
        budget_table.install(TUTR)
    assert "x-new" not in TUTR.budgets


def test_the_budgets_command_lists_the_table_budgets_and_refuses_classical_models(capsys):
    assert main(["budgets", "tutr"]) == 0
    lines = capsys.readouterr().out.splitlines()
    rows = {line.split()[1]: line.split()[2] for line in lines[1:] if line.split()[0] == "tutr"}
    assert rows["cpu-converged"] == "tutr" and rows["study-long"] == "budget_table" and rows["cpu-v2"] == "budget_table"
    assert main(["budgets", "cv"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "learns nothing" in err[0]


def test_every_committed_learned_record_keeps_its_job_key(monkeypatch):
    """The anchor: each committed learned record's job, planned again today (its data checksums
    and its code fingerprint given, so no data is needed and a frozen v1 record counts beside a
    newer code), has the key the record was written under: the identity's layout and contents
    have not moved (that the code has not either is the fingerprint test's business)."""
    from egotraj_bench.leaderboard import runfile

    run = runfile.load(BOARD / "runs.toml")
    runfile.register_variants(run)
    configs = {name: entry.predictor_config().get(name, {}) for entry in run.entries for name in entry.predictors}
    records = [json.loads(p.read_text()) for p in sorted((BOARD / "results").rglob("*.json"))
               if "superseded" not in p.parts]
    # learned records of today's identity layout (checksums per split; older layouts are other jobs)
    records = [r for r in records if isinstance(r, dict) and r.get("budget") and r.get("job", {}).get("budget")
               and set(r["job"]["data_sha256"]) <= {"train", "val", "test"}]
    assert len(records) > 100
    monkeypatch.setattr(jobs, "split_checksums", lambda benchmark, options, split, memo=None: dict(
        current["job"]["data_sha256"][split]))
    facts: dict[str, dict] = {}
    wrong, checked = [], 0
    for current in records:
        name = current["predictor"]
        if name not in predictor_registry.ids() or name not in configs:
            continue
        if name not in facts:
            facts[name] = describe_predictor(name, configs[name])
        ident = current["job"]
        job = Job(name, current["benchmark"], ident["seed"], ident["split"], tuple(ident["k_list"]), ident["budget"],
                  dict(configs[name]), dict(ident.get("benchmark_options") or {}), ident["stratify"],
                  ident.get("batch_size", 256), scene_limit=ident.get("scene_limit"))
        checked += 1
        if resolve(job, facts={**facts[name], "code_sha256": ident["code_sha256"]}).key != current["job_key"]:
            wrong.append(f"{name} {current['benchmark']} seed {ident['seed']} {ident['budget']}")
    assert checked > 100 and not wrong, (checked, len(wrong), wrong[:5])


def test_the_schedule_studys_run_file_has_every_family_on_both_benchmarks_under_every_study_budget():
    from egotraj_bench.leaderboard import runfile

    run = runfile.load(BOARD / "studies" / "schedule" / "runs.toml")
    main = [e for e in run.entries if e.split == "test" and e.benchmarks == ["EgoSim-ETH-Hotel-v1", "EgoSim-Crowd-v1"]]
    full = {e.budget for e in main if set(LEARNED_BASES) <= set(e.predictors) and "tutr+cofe" in e.predictors}
    assert full == {"study-cosine", "study-cosine-2x", "study-cosine-ema", "study-long"}  # fullval was dropped with the choice
    trained = {(e.budget, p) for e in main for p in e.predictors}
    seeds: dict[tuple[str, str, tuple[str, ...]], set[int]] = {}
    for entry in run.entries:
        seeds.setdefault((entry.budget, entry.split, tuple(entry.benchmarks)), set()).update(entry.seeds)
        for name in entry.predictors:
            assert entry.budget in make_predictor(name).budgets, (name, entry.budget)
        if entry.split == "val":  # a whole-val-split score of a model the file also trains and tests
            assert {(entry.budget, p) for p in entry.predictors} <= trained, entry.name
    assert all(found == {0, 1, 2} for found in seeds.values()), seeds  # an entry may hold some of them (study-long)
    clean = [e for e in run.entries if e.benchmarks == ["ETH-UCY-Hotel-v0"]]
    assert {e.budget for e in clean} >= {"study-cosine"} and all(e.predictors == ["vrnn", "ac-vrnn"] for e in clean)
    assert run.leaderboard is None  # a study, not a leaderboard document
