"""One long frame of records and the one aggregation every leaderboard table uses.

`long_frame` turns records into one row per record; `aggregate` turns it into cells. Every
table, figure and export goes through these two, so a number means the same everywhere.

What a cell is. A cell holds the records whose job identity (`record["job"]`, every input
that changes a number) is equal once these fields are left out:

- `seed`: a cell pools its seeds into `mean ± std (n)`;
- `code_sha256` and `package_version`: a code revision is not a setting. Two records of one
  setting and seed from two revisions are duplicates, refused with both files named (delete
  the stale record). Seeds of one setting from two revisions (the predictor's code changed
  after seed 0 and before seeds 1-2 were rerun) are not pooled either: the cell keeps the
  revision of its newest record and the others are left out, listed in RUNS.md
  (`older_code`), so the leaderboard never averages a stale result with a fresh one;
- `stratify`: it only adds per-stratum numbers, no metric changes with it.

Everything else (config, budget, K list, batch size of batch-dependent predictors, split,
benchmark version and options, data checksums) defines the setting. A table row is a
predictor setting (the identity less the benchmark-side fields `DATA_FIELDS`); one
predictor with several settings gets several rows, labelled by what differs (`biflow
(paper)`), never blended. Two settings of one row on one benchmark differ in the data: that
is refused too, a column compares one data version.

A suite AVG is the mean of the fold means and exists only when every fold of the suite (its
members in the benchmark registry) has a value; `pooled` weighs the fold means by their
agents, i.e. the mean over every agent of the suite.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Sequence
from functools import lru_cache
from pathlib import Path
from typing import Any

import pandas as pd

from egotraj_bench.jobs import fixed_epochs
from egotraj_bench.records import RecordError, read_record, record_files, require_results_folder
from egotraj_bench.rows import digest

NOT_A_SETTING = ("seed", "code_sha256", "package_version", "stratify")
DATA_FIELDS = ("benchmark", "benchmark_version", "benchmark_options", "data_sha256")
# Row order: groups of the paper's Table II, each baseline followed by its CoFE variants.
GROUPS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("classical", ("cv", "interp-cv", "kalman")),
    ("end-to-end", tuple(f"{base}{suffix}" for base in ("vrnn", "ac-vrnn", "sgnet", "tutr")
                         for suffix in ("", "+cofe", "+cofe-fv"))),
    ("flow", ("moflow", "moflow+cofe", "biflow", "biflow+cofe")),
)
OTHER_GROUP = "other"
# Suites first in this order, then any other suite, then the benchmarks without a suite.
# The newest simulator's suites first, the real data and the clean twin, then the earlier ones.
UNIT_ORDER = ("EgoSim-ETH-v2", "EgoSim-Crowd-v2", "EgoSim-ETH-v1", "EgoSim-Crowd-v1", "EgoTraj-TBD-v0", "T2FPV-ETH-v0",
              "ETH-UCY-v0", "EgoSim-ETH-v0", "EgoSim-Crowd-v0")
VERSION_SUFFIX = re.compile(r"-v\d+$")
LABEL_WIDTH = 24  # with 6 value columns of <= 15 characters a suite table stays within 140

Results = pd.DataFrame | Sequence[dict] | str | os.PathLike


class AggregationError(RecordError):
    """Records that cannot go into one table as they are (duplicates, mixed data)."""


# ---------------------------------------------------------------------------- loading
def read_folder(results_dir: str | os.PathLike) -> list[dict[str, Any]]:
    """Every record under a folder, each with its file in `_path` (for errors and per-agent
    files); `failed/` logs are skipped, a malformed record raises."""
    root = require_results_folder(results_dir)
    records = []
    for path in record_files(root):
        records.append({**read_record(path), "_path": str(path)})
    return records


def as_records(results: Results) -> list[dict[str, Any]]:
    """Records from a results folder, a list of records, or a frame made by `evaluate`."""
    if isinstance(results, (str, os.PathLike)):
        return read_folder(results)
    if isinstance(results, pd.DataFrame):
        records = results.attrs.get("records")
        if records is not None and len(records) == len(results):
            return list(records)
        return [_record_from_row(row) for row in results.to_dict("records")]
    return list(results)


def _record_from_row(row: dict[str, Any]) -> dict[str, Any]:
    """A frame row without its record: the identity the frame still shows."""
    metrics = {k: v for k, v in row.items() if "@" in k or k in ("collision_rate", "history_error")}
    job = {"predictor": row["predictor"], "benchmark": row["benchmark"], "seed": row["seed"],
           "split": row.get("split"), "budget": row.get("budget"), "config": row.get("predictor_config") or {}}
    return {**row, "job": job, "job_key": row.get("job_key") or "", "metrics": metrics}


# ------------------------------------------------------------------------- identities
_digest = digest  # one canonical digest for the data and setting columns (egotraj_bench.rows)


def setting_of(job: dict[str, Any]) -> dict[str, Any]:
    """The job identity that defines a cell: less seed, code and package revision, stratify."""
    return {k: v for k, v in job.items() if k not in NOT_A_SETTING}


def row_setting_of(job: dict[str, Any]) -> dict[str, Any]:
    """The predictor side of a setting: what one table row holds across benchmarks."""
    return {k: v for k, v in setting_of(job).items() if k not in DATA_FIELDS}


def group_of(predictor: str) -> tuple[int, int, str]:
    """Sort key: (group index, position in the group, name); unknown names go last."""
    for index, (_, names) in enumerate(GROUPS):
        if predictor in names:
            return index, names.index(predictor), predictor
    return len(GROUPS), 0, predictor


def group_name(predictor: str) -> str:
    index = group_of(predictor)[0]
    return GROUPS[index][0] if index < len(GROUPS) else OTHER_GROUP


def short_name(entry_id: str) -> str:
    """`EgoSim-ETH-v0` -> `EgoSim-ETH`."""
    return VERSION_SUFFIX.sub("", entry_id)


def fold_name(benchmark: str, suite: str | None) -> str:
    """`EgoSim-ETH-Hotel-v0` in suite `EgoSim-ETH-v0` -> `Hotel`; else the full id (its
    version says which data: `EgoSim-Crowd-v0` and `-v1` are different benchmarks)."""
    name = short_name(benchmark)
    if suite is not None and name.startswith(short_name(suite) + "-"):
        return name[len(short_name(suite)) + 1:]
    return benchmark


@lru_cache(maxsize=64)
def registry_members(suite: str) -> tuple[str, ...] | None:
    """A suite's folds from the benchmark registry (None for an id it does not know)."""
    try:
        from egotraj_bench import benchmarks

        members = tuple(benchmarks.get(suite).members)
    except Exception:  # unknown or unloadable suite: the caller falls back to the records
        return None
    return members or None


