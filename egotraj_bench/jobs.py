"""Evaluation jobs and their identity: what a result depends on, hashed into one key.

A job is one predictor on one benchmark split with one seed. Its identity (`Job.identity`,
hashed into `Job.key`) holds every input that can change a number:

- the predictor's name, its config (as the predictor resolves it), the training budget of
  learned predictors, and a fingerprint of its code (the source files of its classes and of
  the modules of its package they use, then every other user module they import: see
  `egotraj_bench.code_identity`);
- the benchmark id, version and options (EgoSim seed, preset, overrides), and the sha256 of
  every data file the job reads (the test split, and train/val for learned predictors);
- split, seed, K list, stratify, and the package version;
- for a budget of `egotraj_bench.budget_table` (defined outside the model's fingerprinted
  source), its full resolved settings and the sha256 of that budget's rows
  (`budget_settings`); the models' own budgets add nothing, so their jobs keep their keys;
- the resolved precision of a torch predictor (`fp32` / `bf16`; "auto" is resolved when the
  job is planned and the job runs with the resolved value), only when it is not fp32: bf16
  changes the numbers, and fp32 jobs keep the keys they had before precision was a setting.

`NON_SEMANTIC` lists what is deliberately left out. A record is reused only when its key
equals the planned job's key; anything else is a new job with a new record file.
"""

from __future__ import annotations

import builtins
import hashlib
import inspect
import json
import math
import numbers
import sys
import traceback
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import ModuleType
from typing import Any

from egotraj_bench import benchmarks as bench_mod
from egotraj_bench.errors import DataNotFoundError, EgoTrajError
from egotraj_bench.extras import MissingDependencyError
from egotraj_bench.metrics import DEFAULT_K
from egotraj_bench.records import failure_path, identity_key, record_path
from egotraj_bench.registry import list_predictors, make_predictor, predictor_registry

# Inputs that are not part of the job identity, and why. Declared once, documented in the README.
NON_SEMANTIC: dict[str, str] = {
    "batch_size": "prediction batching; part of the key only for predictors that are not "
                  "batch_invariant (their samplers draw noise per batch)",
    "data_dir": "where the files are; their content is in the key as data_sha256",
    "executor / workers / threads / ray address / timeout / progress": "how jobs run, not what they compute",
    "shard": "which machine runs a job, not what it computes",
    "save_predictions": "whether the predictions are also written to a file",
    "isolate": "whether the predictor runs in an isolated worker (an honest one gives the same numbers); "
               "named in the record as provenance.isolated",
    "device": "where a learned predictor runs (cpu/cuda); stripped from the config, named in the record",
}
# predictor config keys left out of the identity's config (precision enters it resolved, below)
RUNTIME_CONFIG = ("device", "precision")
LOCATION_OPTIONS = ("data_dir",)


class PlanError(EgoTrajError, ValueError):
    """A run that cannot be planned (bad seeds, K, options or config); nothing ran."""


class PredictorBuildError(PlanError):
    """A predictor's constructor raised while the run was planned; `details` holds its
    traceback (`evaluate` writes it to the failure folder; the console gets one line)."""

    def __init__(self, message: str, details: str = "", predictor: str | None = None):
        super().__init__(message)
        self.details = details
        self.predictor = predictor


@dataclass(frozen=True, eq=False)
class Job:
    """One unit of work: one predictor on one benchmark split with one seed.

    `identity` is filled by `plan_jobs` (or `resolve`); `key` hashes it.
    """

    predictor: str
    benchmark: str
    seed: int = 0
    split: str = "test"
    k_list: tuple[int, ...] = DEFAULT_K
    budget: str | None = "cpu"
    predictor_config: dict[str, Any] = field(default_factory=dict)
    benchmark_options: dict[str, Any] = field(default_factory=dict)
    stratify: bool = False
    batch_size: int = 256
    identity: dict[str, Any] = field(default_factory=dict)
    learned: bool = False
    save_predictions: bool = False
    pending: str = ""  # why the identity is not known yet (a dry run: "data generated on first use")
    isolate: bool = False
    worker_target: dict[str, Any] | None = None  # isolated: where the worker finds the predictor
    scene_limit: int | None = None  # a smoke run: the first N scenes of every split (in the identity)

    @property
    def key(self) -> str:
        if self.pending:
            raise PlanError(f"{self} has no key yet: its {self.pending}")
        if not self.identity:
            raise PlanError(f"{self} has no identity yet; build jobs with plan_jobs() or jobs.resolve()")
        return identity_key(self.identity)

    def record_path(self, results_dir: str | Path) -> Path:
        return record_path(results_dir, self.benchmark, self.predictor, self.split, self.seed, self.key)

    def failure_path(self, results_dir: str | Path) -> Path:
        return failure_path(results_dir, self.benchmark, self.predictor, self.split, self.seed, self.key)

    def __str__(self) -> str:
        return f"{self.predictor} on {self.benchmark}/{self.split} seed {self.seed}"


