"""The run file: one TOML file declares a leaderboard (`leaderboard/runs.toml`), and
`egotraj-bench run FILE` plans, runs (resumably, with any executor, `--shard`) and renders it.

A run file has `[defaults]` (settings every entry inherits), optional `[variants.NAME]`
(a registered predictor with some config switched, registered under its own name so its
records and checkpoints stay apart: the ablation rows) and `[[entry]]` tables, each a set of
benchmarks x predictors x seeds with its own settings. Paths are relative to the file.

Resuming and staleness. A planned job whose record exists with the same job key is done.
A record with the same setting and seed but another code fingerprint (the predictor's code
changed since) or other data checksums (the benchmark's files changed: a new download, or
a simulator fix that changed what EgoSim generates) is *stale*: the job runs again and, once
its new record is written, the stale record moves to `<results>/superseded/` (said on the
console, never deleted), so the leaderboard shows one record per setting and seed, from the
current code and data. A record of other data moves aside when the run starts, before any job:
a column compares one data version, so it could not be shown beside the first new record.

Frozen entries. `frozen = true` (on an entry, or in `[defaults]` for a whole file) keeps an
entry's records as history: it is rendered as before, but never planned, run or moved aside,
so a leaderboard whose code has moved on (a new trainer, a new budget) keeps the numbers its
older code made, each record naming that code, instead of retraining them. With
`history = "PATH"` in `[defaults]`, the leaderboard shows only what the live entries claim
(their benchmarks x predictors x seeds at their split, K list and budget), and every other
record of its folder (the frozen entries', older budgets' and versions') is rendered into that
second document with its own RUNS.md and figures: the current table and its history are never
mixed in one column (`documents`).
"""

from __future__ import annotations

import os
import shutil
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pandas as pd

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

from egotraj_bench.leaderboard.aggregate import read_folder, setting_of

from egotraj_bench.benchmarks import expand
from egotraj_bench.egosim.sweeps import is_sweep, parse_sweep_id
from egotraj_bench.errors import EgoTrajError
from egotraj_bench.evaluate import (
    committed_results,
    cost_order,
    ends_in_time,
    estimate,
    evaluate,
    kept_fits,
    log_build_failure,
    predicting_only,
)
from egotraj_bench.jobs import Job, PredictorBuildError, plan_jobs
from egotraj_bench.records import SUPERSEDED_DIR, RecordError, read_record
from egotraj_bench.registry import predictor_registry

if TYPE_CHECKING:
    from egotraj_bench.leaderboard.render import Section

ENTRY_KEYS = {"name", "benchmarks", "predictors", "seeds", "budget", "k_list", "stratify", "precision",
              "config", "results_dir", "split", "benchmark_options", "sweeps", "frozen"}
FILE_KEYS = ("leaderboard", "readme", "site", "order", "history", "robustness")  # [defaults] keys of the whole file, not of an entry
DEFAULT_KEYS = ENTRY_KEYS - {"name", "benchmarks", "predictors", "sweeps"} | set(FILE_KEYS)
ORDERS = ("seeds", "entries")  # `run_order`
VARIANT_KEYS = {"base", "config", "summary"}


class RunFileError(EgoTrajError):
    """A run file that cannot be read or planned; the message names the file and the key."""


@dataclass
class Entry:
    """One block of the matrix: these benchmarks x predictors x seeds with these settings."""

    name: str
    benchmarks: list[str]
    predictors: list[str]
    seeds: list[int]
    results_dir: Path
    budget: str = "cpu"
    k_list: list[int] = field(default_factory=lambda: [1, 3, 5, 20])
    stratify: bool = False
    precision: str | None = None
    config: dict[str, dict[str, Any]] = field(default_factory=dict)
    split: str = "test"
    benchmark_options: dict[str, Any] = field(default_factory=dict)
    frozen: bool = False  # history: rendered, never planned or run (module docstring)

    def predictor_config(self, isolate: bool = False) -> dict[str, dict[str, Any]]:
        """Per-predictor config, with the entry's precision given to every learned one (as
        `--precision` does; `isolate`: which are learned is asked of an isolated worker)."""
        from egotraj_bench.cli import with_runtime

        config = {name: dict(values) for name, values in self.config.items()}
        return with_runtime(config, self.predictors, None, self.precision, isolate=isolate) or {}


@dataclass
class RunFile:
    path: Path
    entries: list[Entry]
    variants: dict[str, dict[str, Any]]
    leaderboard: Path | None
    readme: Path | None = None  # a README whose results section is rewritten with the leaderboard
    site: Path | None = None  # a folder the leaderboard's static web site is written to (leaderboard/site.py)
    order: str = "seeds"  # `run_order`: "seeds" or "entries"
    history: Path | None = None  # where the records no live entry claims are rendered (`documents`)
    robustness: Path | None = None  # a folder of rendered sweep records: the live leaderboard's robustness section

    def results_dirs(self) -> list[Path]:
        return list(dict.fromkeys(entry.results_dir for entry in self.entries))