def suite_members(suite: str, benchmarks_seen: Sequence[str]) -> tuple[str, ...]:
    """The folds an AVG needs: the registry's list, or the folds seen for unknown suites."""
    return registry_members(suite) or tuple(sorted(set(benchmarks_seen)))


def test_checksum(record: dict[str, Any]) -> str:
    """sha256 over the checksums of the evaluated split's files (the agents a record scored)."""
    data = (record.get("job") or {}).get("data_sha256") or {}
    split = record.get("split") or "test"
    if isinstance(data.get(split), dict):
        files = data[split]
    else:  # migrated records: one flat {file: sha256}, the split named by a folder or the file
        files = {k: v for k, v in data.items() if _of_split(k, split)} or data
    return _digest(files) if files else ""


def _of_split(file: str, split: str) -> bool:
    """Whether a data file belongs to `split`: `test.npz`, `splits/hotel/test/biwi_hotel.txt`,
    `biwi_eth_test.txt` do for "test"; `students001_train.txt` does not."""
    path = Path(file)
    return split in path.parts[:-1] or path.stem == split or path.stem.endswith(f"_{split}")


# ------------------------------------------------------------------------- long frame

def long_frame(results: Results, smoke_runs: bool = False) -> pd.DataFrame:
    """One row per record: identity columns, the row label, and one column per metric.

    Refuses duplicates (two records of one setting and seed) and two data versions under one
    row and benchmark, naming the files (or job keys) involved; and smoke runs (`evaluate
    --limit N`: the first N scenes only), whose numbers are not the benchmark's, unless
    `smoke_runs` (the table `evaluate --limit` prints of its own records).
    """
    records = as_records(results)
    smoke = [r for r in records if (r.get("job") or {}).get("scene_limit") is not None]
    if smoke and not smoke_runs:
        where = ", ".join(str(r.get("_path") or r.get("job_key")) for r in smoke[:3])
        raise AggregationError(
            f"{len(smoke)} record(s) of smoke runs (evaluate --limit: the first N scenes only), which are not "
            f"leaderboard numbers: {where}{', ...' if len(smoke) > 3 else ''}; delete them or keep smoke runs "
            "in a results folder of their own")
    rows = []
    metric_names: dict[str, None] = {}
    for record in records:
        job = record.get("job") or {}
        provenance = record.get("provenance") or {}
        row = {
            "predictor": record["predictor"], "benchmark": record["benchmark"],
            "suite": record.get("suite") if isinstance(record.get("suite"), str) and record.get("suite") else None,
            "seed": int(record["seed"]), "split": record.get("split"), "budget": record.get("budget"),
            "k_list": tuple(record.get("k_list") or ()),
            "num_agents": record.get("num_agents"), "elapsed_s": record.get("elapsed_s"),
            "created": record.get("created"), "job_key": record.get("job_key"),
            "path": record.get("_path"), "setting": _digest(setting_of(job)), "code": job.get("code_sha256") or "",
            "row_setting": _digest(row_setting_of(job)), "_row_identity": row_setting_of(job),
            "data": test_checksum(record), "revision": provenance.get("git_revision"),
            "strata": record.get("strata") or {}, "per_agent": record.get("per_agent"),
            "stopped_early": (record.get("training") or {}).get("stopped_early"),
            "epochs_run": (record.get("training") or {}).get("epochs_run"),
            "best_epoch": (record.get("training") or {}).get("best_epoch"),
            "val_curve": (record.get("training") or {}).get("val_curve"),
            "checkpoint": (record.get("training") or {}).get("checkpoint"),
            "fixed_length": fixed_epochs(job) is not None,  # cpu-v2: never stops early
        }
        for name, value in (record.get("metrics") or {}).items():
            row[name] = math.nan if value is None else value
            metric_names[name] = None
        rows.append(row)
    columns = ["predictor", "benchmark", "suite", "seed", "split", "budget", "k_list", "num_agents", "elapsed_s",
               "created", "job_key", "path", "setting", "code", "row_setting", "_row_identity", "data", "revision",
               "strata", "per_agent", "stopped_early", "epochs_run", "best_epoch", "val_curve", "checkpoint",
               "fixed_length"]
    frame = pd.DataFrame(rows, columns=[*columns, *metric_names])
    frame["suite"] = _suites(frame["suite"])
    for name in metric_names:
        frame[name] = pd.to_numeric(frame[name], errors="coerce")
    _refuse_duplicates(frame)
    frame, older = _without_older_code(frame)
    _refuse_mixed_data(frame)
    frame["row"] = _row_labels(frame)
    frame["order"] = [group_of(p) for p in frame["predictor"]]
    frame = frame.drop(columns="_row_identity")
    frame.attrs["older_code"] = older
    return frame


