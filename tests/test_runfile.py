"""The run file (`leaderboard/runfile.py`, `egotraj-bench run`): reading and its errors,
planning with resume, variants, stale records superseded, and the committed runs.toml."""

from __future__ import annotations

import importlib
import json
import sys
from pathlib import Path

import numpy as np
import pytest
from egotraj_bench.leaderboard import runfile

import egotraj_bench as eb
from egotraj_bench import settings
from egotraj_bench.cli import main
from egotraj_bench.records import SUPERSEDED_DIR, read_record
from egotraj_bench.registry import predictor_registry
from tests.fixtures import write_t2fpv, write_tbd
from tests.test_leaderboard import parse_tables

REPO = Path(__file__).resolve().parents[1]
evaluate_module = importlib.import_module("egotraj_bench.evaluate")  # the module, not the function
TBD = "EgoTraj-TBD-v0"
SOURCE = (
    "import numpy as np\nimport egotraj_bench as eb\n\n"
    "class Still(eb.Predictor):\n"
    "    def predict(self, obs, k):\n"
    "        last = obs.history[:, -1] + self.config.get('offset', 0.0)\n"
    "        return eb.Prediction(np.repeat(np.repeat(last[:, None, None], 12, 2), k, 1))\n"
)


@pytest.fixture
def still(tmp_path, monkeypatch):
    """A user predictor in its own package, so a test can edit its code."""
    package = tmp_path / "code" / "runmodels"
    package.mkdir(parents=True)
    (package / "__init__.py").write_text("")
    (package / "still.py").write_text(SOURCE)
    monkeypatch.syspath_prepend(str(tmp_path / "code"))
    for name in ("runmodels", "runmodels.still"):  # this test's files, not an earlier test's
        monkeypatch.delitem(sys.modules, name, raising=False)
    predictor_registry.register("still", "runmodels.still:Still", replace=True)
    yield package / "still.py"
    for name in ("still", "still-far"):
        predictor_registry.unregister(name)


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


@pytest.fixture
def run_toml(tmp_path, still):
    data = write_tbd(tmp_path / "egotraj", num_scenes=10)
    return write(tmp_path / "runs.toml", f"""
[defaults]
results_dir = "out"
leaderboard = "BOARD.md"
seeds = [0, 1]
benchmark_options = {{ data_dir = "{data}" }}

[variants.still-far]
base = "still"
config = {{ offset = 5.0 }}

[[entry]]
name = "main"
benchmarks = ["{TBD}"]
predictors = ["cv", "still", "still-far"]

[[entry]]
name = "more-k"
benchmarks = ["{TBD}"]
predictors = ["cv"]
seeds = [0]
k_list = [1, 10]
""")


def add_study(run_toml: Path, predictors: list[str], more: str = "", summary: str = "") -> None:
    """Append a `study` entry with its own results folder (`own/`, like the ablation) and the
    `still-near` variant (`still` half a metre off)."""
    line = f'summary = "{summary}"\n' if summary else ""
    run_toml.write_text(run_toml.read_text() + f"""
[variants.still-near]
base = "still"
config = {{ offset = 0.5 }}
{line}
[[entry]]
name = "study"
results_dir = "own"
benchmarks = ["{TBD}"]
predictors = {json.dumps(predictors)}
{more}
""")


def test_a_run_plans_runs_resumes_and_renders(run_toml, tmp_path):
    run = runfile.load(run_toml)
    assert [e.name for e in run.entries] == ["main", "more-k"]
    assert run.entries[0].seeds == [0, 1] and run.entries[1].k_list == [1, 10]
    plan = runfile.run(run, dry_run=True, progress=False)["plan"]
    assert plan[["jobs", "done", "to run"]].values.tolist() == [[6, 0, 6], [1, 0, 1]]
    summary = runfile.run(run, progress=False)
    assert summary["failures"] == {} and summary["superseded"] == []
    records = [read_record(p) for p in sorted((tmp_path / "out").rglob("*.json"))]
    assert len(records) == 7
    far = {r["seed"]: r["metrics"]["minADE@20"] for r in records if r["predictor"] == "still-far"}
    near = {r["seed"]: r["metrics"]["minADE@20"] for r in records if r["predictor"] == "still"}
    assert set(far) == {0, 1} and all(far[s] > near[s] + 1.0 for s in far)  # the variant's config took effect
    board = (tmp_path / "BOARD.md").read_text()
    assert "still-far" in board and (tmp_path / "RUNS.md").exists()
    again = runfile.run(runfile.load(run_toml), dry_run=True, progress=False)["plan"]
    assert again["to run"].tolist() == [0, 0] and again["done"].tolist() == [6, 1]


def test_a_run_goes_seed_by_seed_across_entries_so_a_stopped_run_leaves_whole_suites(run_toml, monkeypatch):
    calls = []
    real = runfile.evaluate

    def spy(benchmarks, predictors, seeds, k_list=None, **kwargs):
        calls.append((tuple(predictors), list(seeds), list(k_list)))
        return real(benchmarks, predictors, seeds, k_list=k_list, **kwargs)

    monkeypatch.setattr(runfile, "evaluate", spy)
    runfile.run(runfile.load(run_toml), progress=False, render=False)
    main, more_k = ("cv", "still", "still-far"), ("cv",)
    # seed 0 of every entry (main, then more-k at its own K list) before main's seed 1
    assert calls == [(main, [0], [1, 3, 5, 20]), (more_k, [0], [1, 10]), (main, [1], [1, 3, 5, 20])]


def test_a_study_can_go_entry_by_entry_instead(run_toml, monkeypatch):
    """`order = "entries"`: each entry's seeds before the next entry (a study ranks its entries)."""
    calls = []
    real = runfile.evaluate

    def spy(benchmarks, predictors, seeds, k_list=None, **kwargs):
        calls.append((tuple(predictors), list(seeds)))
        return real(benchmarks, predictors, seeds, k_list=k_list, **kwargs)

    run_toml.write_text(run_toml.read_text().replace("[defaults]\n", '[defaults]\norder = "entries"\n'))
    monkeypatch.setattr(runfile, "evaluate", spy)
    run = runfile.load(run_toml)
    assert run.order == "entries" and all(not hasattr(e, "order") for e in run.entries)
    runfile.run(run, progress=False, render=False)
    main = ("cv", "still", "still-far")
    assert calls == [(main, [0]), (main, [1]), (("cv",), [0])]
    run_toml.write_text(run_toml.read_text().replace('order = "entries"', 'order = "random"'))
    with pytest.raises(runfile.RunFileError, match='`order` must be "seeds"'):
        runfile.load(run_toml)


