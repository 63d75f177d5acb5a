"""Leaderboard tables against hand-computed values: seed means, suite AVG, marks, files."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from egotraj_bench.leaderboard import (
    k_table,
    load_records,
    load_results,
    main_table,
    records_to_frame,
    render,
    strata_table,
    write,
)

SUITE = "ETH-UCY-v0"
ETH, HOTEL, UNIV = "ETH-UCY-Eth-v0", "ETH-UCY-Hotel-v0", "ETH-UCY-Univ-v0"
TBD = "EgoTraj-TBD-v0"

# (predictor, benchmark) -> K=20 (minADE, minFDE) for seed 0 and seed 1.
K20 = {
    ("cv", ETH): [(0.50, 1.00), (0.70, 1.20)],  # mean 0.60/1.10
    ("lstm", ETH): [(0.40, 0.80), (0.40, 0.80)],  # 0.40/0.80
    ("sgan", ETH): [(0.30, 0.60), (0.50, 0.80)],  # 0.40/0.70: ties lstm on ADE, wins on FDE
    ("cv", HOTEL): [(0.20, 0.40), (0.20, 0.40)],  # 0.20/0.40
    ("lstm", HOTEL): [(0.30, 0.50), (0.10, 0.30)],  # 0.20/0.40: exact tie with cv
    ("sgan", HOTEL): [(0.30, 0.50), (0.30, 0.50)],  # 0.30/0.50
    ("cv", UNIV): [(0.80, 1.60), (0.80, 1.60)],
    ("lstm", UNIV): [(0.60, 1.20), (0.60, 1.20)],  # sgan has no Univ run
    ("cv", TBD): [(0.90, 1.80), (0.90, 1.80)],
    ("sgan", TBD): [(0.70, 1.50), (0.70, 1.50)],  # lstm has no TBD run
}
# Offsets added to the K=20 values for the smaller K, except where OWN_K says otherwise.
K_OFFSET = {1: 1.0, 3: 0.5, 5: 0.25}
OWN_K = {("cv", TBD): {1: (1.00, 2.00)}, ("sgan", TBD): {1: (1.20, 2.20)}}
STRATA = {
    ("cv", TBD): [
        {"occluded=yes": (1.0, 2.0, 10), "occluded=no": (0.8, 1.6, 30)},
        {"occluded=yes": (1.2, 2.2, 10), "occluded=no": (0.8, 1.6, 30)},
    ],
    ("sgan", TBD): [
        {"occluded=yes": (0.9, 1.9, 10), "occluded=no": (0.7, 1.4, 30)},
        {"occluded=yes": (0.9, 1.9, 10), "occluded=no": (0.7, 1.4, 30)},
    ],
}


def make_record(
    predictor: str, benchmark: str, seed: int, ade: float, fde: float,
    suite: str | None = None, strata: dict | None = None, own_k: dict | None = None,
) -> dict:
    metrics = {"minADE@20": ade, "minFDE@20": fde, "history_error": 0.0}
    for k, offset in K_OFFSET.items():
        metrics[f"minADE@{k}"], metrics[f"minFDE@{k}"] = (own_k or {}).get(k, (ade + offset, fde + offset))
    strata_dict = {
        name: {"minADE@20": a, "minFDE@20": f, "num_agents": n}
        for name, (a, f, n) in (strata or {}).items()
    }
    return {
        "schema": 1, "predictor": predictor, "benchmark": benchmark, "suite": suite,
        "split": "test", "seed": seed, "budget": None, "num_scenes": 10, "num_agents": 40,
        "metrics": metrics, "strata": strata_dict, "predictor_config": {},
        "provenance": {
            "package_version": "0.1.0", "git_revision": "abc1234",
            "data_sha256": {f"{benchmark}.npz": "0123456789abcdef" * 4},
        },
        "created": "2026-12-12T10:00:00Z", "elapsed_s": 1.0,
    }


def all_records() -> list[dict]:
    records = []
    for (predictor, benchmark), seeds in K20.items():
        suite = None if benchmark == TBD else SUITE
        for seed, (ade, fde) in enumerate(seeds):
            strata = STRATA[(predictor, benchmark)][seed] if (predictor, benchmark) in STRATA else None
            records.append(make_record(
                predictor, benchmark, seed, ade, fde, suite, strata, OWN_K.get((predictor, benchmark))
            ))
    return records


def parse_table(text: str) -> tuple[list[str], list[list[str]]]:
    """Header and body cells of the first markdown table in text; checks its shape."""
    lines: list[str] = []
    for line in text.splitlines():
        if line.startswith("|"):
            lines.append(line)
        elif lines:
            break
    cells = [[cell.strip() for cell in line.strip().strip("|").split("|")] for line in lines]
    header, separator, body = cells[0], cells[1], cells[2:]
    assert all(set(cell) <= {":", "-"} for cell in separator)
    assert all(len(row) == len(header) for row in [separator, *body])
    return header, body


def test_main_table_seed_means_suite_avg_and_marks():
    text = main_table(all_records())
    header, rows = parse_table(text)
    assert header == ["Benchmark", "cv", "lstm", "sgan"]
    assert rows == [
        ["ETH-UCY / Eth", "0.60/1.10", "<u>0.40/0.80</u>", "**0.40/0.70**"],
        ["ETH-UCY / Hotel", "**0.20/0.40**", "**0.20/0.40**", "<u>0.30/0.50</u>"],
        ["ETH-UCY / Univ", "<u>0.80/1.60</u>", "**0.60/1.20**", "–"],
        ["ETH-UCY / AVG", "<u>0.53/1.03</u>", "**0.40/0.80**", "–"],
        [TBD, "<u>0.90/1.80</u>", "–", "**0.70/1.50**"],
    ]
    assert "Values are means over 2 seeds." in text.splitlines()


def test_main_table_predictor_order_and_unknown_predictor():
    header, rows = parse_table(main_table(all_records(), predictors=["sgan", "cv", "ghost"]))
    assert header == ["Benchmark", "sgan", "cv", "ghost"]
    assert rows[0] == ["ETH-UCY / Eth", "**0.40/0.70**", "<u>0.60/1.10</u>", "–"]
    assert [row[3] for row in rows] == ["–"] * 5


def test_main_table_other_k_and_single_seed_has_no_seed_note():
    records = [r for r in all_records() if r["seed"] == 0]
    text = main_table(records, k=1)
    _, rows = parse_table(text)
    assert rows[0] == ["ETH-UCY / Eth", "1.50/2.00", "<u>1.40/1.80</u>", "**1.30/1.60**"]
    assert rows[-1] == [TBD, "**1.00/2.00**", "–", "<u>1.20/2.20</u>"]
    assert "seeds" not in text


def test_tie_break_uses_the_shown_decimals_and_one_cell_is_not_marked():
    records = [
        make_record("a", TBD, 0, 0.199, 0.60),  # shows 0.20/0.60
        make_record("b", TBD, 0, 0.201, 0.50),  # shows 0.20/0.50: same ADE as shown, better FDE
        make_record("c", TBD, 0, 0.30, 0.10),
        make_record("a", "Lonely-v0", 0, 0.5, 1.0),
    ]
    _, rows = parse_table(main_table(records))
    assert rows == [
        [TBD, "<u>0.20/0.60</u>", "**0.20/0.50**", "0.30/0.10"],
        ["Lonely-v0", "0.50/1.00", "–", "–"],
    ]


def test_suite_avg_needs_every_fold_and_fold_names_without_suite_prefix():
    records = [
        make_record("cv", "T2FPV-ETH-Hotel-v0", 0, 0.2, 0.4, suite="T2FPV-ETH-v0"),
        make_record("cv", "T2FPV-ETH-Zara1-v0", 0, 0.4, 0.8, suite="T2FPV-ETH-v0"),
        make_record("cv", "Odd-Name-v0", 0, 0.6, 1.2, suite="T2FPV-ETH-v0"),
        make_record("lstm", "T2FPV-ETH-Hotel-v0", 0, 0.1, 0.2, suite="T2FPV-ETH-v0"),
    ]
    _, rows = parse_table(main_table(records))
    assert [row[0] for row in rows] == [
        "Odd-Name-v0", "T2FPV-ETH / Hotel", "T2FPV-ETH / Zara1", "T2FPV-ETH / AVG",
    ]
    assert rows[-1] == ["T2FPV-ETH / AVG", "0.40/0.80", "–"]


def test_k_table_for_benchmark_suite_and_default():
    tbd = k_table(all_records(), benchmark=TBD)
    header, rows = parse_table(tbd)
    assert header == ["Predictor", "K=1", "K=3", "K=5", "K=20"]
    assert rows == [
        ["cv", "**1.00/2.00**", "<u>1.40/2.30</u>", "<u>1.15/2.05</u>", "<u>0.90/1.80</u>"],
        ["lstm", "–", "–", "–", "–"],
        ["sgan", "<u>1.20/2.20</u>", "**1.20/2.00**", "**0.95/1.75**", "**0.70/1.50**"],
    ]
    _, suite_rows = parse_table(k_table(all_records(), benchmark=SUITE, k_list=(20,)))
    assert suite_rows == [["cv", "<u>0.53/1.03</u>"], ["lstm", "**0.40/0.80**"], ["sgan", "–"]]
    _, fold_rows = parse_table(k_table(all_records(), benchmark=ETH, k_list=(5,)))
    assert fold_rows == [["cv", "0.85/1.35"], ["lstm", "<u>0.65/1.05</u>"], ["sgan", "**0.65/0.95**"]]
    default = k_table(all_records())
    assert [line for line in default.splitlines() if line.startswith("###")] == [
        f"### {SUITE}", f"### {TBD}",
    ]
    with pytest.raises(ValueError, match="Nope-v0"):
        k_table(all_records(), benchmark="Nope-v0")


def test_strata_table_seed_means_agents_and_empty():
    text = strata_table(all_records(), benchmark=TBD)
    header, rows = parse_table(text)
    assert header == ["Stratum", "Agents", "cv", "lstm", "sgan"]
    assert rows == [
        ["occluded=yes", "10", "<u>1.10/2.10</u>", "–", "**0.90/1.90**"],
        ["occluded=no", "30", "<u>0.80/1.60</u>", "–", "**0.70/1.40**"],
    ]
    default = strata_table(all_records())
    assert [line for line in default.splitlines() if line.startswith("###")] == [f"### {TBD}"]
    no_strata = [r for r in all_records() if r["benchmark"] != TBD]
    assert strata_table(no_strata) == ""
    assert "## Strata" not in render(no_strata)


def test_round_trip_through_files_and_write(tmp_path: Path):
    records = all_records()
    results_dir = tmp_path / "results"
    for record in records:
        path = results_dir / record["benchmark"] / record["predictor"] / f"seed{record['seed']}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(record))
    assert len(load_records(results_dir)) == len(records)
    frame = load_results(results_dir)
    assert len(frame) == len(records)
    assert {"predictor", "benchmark", "suite", "seed", "minADE@20", "strata"} <= set(frame.columns)
    assert main_table(frame) == main_table(records)
    assert render(frame) == render(records_to_frame(records))

    out = write(results_dir, tmp_path / "site" / "docs" / "LEADERBOARD.md")
    assert out == tmp_path / "site" / "docs" / "LEADERBOARD.md"
    assert out.read_text(encoding="utf-8") == render(records)
    assert [p.name for p in out.parent.iterdir()] == ["LEADERBOARD.md"]
    write(frame, out)  # replaces the file in place
    assert out.read_text(encoding="utf-8") == render(records)


def test_render_document_sections_and_runs():
    records = all_records()
    text = render(records, title="Test board")
    assert text.startswith("# Test board\n")
    assert "metres" in text and "lower is better" in text and "pooled over agent rows" in text
    positions = [text.index(h) for h in ("## Main table (K=20)", "## minADE/minFDE by K",
                                         "## Strata (K=20)", "## Runs")]
    assert positions == sorted(positions)
    header, rows = parse_table(text[text.index("## Runs"):])
    assert header == ["Predictor", "Benchmark", "Split", "Seed", "Budget", "Version",
                      "Git revision", "Data sha256"]
    assert len(rows) == len(records)
    assert rows[0] == ["cv", ETH, "test", "0", "–", "0.1.0", "abc1234", "0123456789ab"]


def test_malformed_json_names_the_file(tmp_path: Path):
    bad = tmp_path / TBD / "cv" / "seed0.json"
    bad.parent.mkdir(parents=True)
    bad.write_text("{not json")
    with pytest.raises(ValueError, match=r"seed0\.json: not valid JSON"):
        load_results(tmp_path)
    record = make_record("cv", TBD, 0, 0.1, 0.2)
    del record["metrics"]
    bad.write_text(json.dumps(record))
    with pytest.raises(ValueError, match=r"seed0\.json: missing key 'metrics'"):
        load_records(tmp_path)
    bad.write_text(json.dumps([1, 2]))
    with pytest.raises(ValueError, match="expected a JSON object"):
        load_records(tmp_path)


def test_bad_input_is_an_error():
    with pytest.raises(ValueError, match="record 0: key 'seed' should be int"):
        records_to_frame([{**make_record("cv", TBD, 0, 0.1, 0.2), "seed": "0"}])
    with pytest.raises(ValueError, match="several splits"):
        main_table([make_record("cv", TBD, 0, 0.1, 0.2),
                    {**make_record("cv", TBD, 1, 0.1, 0.2), "split": "val"}])
    with pytest.raises(FileNotFoundError):
        load_records("/nonexistent/results")


def test_leaderboard_imports_on_its_own(tmp_path):
    """`import egotraj_bench.leaderboard` in a fresh interpreter must not hit an import cycle."""
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-c", "import egotraj_bench.leaderboard"], capture_output=True, text=True,
                          cwd=tmp_path)
    assert done.returncode == 0, done.stderr