def older_code(long: pd.DataFrame) -> list[dict[str, Any]]:
    """The records `long_frame` left out: predictor, benchmark, seed and job key of each."""
    return list(long.attrs.get("older_code") or [])


def _without_older_code(frame: pd.DataFrame) -> tuple[pd.DataFrame, list[dict[str, Any]]]:
    """Keep, per setting, the records of the code revision of its newest record (by `created`)."""
    if frame.empty:
        return frame, []
    newest = frame.sort_values("created", kind="stable", na_position="first").groupby("setting")["code"].last()
    older = frame["code"] != frame["setting"].map(newest)
    left_out = [{"predictor": row["predictor"], "benchmark": row["benchmark"], "seed": int(row["seed"]),
                 "job_key": str(row["job_key"] or "")} for _, row in frame[older].iterrows()]
    return frame[~older].reset_index(drop=True), left_out


def _suites(column: pd.Series) -> pd.Series:
    """Suite ids as str or None (pandas turns None into NaN in places)."""
    return pd.Series([s if isinstance(s, str) and s else None for s in column], index=column.index, dtype=object)


def _where(row: pd.Series) -> str:
    return str(row["path"]) if isinstance(row["path"], str) else f"job key {row['job_key']}"


def _refuse_duplicates(frame: pd.DataFrame) -> None:
    for (_, seed), rows in frame.groupby(["setting", "seed"], sort=False):
        if len(rows) > 1:
            first, second = rows.iloc[0], rows.iloc[1]
            raise AggregationError(
                f"{first['predictor']} on {first['benchmark']} seed {seed}: {len(rows)} records of one "
                f"setting ({_where(first)} and {_where(second)}); they differ at most in code revision or stratify, "
                "so the leaderboard would average a stale result with a fresh one: keep one")