def test_a_frozen_entry_keeps_its_records_of_older_code_and_is_never_run(run_toml, still, tmp_path, capsys):
    """History: after a code change, a frozen entry's records stay where they are (not stale,
    not moved aside, not rerun) and are still rendered; the other entries rerun as usual."""
    runfile.run(runfile.load(run_toml), progress=False)
    before = sorted((tmp_path / "out").rglob("*.json"))
    still.write_text(SOURCE + "\n# edited: a new code fingerprint\n")  # its records are now of older code
    run_toml.write_text(run_toml.read_text().replace('name = "main"\n', 'name = "main"\nfrozen = true\n'))
    run = runfile.load(run_toml)
    assert [e.frozen for e in run.entries] == [True, False]
    summary = runfile.run(run, progress=False)
    assert summary["frozen"] == ["main"] and summary["plan"]["entry"].tolist() == ["more-k"]
    assert summary["superseded"] == [] and sorted((tmp_path / "out").rglob("*.json")) == before
    assert "still-far" in (tmp_path / "BOARD.md").read_text()  # rendered from its records as before
    assert main(["run", str(run_toml), "--dry-run"]) == 0
    assert "frozen (history: rendered, never run): main" in capsys.readouterr().out
    run_toml.write_text(run_toml.read_text().replace("frozen = true", 'frozen = "yes"'))
    with pytest.raises(runfile.RunFileError, match="`frozen` must be true or false"):
        runfile.load(run_toml)


def with_history(run_toml: Path, frozen: list[str], more: str, defaults: str = "") -> runfile.RunFile:
    """The fixture's run file with the named entries frozen, a history document, `defaults`
    added to [defaults] and `more` (variants, live entries) appended, loaded."""
    text = run_toml.read_text()
    for name in frozen:
        text = text.replace(f'name = "{name}"\n', f'name = "{name}"\nfrozen = true\n')
    text = text.replace('leaderboard = "BOARD.md"', 'leaderboard = "BOARD.md"\nhistory = "history/BOARD.md"'
                        + (f"\n{defaults}" if defaults else ""))
    run_toml.write_text(text + more)
    return runfile.load(run_toml)


def test_a_history_document_takes_what_no_live_entry_claims(run_toml, still, tmp_path):
    """`history`: the leaderboard shows only the live entries' cells; the frozen entry's records
    (cv, still, still-far) go to the history document, with its own RUNS.md, each linking the
    other. Kills a history that duplicates the live rows, a live table that keeps frozen rows,
    or a claim that ignores the budget or the K list (cv's K 1,10 records are more-k's)."""
    runfile.run(runfile.load(run_toml), progress=False)
    run = with_history(run_toml, ["main"], f"""
[variants.still-near]
base = "still"
config = {{ offset = 0.5 }}

[[entry]]
name = "next"
benchmarks = ["{TBD}"]
predictors = ["still-near"]
seeds = [0]
""")
    assert run.history == (tmp_path / "history" / "BOARD.md").resolve()
    runfile.run(run, progress=False)
    docs = runfile.documents(run)
    assert [(d.path.name, d.live) for d in docs] == [("BOARD.md", True), ("BOARD.md", False)]
    live, history = docs
    assert sorted(set(zip(live.long["predictor"], live.long["k_list"], strict=True))) == [
        ("cv", (1, 10)), ("still-near", (1, 3, 5, 20))]
    assert sorted(history.long["predictor"].unique()) == ["cv", "still", "still-far"]
    assert set(history.long["k_list"]) == {(1, 3, 5, 20)}
    board, old = (tmp_path / "BOARD.md").read_text(), (tmp_path / "history" / "BOARD.md").read_text()
    assert "still-near" in board and "still-far" not in board and "[history](history/BOARD.md)" in board
    assert "still-far" in old and "still-near" not in old and "[BOARD.md](../BOARD.md)" in old
    assert (tmp_path / "history" / "RUNS.md").is_file()
    run_toml.write_text(run_toml.read_text().replace('leaderboard = "BOARD.md"\n', ""))
    with pytest.raises(runfile.RunFileError, match="`history` needs `leaderboard`"):
        runfile.load(run_toml)


def test_the_readme_shows_the_history_until_the_live_entries_have_records(run_toml, still, tmp_path):
    """A new run's first hours must not blank the README: with no live record it summarises the
    history, says so and links it; once the live entries have records it is theirs. Its links
    resolve from the README's folder (here one below the boards). Kills an empty README
    section, a history shown after live records exist, and links left relative to the board."""
    from egotraj_bench.leaderboard import readme

    runfile.run(runfile.load(run_toml), progress=False, render=False)
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "README.md").write_text(f"# pkg\n\n{readme.START}\n{readme.END}\n")
    run = with_history(run_toml, ["main", "more-k"], f"""
[[entry]]
name = "next"
benchmarks = ["{TBD}"]
predictors = ["still", "cv"]
seeds = [7]
""", defaults='readme = "pkg/README.md"')
    runfile.write_leaderboard(run)
    before = (tmp_path / "pkg" / "README.md").read_text()
    assert "**The current run has no records yet** ([../BOARD.md](../BOARD.md)" in before
    assert "[../history/BOARD.md](../history/BOARD.md)" in before and "[history](../history/BOARD.md)" in before
    assert "[BOARD.md](../BOARD.md)" in before  # the history's own link back to the live board, rebased
    assert "[../history/RUNS.md](../history/RUNS.md)" in before  # the records of what it shows
    view = runfile.readme_view(run, runfile.documents(run))
    assert view.board == "../history/BOARD.md" and set(view.long["seed"]) == {0, 1}
    runfile.run(run, progress=False)  # the live entry's seed 7
    after = (tmp_path / "pkg" / "README.md").read_text()
    assert "no records yet" not in after and "[../BOARD.md](../BOARD.md)" in after
    view = runfile.readme_view(run, runfile.documents(run))
    assert view.board == "../BOARD.md" and set(view.long["seed"]) == {7}
    # one of the live entry's two cells without a record: the README keeps the finished run
    cv = next((tmp_path / "out" / TBD / "cv").glob("test-seed7-*.json"))
    cv.rename(tmp_path / "cv-seed7.json")
    view = runfile.readme_view(run, runfile.documents(run))
    assert view.board == "../history/BOARD.md"
    assert "**The current run has a record in 1 of the 2 cells of `next` so far**" in view.status


def test_rebased_links_resolve_from_the_new_folder_and_leave_urls_and_anchors():
    from egotraj_bench.leaderboard.readme import rebase_links

    text = "[a](history/B.md) [b](../docs/g.md#terms) [c](https://x.org/a) [d](#top) [e](/abs/p.md)"
    assert rebase_links(text, "repo/leaderboard", "repo") == (
        "[a](leaderboard/history/B.md) [b](docs/g.md#terms) [c](https://x.org/a) [d](#top) [e](/abs/p.md)")
    assert rebase_links("[x](../LEADERBOARD.md)", "repo/leaderboard/history", "repo") == "[x](leaderboard/LEADERBOARD.md)"


