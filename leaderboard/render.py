"""Markdown leaderboard tables from result records (one JSON file per predictor/benchmark/seed).

Records live at `<results_dir>/<benchmark>/<predictor>/<split>-seed<seed>.json`. Every table first
averages a (predictor, benchmark) cell over its seeds; a suite (e.g. `ETH-UCY-v0`) is shown
as its folds followed by an AVG row, the plain mean over folds, given only where every fold
has a value. The best cell of a row (lowest minADE, ties broken by minFDE, compared at the two
decimals shown) is bold and the second best underlined; cells that tie share the mark.
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from egotraj_bench.fileio import atomic_write_text

SCHEMA_VERSION = 1
META_COLUMNS = (
    "predictor", "benchmark", "suite", "split", "seed", "budget", "num_scenes", "num_agents", "elapsed_s",
)
EXTRA_COLUMNS = ("strata", "provenance")
VERSION_SUFFIX = re.compile(r"-v\d+$")
MISSING = "–"
DEFAULT_TITLE = "EgoTraj-Bench leaderboard"
INTRO = (
    "Metrics are in metres; lower is better. minADE@K / minFDE@K are pooled over agent rows "
    "(every evaluated agent counts once), and where a predictor outputs more than K candidates "
    "the K it scores highest are used (K-subsets chosen by score, never by the ground truth)."
)

Results = pd.DataFrame | Sequence[dict] | str | os.PathLike
Pair = tuple[float, float]


# ---------------------------------------------------------------------------- loading


def _record_problem(record: Any) -> str | None:
    """What is wrong with one record (None if nothing), so errors can name the cause."""
    if not isinstance(record, dict):
        return f"expected a JSON object, got {type(record).__name__}"
    schema = record.get("schema", SCHEMA_VERSION)
    if schema != SCHEMA_VERSION:
        return f"schema {schema!r} is not supported (this version reads schema {SCHEMA_VERSION})"
    for key, kind in (("predictor", str), ("benchmark", str), ("seed", int), ("metrics", dict)):
        if key not in record:
            return f"missing key '{key}'"
        value = record[key]
        if not isinstance(value, kind) or isinstance(value, bool):
            return f"key '{key}' should be {kind.__name__}, got {type(value).__name__} {value!r}"
    for key in ("predictor", "benchmark"):
        if not record[key]:
            return f"key '{key}' is empty"
    suite = record.get("suite")
    if suite is not None and not isinstance(suite, str):
        return f"key 'suite' should be a string or null, got {type(suite).__name__}"
    for key in EXTRA_COLUMNS:
        value = record.get(key)
        if value is not None and not isinstance(value, dict):
            return f"key '{key}' should be an object or null, got {type(value).__name__}"
    for name, stratum in (record.get("strata") or {}).items():
        if not isinstance(stratum, dict):
            return f"stratum '{name}' should be an object, got {type(stratum).__name__}"
    return None


def _read_record(path: Path) -> dict:
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from exc
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not UTF-8 text ({exc})") from exc
    problem = _record_problem(record)
    if problem is not None:
        raise ValueError(f"{path}: {problem}")
    return record


def load_records(results_dir: str | os.PathLike) -> list[dict]:
    """Every `*.json` record under `results_dir` (recursively, in path order).

    A malformed file raises ValueError naming it, rather than being skipped: a missing run
    should never look like a finished one.
    """
    root = Path(results_dir)
    if not root.is_dir():
        raise FileNotFoundError(f"results folder {root} does not exist")
    return [_read_record(path) for path in sorted(root.rglob("*.json"))]


def records_to_frame(records: Sequence[dict]) -> pd.DataFrame:
    """One row per record: the meta columns, one column per metric, then `strata`/`provenance`."""
    rows = []
    metric_keys: dict[str, None] = {}
    for index, record in enumerate(records):
        problem = _record_problem(record)
        if problem is not None:
            raise ValueError(f"record {index}: {problem}")
        row = {column: record.get(column) for column in META_COLUMNS}
        for key, value in record["metrics"].items():
            if key in row or key in EXTRA_COLUMNS:
                continue
            row[key] = value
            metric_keys[key] = None
        row["strata"] = record.get("strata") or {}
        row["provenance"] = record.get("provenance") or {}
        rows.append(row)
    columns = [*META_COLUMNS, *metric_keys, *EXTRA_COLUMNS]
    return pd.DataFrame(rows, columns=columns)


def load_results(results_dir: str | os.PathLike) -> pd.DataFrame:
    """`load_records` then `records_to_frame`: the tabular form every table accepts."""
    return records_to_frame(load_records(results_dir))


def _as_frame(results: Results) -> pd.DataFrame:
    """Accept a frame, a list of records or a results folder, so callers need not convert."""
    if isinstance(results, pd.DataFrame):
        return results
    if isinstance(results, (str, os.PathLike)):
        return load_results(results)
    return records_to_frame(list(results))


def _text_or_none(value: Any) -> str | None:
    return value if isinstance(value, str) and value else None


def _prepare(results: Results) -> pd.DataFrame:
    """A checked copy: suites as str/None, one split and one suite per benchmark."""
    frame = _as_frame(results).copy()
    for column in ("predictor", "benchmark", "seed"):
        if column not in frame.columns:
            raise ValueError(f"results have no '{column}' column (columns: {list(frame.columns)})")
    frame = frame.reset_index(drop=True)
    suites = frame["suite"] if "suite" in frame.columns else [None] * len(frame)
    # object dtype keeps None (pandas 3 would turn a str column's None into NaN)
    frame["suite"] = pd.Series([_text_or_none(suite) for suite in suites], dtype=object)
    for benchmark, rows in frame.groupby("benchmark", sort=True):
        found = sorted({suite or "none" for suite in rows["suite"]})
        if len(found) > 1:
            raise ValueError(f"benchmark {benchmark!r} is listed under several suites: {found}")
        if "split" in frame.columns:
            splits = sorted({str(split) for split in rows["split"].dropna()})
            if len(splits) > 1:
                raise ValueError(
                    f"benchmark {benchmark!r} has results for several splits {splits}; "
                    "pass one split, e.g. results[results['split'] == 'test']"
                )
    return frame


# ------------------------------------------------------------------------ aggregation


@dataclass(frozen=True)
class _Unit:
    """One thing a table reports on: a benchmark, or a suite averaged over its folds."""

    id: str
    folds: tuple[str, ...]
    is_suite: bool


def _layout(frame: pd.DataFrame) -> list[tuple[str | None, list[str]]]:
    """(suite or None, benchmarks): suites first (by id, folds by id), then lone benchmarks."""
    suites: dict[str, set[str]] = {}
    lone: set[str] = set()
    for benchmark, suite in zip(frame["benchmark"], frame["suite"], strict=True):
        if suite is None:
            lone.add(benchmark)
        else:
            suites.setdefault(suite, set()).add(benchmark)
    groups: list[tuple[str | None, list[str]]] = [
        (suite, sorted(suites[suite])) for suite in sorted(suites)
    ]
    groups += [(None, [benchmark]) for benchmark in sorted(lone)]
    return groups


def _units(frame: pd.DataFrame) -> list[_Unit]:
    """The suites and the suite-less benchmarks, in table order."""
    units = []
    for suite, folds in _layout(frame):
        if suite is None:
            units.append(_Unit(folds[0], (folds[0],), False))
        else:
            units.append(_Unit(suite, tuple(folds), True))
    return units


def _find_unit(frame: pd.DataFrame, unit_id: str) -> _Unit:
    """A suite id or benchmark id from the results; unknown ids list what exists."""
    units = _units(frame)
    for unit in units:
        if unit.id == unit_id:
            return unit
    for unit in units:
        if unit_id in unit.folds:
            return _Unit(unit_id, (unit_id,), False)
    known = sorted({unit.id for unit in units} | set(frame["benchmark"]))
    raise ValueError(f"no results for benchmark or suite {unit_id!r}; results have: {known}")


def _name(entry_id: str) -> str:
    """`T2FPV-ETH-v0` -> `T2FPV-ETH`; local so the leaderboard needs no egotraj_bench import."""
    return VERSION_SUFFIX.sub("", entry_id)


def _short_label(benchmark: str, suite: str | None) -> str:
    """`T2FPV-ETH-Hotel-v0` in suite `T2FPV-ETH-v0` reads `T2FPV-ETH / Hotel`."""
    if suite is None:
        return benchmark
    suite_name = _name(suite)
    name = _name(benchmark)
    if name.startswith(suite_name + "-") and len(name) > len(suite_name) + 1:
        return f"{suite_name} / {name[len(suite_name) + 1:]}"
    return benchmark


def _seed_means(frame: pd.DataFrame, columns: Sequence[str]) -> pd.DataFrame:
    """Mean of `columns` over seeds per (predictor, benchmark), plus `n_seeds`."""
    data = frame[["predictor", "benchmark", "seed"]].copy()
    for column in columns:
        if column in frame.columns:
            data[column] = pd.to_numeric(frame[column], errors="coerce")
        else:
            data[column] = math.nan
    grouped = data.groupby(["predictor", "benchmark"], sort=True)
    means = grouped[list(columns)].mean()
    means["n_seeds"] = grouped["seed"].nunique()
    return means


def _pair(means: pd.DataFrame, predictor: str, unit: _Unit, ade: str, fde: str) -> Pair | None:
    """(minADE, minFDE) of a predictor on a unit; a suite needs every fold, else None."""
    values = []
    for benchmark in unit.folds:
        if (predictor, benchmark) not in means.index:
            return None
        row = means.loc[(predictor, benchmark)]
        if pd.isna(row[ade]) or pd.isna(row[fde]):
            return None
        values.append((float(row[ade]), float(row[fde])))
    count = len(values)
    return sum(v[0] for v in values) / count, sum(v[1] for v in values) / count


# ------------------------------------------------------------------------- formatting


def _format(pair: Pair | None) -> str:
    return MISSING if pair is None else f"{pair[0]:.2f}/{pair[1]:.2f}"


def _rank_key(pair: Pair) -> Pair:
    """Rank on the values as shown, so the bold cell never looks worse than another."""
    return float(f"{pair[0]:.2f}"), float(f"{pair[1]:.2f}")


def _marked(pairs: Sequence[Pair | None]) -> list[str]:
    """Cell texts with the best bold and the second best underlined (needs two cells)."""
    texts = [_format(pair) for pair in pairs]
    present = [pair for pair in pairs if pair is not None]
    if len(present) < 2:
        return texts
    ranks = sorted({_rank_key(pair) for pair in present})
    second = ranks[1] if len(ranks) > 1 else None
    for index, pair in enumerate(pairs):
        if pair is None:
            continue
        if _rank_key(pair) == ranks[0]:
            texts[index] = f"**{texts[index]}**"
        elif _rank_key(pair) == second:
            texts[index] = f"<u>{texts[index]}</u>"
    return texts


def _escape(text: Any) -> str:
    """Keep a `|` in a name from splitting a markdown cell."""
    return str(text).replace("|", "\\|")


def _markdown(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    table = pd.DataFrame([list(row) for row in rows], columns=list(range(len(header))))
    return table.to_markdown(index=False, headers=list(header), disable_numparse=True)


def _predictor_order(frame: pd.DataFrame, predictors: Sequence[str] | None) -> list[str]:
    if predictors is None:
        return sorted(str(name) for name in frame["predictor"].unique())
    if isinstance(predictors, str):
        raise TypeError("predictors should be a list of names, not one string")
    return list(predictors)


def _seed_note(counts: Sequence[int]) -> list[str]:
    """'Values are means over N seeds.' when some cell averages more than one seed."""
    seen = sorted({int(count) for count in counts})
    if not seen or seen[-1] <= 1:
        return []
    if len(seen) == 1:
        return [f"Values are means over {seen[0]} seeds."]
    return [f"Values are means over {seen[0]}–{seen[-1]} seeds (varies by cell)."]


def _notes(frame: pd.DataFrame, means: pd.DataFrame, predictors: Sequence[str]) -> list[str]:
    """Footnote lines for the cells of `frame`: seeds averaged, training budgets used."""
    shown = means[
        means.index.get_level_values("predictor").isin(list(predictors))
        & means.index.get_level_values("benchmark").isin(list(frame["benchmark"]))
    ]
    notes = _seed_note(list(shown["n_seeds"]))
    if "budget" in frame.columns and frame["budget"].notna().any():
        budgets = sorted({str(b) for b in frame["budget"].dropna()})
        notes.append(f"Learned predictors were trained with the {'/'.join(budgets)} budget "
                     "(cpu = a short schedule for 2 CPU cores, paper = the published one); see Runs.")
    return notes


def _with_notes(table: str, notes: Sequence[str]) -> str:
    return table if not notes else table + "\n\n" + "\n".join(notes)


# ---------------------------------------------------------------------------- tables


def main_table(results: Results, k: int = 20, predictors: Sequence[str] | None = None) -> str:
    """Benchmarks x predictors, `minADE@k/minFDE@k`, suites grouped with an AVG row."""
    frame = _prepare(results)
    if frame.empty:
        return "No results."
    ade, fde = f"minADE@{k}", f"minFDE@{k}"
    means = _seed_means(frame, [ade, fde])
    names = _predictor_order(frame, predictors)
    rows = []
    for suite, folds in _layout(frame):
        for benchmark in folds:
            unit = _Unit(benchmark, (benchmark,), False)
            cells = _marked([_pair(means, name, unit, ade, fde) for name in names])
            rows.append([_escape(_short_label(benchmark, suite)), *cells])
        if suite is not None:
            unit = _Unit(suite, tuple(folds), True)
            cells = _marked([_pair(means, name, unit, ade, fde) for name in names])
            rows.append([_escape(f"{_name(suite)} / AVG"), *cells])
    table = _markdown(["Benchmark", *(_escape(name) for name in names)], rows)
    notes = _notes(frame, means, names)
    if frame["suite"].notna().any():
        notes.append("AVG: mean over the suite's folds, shown only where every fold has a value.")
    return _with_notes(table, notes)


def _k_table_for(frame: pd.DataFrame, unit: _Unit, k_list: Sequence[int], names: list[str]) -> str:
    columns = [metric for k in k_list for metric in (f"minADE@{k}", f"minFDE@{k}")]
    means = _seed_means(frame, columns)
    by_column = []
    for k in k_list:
        pairs = [_pair(means, name, unit, f"minADE@{k}", f"minFDE@{k}") for name in names]
        by_column.append(_marked(pairs))
    rows = [[_escape(name), *(column[i] for column in by_column)] for i, name in enumerate(names)]
    table = _markdown(["Predictor", *(f"K={k}" for k in k_list)], rows)
    folds = frame[frame["benchmark"].isin(list(unit.folds))]
    return _with_notes(table, _notes(folds, means, names))


def k_table(
    results: Results,
    benchmark: str | None = None,
    k_list: Sequence[int] = (1, 3, 5, 20),
    predictors: Sequence[str] | None = None,
) -> str:
    """Predictors x K, `minADE/minFDE`, best per column marked.

    `benchmark` is a benchmark id or a suite id (its folds averaged). By default every suite
    and every suite-less benchmark gets its own table under a `### <id>` heading.
    """
    frame = _prepare(results)
    if frame.empty:
        return "No results."
    names = _predictor_order(frame, predictors)
    if benchmark is not None:
        return _k_table_for(frame, _find_unit(frame, benchmark), k_list, names)
    parts = [f"### {unit.id}\n\n{_k_table_for(frame, unit, k_list, names)}" for unit in _units(frame)]
    return "\n\n".join(parts)


def _strata_rows(frame: pd.DataFrame, k: int) -> pd.DataFrame:
    """Long form of the `strata` column: one row per (record, stratum)."""
    columns = ["predictor", "benchmark", "seed", "stratum", "ade", "fde", "agents"]
    rows = []
    if "strata" in frame.columns:
        for record in frame.to_dict("records"):
            strata = record["strata"]
            if not isinstance(strata, dict):
                continue
            for name, values in strata.items():
                if not isinstance(values, dict):
                    raise ValueError(
                        f"{record['predictor']}/{record['benchmark']} seed {record['seed']}: "
                        f"stratum {name!r} should be a dict, got {type(values).__name__}"
                    )
                rows.append([
                    record["predictor"], record["benchmark"], record["seed"], str(name),
                    values.get(f"minADE@{k}"), values.get(f"minFDE@{k}"), values.get("num_agents"),
                ])
    long = pd.DataFrame(rows, columns=columns)
    for column in ("ade", "fde", "agents"):
        long[column] = pd.to_numeric(long[column], errors="coerce")
    return long


def _agent_text(low: float, high: float) -> str:
    if pd.isna(low) or pd.isna(high):
        return MISSING
    if low == high:
        return str(int(low))
    return f"{int(low)}–{int(high)}"


def _strata_pair(means: pd.DataFrame, name: str, unit: _Unit, stratum: str) -> Pair | None:
    """Seed-mean (minADE, minFDE) of one stratum; a suite needs it in every fold."""
    values = []
    for benchmark in unit.folds:
        key = (name, benchmark, stratum)
        if key not in means.index or means.loc[key].isna().any():
            return None
        values.append((float(means.loc[key, "ade"]), float(means.loc[key, "fde"])))
    count = len(values)
    return sum(v[0] for v in values) / count, sum(v[1] for v in values) / count


def _strata_table_for(long: pd.DataFrame, unit: _Unit, names: list[str]) -> str:
    """One table for one unit; '' when its records carry no strata."""
    rows_of_unit = long[long["benchmark"].isin(list(unit.folds))]
    if rows_of_unit.empty:
        return ""
    means = rows_of_unit.groupby(["predictor", "benchmark", "stratum"])[["ade", "fde"]].mean()
    agents = rows_of_unit.groupby(["benchmark", "stratum"])["agents"].agg(["min", "max"])
    rows = []
    for stratum in dict.fromkeys(rows_of_unit["stratum"]):
        pairs = [_strata_pair(means, name, unit, stratum) for name in names]
        counts = agents[agents.index.get_level_values("stratum") == stratum]
        low = counts["min"].sum(min_count=1)
        high = counts["max"].sum(min_count=1)
        rows.append([_escape(stratum), _agent_text(low, high), *_marked(pairs)])
    table = _markdown(["Stratum", "Agents", *(_escape(name) for name in names)], rows)
    shown = rows_of_unit[rows_of_unit["predictor"].isin(names)]
    seeds = shown.groupby(["predictor", "benchmark"])["seed"].nunique()
    return _with_notes(table, _seed_note(list(seeds)))


def strata_table(
    results: Results,
    k: int = 20,
    benchmark: str | None = None,
    predictors: Sequence[str] | None = None,
) -> str:
    """Strata x predictors, `minADE@k/minFDE@k`, with the agent count of each stratum.

    `benchmark` is a benchmark or suite id (a suite averages its folds and sums the agents);
    by default each suite/benchmark with strata gets a `### <id>` table. Returns '' when no
    record has strata, so callers can skip the section.
    """
    frame = _prepare(results)
    long = _strata_rows(frame, k)
    if long.empty:
        return ""
    names = _predictor_order(frame, predictors)
    if benchmark is not None:
        return _strata_table_for(long, _find_unit(frame, benchmark), names)
    parts = []
    for unit in _units(frame):
        table = _strata_table_for(long, unit, names)
        if table:
            parts.append(f"### {unit.id}\n\n{table}")
    return "\n\n".join(parts)


# ------------------------------------------------------------------------- documents


def _checksum_text(provenance: dict) -> str:
    """First 12 hex chars of each data file's sha256 (file names when several)."""
    sums = provenance.get("data_sha256") or {}
    if not isinstance(sums, dict) or not sums:
        return MISSING
    if len(sums) == 1:
        return str(next(iter(sums.values())))[:12]
    return ", ".join(f"{name}: {str(value)[:12]}" for name, value in sorted(sums.items()))