# ---------------------------------------------------------------------------- reading
def load(path: str | os.PathLike) -> RunFile:
    """Read and check a run file; every problem is one `RunFileError` naming where it is."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise RunFileError(f"run file {path} does not exist") from exc
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise RunFileError(f"{path}: not a readable TOML run file ({exc})") from exc
    unknown = sorted(set(data) - {"defaults", "variants", "entry"})
    if unknown:
        raise RunFileError(f"{path}: unknown top-level table(s) {unknown}; a run file has [defaults], "
                           "[variants.NAME] and [[entry]]")
    defaults = data.get("defaults", {})
    _check_keys(defaults, DEFAULT_KEYS, f"{path} [defaults]")
    _check_types(defaults, f"{path} [defaults]")
    variants = data.get("variants", {})
    if not isinstance(variants, dict):
        raise RunFileError(f"{path}: `variants` must be tables [variants.NAME], got {variants!r}")
    for name, variant in variants.items():
        _check_keys(variant, VARIANT_KEYS, f"{path} [variants.{name}]")
        if "base" not in variant:
            raise RunFileError(f"{path} [variants.{name}]: needs `base`, the predictor it changes")
        if not isinstance(variant["base"], str) or not isinstance(variant.get("config", {}), dict):
            raise RunFileError(f"{path} [variants.{name}]: `base` must name a predictor (a string) and `config` "
                               f"be a table, got base = {variant['base']!r}, config = {variant.get('config')!r}")
    raw_entries = data.get("entry", [])
    if not isinstance(raw_entries, list) or not all(isinstance(raw, dict) for raw in raw_entries):
        raise RunFileError(f"{path}: `entry` must be [[entry]] tables, got {raw_entries!r}")
    if not raw_entries:
        raise RunFileError(f"{path}: no [[entry]] tables: nothing to run")
    root = path.parent
    entries, names = [], set()
    for index, raw in enumerate(raw_entries):
        where = f"{path} entry {index + 1}" + (f" ({raw['name']!r})" if "name" in raw else "")
        _check_keys(raw, ENTRY_KEYS, where)
        _check_types(raw, where)
        values = {**{k: v for k, v in defaults.items() if k not in FILE_KEYS}, **raw}
        for key in ("benchmarks", "predictors"):
            if not isinstance(values.get(key), list) or not values[key] \
                    or not all(isinstance(v, str) for v in values[key]):
                raise RunFileError(f"{where}: `{key}` must be a non-empty list of ids")
        seeds = values.get("seeds", [0])
        if not isinstance(seeds, list) or not seeds \
                or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds):
            raise RunFileError(f"{where}: `seeds` must be a non-empty list of integers >= 0")
        benchmarks = list(values["benchmarks"])
        if "sweeps" in values:  # extra test sets for one fit: every severity level of these stages
            benchmarks = _with_sweeps(benchmarks, values["sweeps"], where)
        name = str(values.get("name", f"entry-{index + 1}"))
        if name in names:
            raise RunFileError(f"{where}: two entries are named {name!r}")
        names.add(name)
        entries.append(Entry(
            name=name, benchmarks=benchmarks, predictors=list(values["predictors"]),
            seeds=list(seeds), results_dir=(root / values.get("results_dir", "results")).resolve(),
            budget=str(values.get("budget", "cpu")), k_list=[int(k) for k in values.get("k_list", [1, 3, 5, 20])],
            stratify=bool(values.get("stratify", False)), precision=values.get("precision"),
            config=dict(values.get("config", {})), split=str(values.get("split", "test")),
            benchmark_options=dict(values.get("benchmark_options", {})), frozen=bool(values.get("frozen", False))))
    board, readme, site = defaults.get("leaderboard"), defaults.get("readme"), defaults.get("site")
    history, robustness = defaults.get("history"), defaults.get("robustness")
    if history and not board:
        raise RunFileError(f"{path} [defaults]: `history` needs `leaderboard`, the document it is the history of")
    order = defaults.get("order", "seeds")
    if order not in ORDERS:
        raise RunFileError(f'{path} [defaults]: `order` must be "seeds" (every entry\'s first seed before any '
                           f'second one, the default) or "entries" (each entry\'s seeds before the next entry), '
                           f"got {order!r}")
    return RunFile(path=path, entries=entries, variants=dict(variants), order=order,
                   leaderboard=(root / board).resolve() if board else None,
                   readme=(root / readme).resolve() if readme else None,
                   site=(root / site).resolve() if site else None,
                   history=(root / history).resolve() if history else None,
                   robustness=(root / robustness).resolve() if robustness else None)


# What each setting must be (TOML types, strictly: `stratify = "no"` is not false)
TEXT_KEYS = ("name", "budget", "split", "precision", "results_dir", "leaderboard", "readme", "history", "robustness")
TABLE_KEYS = ("config", "benchmark_options")


def _check_types(table: dict[str, Any], where: str) -> None:
    """Refuse a value of the wrong type, naming the key and what it must be."""
    for key, value in table.items():
        if key in TEXT_KEYS and (not isinstance(value, str) or not value.strip()):
            what = "a file or folder path" if key in ("results_dir", "leaderboard", "readme") else "a string"
            raise RunFileError(f"{where}: `{key}` must be {what} (a non-empty string in quotes), got {value!r}")
        if key in ("stratify", "frozen") and not isinstance(value, bool):
            raise RunFileError(f"{where}: `{key}` must be true or false (unquoted), got {value!r}")
        if key == "k_list" and (not isinstance(value, list) or not value or not all(
                isinstance(k, int) and not isinstance(k, bool) and k >= 1 for k in value)):
            raise RunFileError(f"{where}: `k_list` must be a non-empty list of integers >= 1, got {value!r}")
        if key in TABLE_KEYS and not isinstance(value, dict):
            raise RunFileError(f"{where}: `{key}` must be a table, got {value!r}")
        if key == "config" and not all(isinstance(v, dict) for v in value.values()):
            raise RunFileError(f"{where}: `config` must map each predictor to a table of its settings, "
                               f"got {value!r}")


def _with_sweeps(benchmarks: list[str], stages: Any, where: str) -> list[str]:
    """`sweeps = "all"` or a list of stage names: each benchmark followed by its sweep levels."""
    from egotraj_bench.egosim.sweeps import with_sweeps

    if stages == "all":
        stages = []
    if not isinstance(stages, list) or not all(isinstance(stage, str) for stage in stages):
        raise RunFileError(f'{where}: `sweeps` must be "all" or a list of stage names, got {stages!r}')
    try:
        return with_sweeps(benchmarks, stages)
    except EgoTrajError as exc:
        raise RunFileError(f"{where}: {exc}") from None


def _check_keys(table: Any, allowed: set[str], where: str) -> None:
    if not isinstance(table, dict):
        raise RunFileError(f"{where}: expected a table")
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise RunFileError(f"{where}: unknown key(s) {unknown}; allowed: {sorted(allowed)}")


def register_variants(run: RunFile) -> None:
    """Register each `[variants.NAME]` as its base's class with the switched config."""
    for name, variant in run.variants.items():
        try:
            base = predictor_registry.spec(variant["base"])
        except EgoTrajError as exc:
            raise RunFileError(f"{run.path} [variants.{name}]: {exc}") from exc
        kwargs = {**base.kwargs, **variant.get("config", {})}
        summary = variant.get("summary", f"{variant['base']} with {variant.get('config', {})}")
        predictor_registry.register(name, base.target, kwargs=kwargs, replace=True, summary=summary,
                                    variant_of=variant["base"])