def test_a_sweeps_folder_gives_the_live_leaderboard_its_robustness_section(run_toml, tmp_path):
    """`robustness = "PATH"` (a folder of sweep records): the leaderboard gets the folder's robustness section (here: no sweep
    records yet), before the paper's reference rows; without the key it has none."""
    runfile.run(runfile.load(run_toml), progress=False)
    assert "## Robustness" not in (tmp_path / "BOARD.md").read_text()
    (tmp_path / "sw").mkdir()
    run_toml.write_text(run_toml.read_text().replace('leaderboard = "BOARD.md"',
                                                     'leaderboard = "BOARD.md"\nrobustness = "sw"'))
    run = runfile.load(run_toml)
    (document,) = runfile.documents(run)
    assert document.extra == ["## Robustness: one noise stage at a time\n\nNo sweep records in `sw/` yet."]
    runfile.write_leaderboard(run)
    board = (tmp_path / "BOARD.md").read_text()
    assert board.index("## Robustness") < board.index("## Paper reference")


def test_a_run_file_readme_gets_its_results_section_rewritten(run_toml, tmp_path):
    from egotraj_bench.leaderboard import readme

    (tmp_path / "README.md").write_text(f"# mine\n{readme.START}\n{readme.END}\ntail\n")
    run_toml.write_text(run_toml.read_text().replace('leaderboard = "BOARD.md"',
                                                     'leaderboard = "BOARD.md"\nreadme = "README.md"'))
    run = runfile.load(run_toml)
    assert run.readme == (tmp_path / "README.md").resolve()
    runfile.run(run, progress=False)
    text = (tmp_path / "README.md").read_text()
    assert text.startswith("# mine\n") and text.endswith(f"{readme.END}\ntail\n")
    assert text.count(readme.START) == 1 and f"No records on {readme.SUITE}" in text  # this run has none there


def test_a_code_change_reruns_and_moves_the_stale_record_aside(run_toml, still, tmp_path):
    runfile.run(runfile.load(run_toml), progress=False)
    old = sorted((tmp_path / "out" / TBD / "still").glob("test-seed0-*.json"))
    still.write_text(SOURCE + "\n# edited: a new code fingerprint\n")
    planned = runfile.plan(runfile.load(run_toml))
    status = {(p.job.predictor, p.job.seed): p.status for p in planned if p.entry.name == "main"}
    assert status[("still", 0)] == "stale" and status[("cv", 0)] == "done"
    summary = runfile.run(runfile.load(run_toml), progress=False)
    assert len(summary["superseded"]) == 4  # still and still-far, two seeds each
    current = sorted((tmp_path / "out" / TBD / "still").glob("test-seed0-*.json"))
    assert len(current) == 1 and current != old
    moved = tmp_path / "out" / SUPERSEDED_DIR / TBD / "still" / old[0].name
    assert moved.exists() and moved.with_name(moved.stem + ".agents.npz").exists()
    # the leaderboard reads one record per setting and seed again
    assert "still" in (tmp_path / "BOARD.md").read_text()


def test_an_entry_with_its_own_results_folder_gets_its_own_leaderboard_section(run_toml, tmp_path):
    """Like the ablation: its records stay in their folder, its section shows them by K with
    the spread over seeds, its variants say what they are, RUNS.md lists its records."""
    add_study(run_toml, ["still", "still-near"], "k_list = [1, 10]", summary="Still, half a metre off")
    runfile.run(runfile.load(run_toml), progress=False)
    own = [read_record(p) for p in sorted((tmp_path / "own").rglob("*.json"))]
    assert sorted((r["predictor"], r["seed"]) for r in own) == [("still", 0), ("still", 1),
                                                                ("still-near", 0), ("still-near", 1)]
    board = (tmp_path / "BOARD.md").read_text()
    section = board.split(f"## Study ({TBD})")[1].split("\n## ")[0]
    assert "records in `own/`" in section and "- `still-near`: Still, half a metre off" in section
    near = [r["metrics"] for r in own if r["predictor"] == "still-near"]
    mean = np.mean([m["minADE@10"] for m in near])
    header, rows = parse_tables(section)[0]
    assert header == ["Predictor", "K=1", "K=10"]  # the entry's own K list
    cells = {row[0]: row[1:] for row in rows}
    # `still` ignores its seed: the two seeds agree, and the cell says so instead of ± 0.00
    assert cells["still-near"][1].startswith(f"{mean:.2f} / ") and cells["still-near"][1].endswith("(2, deterministic)")
    assert "## Study" in (tmp_path / "RUNS.md").read_text()
    (tmp_path / "BOARD.md").unlink()
    assert main(["run", str(run_toml), "--render-only"]) == 0  # the same document, nothing run
    assert (tmp_path / "BOARD.md").read_text() == board


def test_a_section_lists_its_rows_in_the_entrys_order_and_pairs_each_step(run_toml, tmp_path):
    """The ablation's rows are steps (MoFlow, + SI, + EA, the full BiFlow): the entry's order,
    not the registry's, which put the full BiFlow second; each step is paired with the one before."""
    add_study(run_toml, ["still-near", "still"], "seeds = [0]")
    runfile.run(runfile.load(run_toml), progress=False)

    def section() -> str:
        return (tmp_path / "BOARD.md").read_text().split(f"## Study ({TBD})")[1].split("\n## ")[0]

    def rows() -> list[str]:
        return [row[0] for row in parse_tables(section())[0][1]]

    assert rows() == ["still-near", "still"]
    # under it, each row against the one above, at the K the per-agent files keep (1 and 20)
    header, steps = parse_tables(section())[1]
    own = {r["predictor"]: r["metrics"] for r in map(read_record, (tmp_path / "own").rglob("*.json"))}
    assert [row[:4] for row in steps] == [["still", "still-near", TBD, f"minADE@{k}"] for k in (1, 20)]
    for row, k in zip(steps, (1, 20), strict=True):  # one seed each: A - B is the two records' difference
        diff = own["still"][f"minADE@{k}"] - own["still-near"][f"minADE@{k}"]
        shown = float(row[header.index("A − B [95% CI] (m)")].split(" [")[0])
        assert shown == pytest.approx(diff, abs=0.005)  # per-agent files keep centimetres
    run_toml.write_text(run_toml.read_text().replace('predictors = ["still-near", "still"]',
                                                     'predictors = ["still", "still-near"]'))
    assert main(["run", str(run_toml), "--render-only"]) == 0
    assert rows() == ["still", "still-near"]