def _cell(value: Any) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return MISSING
    if isinstance(value, float) and value.is_integer():
        return str(int(value))
    return _escape(value)


def _runs_table(frame: pd.DataFrame) -> str:
    """Per record: what ran, with which code and which data, so results can be traced."""
    rows = []
    ordered = frame.sort_values(["benchmark", "predictor", "seed"], kind="stable")
    for record in ordered.to_dict("records"):
        provenance = record.get("provenance")
        provenance = provenance if isinstance(provenance, dict) else {}
        rows.append([
            _escape(record["predictor"]), _escape(record["benchmark"]), _cell(record.get("split")),
            _cell(record["seed"]), _cell(record.get("budget")),
            _cell(provenance.get("package_version")), _cell(provenance.get("git_revision")),
            _checksum_text(provenance),
        ])
    header = ["Predictor", "Benchmark", "Split", "Seed", "Budget", "Version", "Git revision",
              "Data sha256"]
    return _markdown(header, rows)


def render(results: Results, title: str = DEFAULT_TITLE) -> str:
    """The whole leaderboard document: main table, K tables, strata, and the runs behind them."""
    frame = _prepare(results)
    parts = [f"# {title}", INTRO]
    if frame.empty:
        parts.append("No results.")
        return "\n\n".join(parts) + "\n"
    parts += ["## Main table (K=20)", main_table(frame, k=20)]
    parts += ["## minADE/minFDE by K", k_table(frame)]
    strata = strata_table(frame, k=20)
    if strata:
        parts += ["## Strata (K=20)", strata]
    parts += ["## Runs", _runs_table(frame)]
    return "\n\n".join(parts) + "\n"


def write(results: Results, path: str | os.PathLike) -> Path:
    """Write `render(results)` to `path` atomically, so a reader never sees half a file."""
    target = Path(path)
    text = render(results)
    return atomic_write_text(target, text)