# ---------------------------------------------------------------------------- planning
@dataclass
class PlannedJob:
    entry: Entry
    job: Job
    status: str = "run"             # run | done | stale
    stale: list[Path] = field(default_factory=list)
    other_data: list[Path] = field(default_factory=list)  # the stale ones made on other data files


def plan(run: RunFile, shard: tuple[int, int] | str | None = None, isolate: bool = False,
         only: list[str] | None = None) -> list[PlannedJob]:
    """Every job of every entry that is not frozen (the first entry wins a duplicate), with its
    status; `only`: of the entries so named (`selected`)."""
    register_variants(run)
    chosen = selected(run, only)
    planned: list[PlannedJob] = []
    seen: set[str] = set()
    for entry in run.entries:
        if entry.frozen or entry.name not in chosen:
            continue
        try:
            jobs = plan_jobs(entry.benchmarks, entry.predictors, entry.seeds, split=entry.split,
                             k_list=entry.k_list, budget=entry.budget, predictor_config=entry.predictor_config(isolate),
                             stratify=entry.stratify, shard=shard, benchmark_options=entry.benchmark_options or None,
                             isolate=isolate)
        except PredictorBuildError as exc:  # its traceback to the entry's failed/, one line here
            raise RunFileError(f"{run.path} entry {entry.name!r}: {log_build_failure(exc, entry.results_dir)}") from exc
        except EgoTrajError as exc:
            raise RunFileError(f"{run.path} entry {entry.name!r}: {exc}") from exc
        for job in jobs:
            if job.key in seen:
                continue
            seen.add(job.key)
            planned.append(_with_status(PlannedJob(entry, job)))
    return planned


def selected(run: RunFile, only: list[str] | None) -> set[str]:
    """The names of the entries `only` names (all when None), so that one part of a file (the main
    table before a study that reuses its models) can run first; a frozen or unknown name is an error."""
    if only is None:
        return {entry.name for entry in run.entries}
    names = {entry.name: entry for entry in run.entries}
    unknown = [name for name in only if name not in names]
    if unknown:
        raise RunFileError(f"{run.path} has no entry {', '.join(map(repr, unknown))}: its entries are "
                           f"{', '.join(repr(e.name) for e in run.entries if not e.frozen)}")
    frozen = [name for name in only if names[name].frozen]
    if frozen:
        raise RunFileError(f"{run.path} entry {', '.join(map(repr, frozen))} is frozen (history: rendered, "
                           "never run); name a live entry")
    return set(only)


def narrowed(run: RunFile, benchmarks: list[str] | None = None, predictors: list[str] | None = None,
             seeds: list[int] | None = None) -> RunFile:
    """The run file with each live entry cut to these benchmarks, predictors and seeds (None: all),
    entries left empty dropped: a slice of the matrix, such as the fits a sweep reuses, run in the
    same session as the sweep. A benchmark names a member, a suite (its folds) or a sweep base (its
    levels too). A name no live entry has is an error that lists what they have."""
    if benchmarks is None and predictors is None and seeds is None:
        return run
    live = [entry for entry in run.entries if not entry.frozen]
    for name in benchmarks or []:
        if not any(_cut_benchmarks(entry.benchmarks, [name]) for entry in live):
            raise RunFileError(f"no live entry of {run.path} has benchmark {name}: theirs are "
                               f"{', '.join(dict.fromkeys(b for e in live for b in e.benchmarks if not is_sweep(b)))}")
    for kind, asked, have in (("predictor", predictors, [p for e in live for p in e.predictors]),
                              ("seed", seeds, sorted({seed for e in live for seed in e.seeds}))):
        missing = [str(name) for name in asked or [] if name not in have]
        if missing:
            raise RunFileError(f"no live entry of {run.path} has {kind} {', '.join(missing)}: theirs are "
                               f"{', '.join(map(str, dict.fromkeys(have)))}")
    entries = []
    for entry in run.entries:
        cut = replace(entry, benchmarks=entry.benchmarks if benchmarks is None else _cut_benchmarks(entry.benchmarks, benchmarks),
                      predictors=[p for p in entry.predictors if predictors is None or p in predictors],
                      seeds=[seed for seed in entry.seeds if seeds is None or seed in seeds])
        if entry.frozen or (cut.benchmarks and cut.predictors and cut.seeds):
            entries.append(entry if entry.frozen else cut)
    return replace(run, entries=entries)