# ------------------------------------------------------------------------ fingerprints
def _package_of(module_name: str) -> str:
    """The package whose modules count as one predictor's code (`egotraj_bench.predictors`,
    `predictors`, or a plugin's top-level package)."""
    parts = module_name.split(".")
    if parts[0] == "egotraj_bench" and len(parts) > 2:
        return ".".join(parts[:2])
    return parts[0]


def _module_closure(modules: Iterable[ModuleType]) -> dict[str, ModuleType]:
    """The given modules plus, transitively, the modules of their own package they use."""
    found: dict[str, ModuleType] = {}
    todo = list(modules)
    while todo:
        module = todo.pop()
        if module.__name__ in found or getattr(module, "__file__", None) is None:
            continue
        found[module.__name__] = module
        package = _package_of(module.__name__)
        for value in vars(module).values():
            name = value.__name__ if isinstance(value, ModuleType) else getattr(value, "__module__", None)
            if isinstance(name, str) and name != module.__name__ and _package_of(name) == package \
                    and name in sys.modules and name not in found:
                todo.append(sys.modules[name])
    return found


def code_fingerprint(predictor: Any) -> str:
    """sha256 over the source files of a predictor's classes (and of wrapped predictors,
    e.g. CoFE's base) and of the modules of their package that those files use, then over
    every other user-code module they import (`code_identity.user_code`: files outside the
    interpreter's library and outside egotraj_bench, a helper module beside a model file
    included). The built-in predictors import no such module, so their fingerprint is the
    one it always was. Module names enter the hash, so a model must be importable under one
    name: `--import my_model.py` imports it as `my_model`, as `import my_model` does."""
    from egotraj_bench.code_identity import CodeIdentityError, user_code

    classes: list[type] = []
    seen: set[int] = set()

    def visit(obj: Any) -> None:
        if id(obj) in seen:
            return
        seen.add(id(obj))
        classes.extend(c for c in type(obj).__mro__ if c.__module__ not in ("builtins", "abc", "typing"))
        for value in vars(obj).values():
            if hasattr(value, "predict") and hasattr(value, "get_config") and not isinstance(value, type):
                visit(value)

    visit(predictor)
    modules = [sys.modules[c.__module__] for c in classes if c.__module__ in sys.modules]
    digest = hashlib.sha256()
    closure = _module_closure(modules)
    for name, module in sorted(closure.items()):
        try:
            source = Path(inspect.getsourcefile(module) or "").read_bytes()
        except (OSError, TypeError):
            source = b"<no source>"
        digest.update(name.encode() + b"\0" + hashlib.sha256(source).digest())
    try:
        extra = user_code(modules, classes)
    except CodeIdentityError as exc:
        raise PlanError(str(exc)) from exc
    for name, source in sorted(extra.items()):
        if name not in closure:  # hashed above, as before
            digest.update(b"+" + name.encode() + b"\0" + hashlib.sha256(source).digest())
    return digest.hexdigest()