def test_a_section_labels_its_rows_by_its_own_records_only(run_toml, tmp_path):
    """An older study in the same folder (another benchmark, another K list) must not make the
    section tell its rows apart by K: the ablation's BiFlow read "biflow (K 1,5,10,20)"."""
    t2fpv = write_t2fpv(tmp_path / "t2fpv", num_scenes=6)
    for name, benchmark, k_list, more in (("study", TBD, [1, 10], ""),
                                          ("older", "T2FPV-ETH-Hotel-v0", [1, 20],
                                           f'benchmark_options = {{ data_dir = "{t2fpv}" }}')):
        run_toml.write_text(run_toml.read_text() + f"""
[[entry]]
name = "{name}"
results_dir = "own"
benchmarks = ["{benchmark}"]
predictors = ["still"]
seeds = [0]
k_list = {k_list}
{more}
""")
    runfile.run(runfile.load(run_toml), progress=False)
    board = (tmp_path / "BOARD.md").read_text()
    for title, ks in ((f"Study ({TBD})", ["K=1", "K=10"]), ("Older (T2FPV-ETH-Hotel-v0)", ["K=1", "K=20"])):
        header, rows = parse_tables(board.split(f"## {title}")[1].split("\n## ")[0])[0]
        assert header == ["Predictor", *ks] and [row[0] for row in rows] == ["still"]


def test_the_leaderboard_and_readme_say_how_far_the_run_file_is(run_toml, tmp_path):
    """Counted per entry from the records the tables show, at the entry's own K list: more-k's
    cv record (K 1,10) in the same folder must not fill the gap of main's cv (K 1,3,5,20)."""
    from egotraj_bench.leaderboard import readme

    run = runfile.load(run_toml)
    assert runfile.progress(run)[["records", "planned", "complete cells"]].values.tolist() == [[0, 6, 0], [0, 1, 0]]
    (tmp_path / "README.md").write_text(f"{readme.START}\n{readme.END}\n")
    run_toml.write_text(run_toml.read_text().replace('leaderboard = "BOARD.md"',
                                                     'leaderboard = "BOARD.md"\nreadme = "README.md"'))
    runfile.run(runfile.load(run_toml), progress=False)
    board = (tmp_path / "BOARD.md").read_text()
    done = ("**How far `runs.toml` is** (the records shown here, of the matrix it plans): main 6 of 6 records, "
            "3 of 3 cells with all 2 seeds; more-k 1 of 1 records, 1 of 1 cells with its seed.")
    assert board.split("\n\n")[2] == done  # first, under the intro
    assert done in (tmp_path / "README.md").read_text()
    main_cv = [p for p in (tmp_path / "out" / TBD / "cv").glob("test-seed0-*.json")
               if read_record(p)["k_list"] == [1, 3, 5, 20]]
    assert len(main_cv) == 1
    main_cv[0].unlink()
    assert main(["run", str(run_toml), "--render-only"]) == 0
    note = (tmp_path / "BOARD.md").read_text().split("\n\n")[2]
    assert note.startswith("**How far `runs.toml` is** (the records shown here, of the matrix it plans): main 5 of "
                           "6 records, 2 of 3 cells with all 2 seeds; more-k 1 of 1 records, 1 of 1 cells with its seed. "
                           "Until every cell has its seeds")
    assert note.endswith("`--dry-run` on the run file gives the hours left.")


def test_a_new_variant_in_its_own_folder_is_estimated_from_its_base_in_the_main_folder(run_toml):
    runfile.run(runfile.load(run_toml), progress=False, render=False)
    add_study(run_toml, ["still-near"])
    run = runfile.load(run_toml)
    table = runfile.run(run, dry_run=True, progress=False)["plan"].set_index("entry")
    assert table.loc["study", ["to run", "same budget", "unestimated"]].tolist() == [2, 2, 0]
    still = [read_record(p)["elapsed_s"] for p in (run_toml.parent / "out" / TBD / "still").glob("*.json")]
    item = next(p for p in runfile.plan(run) if p.entry.name == "study")
    assert runfile.job_estimate(item, run) == (pytest.approx(float(np.median(still))), "same budget")
    assert runfile.job_estimate(item) == (None, None)  # without the run file: no base, no main folder


def test_jobs_whose_model_an_earlier_or_finished_job_trains_are_estimated_by_their_prediction(tmp_path):
    """A val entry after its test entry (the schedule study's layout): in run order the test job
    trains, the val job of the same fit predicts only; a finished test job's fit counts too while
    its checkpoint is in this machine's cache (a record made elsewhere retrains), and another seed
    trains its own. Its estimate is then the records' prediction time."""
    from egotraj_bench.jobs import Job

    run = runfile.load(write(tmp_path / "runs.toml", """
[defaults]
results_dir = "out"
budget = "cpu-v2"
[[entry]]
name = "test"
benchmarks = ["EgoSim-Crowd-v1"]
predictors = ["sgnet"]
seeds = [0, 1]
[[entry]]
name = "val"
split = "val"
benchmarks = ["EgoSim-Crowd-v1"]
predictors = ["sgnet"]
seeds = [0, 1]
"""))
    test, val = run.entries

    def job(entry, seed, status="run"):
        made = Job("sgnet", "EgoSim-Crowd-v1", seed=seed, split=entry.split, budget="cpu-v2", learned=True,
                   identity={"entry": entry.name, "seed": seed})
        return runfile.PlannedJob(entry, made, status)

    planned = [job(test, 0), job(test, 1, "done"), job(val, 0), job(val, 1)]
    finished = planned[1].job.record_path(test.results_dir)
    finished.parent.mkdir(parents=True)
    finished.write_text(json.dumps({"training": {"checkpoint": "sgnet/EgoSim-Crowd-v1/cpu-v2-seed1-abc"}}))
    kept = settings.cache_root() / "checkpoints" / "sgnet" / "EgoSim-Crowd-v1" / "cpu-v2-seed1-abc"
    assert runfile.reusing_fits(planned, run) == {id(planned[2].job)}  # that fit's checkpoint is not here
    kept.mkdir(parents=True)
    (kept / "best.pt").write_bytes(b"weights")
    assert runfile.reusing_fits(planned, run) == {id(planned[2].job), id(planned[3].job)}
    assert runfile.reusing_fits(planned[2:], run) == set()  # without the test jobs each val job trains
    folder = tmp_path / "out" / "EgoSim-Crowd-v1" / "sgnet"
    finished.unlink()  # the estimates below read the folder's records
    (folder / "a.json").write_text(json.dumps({"budget": "cpu-v2", "suite": "EgoSim-Crowd-v1", "elapsed_s": 700.0,
                                               "training": {"seconds": 650.0}}))
    assert runfile.job_estimate(planned[2], run, fitted=True) == (50.0, "same budget")
    assert runfile.job_estimate(planned[2], run) == (700.0, "same budget")