def _cut_benchmarks(names: list[str], wanted: list[str]) -> list[str]:
    """The benchmarks of `names` (suites as their folds) that `wanted` names: a member, its suite,
    or for a sweep level, its base."""
    ids = {bench.id for name in wanted for bench in expand([name])}
    out: list[str] = []
    for name in names:
        sweep = parse_sweep_id(name)
        if sweep:
            out += [name] if name in ids or sweep[0] in ids else []
        else:
            out += [bench.id for bench in expand([name]) if bench.id in ids]
    return out


def _with_status(item: PlannedJob) -> PlannedJob:
    """done (its record exists) or run; either way, the records it makes stale."""
    job, folder = item.job, item.entry.results_dir
    own = job.record_path(folder)
    wanted = _less_data_checksums(setting_of(job.identity))
    for path in sorted((folder / job.benchmark / job.predictor).glob(f"{job.split}-seed{job.seed}-*.json")):
        if path == own:
            continue
        try:
            record = read_record(path)
        except RecordError:
            continue  # evaluate names a corrupt file at a job's own path; others are not ours
        if _less_data_checksums(setting_of(record.get("job") or {})) == wanted:
            item.stale.append(path)
            if (record.get("job") or {}).get("data_sha256") != job.identity.get("data_sha256"):
                item.other_data.append(path)
    item.status = "done" if own.exists() else "stale" if item.stale else "run"
    return item


def _less_data_checksums(setting: dict[str, Any]) -> dict[str, Any]:
    """A setting as the run file plans it: one benchmark id, version and options name one
    data set, whose files of the day are the ones its records must be made on."""
    return {k: v for k, v in setting.items() if k != "data_sha256"}


def job_estimate(item: PlannedJob, run_file: RunFile | None = None,
                 fitted: bool = False) -> tuple[float | None, str | None]:
    """`evaluate.estimate` from the entry's own results folder, else from the run file's main
    one, and for a variant without records of its own, from those of its base predictor
    (the ablation's BiFlow variants cost about what BiFlow does), and last from the committed
    leaderboard records (a study's first plan). `fitted`: the job predicts from a model another
    job trains (`reusing_fits`)."""
    committed = committed_results()  # the leaderboard's records: a new study's first estimates
    folders = list(dict.fromkeys(Path(f).resolve() for f in [item.entry.results_dir,
                                                              *(run_file.results_dirs()[:1] if run_file else []),
                                                              *([committed] if committed else [])]))
    variant = (run_file.variants.get(item.job.predictor) if run_file else None) or {}
    jobs = [item.job] + ([replace(item.job, predictor=variant["base"])] if variant.get("base") else [])
    found = [estimate(job, folder, fitted) for job in jobs for folder in folders]
    found = [hit for hit in found if hit[0] is not None]
    return next((hit for hit in found if hit[1] == "same budget"), found[0] if found else (None, None))


def reusing_fits(planned: list[PlannedJob], run_file: RunFile) -> set[int]:
    """The `id`s of the jobs left whose model a finished job, or one earlier in run order, trains
    (`evaluate.predicting_only`): a val-split entry after its test one, every sweep level after
    its base; a done job counts only while its fit is in this machine's cache: `kept_fits`). They
    are estimated at their prediction time."""
    order = [p.job for _, _, batch in batches(planned, run_file) for p in batch.values()]
    done = [job for p in planned if p.status == "done" for job in kept_fits([p.job], p.entry.results_dir)]
    return predicting_only(order, done)


def plan_table(planned: list[PlannedJob], run_file: RunFile | None = None) -> pd.DataFrame:
    """One row per entry: jobs done, to run (new or stale) and the time estimate, with how
    many estimates came from records of the same budget, of another one, or only of other
    suites (`evaluate.estimate`)."""
    rows = []
    fitted = reusing_fits(planned, run_file) if run_file is not None else set()
    for name in dict.fromkeys(p.entry.name for p in planned):
        items = [p for p in planned if p.entry.name == name]
        todo = [p for p in items if p.status != "done"]
        estimates = [job_estimate(p, run_file, id(p.job) in fitted) for p in todo]
        known = [seconds for seconds, _ in estimates if seconds is not None]
        rows.append({"entry": name, "jobs": len(items), "done": len(items) - len(todo),
                     "stale": sum(p.status == "stale" for p in items), "to run": len(todo),
                     "estimate_h": round(sum(known) / 3600, 2) if known else None,
                     "same budget": sum(source == "same budget" for _, source in estimates),
                     "other budget": sum(source == "other budget" for _, source in estimates),
                     "other suite": sum(source == "other suite" for _, source in estimates),
                     "unestimated": len(todo) - len(known)})
    return pd.DataFrame(rows, columns=["entry", "jobs", "done", "stale", "to run", "estimate_h", "same budget",
                                       "other budget", "other suite", "unestimated"])