def split_checksums(benchmark_id: str, options: dict[str, Any], split: str,
                    memo: dict[tuple[str, str, str], dict[str, str]] | None = None) -> dict[str, str]:
    """The sha256 of every file one split is read from (the loader computes them). `memo`
    shares the answers within one planning pass; files are read afresh by the next one."""
    memo_key = (benchmark_id, _canonical(options, "benchmark options"), split)
    if memo is None or memo_key not in memo:
        scenes = bench_mod.get(benchmark_id, **options).load(split)
        answer = dict(sorted(dict(scenes.provenance.get("sha256", {})).items()))
        if memo is None:
            return answer
        memo[memo_key] = answer
    return dict(memo[memo_key])


def _canonical(value: Any, what: str) -> str:
    try:
        return json.dumps(value, sort_keys=True, default=_path_to_str, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise PlanError(f"{what} must be JSON values (numbers, strings, lists, dicts): {exc}") from exc


def _path_to_str(value: Any) -> str:
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"{type(value).__name__} {value!r} is not JSON-serialisable")


# ----------------------------------------------------------------------------- planning
def build_for_plan(name: str, make: Callable[[], Any]) -> Any:
    """`make()` (a predictor's constructor), its exceptions as planning errors: one line
    for the console, the traceback kept in `PredictorBuildError.details`."""
    try:
        return make()
    except TypeError as exc:
        raise PlanError(f"predictor {name!r} does not take this config: {exc}") from exc
    except MissingDependencyError:  # not a bug of the predictor: its own line names the extra to install
        raise
    except (Exception, SystemExit) as exc:  # noqa: BLE001 - a predictor's own bug, said in one line
        text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        if isinstance(exc, SystemExit):
            text = f"called sys.exit({exc.code!r})"
        what = text if isinstance(exc, EgoTrajError) and text else f"{type(exc).__name__}: {text}".rstrip(": ")
        raise PredictorBuildError(f"predictor {name!r} could not be built ({what})",
                                  traceback.format_exc(), name) from exc


def describe_built(predictor: Any, name: str) -> dict[str, Any]:
    """What planning takes from a built predictor: its resolved config (runtime keys left out),
    kind, batch invariance, precision and code fingerprint; JSON values only, so an isolated
    worker can send them (`egotraj_bench.isolation`)."""
    from egotraj_bench.budget_table import identities

    config = {k: v for k, v in predictor.get_config().items() if k not in RUNTIME_CONFIG}
    budgets = getattr(predictor, "budgets", None)
    return {"config": json.loads(_canonical(config, f"config of predictor {name!r}")),
            "learned": bool(predictor.learned), "batch_invariant": bool(predictor.batch_invariant),
            "precision": getattr(predictor, "precision", None), "code_sha256": code_fingerprint(predictor),
            "table_budgets": identities(predictor) if predictor.learned else {},
            "budgets": sorted(budgets) if predictor.learned and isinstance(budgets, dict) and budgets else None}


def describe_predictor(name: str, config: dict[str, Any]) -> dict[str, Any]:
    """`describe_built` of the predictor built here, in this process."""
    return describe_built(build_for_plan(name, lambda: make_predictor(name, **config)), name)


def resolve(job: Job, memo: dict | None = None, facts: dict[str, Any] | None = None) -> Job:
    """The job with its identity filled in (builds the predictor, unless its `facts` from
    `describe_predictor` are given, and reads data checksums)."""
    facts = facts if facts is not None else describe_predictor(job.predictor, job.predictor_config)
    config = facts["config"]
    bench = bench_mod.get(job.benchmark, **job.benchmark_options)
    semantic_options = {k: v for k, v in job.benchmark_options.items() if k not in LOCATION_OPTIONS}
    options = json.loads(_canonical({**semantic_options, **bench.options}, "benchmark options"))
    learned = facts["learned"]
    known = facts.get("budgets")
    if learned and job.budget is not None and known is not None and job.budget not in known:
        raise PlanError(f"predictor {job.predictor!r} has no budget {job.budget!r}; its budgets: {', '.join(known)} "
                        "(`egotraj-bench budgets` lists them)")
    splits = [job.split] + (["train", "val"] if learned else [])
    data = {split: split_checksums(job.benchmark, job.benchmark_options, split, memo) for split in splits}
    from egotraj_bench import __version__

    identity = {
        "predictor": job.predictor, "config": config,
        "budget": job.budget if learned else None,
        "code_sha256": facts["code_sha256"],
        "benchmark": job.benchmark, "benchmark_version": bench.version, "benchmark_options": options,
        "data_sha256": data, "split": job.split, "seed": job.seed, "k_list": list(job.k_list),
        "stratify": job.stratify, "package_version": __version__,
    }
    if not facts["batch_invariant"]:
        identity["batch_size"] = job.batch_size
    if job.scene_limit is not None:  # other numbers than the full split's: never the same record
        identity["scene_limit"] = int(job.scene_limit)
    predictor_config = dict(job.predictor_config)
    precision = facts["precision"]
    if precision is not None and "precision" in predictor_config:
        predictor_config["precision"] = precision  # "auto" as resolved here, wherever the job runs
    if precision not in (None, "fp32"):
        identity["precision"] = precision
    table_budget = facts.get("table_budgets", {}).get(job.budget) if learned else None
    if table_budget is not None:  # defined outside the fingerprinted module: its settings are the key's
        identity["budget_settings"] = table_budget
    return replace(job, identity=identity, learned=learned, predictor_config=predictor_config,
                   budget=job.budget if learned else None)