def _refuse_mixed_data(frame: pd.DataFrame) -> None:
    for (_, benchmark), rows in frame.groupby(["row_setting", "benchmark"], sort=False):
        if rows["setting"].nunique() > 1:
            first = rows.iloc[0]
            other = rows[rows["setting"] != first["setting"]].iloc[0]
            raise AggregationError(
                f"{first['predictor']} on {benchmark}: records over different benchmark data or options "
                f"({_where(first)} and {_where(other)}); one column compares one data version: "
                "move the stale records out of the results folder")


def _row_labels(frame: pd.DataFrame) -> list[str]:
    """The predictor name, plus what differs where a predictor has several settings. Where
    a label would not fit, the budget of the newest learned records is left out of every
    label (the tables' notes name it), so `vrnn+cofe` and `vrnn+cofe (cpu)` stay readable."""
    labels = _labels(frame, omit_budget=None)
    learned = frame[frame["budget"].notna()]
    if max(map(len, labels.values()), default=0) > LABEL_WIDTH and len(learned):
        newest = learned.sort_values("created", kind="stable")["budget"].iloc[-1]
        labels = _labels(frame, omit_budget=str(newest))
    short = {key: label if len(label) <= LABEL_WIDTH else f"{label.split(' (')[0]} #{key[:6]}"
             for key, label in labels.items()}
    return [short[key] for key in frame["row_setting"]]


def _labels(frame: pd.DataFrame, omit_budget: str | None) -> dict[str, str]:
    labels: dict[str, str] = {}
    for predictor, rows in frame.groupby("predictor", sort=False):
        settings = {key: identity for key, identity in zip(rows["row_setting"], rows["_row_identity"],
                                                           strict=True)}
        if len(settings) == 1:
            labels.update({key: str(predictor) for key in settings})
            continue
        differing = sorted({k for ident in settings.values() for k in ident
                            if len({_digest(other.get(k)) for other in settings.values()}) > 1})
        # a key only newer records have (one value, the rest None) is said only if nothing else tells them apart
        newer_only = {k for k in differing
                      if len({_digest(other.get(k)) for other in settings.values() if other.get(k) is not None}) == 1}
        mine: dict[str, str] = {}
        for key, identity in settings.items():
            shown = [k for k in differing if k not in newer_only
                     and not (k == "budget" and identity.get(k) == omit_budget)]
            difference = _difference(identity, shown, settings.values())
            mine[key] = f"{predictor} ({difference})" if difference else str(predictor)
        if len(set(mine.values())) < len(mine):  # unsaid values made two settings alike: say them all
            said = {key: _difference(identity, differing, settings.values()) for key, identity in settings.items()}
            mine = {key: f"{predictor} ({text})" if text else str(predictor) for key, text in said.items()}
        labels.update(mine)
    return labels


def _difference(identity: dict[str, Any], differing: list[str], everyone) -> str:
    parts = []
    for key in differing:
        value = identity.get(key)
        if key == "budget":
            parts.append(str(value))
        elif key == "config" and isinstance(value, dict):
            keys = sorted({k for other in everyone for k in (other.get("config") or {})
                           if _digest((other.get("config") or {}).get(k)) != _digest(value.get(k))})
            parts.extend(f"{k}={value.get(k)}" for k in keys)
        elif key == "k_list":
            parts.append("K " + ",".join(str(k) for k in value or []))
        elif value is None:
            continue  # a key older records do not have (or its default): the other setting says its value
        elif key == "batch_size":
            parts.append(f"batch {value}")
        else:
            parts.append(f"{key}={value}")
    return ", ".join(parts)