def todo_table(planned: list[PlannedJob], run_file: RunFile) -> pd.DataFrame:
    """One row per job left, in the order a run would start them now (`run_order` batches, each
    in `evaluate.cost_order`, whose estimates move as records land): what it is, why it runs
    (new; stale: older code of its predictor, or other data files) and its estimate."""
    rows = []
    fitted = reusing_fits(planned, run_file)
    for _, entry, batch in batches(planned, run_file):
        for job in cost_order([p.job for p in batch.values()], entry.results_dir, fitted):
            item = batch[job.key]
            seconds, source = job_estimate(item, run_file, id(job) in fitted)
            why = "new" if not item.stale else "stale: other data" if item.other_data else "stale: older code"
            rows.append({"entry": item.entry.name, "seed": job.seed, "predictor": job.predictor,
                         "benchmark": job.benchmark, "why": why,
                         "estimate_min": None if seconds is None else round(seconds / 60, 1),
                         "estimate from": source})
    return pd.DataFrame(rows, columns=["entry", "seed", "predictor", "benchmark", "why", "estimate_min",
                                       "estimate from"])


def simulate(planned: list[PlannedJob], run_file: RunFile, workers: int = 1,
             time_limit: float | None = None) -> dict[str, Any]:
    """The run replayed on the estimates: batch after batch (`run_order`; a batch starts when
    the last one has ended), each job in `cost_order` going to the first worker free, and, with
    `time_limit` (seconds), started only if it would end within it, as `evaluate(stop_by=)`
    decides. Returns the wall time in seconds, the jobs started and not started, and how many
    had no estimate (they count as 0 s here, so the wall time is then a lower bound)."""
    clock, started, not_started, unestimated = 0.0, 0, 0, 0
    fitted = reusing_fits(planned, run_file)
    for _, entry, batch in batches(planned, run_file):
        free = [clock] * max(1, workers)  # when each worker is next free
        for job in cost_order([p.job for p in batch.values()], entry.results_dir, fitted):
            seconds, _ = job_estimate(batch[job.key], run_file, id(job) in fitted)
            unestimated += seconds is None
            worker = min(range(len(free)), key=free.__getitem__)
            if time_limit is not None and not ends_in_time(free[worker], seconds, time_limit):
                not_started += 1
                continue
            free[worker] += seconds or 0.0
            started += 1
        clock = max(free)
    return {"wall_s": clock, "started": started, "not_started": not_started, "unestimated": unestimated}


# ----------------------------------------------------------------------------- running
def run(run_file: RunFile, *, dry_run: bool = False, executor: str = "sequential", shard: Any = None,
        workers: int | None = None, threads_per_worker: int | None = None, keep_going: bool = False,
        timeout: float | None = None, progress: bool = True, render: bool = True,
        stop_by: float | None = None, isolate: bool | None = None, only: list[str] | None = None,
        benchmarks: list[str] | None = None, predictors: list[str] | None = None,
        seeds: list[int] | None = None) -> dict[str, Any]:
    """Plan the run file (`only`: the entries so named; `benchmarks`, `predictors`, `seeds`: that
    slice of them, `narrowed`); unless `dry_run`, run what is not done seed by seed (`run_order`),
    move the records it supersedes aside and regenerate the whole leaderboard. `stop_by` (a
    `time.time()` value) starts only jobs whose estimate ends by then (`evaluate`). Returns a
    summary; its `run_file` is the slice that was planned."""
    isolate = executor == "ray" if isolate is None else isolate  # as evaluate's default
    whole, run_file = run_file, narrowed(run_file, benchmarks, predictors, seeds)
    planned = plan(run_file, shard, isolate, only)  # isolated: the predictors are built in a worker here too
    table = plan_table(planned, run_file)
    summary: dict[str, Any] = {"plan": table, "failures": {}, "superseded": [], "not_started": [],
                               "frozen": [entry.name for entry in run_file.entries if entry.frozen],
                               "run_file": run_file}
    if dry_run:
        summary["planned"] = planned  # for `todo_table`
        return summary
    stale = {p.job.key: p for p in planned if p.stale}
    for item in planned:
        for path in item.other_data:
            summary["superseded"].append(_move_aside(item.entry.results_dir, path, "made on other data files"))

    summary["saved"] = 0

    def replaced(job: Job, record: dict[str, Any]) -> None:  # as each record lands, even if the run is killed
        summary["saved"] += 1
        if job.key in stale:
            summary["superseded"].extend(supersede([stale[job.key]]))

    try:
        for seed, entry, batch in batches(planned, run_file):
            todo = list(batch.values())
            _say(f"entry {entry.name!r}, seed {seed}: {len(todo)} job(s) to run", progress)
            frame = evaluate(entry.benchmarks, entry.predictors, [seed], k_list=entry.k_list,
                             results_dir=entry.results_dir, split=entry.split, budget=entry.budget,
                             predictor_config=entry.predictor_config(isolate), stratify=entry.stratify,
                             benchmark_options=entry.benchmark_options or None, executor=executor,
                             on_error="skip" if keep_going else "raise", timeout=timeout, progress=progress,
                             shard=shard, workers=workers, threads_per_worker=threads_per_worker,
                             on_record=replaced, stop_by=stop_by, isolate=isolate,
                             max_training_jobs=None)  # a run file declares its matrix: it is the confirmation
            summary["failures"].update(frame.attrs.get("failures") or {})
            summary["not_started"] += frame.attrs.get("not_started") or []
    finally:  # a record saved while a signal hit, or written by another shard: move its stale twin too
        summary["superseded"] += supersede([p for p in planned if p.stale])
    if render and whole.leaderboard is not None:
        summary["leaderboard"] = write_leaderboard(whole)
    return summary