def fixed_epochs(identity: dict[str, Any]) -> int | None:
    """The epochs a job trains when its budget fixes them: a table budget without early stopping
    (its settings are in the identity, `budget_settings`); None otherwise (a module budget,
    early stopping). Plans scale estimates by it; the leaderboard's training note tells such
    records from those that stop by patience."""
    settings = ((identity or {}).get("budget_settings") or {}).get("settings") or {}
    epochs = settings.get("epochs")
    return int(epochs) if isinstance(epochs, int) and epochs > 0 and not settings.get("patience") else None


def _names(value: Any, kind: str) -> Any:
    """`"all"`, the builtin `all` (as in `evaluate(all)`), one id or a list of ids."""
    if value is builtins.all or value == "all":
        return "all"
    if isinstance(value, str):
        return [value]
    items = list(value)
    if not items:
        raise PlanError(f"no {kind} given")
    return list(dict.fromkeys(items))  # duplicates run once


def _checked_ints(values: Iterable[Any], what: str, minimum: int) -> list[int]:
    out = []
    for value in values:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not float(value).is_integer() \
                or not math.isfinite(float(value)) or value < minimum:
            raise PlanError(f"{what} must be whole numbers >= {minimum}, got {value!r}")
        out.append(int(value))
    if not out:
        raise PlanError(f"no {what} given")
    return list(dict.fromkeys(out))


def check_options(benchmark_id: str, options: dict[str, Any]) -> None:
    """Refuse options a benchmark's factory does not take, naming the ones it does."""
    if not options:
        return
    entry = bench_mod.benchmark_registry.spec(benchmark_id)
    factory = entry.load()
    try:
        parameters = inspect.signature(factory).parameters
    except (TypeError, ValueError):
        return
    if any(p.kind is p.VAR_KEYWORD for p in parameters.values()):
        return
    known = [n for n, p in parameters.items() if p.kind is not p.VAR_POSITIONAL and n not in entry.kwargs]
    unknown = sorted(set(options) - set(parameters))
    if unknown:
        raise PlanError(f"{benchmark_id} takes no option {', '.join(unknown)} "
                        f"(its options: {', '.join(known) or 'none'})")
    for name, value in options.items():
        kinds = _number_kinds(parameters[name].annotation)
        if kinds and value is not None and (isinstance(value, bool) or not isinstance(value, kinds)):
            default = parameters[name].default
            example = f" (default {default})" if default is not parameters[name].empty else ""
            what = "a whole number" if kinds == (numbers.Integral,) else "a number"
            raise PlanError(f"benchmark option {name}={value!r} of {benchmark_id} must be {what}{example}, "
                            f"e.g. {name}={1 if default in (None, parameters[name].empty) else default}")