# ------------------------------------------------------------------------ aggregation
def aggregate(long: pd.DataFrame, values: Sequence[str], keys: Sequence[str] = ()) -> pd.DataFrame:
    """Cells: seed mean, std and count of each value per (row, benchmark, *keys), then one
    `avg` cell (mean of fold means, only with every fold) and one `pooled` cell (weighted by
    agents) per (row, suite, *keys).

    Columns: row, predictor, order, suite, column (benchmark or suite id), kind
    ("fold"/"avg"/"pooled"), *keys, agents, seeds, and per value `<v>`, `<v>_std`, `<v>_n`.
    `long` needs the columns row, predictor, order, benchmark, suite, seed, agents (or
    num_agents), *keys and the values.
    """
    values = [v for v in dict.fromkeys(values)]
    data = long.copy()
    if "agents" not in data.columns:
        data["agents"] = data["num_agents"]
    for value in values:
        data[value] = pd.to_numeric(data[value], errors="coerce") if value in data.columns else math.nan
    by = ["row", "benchmark", *keys]
    out_columns = ["row", "predictor", "order", "suite", "column", "kind", *keys, "agents", "seeds",
                   *[f"{v}{s}" for v in values for s in ("", "_std", "_n")]]
    if data.empty:
        return pd.DataFrame(columns=out_columns)
    grouped = data.groupby(by, sort=False, dropna=False)
    cells = grouped.agg(predictor=("predictor", "first"), order=("order", "first"), suite=("suite", "first"),
                        agents=("agents", "max"), seeds=("seed", "nunique")).reset_index()
    for value in values:
        stats = grouped[value].agg(["mean", "std", "count"]).reset_index(drop=True)
        cells[value], cells[f"{value}_std"], cells[f"{value}_n"] = stats["mean"], stats["std"], stats["count"]
    cells = cells.rename(columns={"benchmark": "column"})
    cells["suite"] = _suites(cells["suite"])
    cells["kind"] = "fold"
    suites = [_suite_cells(cells, values, keys, how, data) for how in ("avg", "pooled")]
    return pd.concat([cells, *suites], ignore_index=True)[out_columns]


def suite_avg_per_seed(rows: pd.DataFrame, folds: Sequence[str], values: Sequence[str]) -> pd.DataFrame:
    """One row per seed that has every fold: the mean of its fold means, i.e. the suite AVG
    of one training run per fold; its spread over seeds is the spread of the AVG."""
    part = rows[rows["benchmark"].isin(folds)]
    fold_means = part.groupby(["seed", "benchmark"])[list(values)].mean().reset_index()
    complete = fold_means.groupby("seed").filter(lambda group: group["benchmark"].nunique() == len(folds))
    return complete.groupby("seed")[list(values)].mean()


def _suite_cells(cells: pd.DataFrame, values: Sequence[str], keys: Sequence[str], how: str,
                 data: pd.DataFrame) -> pd.DataFrame:
    """An `avg` cell is the mean over the seeds that have every fold of their fold means
    (`suite_avg_per_seed`), so a row whose folds have different seed counts (a run part-way)
    averages one set of training runs, as the README and the site do."""
    rows = []
    in_suite = cells[cells["suite"].notna()]
    seen = in_suite.groupby("suite")["column"].agg(list).to_dict()
    for group, part in in_suite.groupby(["row", "suite", *keys], sort=False, dropna=False):
        suite = group[1]
        members = suite_members(suite, seen[suite])
        folds = part.set_index("column")
        row = {"row": group[0], "predictor": part["predictor"].iloc[0], "order": part["order"].iloc[0],
               "suite": suite, "column": suite, "kind": how, **dict(zip(keys, group[2:], strict=True))}
        complete = all(m in folds.index for m in members)
        agents = folds["agents"].reindex(list(members)) if complete else None
        row["agents"] = float(agents.sum()) if complete and agents.notna().all() else math.nan
        row["seeds"] = int(folds["seeds"].min())
        per_seed = None
        if how == "avg" and complete:
            mine = data[(data["row"] == group[0]) & data["benchmark"].isin(list(members))]
            for key, wanted in zip(keys, group[2:], strict=True):
                mine = mine[mine[key].isna()] if pd.isna(wanted) else mine[mine[key] == wanted]
            per_seed = suite_avg_per_seed(mine, list(members), values)
        for value in values:
            means = folds[value].reindex(list(members)) if complete else None
            if means is None or (how == "pooled" and (agents.isna().any() or agents.sum() == 0)):
                row[value] = math.nan
            elif how == "avg":
                row[value] = math.nan if means.isna().any() or per_seed is None or per_seed.empty \
                    else float(per_seed[value].mean())
            else:  # folds without agents (a noise bin absent there) add nothing to the pool
                used = agents > 0
                row[value] = math.nan if means[used].isna().any() else \
                    float((means[used] * agents[used]).sum() / agents[used].sum())
            row[f"{value}_std"] = math.nan
            row[f"{value}_n"] = int(folds[value + "_n"].min()) if complete else 0
        rows.append(row)
    return pd.DataFrame(rows)