def run_order(run_file: RunFile) -> list[tuple[int, Entry]]:
    """(seed, entry) batches, seed by seed across the whole file: every entry's first seed
    before any second one, so a run stopped part-way leaves a complete one-seed leaderboard
    (every suite, every finding) rather than three seeds of the first entry and nothing else.
    With `order = "entries"` (a study whose entries are ranked by what they decide: the
    schedule study's cheap arms before its 4x reference), entry by entry, each one's seeds in order."""
    if run_file.order == "entries":
        return [(seed, entry) for entry in run_file.entries for seed in sorted(set(entry.seeds))]
    seeds = sorted({s for e in run_file.entries for s in e.seeds})
    return [(seed, entry) for seed in seeds for entry in run_file.entries if seed in entry.seeds]


def batches(planned: list[PlannedJob], run_file: RunFile) -> list[tuple[int, Entry, dict[str, PlannedJob]]]:
    """The jobs left, by (seed, entry) batch in `run_order`, each batch keyed by job key; empty
    batches are left out. The run, its job list and its replay all walk these."""
    out = []
    for seed, entry in run_order(run_file):
        batch = {p.job.key: p for p in planned if p.entry is entry and p.job.seed == seed and p.status != "done"}
        if batch:
            out.append((seed, entry, batch))
    return out


def supersede(items: list[PlannedJob]) -> list[Path]:
    """Move the stale records of jobs that now have a fresh record to `superseded/`."""
    moved = []
    for item in items:
        if not item.job.record_path(item.entry.results_dir).exists():
            continue  # the job failed or did not run: its old record stays
        for path in (p for p in item.stale if p.exists()):  # moved already by an earlier call
            moved.append(_move_aside(item.entry.results_dir, path, "older code"))
    return moved


def _move_aside(root: Path, path: Path, why: str) -> Path:
    """Move one record and its per-agent files to `<root>/superseded/`, saying so."""
    for part in [path, *path.parent.glob(path.stem + ".*.npz")]:
        target = root / SUPERSEDED_DIR / part.relative_to(root)
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.move(str(part), str(target))
    _say(f"superseded: {path.relative_to(root)} ({why}) moved to {SUPERSEDED_DIR}/", True)
    return path


# ---------------------------------------------------------------------------- progress
def progress(run_file: RunFile, frames: dict[Path, pd.DataFrame] | None = None,
             entries: list[Entry] | None = None) -> pd.DataFrame:
    """Per entry, how much of its matrix the leaderboard shows: records of its benchmarks x
    predictors x seeds at its split, K list and budget, of those planned, and its cells
    (benchmark x predictor) with every seed. Counted from the records each table reads (older-code
    seeds left out), so it needs no data files; `--dry-run` gives the jobs left and their hours.
    `frames` maps a results folder to its `long_frame`, where the caller has one; `entries`: these
    only (a document's own), else all."""
    from egotraj_bench.leaderboard.aggregate import long_frame

    frames = dict(frames or {})
    rows = []
    for entry in run_file.entries if entries is None else entries:
        folder = entry.results_dir
        if folder not in frames:
            frames[folder] = long_frame(folder) if folder.is_dir() else long_frame([])
        long = frames[folder]
        benchmarks = [bench.id for bench in expand(entry.benchmarks)]
        seen: set[tuple[str, str, int]] = set()
        if not long.empty:
            mine = long[long["benchmark"].isin(benchmarks) & long["predictor"].isin(entry.predictors)
                        & long["seed"].isin(entry.seeds) & (long["split"] == entry.split)
                        & long["k_list"].isin([tuple(entry.k_list)])
                        & (long["budget"].isna() | (long["budget"] == entry.budget))]
            seen = set(zip(mine["benchmark"], mine["predictor"], mine["seed"].astype(int), strict=True))
        cells = [(b, p) for b in benchmarks for p in entry.predictors]
        rows.append({"entry": entry.name, "seeds": len(entry.seeds), "records": len(seen),
                     "planned": len(cells) * len(entry.seeds), "cells": len(cells),
                     "complete cells": sum(all((b, p, s) in seen for s in entry.seeds) for b, p in cells),
                     "started cells": sum(any((b, p, s) in seen for s in entry.seeds) for b, p in cells)})
    return pd.DataFrame(rows, columns=["entry", "seeds", "records", "planned", "cells", "complete cells",
                                       "started cells"])