def _number_kinds(annotation: Any) -> tuple[type, ...]:
    """(Integral,) for an `int` / `int | None` parameter, (Real,) for a `float` one, else ()
    (annotations are strings here: the factories use `from __future__ import annotations`)."""
    text = annotation if isinstance(annotation, str) else getattr(annotation, "__name__", "")
    parts = {part.strip() for part in text.split("|")} - {"None"}
    return {frozenset({"int"}): (numbers.Integral,), frozenset({"float"}): (numbers.Real,)}.get(frozenset(parts), ())


def parse_shard(value: Any) -> tuple[int, int] | None:
    """`"I/N"` or `(I, N)`, 0-based (0 <= I < N, as Slurm's `--array=0-(N-1)`), or None."""
    if value is None:
        return None
    parts = value.split("/") if isinstance(value, str) else list(value) if isinstance(value, (tuple, list)) else []
    try:
        if len(parts) != 2 or any(isinstance(p, (bool, float)) for p in parts):
            raise ValueError
        index, count = (int(p) for p in parts)
    except (TypeError, ValueError):
        index, count = -1, 0
    if not 0 <= index < count:
        raise PlanError(f"shard must be I/N with 0 <= I < N (0-based: 0/4, 1/4, 2/4 and 3/4 are the four "
                        f"shards of four), got {value!r}")
    return index, count


def shard_of(job: Job, count: int) -> int:
    """The shard of `count` a job belongs to: from its key alone, so every machine agrees
    whatever the order of the ids it was given."""
    return int(job.key, 16) % count


def plan_jobs(
    benchmarks: Any = "all",
    predictors: Any = "all",
    seeds: Iterable[int] = (0,),
    *,
    split: str = "test",
    k_list: Sequence[int] = DEFAULT_K,
    budget: str | None = "cpu",
    predictor_config: dict[str, dict[str, Any]] | None = None,
    benchmark_options: dict[str, Any] | None = None,
    stratify: bool = False,
    batch_size: int = 256,
    skip_unavailable: bool | None = None,
    shard: tuple[int, int] | str | None = None,
    generate: bool = True,
    progress: bool = False,
    isolate: bool = False,
    scene_limit: int | None = None,
) -> list[Job]:
    """The resolved job list, checked before any work. With benchmarks="all", benchmarks
    whose data is absent are skipped with one warning; otherwise missing data is an error.
    With predictors="all", the learned ones are skipped with one warning where torch is not
    installed. `shard=(i, n)` keeps the i-th (0-based) of n disjoint slices, assigned by job key.

    `generate=False` (a dry run) generates no simulated data: jobs of a benchmark not generated
    yet come back unresolved, `pending="data generated on first use"` (their key needs the
    data's checksums), and are not sharded. `progress` shows a bar over the benchmarks on stderr.
    `isolate`: each predictor is built in an isolated worker, never in this process, and its
    jobs run isolated (`egotraj_bench.isolation`). `scene_limit=N` plans smoke runs on the
    first N scenes of each split: the limit is part of the job key, and the leaderboard
    refuses such records."""
    import warnings

    from tqdm.auto import tqdm

    from egotraj_bench.egosim.benchmarks import NotGeneratedError, generation

    shard = parse_shard(shard)

    bench_names = _names(benchmarks, "benchmarks")
    if bench_names != "all":
        from egotraj_bench.custom import resolve_benchmark_ids

        bench_names = resolve_benchmark_ids(bench_names)
    pred_names = _names(predictors, "predictors")
    if skip_unavailable is None:
        skip_unavailable = bench_names == "all"
    seeds = _checked_ints(seeds, "seeds", 0)
    if scene_limit is not None:
        scene_limit = _checked_ints([scene_limit], "the scene limit", 1)[0]
    k_values = tuple(sorted(_checked_ints(k_list, "K values", 1)))
    if split not in bench_mod.SPLITS:
        raise PlanError(f"unknown split {split!r}; splits are {', '.join(bench_mod.SPLITS)}")
    names = list_predictors() if pred_names == "all" else pred_names
    for name in names:
        predictor_registry.spec(name)  # unknown names fail here, before any work
    if pred_names == "all":
        names = _loadable(names)
    config = dict(predictor_config or {})
    for name in config:
        if name not in names:
            raise PlanError(f"predictor_config names {name!r}, which is not among the predictors run")
        _canonical(config[name], f"config of predictor {name!r}")
    options = dict(benchmark_options or {})
    _canonical(options, "benchmark options")
    jobs: list[Job] = []
    pending: list[Job] = []
    skipped: list[str] = []
    memo: dict = {}
    benches = bench_mod.expand(bench_names)
    facts: dict[str, dict[str, Any]] = {}
    targets: dict[str, dict[str, Any]] = {}
    bar = tqdm(benches, desc="planning", unit="benchmark", disable=not progress or len(benches) < 2, leave=False)
    with generation(generate):
        for bench in bar:
            bar.set_postfix_str(bench.id)
            check_options(bench.id, options)
            try:
                missing = data_problem(bench.id, split, options, memo)
                if missing is not None and not skip_unavailable:
                    raise missing  # one clear message before any work, not one per job
                if missing is not None:
                    skipped.append(bench.id)
                    continue
                if not facts:
                    facts = _described(names, config, isolate)
                    targets = _worker_targets(names) if isolate else {}
                jobs += [resolve(Job(name, bench.id, seed, split, k_values, budget, dict(config.get(name, {})),
                                     dict(options), stratify, batch_size, isolate=isolate,
                                     worker_target=targets.get(name), scene_limit=scene_limit), memo, facts[name])
                         for name in names for seed in seeds]
            except NotGeneratedError:
                learned = {name: bool(getattr(predictor_registry.spec(name).load(), "learned", False))
                           for name in names}
                pending += [Job(name, bench.id, seed, split, k_values, budget if learned[name] else None,
                                dict(config.get(name, {})), dict(options), stratify, batch_size,
                                learned=learned[name], pending="data is generated on first use",
                                isolate=isolate, scene_limit=scene_limit)
                            for name in names for seed in seeds]
    bar.close()
    if skipped:
        warnings.warn(f"skipping {len(skipped)} benchmark(s) whose data is not here ({_id_summary(skipped)}); "
                      "`egotraj-bench download ID` fetches it", stacklevel=2)
    if shard is not None:
        jobs = [job for job in jobs if shard_of(job, shard[1]) == shard[0]]
    return jobs + pending


