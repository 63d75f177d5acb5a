"""Regression anchors: committed numbers that code changes must not move silently.

- the classical predictors on the ETH-UCY folds reproduce their committed records (to 1e-9;
  needs the real data, EGOTRAJ_BENCH_DATA, and skips without it);
- the EgoSim-Crowd-v0 test split keeps the counts and noise statistics the README prints
  (generated on demand: needs no data folder);
- leaderboard/LEADERBOARD.md and RUNS.md are the rendering of the committed records (a
  stale leaderboard fails here; rerun `egotraj-bench leaderboard`);
- the committed cpu-budget MoFlow / BiFlow records beat constant velocity wherever both are
  committed (ETH-UCY-Hotel, the EgoSim-ETH v0 folds). The training itself is checked by the
  slow `test_cpu_budget_beats_constant_velocity_on_hotel` (minutes:
  `python -m pytest -m slow tests/predictors/test_flow.py -k beats`); the records are
  rewritten by `egotraj-bench evaluate -b ETH-UCY-Hotel-v0 -p moflow biflow cv
  --results-dir leaderboard/results --force`.
"""

from __future__ import annotations

import importlib
import json
import math
from pathlib import Path

import pytest

import egotraj_bench as eb
from egotraj_bench.evaluate import run_job
from egotraj_bench.jobs import Job
from egotraj_bench.records import record_files

REPO = Path(__file__).resolve().parents[1]
BOARD = REPO / "leaderboard"
CLASSICAL = ("cv", "interp-cv", "kalman")
ANCHOR_RECORDS = sorted(p for p in (BOARD / "results").glob("ETH-UCY-*/*/*.json") if p.parent.name in CLASSICAL)


def test_every_classical_fold_has_an_anchor():
    assert len(ANCHOR_RECORDS) == 15  # 5 folds x 3 predictors


@pytest.mark.parametrize("path", ANCHOR_RECORDS, ids=lambda p: f"{p.parents[1].name}/{p.parent.name}")
def test_classical_records_on_eth_ucy_are_reproduced(path, data_root):
    committed = json.loads(path.read_text())
    job = committed["job"]
    record = run_job(Job(job["predictor"], job["benchmark"], job["seed"], job["split"], tuple(job["k_list"]), None,
                         dict(job["config"]), dict(job["benchmark_options"] or {}), job["stratify"]))
    assert record["job"]["data_sha256"] == job["data_sha256"]  # the same files
    expected = committed["metrics"]
    # records committed before `incomplete/` existed lack only those keys
    assert sorted(k for k in record["metrics"] if k not in expected and not k.startswith("incomplete/")) == []
    assert set(expected) <= set(record["metrics"])
    for key, value in expected.items():
        got = record["metrics"][key]
        if value is None:  # NaN is written as null
            assert got != got, key
        else:
            assert got == pytest.approx(value, rel=0, abs=1e-9), key


def test_egosim_crowd_v0_test_split_keeps_its_noise_statistics():
    """The README row: 168 scenes, noisy rate 0.374 / 0.509 (all / non-ego), history error
    0.57 / 0.78 m, to the printed precision (the crowd is the same on every CPU since its state
    grid, docs/egosim.md#reproducibility; before it, another machine gave 154 scenes)."""
    from egotraj_bench.egosim.stats import noise_statistics

    stats = noise_statistics(eb.load("EgoSim-Crowd-v0", "test"))
    assert stats["scenes"] == 168
    assert round(stats["all"]["noisy_rate"], 3) == 0.374
    assert round(stats["non_ego"]["noisy_rate"], 3) == 0.509
    assert round(stats["all"]["history_error"], 2) == 0.57
    assert round(stats["non_ego"]["history_error"], 2) == 0.78
    assert "| EgoSim-Crowd-v0 (`tbd-like`) | 168 | 0.374 / 0.509 | 0.57 / 0.78 |" in (REPO / "README.md").read_text()


def test_the_committed_leaderboard_is_the_rendering_of_the_committed_records():
    """Every document the run file renders (`runfile.documents`: the leaderboard, and its
    history where it names one) against its rendering. Compares the markdown only and draws
    nothing: the committed PNGs stand for the ones `write` would draw (slow: about a minute,
    mostly the bootstrap of the significance table)."""
    render = importlib.import_module("egotraj_bench.leaderboard.render")
    from egotraj_bench.leaderboard import figures, readme, runfile

    stale = ("stale: rerun `egotraj-bench run leaderboard/runs.toml --render-only` and commit LEADERBOARD.md, "
             "RUNS.md, the PNGs and the README")
    run_file = runfile.load(BOARD / "runs.toml")
    docs = runfile.documents(run_file)
    for document in docs:
        folder = document.path.parent
        pictures = [figure for figure in figures.catalog(document.long) if (folder / figure.filename).exists()]
        assert render.render(document.long, pictures=pictures, sections=document.sections, status=document.status,
                             glossary=render.glossary_link(document.path), extra=document.extra) \
            == document.path.read_text(), f"{document.path}: {stale}"
        assert render.runs(document.long, document.sections, glossary=render.glossary_link(document.path)) \
            == (folder / render.RUNS_FILE).read_text(), f"{folder / render.RUNS_FILE}: {stale}"
    view = runfile.readme_view(run_file, docs)
    assert readme.results_block(view.long, view.status, view.sections, view.board) in (REPO / "README.md").read_text(), \
        "the README's results section is stale: rerun `egotraj-bench run leaderboard/runs.toml --render-only`"