def progress_note(run_file: RunFile, frames: dict[Path, pd.DataFrame] | None = None,
                  entries: list[Entry] | None = None) -> str:
    """One paragraph for the leaderboard and the README: how far the run file is (`progress`)."""
    table = progress(run_file, frames, entries)
    return (f"**How far `{run_file.path.name}` is** (the records shown here, of the matrix it plans): "
            + progress_parts(table) + "."
            + ("" if complete(table) else " Until every cell has its seeds, a cell shows the mean of the seeds it has "
               "(how many: the spread tables) and a verdict may still move; `egotraj-bench run` with "
               "`--dry-run` on the run file gives the hours left."))


def progress_parts(table: pd.DataFrame) -> str:
    """`progress` in words, entry by entry: the leaderboard's note and the console's last line."""
    return "; ".join(f"{row['entry']} {row['records']} of {row['planned']} records, {row['complete cells']} of "
                     f"{row['cells']} cells with " + ("its seed" if row["seeds"] == 1 else f"all {row['seeds']} seeds")
                     for _, row in table.iterrows())


def complete(table: pd.DataFrame) -> bool:
    """Whether every entry of a `progress` table has all the records it plans."""
    return bool((table["records"] == table["planned"]).all())


def _run_files_in(folder: Path) -> list[RunFile]:
    """The run files (`*.toml` that load as one) in a folder."""
    found = []
    for path in sorted(folder.glob("*.toml")) if folder.is_dir() else []:
        try:
            found.append(load(path))
        except EgoTrajError:
            continue
    return found


def owning(results_dir: str | os.PathLike) -> RunFile | None:
    """The run file beside a results folder whose leaderboard is made from it
    (`leaderboard/runs.toml` for `leaderboard/results`), or None."""
    folder = Path(results_dir).resolve()
    return next((run for run in _run_files_in(folder.parent)
                 if run.leaderboard is not None and run.results_dirs()[0] == folder), None)


def declaring(document: str | os.PathLike) -> RunFile | None:
    """The run file beside a leaderboard document that declares it as its `leaderboard`, or None:
    that document is rendered through its run file (own sections, progress), never bare."""
    target = Path(document).resolve()
    return next((run for run in _run_files_in(target.parent) if run.leaderboard == target), None)


@dataclass
class Document:
    """One leaderboard document of a run file: where it goes, the records it shows (`long`), its
    own sections and its progress note. `live`: the current leaderboard (README and site come
    from it), not the history."""

    path: Path
    long: pd.DataFrame
    sections: list[Section]
    status: str
    live: bool = True
    records: list[dict[str, Any]] | None = None  # the records `long` was made from (the site's), None: the folder's
    extra: list[str] = field(default_factory=list)  # finished sections (the robustness curves)


def claims(entry: Entry, record: dict[str, Any], ids: frozenset[str] | None = None) -> bool:
    """Whether a record is one of an entry's cells: its benchmarks x predictors x seeds at its
    split, K list and budget (a classical record has no budget); `ids`: the entry's benchmark
    ids, suites expanded, where the caller has them (once per entry, not once per record)."""
    ids = ids if ids is not None else frozenset(bench.id for bench in expand(entry.benchmarks))
    return (record.get("benchmark") in ids
            and record.get("predictor") in entry.predictors and record.get("seed") in entry.seeds
            and record.get("split", "test") == entry.split and list(record.get("k_list") or []) == entry.k_list
            and record.get("budget") in (None, entry.budget))


def documents(run_file: RunFile) -> list[Document]:
    """What the run file renders: its leaderboard from its first results folder, and, where it
    names a `history` and has frozen entries, the records no live entry claims in that second
    document (module docstring). The anchor test renders these and compares."""
    from egotraj_bench.leaderboard import sweeps

    from egotraj_bench import leaderboard

    folder = run_file.results_dirs()[0]
    frozen = [entry for entry in run_file.entries if entry.frozen]
    extra = ([sweeps.leaderboard_section(run_file.robustness, run_file.leaderboard.parent)]
             if run_file.robustness is not None and run_file.leaderboard is not None else [])
    if run_file.history is None or not frozen:
        long = leaderboard.long_frame(folder)
        return [Document(run_file.leaderboard, long, own_sections(run_file), progress_note(run_file, {folder: long}),
                         extra=extra)]
    live = [entry for entry in run_file.entries if not entry.frozen]
    records = read_folder(folder) if folder.is_dir() else []
    ids = [frozenset(bench.id for bench in expand(entry.benchmarks)) for entry in live]
    claimed = [any(claims(entry, record, own) for entry, own in zip(live, ids, strict=True)) for record in records]
    mine = [record for record, taken in zip(records, claimed, strict=True) if taken]
    older = [record for record, taken in zip(records, claimed, strict=True) if not taken]
    frames = {"live": leaderboard.long_frame(mine), "history": leaderboard.long_frame(older)}
    link = os.path.relpath(run_file.history, run_file.leaderboard.parent)
    back = os.path.relpath(run_file.leaderboard, run_file.history.parent)
    return [
        Document(run_file.leaderboard, frames["live"], own_sections(run_file, live),
                 progress_note(run_file, {folder: frames["live"]}, live)
                 + f" Earlier results (the frozen entries {', '.join(f'`{e.name}`' for e in frozen)}, and older "
                 f"budgets and versions), never mixed with these: [history]({link}).", records=mine, extra=extra),
        Document(run_file.history, frames["history"], own_sections(run_file, frozen),
                 f"**History**: the records of `{run_file.path.name}` that its live entries do not claim (frozen "
                 f"entries, older budgets and versions), kept as they were made, each naming its code; the "
                 f"current leaderboard is [{os.path.basename(back)}]({back}). "
                 + progress_note(run_file, {folder: frames["history"]}, frozen), live=False, records=older),
    ]