def _id_summary(ids: Sequence[str], shown: int = 6) -> str:
    """`a, b, c and 18 more`: a long list of ids in one line."""
    return ", ".join(ids[:shown]) + (f" and {len(ids) - shown} more" if len(ids) > shown else "")


def _loadable(names: Sequence[str]) -> list[str]:
    """The predictors whose code imports here; the others (the learned ones, without torch)
    are left out of "all" with one warning naming the extra to install."""
    import warnings

    from egotraj_bench.extras import MissingDependencyError

    kept, missing = [], []
    for name in names:
        try:
            predictor_registry.spec(name).load()
            kept.append(name)
        except MissingDependencyError as exc:
            missing.append((name, exc))
    if missing:
        warnings.warn(f"leaving out {len(missing)} predictor(s) ({_id_summary([n for n, _ in missing])}): "
                      f"{missing[0][1]}", stacklevel=3)
    return kept


def _described(names: Sequence[str], config: dict[str, dict[str, Any]], isolate: bool) -> dict[str, dict[str, Any]]:
    """`describe_predictor` of each predictor once, here or (isolated) in one worker for all."""
    if not isolate:
        return {name: describe_predictor(name, config.get(name, {})) for name in names}
    from egotraj_bench.isolation import describe_isolated

    return dict(zip(names, describe_isolated([(name, config.get(name, {})) for name in names]), strict=True))


def _worker_targets(names: Sequence[str]) -> dict[str, dict[str, Any]]:
    from egotraj_bench.isolation import target_of

    return {name: target_of(name) for name in names}


def data_problem(benchmark_id: str, split: str = "test", options: dict[str, Any] | None = None,
                 memo: dict | None = None) -> DataNotFoundError | None:
    """None when a benchmark's split loads here (data present, or generated on demand; in
    `generation(False)` a split not generated yet raises `NotGeneratedError`)."""
    try:
        split_checksums(benchmark_id, options or {}, split, memo)
    except DataNotFoundError as exc:
        return exc
    return None