def test_a_time_limit_leaves_the_jobs_that_would_not_end_in_time_for_a_rerun(run_toml, tmp_path, capsys,
                                                                              monkeypatch):
    # evaluation's clock, faked: one second passes between any two readings, whatever the load
    ticks = iter(range(10**6))
    monkeypatch.setattr(evaluate_module, "now", lambda: 1e9 + next(ticks))
    # a limit over by the time the first job could start: nothing starts, the run says so
    assert main(["run", str(run_toml), "--time-limit", "0.01", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "7 job(s) not started" in out and "run the same command again" in out
    assert "this run: 0 record(s) saved, 0 failed, 7 not started; now main 0 of 6 records" in out
    assert not list((tmp_path / "out").rglob("*.json"))
    assert main(["run", str(run_toml), "--time-limit", "2h", "--quiet"]) == 0  # time enough: all seven run
    out = capsys.readouterr().out
    assert "job(s) not started" not in out
    # the plan table is the one it started from (7 to run); the last line says where it ended
    assert out.index("the plan this run started from:") < out.index("7 to run")
    assert out.rstrip().endswith("this run: 7 record(s) saved, 0 failed, 0 not started; now main 6 of 6 records, "
                                 "3 of 3 cells with all 2 seeds; more-k 1 of 1 records, 1 of 1 cells with its seed "
                                 "(the matrix is complete)")
    assert len(list((tmp_path / "out").rglob("*.json"))) == 7


@pytest.mark.parametrize("bad", ["1h30", "soon", "0", "-5m"])
def test_a_bad_time_limit_is_one_error_naming_the_format(run_toml, bad, capsys):
    with pytest.raises(SystemExit) as stop:
        main(["run", str(run_toml), f"--time-limit={bad}"])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert "--time-limit" in err and ("90m" in err or "more than 0" in err)


def test_the_dry_run_replays_the_batches_on_the_estimates(run_toml, monkeypatch, capsys):
    """Seconds each, by hand: seed 0 of main on 2 workers in cost order cv 1, still-far 4, still 10:
    cv and still-far start at 0, still at 1 when cv ends: the batch ends at 11. More-k (cv) takes
    1 more, seed 1 of main 11 more: 23 s, not the 31 s / 2 workers of job time."""
    seconds = {"cv": 1.0, "still-far": 4.0, "still": 10.0}
    evaluate_module = importlib.import_module("egotraj_bench.evaluate")  # cost_order's estimates
    monkeypatch.setattr(evaluate_module, "estimate_seconds", lambda job, folder, fitted=False: seconds[job.predictor])
    monkeypatch.setattr(runfile, "job_estimate", lambda item, run_file=None, fitted=False: (seconds[item.job.predictor], "same budget"))
    run = runfile.load(run_toml)
    planned = runfile.run(run, dry_run=True, progress=False)["planned"]
    assert runfile.simulate(planned, run, workers=2) == {"wall_s": 23.0, "started": 7, "not_started": 0,
                                                         "unestimated": 0}
    assert runfile.simulate(planned, run, workers=1)["wall_s"] == 31.0
    # 12 s: main seed 0 ends at 11, more-k's cv at 12; seed 1 starts at 12 and nothing fits
    assert runfile.simulate(planned, run, workers=2, time_limit=12) == {"wall_s": 12.0, "started": 4,
                                                                        "not_started": 3, "unestimated": 0}
    assert main(["run", str(run_toml), "--dry-run", "--executor", "process", "--workers", "2",
                 "--time-limit", "12s"]) == 0
    out = capsys.readouterr().out
    assert "(about 0.0 h on 2 workers, batch after batch)" in out  # 23 s: the whole run, not the 12 s
    assert "4 job(s) would start, 3 would be left for a rerun" in out


def test_render_only_needs_a_leaderboard_to_write(run_toml, capsys):
    run_toml.write_text(run_toml.read_text().replace('leaderboard = "BOARD.md"\n', ""))
    assert main(["run", str(run_toml), "--render-only"]) == 2
    assert "names no leaderboard" in capsys.readouterr().err


def _stale_after_edit(run_toml, still, tmp_path):
    """Run once, edit Still's code: its four records (two seeds, still and still-far) go stale."""
    runfile.run(runfile.load(run_toml), progress=False)
    still.write_text(SOURCE + "\n# edited: a new code fingerprint\n")
    return sorted((tmp_path / "out" / TBD / "still").glob("test-seed*.json"))


def test_changed_data_files_rerun_and_move_the_records_of_the_old_files_aside(run_toml, tmp_path):
    """The same benchmark id with other files (a new download; an EgoSim fix that changed the
    crowd it generates): its records are stale, not a second cell the leaderboard refuses."""
    runfile.run(runfile.load(run_toml), progress=False)
    old = sorted((tmp_path / "out" / TBD / "cv").glob("test-seed0-*.json"))
    write_tbd(tmp_path / "egotraj", num_scenes=12)
    planned = runfile.plan(runfile.load(run_toml))
    status = {(p.entry.name, p.job.predictor, p.job.seed): p.status for p in planned}
    assert set(status.values()) == {"stale"}, status
    summary = runfile.run(runfile.load(run_toml), progress=False)
    assert len(summary["superseded"]) == len(set(summary["superseded"])) == 7  # each named once
    current = sorted((tmp_path / "out" / TBD / "cv").glob("test-seed0-*.json"))
    assert len(current) == 2 and not set(current) & set(old)  # the main and more-k settings, new data
    assert all(read_record(p)["num_scenes"] == 12 for p in current)
    assert all((tmp_path / "out" / SUPERSEDED_DIR / TBD / "cv" / p.name).exists() for p in old)
    assert "still-far" in (tmp_path / "BOARD.md").read_text()  # rendered: no second data version in a column


def test_records_of_other_data_move_aside_before_any_job_runs(run_toml, still, tmp_path, monkeypatch):
    """A stopped run must not leave old-data records beside new ones (the leaderboard refuses
    a column of two data versions); records that are stale by code only wait for their rerun."""
    runfile.run(runfile.load(run_toml), progress=False)
    old_data = sorted((tmp_path / "out" / TBD).rglob("test-seed*.json"))
    write_tbd(tmp_path / "egotraj", num_scenes=12)

    def stopped(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(runfile, "evaluate", stopped)
    with pytest.raises(KeyboardInterrupt):
        runfile.run(runfile.load(run_toml), progress=False)
    assert old_data and not any(p.exists() for p in old_data)
    assert all((tmp_path / "out" / SUPERSEDED_DIR / p.relative_to(tmp_path / "out")).exists() for p in old_data)
    assert all((tmp_path / "out" / SUPERSEDED_DIR / p.relative_to(tmp_path / "out")).with_name(
        p.stem + ".agents.npz").exists() for p in old_data)


def test_a_stale_record_moves_aside_as_soon_as_its_seed_is_rerun(run_toml, still, tmp_path, monkeypatch):
    old = _stale_after_edit(run_toml, still, tmp_path)
    real, seen = runfile.evaluate, []

    def spy(benchmarks, predictors, seeds, **kwargs):
        seen.append((list(seeds), sorted(p.name for p in (tmp_path / "out" / TBD / "still").glob("*.json"))))
        return real(benchmarks, predictors, seeds, **kwargs)

    monkeypatch.setattr(runfile, "evaluate", spy)
    runfile.run(runfile.load(run_toml), progress=False, render=False)
    (seed0, before0), (seed1, before1) = seen
    assert seed0 == [0] and before0 == [p.name for p in old]
    assert seed1 == [1] and old[0].name not in before1 and old[1].name in before1  # seed 0's went at once
    assert len(before1) == 2  # seed 0's fresh record and seed 1's stale one, never two of a seed


def test_a_stale_record_moves_aside_the_moment_its_replacement_is_saved(run_toml, still, tmp_path, monkeypatch):
    """Not at the end of the seed's batch: a run killed (SIGKILL: no `finally`) while other
    jobs of the batch still train leaves no stale twin beside a fresh record."""
    _stale_after_edit(run_toml, still, tmp_path)
    real, twins = runfile.evaluate, []

    def spy(benchmarks, predictors, seeds, on_record=None, **kwargs):
        def watched(job, record):
            on_record(job, record)
            folder = tmp_path / "out" / TBD / job.predictor
            twins.append(len(list(folder.glob(f"test-seed{job.seed}-*.json"))))
        return real(benchmarks, predictors, seeds, on_record=watched, **kwargs)

    monkeypatch.setattr(runfile, "evaluate", spy)
    runfile.run(runfile.load(run_toml), progress=False, render=False)
    assert twins == [1, 1, 1, 1]  # still and still-far, two seeds: one record of a seed at every moment


def test_sigterm_during_a_run_still_moves_the_superseded_records_aside(run_toml, still, tmp_path, monkeypatch,
                                                                       capsys):
    """`kill` (or the end of a session) mid-run: the CLI exits 143 and the records that were
    rerun before the signal do not stay beside their stale twins."""
    import os
    import signal

    old = _stale_after_edit(run_toml, still, tmp_path)
    real = runfile.evaluate

    def killed_in_seed_1(benchmarks, predictors, seeds, **kwargs):
        if seeds == [1]:
            os.kill(os.getpid(), signal.SIGTERM)
        return real(benchmarks, predictors, seeds, **kwargs)

    monkeypatch.setattr(runfile, "evaluate", killed_in_seed_1)
    before = signal.getsignal(signal.SIGTERM)
    assert main(["run", str(run_toml), "--quiet"]) == 143
    assert "terminated; finished jobs are saved" in capsys.readouterr().err
    assert signal.getsignal(signal.SIGTERM) is before  # the CLI's handler is gone again
    left = sorted(p.name for p in (tmp_path / "out" / TBD / "still").glob("*.json"))
    assert old[0].name not in left and old[1].name in left  # seed 0 rerun and moved; seed 1 untouched
    assert (tmp_path / "out" / SUPERSEDED_DIR / TBD / "still" / old[0].name).exists()


@pytest.mark.parametrize("text, words", [
    ("[[entry]]\nbenchmarks = ['X-v0']\n", "`predictors` must be a non-empty list"),
    ("[[entry]]\nbenchmarks = ['X-v0']\npredictors = ['cv']\nseeds = [-1]\n", "`seeds` must be"),
    ("[[entry]]\nbenchmarks = ['X-v0']\npredictors = ['cv']\nepochs = 3\n", "unknown key(s) ['epochs']"),
    ("[defaults]\nbudget = 'cpu'\n", "no [[entry]] tables"),
    ("[default]\n", "unknown top-level table(s) ['default']"),
    ("[variants.x]\nconfig = {}\n[[entry]]\nbenchmarks = ['X-v0']\npredictors = ['x']\n", "needs `base`"),
    ("this is = not toml ]", "not a readable TOML run file"),
    ("[[entry]]\nname = 'a'\nbenchmarks = ['X-v0']\npredictors = ['cv']\n"
     "[[entry]]\nname = 'a'\nbenchmarks = ['X-v0']\npredictors = ['cv']\n", "two entries are named 'a'"),
    # strict types: a quoted "no" is not false, a number names no folder, an entry is a table
    ("[[entry]]\nbenchmarks = ['X-v0']\npredictors = ['cv']\nstratify = 'no'\n", "`stratify` must be true or false"),
    ("[defaults]\nstratify = 1\n[[entry]]\nbenchmarks = ['X-v0']\npredictors = ['cv']\n", "`stratify` must be"),
    ("[[entry]]\nbenchmarks = ['X-v0']\npredictors = ['cv']\nresults_dir = 3\n", "`results_dir` must be a file"),
    ("[defaults]\nleaderboard = ''\n[[entry]]\nbenchmarks = ['X-v0']\npredictors = ['cv']\n", "`leaderboard` must"),
    ("entry = 3\n", "`entry` must be [[entry]] tables"),
    ("variants = 'x'\n[[entry]]\nbenchmarks = ['X-v0']\npredictors = ['cv']\n", "`variants` must be tables"),
    ("[variants.x]\nbase = 3\n[[entry]]\nbenchmarks = ['X-v0']\npredictors = ['cv']\n", "`base` must name"),
    ("[[entry]]\nbenchmarks = ['X-v0']\npredictors = ['cv']\nk_list = [1, true]\n", "`k_list` must be"),
    ("[[entry]]\nbenchmarks = ['X-v0']\npredictors = ['cv']\nseeds = [true]\n", "`seeds` must be"),
    ("[[entry]]\nbenchmarks = ['X-v0']\npredictors = ['cv']\nconfig = {cv = 1}\n", "`config` must map"),
    ("[[entry]]\nbenchmarks = ['X-v0']\npredictors = ['cv']\nbudget = 5\n", "`budget` must be a string"),
])
def test_a_bad_run_file_is_one_error_naming_the_place(tmp_path, text, words):
    path = write(tmp_path / "bad.toml", text)
    with pytest.raises(runfile.RunFileError) as info:
        runfile.load(path)
    assert words in str(info.value) and str(path) in str(info.value)


def test_unknown_ids_in_an_entry_fail_at_planning_with_the_entry_named(tmp_path):
    path = write(tmp_path / "r.toml", "[[entry]]\nname = 'typo'\nbenchmarks = ['EgoSim-Crowd-v0']\n"
                                      "predictors = ['biflw']\n")
    with pytest.raises(runfile.RunFileError, match="entry 'typo'.*biflw"):
        runfile.plan(runfile.load(path))


def test_the_cli_dry_run_prints_the_plan(run_toml, capsys):
    assert main(["run", str(run_toml), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "| main " in out and "7 job(s) planned, 0 done, 7 to run" in out and "h of job time for" in out
    runfile.run(runfile.load(run_toml), progress=False)  # records with job times: estimates for a rerun
    next(run_toml.parent.joinpath("out", TBD, "still").glob("*seed0*.json")).unlink()
    assert main(["run", str(run_toml), "--dry-run", "--executor", "process", "--workers", "2"]) == 0
    assert "on 2 workers, batch after batch) for those with an estimate, 0 without" in capsys.readouterr().out
    assert main(["run", str(run_toml.with_name("missing.toml"))]) == 2
    assert "error: run file" in capsys.readouterr().err


def test_the_cli_list_names_every_job_left_in_the_order_a_run_starts_them(run_toml, still, tmp_path, capsys,
                                                                         monkeypatch):
    evaluate_module = sys.modules["egotraj_bench.evaluate"]  # the package's `evaluate` is the function
    assert main(["run", str(run_toml), "--list"]) == 0  # implies --dry-run: nothing runs
    out = capsys.readouterr().out
    assert not (tmp_path / "out").exists() and out.count("| new ") == 7
    runfile.run(runfile.load(run_toml), progress=False)
    next((tmp_path / "out" / TBD / "cv").glob("test-seed1-*.json")).unlink()
    assert main(["run", str(run_toml), "--dry-run", "--list"]) == 0
    assert capsys.readouterr().out.count("| main ") == 2  # the plan's row and cv seed 1
    still.write_text(SOURCE + "\n# edited: a new code fingerprint\n")
    run = runfile.load(run_toml)
    todo = runfile.todo_table(runfile.run(run, dry_run=True, progress=False)["planned"], run)
    assert sorted(todo[["seed", "predictor", "why"]].values.tolist()) == [
        [0, "still", "stale: older code"], [0, "still-far", "stale: older code"], [1, "cv", "new"],
        [1, "still", "stale: older code"], [1, "still-far", "stale: older code"]]
    assert todo["entry"].unique().tolist() == ["main"] and todo["estimate_min"].notna().all()
    started = []
    real = evaluate_module.run_job

    def spy(job):
        started.append([job.seed, job.predictor])
        return real(job)

    monkeypatch.setattr(evaluate_module, "run_job", spy)
    runfile.run(runfile.load(run_toml), progress=False, render=False)
    listed = todo[["seed", "predictor"]].values.tolist()
    # the run's batches in its order; within one, the order of the estimates of the moment (a batch
    # starts after the records of the one before landed, so its estimates may have moved)
    assert [seed for seed, _ in started] == [seed for seed, _ in listed] and sorted(started) == sorted(listed)


def test_entry_runs_only_the_named_entries_and_still_renders_the_whole_board(run_toml, tmp_path, capsys):
    """`--entry NAME`: the main table first, a study reusing its models later; a name that is not a
    live entry is one error line naming the live ones."""
    assert main(["run", str(run_toml), "--entry", "more-k", "--list"]) == 0
    out = capsys.readouterr().out
    assert out.count("| more-k ") == 2 and "| main " not in out  # its plan row and its one job
    runfile.run(runfile.load(run_toml), progress=False, only=["more-k"])
    records = sorted(p.name.split("-")[1] for p in (tmp_path / "out").rglob("*.json"))
    assert records == ["seed0"]  # cv seed 0 with k 1 and 10, nothing of `main`
    assert (tmp_path / "BOARD.md").exists()
    plan = runfile.plan_table(runfile.plan(runfile.load(run_toml)))
    assert plan.set_index("entry")["done"].to_dict() == {"main": 0, "more-k": 1}
    write(run_toml, run_toml.read_text().replace('name = "more-k"', 'name = "more-k"\nfrozen = true'))
    capsys.readouterr()
    for name, says in (("nope", "has no entry 'nope': its entries are 'main'"), ("more-k", "is frozen")):
        assert main(["run", str(run_toml), "--entry", name, "--dry-run"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: ") and says in err[0], err


def test_a_slice_of_the_matrix_keeps_the_entries_benchmarks_predictors_and_seeds_named(tmp_path):
    """`narrowed` (`run --benchmark/--predictor/--seed`): a member is cut out of its suite, a sweep
    base brings its levels, a suite brings its members' sweeps, entries left empty drop out and a
    frozen one stays as it was; a name no live entry has is an error naming what they have."""
    from egotraj_bench.egosim.sweeps import with_sweeps

    run = runfile.load(write(tmp_path / "runs.toml", """
[defaults]
results_dir = "out"
seeds = [0, 1, 2]
[[entry]]
name = "main"
benchmarks = ["EgoSim-ETH-v2", "EgoSim-Crowd-v2"]
predictors = ["cv", "kalman"]
[[entry]]
name = "sweeps"
benchmarks = ["EgoSim-ETH-Hotel-v2"]
predictors = ["cv"]
seeds = [0]
sweeps = ["miss"]
[[entry]]
name = "old"
frozen = true
benchmarks = ["EgoSim-Crowd-v1"]
predictors = ["interp-cv"]
"""))
    hotel = "EgoSim-ETH-Hotel-v2"
    levels = with_sweeps([hotel], ["miss"])
    assert len(levels) > 3 and levels[0] == hotel

    def shape(cut):
        return {e.name: (e.benchmarks, e.predictors, e.seeds) for e in cut.entries}

    assert runfile.narrowed(run) is run
    assert shape(runfile.narrowed(run, benchmarks=[hotel], seeds=[1])) == {
        "main": ([hotel], ["cv", "kalman"], [1]), "old": (["EgoSim-Crowd-v1"], ["interp-cv"], [0, 1, 2])}
    assert shape(runfile.narrowed(run, benchmarks=[hotel]))["sweeps"] == (levels, ["cv"], [0])
    suite = shape(runfile.narrowed(run, benchmarks=["EgoSim-ETH-v2"], predictors=["cv"]))
    assert len(suite["main"][0]) == 5 and "EgoSim-Crowd-v2" not in suite["main"][0] and suite["sweeps"][0] == levels
    assert set(shape(runfile.narrowed(run, predictors=["kalman"]))) == {"main", "old"}
    assert shape(runfile.narrowed(run, benchmarks=[levels[2]]))["sweeps"][0] == [levels[2]]
    for kind, name, says in (("benchmarks", ["EgoSim-Crowd-v1"], "has benchmark EgoSim-Crowd-v1: theirs are "
                              "EgoSim-ETH-v2, EgoSim-Crowd-v2, EgoSim-ETH-Hotel-v2"),
                             ("predictors", ["interp-cv"], "has predictor interp-cv: theirs are cv, kalman"),
                             ("seeds", [3], "has seed 3: theirs are 0, 1, 2")):
        with pytest.raises(runfile.RunFileError, match=says):
            runfile.narrowed(run, **{kind: name})


def test_run_benchmark_predictor_seed_plan_and_run_only_that_slice_and_render_the_whole_board(run_toml, tmp_path,
                                                                                              capsys):
    """The CLI options: `--list` shows only the slice, a run writes only its records and the board is
    still rendered from every record; an unknown name is one `error:` line."""
    assert main(["run", str(run_toml), "--predictor", "cv", "--seed", "1", "--list"]) == 0
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if line.startswith("| main ") and "| cv " in line]
    jobs = out.split("estimate from")[-1]  # the one-row-per-job table
    assert len(rows) == 1 and "| more-k " not in jobs and "still" not in jobs
    assert main(["run", str(run_toml), "--predictor", "cv", "--seed", "1", "--quiet"]) == 0
    made = sorted((p.parent.name, p.name.split("-")[1]) for p in (tmp_path / "out").rglob("*.json"))
    assert made == [("cv", "seed1")]
    assert "main 1 of 6 records" in (tmp_path / "BOARD.md").read_text()  # the whole file's progress, not the slice's
    capsys.readouterr()
    assert main(["run", str(run_toml), "--seed", "5", "--dry-run"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "has seed 5: theirs are 0, 1" in err[0]


def test_the_committed_run_file_reads_and_names_real_predictors():
    """leaderboard/runs.toml: every entry plans (ids exist, settings are known) without data."""
    run = runfile.load(REPO / "leaderboard" / "runs.toml")
    runfile.register_variants(run)
    names = {name for entry in run.entries for name in entry.predictors}
    assert set(predictor_registry.ids()) >= names
    assert {entry.budget for entry in run.entries if entry.frozen} == {"cpu-converged"}  # v1, history
    assert {entry.budget for entry in run.entries if not entry.frozen} == {"cpu-v2"}
    for name in ("ego-view", "v2-ego-view"):
        ego = next(e for e in run.entries if e.name == name)
        assert ego.seeds == [0, 1, 2] and {"biflow", "moflow+cofe", "tutr+cofe"} <= set(ego.predictors)
    assert run.history is not None and run.robustness is not None
    assert json.dumps(run.variants["biflow-si"]["config"], sort_keys=True) == \
        '{"ego_anchor": false, "shared_encoder": false}'


def test_the_leaderboard_command_renders_a_run_files_board_through_it_and_never_clobbers_it(run_toml, tmp_path,
                                                                                            capsys):
    runfile.run(runfile.load(run_toml), progress=False)  # the run renders its board, with its progress note
    expected = {name: (tmp_path / name).read_text() for name in ("BOARD.md", "RUNS.md")}
    assert expected["BOARD.md"].count("**How far `runs.toml` is**") == 1
    for name in expected:
        (tmp_path / name).write_text("stale")
    capsys.readouterr()
    assert main(["leaderboard", "--results-dir", str(tmp_path / "out")]) == 0  # its folder: through the run file
    assert {name: (tmp_path / name).read_text() for name in expected} == expected
    assert "through" in capsys.readouterr().err
    mine = tmp_path / "mine"
    assert main(["evaluate", "-b", TBD, "-p", "cv", "--results-dir", str(mine), "--quiet",
                 "--data-dir", str(tmp_path / "egotraj")]) == 0
    capsys.readouterr()
    assert main(["leaderboard", "--results-dir", str(mine), "--out", str(tmp_path / "BOARD.md")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "is the leaderboard of" in err[0]
    assert (tmp_path / "BOARD.md").read_text() == expected["BOARD.md"]  # another folder never writes over it


def test_a_run_file_is_its_own_confirmation_of_a_large_training_plan(run_toml, monkeypatch):
    """`evaluate` refuses more than 20 trainings unasked; a run file declares its matrix, so it asks."""
    limits = []
    real = runfile.evaluate

    def spy(*args, **kwargs):
        limits.append(kwargs.get("max_training_jobs", "default"))
        return real(*args, **kwargs)

    monkeypatch.setattr(runfile, "evaluate", spy)
    runfile.run(runfile.load(run_toml), progress=False, render=False)
    assert limits and set(limits) == {None}


class BuildFails(eb.Predictor):
    def __init__(self, **config):
        raise RuntimeError("no weights found")


@pytest.mark.parametrize("isolate", [[], ["--isolate"]])
def test_a_predictor_that_cannot_be_built_is_one_error_line_and_a_log(isolate, tmp_path, capsys):
    data = write_tbd(tmp_path / "egotraj", num_scenes=4)
    path = write(tmp_path / "r.toml", f"[[entry]]\nname = 'e'\nbenchmarks = ['{TBD}']\npredictors = ['build-fails']\n"
                                      f"benchmark_options = {{ data_dir = '{data}' }}\n")
    predictor_registry.register("build-fails", BuildFails, replace=True)
    try:
        assert main(["run", str(path), "--quiet", *isolate]) == 2
    finally:
        predictor_registry.unregister("build-fails")
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert "entry 'e': predictor 'build-fails' could not be built (RuntimeError: no weights found)" in err
    log = tmp_path / "results" / "failed" / "build-fails.build.txt"
    assert log.is_file() and "Traceback" in log.read_text() and str(log) in err


def test_an_entry_with_sweeps_adds_every_severity_level_after_each_benchmark(tmp_path):
    """`sweeps`: extra test sets for one fit (issue 41); the committed sweep run file plans."""
    from egotraj_bench.egosim.sweeps import LEVELS, sweep_id

    path = write(tmp_path / "runs.toml", '[[entry]]\nbenchmarks = ["EgoSim-Crowd-v2"]\npredictors = ["cv"]\n'
                                         'sweeps = ["occlusion", "miss"]\n')
    entry = runfile.load(path).entries[0]
    assert entry.benchmarks == ["EgoSim-Crowd-v2"] + [sweep_id("EgoSim-Crowd-v2", stage, level)
                                                      for stage in ("occlusion", "miss") for level in LEVELS
                                                      if level != 1.0]  # level 1 is the base's own record
    bad = write(tmp_path / "bad.toml", '[[entry]]\nbenchmarks = ["EgoSim-Crowd-v2"]\npredictors = ["cv"]\n'
                                       'sweeps = ["blur"]\n')
    with pytest.raises(runfile.RunFileError, match="entry 1.*unknown sweep stage blur"):
        runfile.load(bad)
    committed = runfile.load(Path(__file__).parents[1] / "leaderboard" / "studies" / "sweeps" / "runs.toml")
    # the crowd (6 stages: its preset has no range noise), Zara2 and Hotel (7 each), each after its base
    assert len(committed.entries[0].benchmarks) == 3 + 6 * (len(LEVELS) - 1) + 2 * 7 * (len(LEVELS) - 1)
    learned = next(e for e in committed.entries if e.name == "learned-sweeps")  # the crowd and Hotel
    assert len(learned.benchmarks) == 2 + 13 * (len(LEVELS) - 1) and learned.seeds == [0, 1, 2]  # no level 1
    assert learned.budget == "cpu-v2" and "biflow" in learned.predictors