@dataclass
class ReadmeView:
    """What the README's results section shows: a document's records, its status with links
    that resolve from the README, and the document's path relative to the README."""

    long: pd.DataFrame
    status: str
    sections: list[pd.DataFrame]
    board: str


def readme_view(run_file: RunFile, docs: list[Document]) -> ReadmeView:
    """The live leaderboard once its first entry (the paper's matrix) has a record in every cell;
    before that its history, said so, so a new user reads the last finished run rather than a
    table of dashes while a new one starts (the live board shows its records from the first)."""
    assert run_file.readme is not None
    from egotraj_bench.leaderboard.readme import rebase_links

    here = run_file.readme.parent
    live = docs[0]
    history = next((document for document in docs if not document.live), None)
    first = next((entry for entry in run_file.entries if not entry.frozen), None)
    counts = progress(run_file, {first.results_dir: live.long}, [first]).iloc[0] if first is not None else None
    started = counts is not None and not live.long.empty and counts["started cells"] == counts["cells"]
    shown = live if started or history is None or history.long.empty else history
    status = rebase_links(live.status, live.path.parent, here)
    board = Path(os.path.relpath(shown.path, here)).as_posix()
    if shown is not live:
        current = Path(os.path.relpath(live.path, here)).as_posix()
        what = "has no records yet" if live.long.empty or counts is None else \
            f"has a record in {counts['started cells']} of the {counts['cells']} cells of `{first.name}` so far"
        status += (f"\n\n**The current run {what}** ([{current}]({current}) fills in as it runs), so "
                   f"this section shows the earlier run, from [{board}]({board}). "
                   + rebase_links(history.status, history.path.parent, here))
    return ReadmeView(shown.long, status, [section.long for section in shown.sections], board)


def write_leaderboard(run_file: RunFile) -> Path:
    """Every document of `documents` (RUNS.md and figures beside each), the README's results
    section from the live one where the run file names a README, and the web site where it
    names a `site` folder; the live document's path."""
    from egotraj_bench.leaderboard import readme

    from egotraj_bench import leaderboard

    folder = run_file.results_dirs()[0]
    _say(f"leaderboard: reading the records in {folder}", True)
    written = None
    docs = documents(run_file)
    for document in docs:
        path = leaderboard.write(document.long, document.path, sections=document.sections, status=document.status,
                                 extra=document.extra)
        if not document.live:
            continue
        written = path
        if run_file.readme is not None:
            _say(f"leaderboard: the results section of {run_file.readme}", True)
            view = readme_view(run_file, docs)
            readme.update(run_file.readme, view.long, status=view.status, sections=view.sections, board=view.board)
        if run_file.site is not None:  # the document and figures just written, as a web site
            from egotraj_bench.leaderboard import site
            from egotraj_bench.leaderboard.render import RUNS_FILE

            site.build(document.long, run_file.site, path.read_text(encoding="utf-8"),
                       (path.parent / RUNS_FILE).read_text(encoding="utf-8"),
                       records=read_folder(folder) if document.records is None else document.records,
                       figures_from=path.parent, results_dir=folder)
    return written


def own_sections(run_file: RunFile, entries: list[Entry] | None = None) -> list[Section]:
    """A leaderboard section for each entry with a results folder of its own (the ablation):
    its benchmarks x predictors at its K list, with the spread over seeds (`entries`: of these
    only, else of all)."""
    from egotraj_bench.leaderboard.render import Section

    from egotraj_bench import leaderboard

    main = run_file.results_dirs()[0]
    sections = []
    for entry in run_file.entries if entries is None else entries:
        if entry.results_dir == main:
            continue
        # filter the records, not the frame: row labels then tell apart only this entry's settings
        # (an older study in the same folder would otherwise add "(K 1,5,10,20)" to a row)
        records = [record for record in read_folder(entry.results_dir)
                   if record.get("benchmark") in entry.benchmarks and record.get("predictor") in entry.predictors
                   ] if entry.results_dir.is_dir() else []
        frame = leaderboard.long_frame(records)
        rows = [f"`{name}`" + (f": {run_file.variants[name]['summary']}" if name in run_file.variants and
                               run_file.variants[name].get("summary") else "") for name in entry.predictors]
        relative = os.path.relpath(entry.results_dir, run_file.leaderboard.parent if run_file.leaderboard else ".")
        intro = (f"Entry `{entry.name}` of `{run_file.path.name}`, records in `{relative}/`: "
                 f"{', '.join(entry.benchmarks)}, seeds {', '.join(map(str, entry.seeds))}, {entry.budget} budget; "
                 "minADE / minFDE in metres, mean ± std over seeds (number of seeds).\n\n"
                 + "\n".join(f"- {row}" for row in rows))
        title = f"{entry.name[:1].upper()}{entry.name[1:]} ({', '.join(entry.benchmarks)})"
        sections.append(Section(title, intro, frame, tuple(entry.k_list), tuple(entry.predictors)))
    return sections


def _say(message: str, verbose: bool) -> None:
    if verbose:
        print(message, file=sys.stderr, flush=True)