def units(long: pd.DataFrame) -> list[tuple[str, str | None, list[str]]]:
    """Tables to show: (title, suite id or None, benchmark columns). Suites in UNIT_ORDER then
    by id; the benchmarks without a suite share one table (EgoSim-Crowd next to EgoTraj-TBD)."""
    found: dict[str, set[str]] = {}
    lone: set[str] = set()
    for benchmark, suite in zip(long["benchmark"], long["suite"], strict=True):
        (found.setdefault(suite, set()).add(benchmark) if isinstance(suite, str) else lone.add(benchmark))

    def rank(entry: str) -> tuple[int, str]:
        return (UNIT_ORDER.index(entry) if entry in UNIT_ORDER else len(UNIT_ORDER), entry)

    out: list[tuple[str, str | None, list[str]]] = []
    for suite in sorted(found, key=rank):
        members = suite_members(suite, sorted(found[suite]))
        columns = [m for m in members if m in found[suite]] + sorted(found[suite] - set(members))
        out.append((suite, suite, columns))  # with its version: v0 and v1 are other data
    if lone:
        columns = sorted(lone, key=rank)
        out.append((" / ".join(columns), None, columns))
    return out


def strata_frame(long: pd.DataFrame, k: int = 20) -> pd.DataFrame:
    """Long form of the records' strata: one row per (record, stratum), with factor and bin.

    A bin that other records of the same suite (or benchmark) have but this record lacks gets
    a row with 0 agents, so a pooled suite cell counts it as empty rather than missing."""
    rows = []
    keep = ["row", "predictor", "order", "benchmark", "suite", "seed"]
    known: dict[str, set[str]] = {}
    for record in long[["benchmark", "suite", "strata"]].to_dict("records"):
        known.setdefault(record["suite"] or record["benchmark"], set()).update(record["strata"] or {})
    for record in long[[*keep, "strata"]].to_dict("records"):
        strata = dict(record["strata"] or {})
        if not strata:
            continue
        for name in known[record["suite"] or record["benchmark"]] - set(strata):
            strata[name] = {"num_agents": 0}
        for name, values in strata.items():
            factor, _, label = str(name).partition("=")
            rows.append({**{c: record[c] for c in keep}, "stratum": str(name), "factor": factor, "bin": label,
                         f"minADE@{k}": values.get(f"minADE@{k}"), f"minFDE@{k}": values.get(f"minFDE@{k}"),
                         "agents": values.get("num_agents")})
    return pd.DataFrame(rows, columns=[*keep, "stratum", "factor", "bin", f"minADE@{k}", f"minFDE@{k}", "agents"])


_NUMBER = re.compile(r"[-+]?\d*\.?\d+")


def bin_key(label: str) -> tuple[float, float, str]:
    """Numeric order of a bin label: `0-3m` < `3-6m` < `10-15m`, `1-2` < `6+`, `no` < `yes`."""
    text = str(label).strip()
    if text.lower() in ("no", "false"):
        return (0.0, 0.0, text)
    if text.lower() in ("yes", "true"):
        return (1.0, 1.0, text)
    numbers = [float(n) for n in _NUMBER.findall(text.replace("+", " "))]
    if not numbers:
        return (math.inf, math.inf, text)
    upper = math.inf if text.endswith("+") else numbers[-1]
    return (numbers[0], upper, text)