def committed(benchmark: str, predictor: str, budget: str | None = None) -> dict:
    paths = sorted((BOARD / "results" / benchmark / predictor).glob("test-seed0-*.json"))
    records = [r for r in map(lambda p: json.loads(p.read_text()), paths) if r.get("budget") == budget]
    assert len(records) == 1, paths
    return records[0]


def _cpu_budget(path: Path) -> bool:
    return json.loads(path.read_text()).get("budget") == "cpu"


# The cpu-budget flow records (the converged budget's go through the findings instead: on
# some folds no learned model beats constant velocity, which is a result, not a bug).
FLOW_RECORDS = sorted((p.parents[1].name, p.parent.name) for p in (BOARD / "results").glob("*/*flow/test-seed0-*.json")
                      if (p.parents[1] / "cv").is_dir() and _cpu_budget(p))


def test_the_flow_evidence_covers_clean_and_noisy_benchmarks():
    assert {("ETH-UCY-Hotel-v0", "moflow"), ("ETH-UCY-Hotel-v0", "biflow")} <= set(FLOW_RECORDS)
    assert len(FLOW_RECORDS) >= 12


@pytest.mark.parametrize(("benchmark", "predictor"), FLOW_RECORDS, ids=lambda v: v)
def test_committed_learned_flow_records_beat_constant_velocity(benchmark, predictor):
    """The committed evidence that the learned flows learn: their cpu-budget records, on the
    test files CV was scored on (the same checksums), have a lower minADE@20 and minFDE@20."""
    ours, cv = committed(benchmark, predictor, "cpu"), committed(benchmark, "cv")
    test_files = cv["job"]["data_sha256"]["test"]
    assert test_files.items() <= ours["provenance"]["data_sha256"].items()
    for metric in ("minADE@20", "minFDE@20"):
        assert ours["metrics"][metric] < cv["metrics"][metric], metric


# the leaderboard's learned records and the studies' (which hold the only ones while a
# change of the training rule has the leaderboard's retrained)
TRAINED = [p for folder in ("results", "studies") for p in record_files(BOARD / folder)
           if "training" in json.loads(p.read_text())]


def test_there_are_committed_training_summaries():
    assert len(TRAINED) >= 18


@pytest.mark.parametrize("path", TRAINED, ids=lambda p: f"{p.parents[1].name}/{p.parent.name}/{p.stem[:10]}")
def test_committed_training_on_real_data_improved_validation_and_kept_the_best_epoch(path):
    """The evidence that training on the real-data benchmarks works (it replaces a slow test
    that only checked a finite loss): validation improved on its first epoch, the kept
    checkpoint is the epoch of the lowest validation minADE@20, and early stopping stopped
    before the cap. A run validated on its EMA weights (the study's EMA arm) is exempt from the
    first: its first epochs' average can score best, as VRNN's did on EgoSim-Crowd-v1 seed 2
    (a measured reason the study does not take EMA). A run validating only its last epochs
    (`val_last_frac`, cpu-v2) has no first-epoch score (None until its window): its kept epoch
    is the best of the window."""
    record = json.loads(path.read_text())
    training = record["training"]
    curve = training["val_curve"]
    assert training["epochs_run"] == len(curve) and training["select_metric"] == "minADE@20"
    settings = ((record.get("job") or {}).get("budget_settings") or {}).get("settings") or {}
    validated = [value for value in curve if value is not None]
    windowed = len(validated) < len(curve)
    if windowed:  # None exactly before the last `val_last_frac` of the epochs, then every epoch
        start = len(curve) - math.ceil(settings["val_last_frac"] * len(curve))
        assert all(value is None for value in curve[:start]) and None not in curve[start:]
    if not settings.get("eval_ema") and not windowed:
        assert min(curve) < curve[0]
    assert curve[training["best_epoch"] - 1] == min(validated)
    if training["stopped_early"]:
        # the best epoch may be the last: a gain below min_improvement is kept but counts against patience
        assert training["best_epoch"] <= training["epochs_run"] < training["epoch_cap"]


def test_every_predictor_of_the_run_file_keeps_the_code_fingerprint_of_its_committed_records():
    """Every predictor's code fingerprint hashes the core modules it imports (errors.py,
    predictor.py, fileio.py, its own file): an edit there makes every committed record stale
    (a rerun would retrain the whole matrix). Fast, without data: fingerprints only."""
    from egotraj_bench.leaderboard import runfile

    from egotraj_bench.jobs import describe_predictor

    run = runfile.load(BOARD / "runs.toml")
    runfile.register_variants(run)
    live = [e for e in run.entries if not e.frozen]  # a frozen entry keeps its older code's records
    committed: dict[str, set[str]] = {}
    for folder in dict.fromkeys(entry.results_dir for entry in live):
        for path in record_files(folder):
            record = json.loads(path.read_text())
            if any(runfile.claims(entry, record) for entry in live):  # the live matrix's records only
                committed.setdefault(record["predictor"], set()).add(record["job"]["code_sha256"])
    stale = {}
    for entry in live:
        for name in (n for n in entry.predictors if n in committed):  # none yet: a new run not yet there
            got = describe_predictor(name, entry.predictor_config().get(name, {}))["code_sha256"]
            if got not in committed[name]:
                stale[name] = got[:12]
    assert not stale, (f"these predictors' code fingerprints differ from their committed records' {stale}: an "
                       "edit to a module they import; put the edit back or move new code to a module of its own")
