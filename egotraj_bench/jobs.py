"""Evaluation jobs and their identity: what a result depends on, hashed into one key.

A job is one predictor on one benchmark split with one seed. Its identity (`Job.identity`,
hashed into `Job.key`) holds every input that can change a number:

- the predictor's name, its config (as the predictor resolves it), the training budget of
  learned predictors, and a fingerprint of its code (the source files of its classes and of
  the modules of its package they use);
- the benchmark id, version and options (EgoSim seed, preset, overrides), and the sha256 of
  every data file the job reads (the test split, and train/val for learned predictors);
- split, seed, K list, stratify, and the package version;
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
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import ModuleType
from typing import Any

from egotraj_bench import benchmarks as bench_mod
from egotraj_bench.errors import DataNotFoundError, EgoTrajError
from egotraj_bench.metrics import DEFAULT_K
from egotraj_bench.records import failure_path, record_path
from egotraj_bench.registry import list_predictors, make_predictor, predictor_registry

# Inputs that are not part of the job identity, and why. Declared once, documented in the README.
NON_SEMANTIC: dict[str, str] = {
    "batch_size": "prediction batching; part of the key only for predictors that are not "
                  "batch_invariant (their samplers draw noise per batch)",
    "data_dir": "where the files are; their content is in the key as data_sha256",
    "executor / workers / threads / ray address / timeout / progress": "how jobs run, not what they compute",
    "shard": "which machine runs a job, not what it computes",
    "save_predictions": "whether the predictions are also written to a file",
    "device": "where a learned predictor runs (cpu/cuda); stripped from the config, named in the record",
}
# predictor config keys left out of the identity's config (precision enters it resolved, below)
RUNTIME_CONFIG = ("device", "precision")
LOCATION_OPTIONS = ("data_dir",)


class PlanError(EgoTrajError, ValueError):
    """A run that cannot be planned (bad seeds, K, options or config); nothing ran."""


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
    scene_limit: int | None = None  # a smoke run: the first N scenes of every split (in the identity)

    @property
    def key(self) -> str:
        if not self.identity:
            raise PlanError(f"{self} has no identity yet; build jobs with plan_jobs() or jobs.resolve()")
        return identity_key(self.identity)

    def record_path(self, results_dir: str | Path) -> Path:
        return record_path(results_dir, self.benchmark, self.predictor, self.split, self.seed, self.key)

    def failure_path(self, results_dir: str | Path) -> Path:
        return failure_path(results_dir, self.benchmark, self.predictor, self.split, self.seed, self.key)

    def __str__(self) -> str:
        return f"{self.predictor} on {self.benchmark}/{self.split} seed {self.seed}"


def identity_key(identity: dict[str, Any]) -> str:
    """sha256 of the canonical JSON of an identity, 16 hex digits."""
    text = json.dumps(identity, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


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
    e.g. CoFE's base) and of the modules of their package that those files use."""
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
    for name, module in sorted(_module_closure(modules).items()):
        try:
            source = Path(inspect.getsourcefile(module) or "").read_bytes()
        except (OSError, TypeError):
            source = b"<no source>"
        digest.update(name.encode() + b"\0" + hashlib.sha256(source).digest())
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
def resolve(job: Job, memo: dict | None = None) -> Job:
    """The job with its identity filled in (builds the predictor, reads data checksums)."""
    try:
        predictor = make_predictor(job.predictor, **job.predictor_config)
    except TypeError as exc:
        raise PlanError(f"predictor {job.predictor!r} does not take this config: {exc}") from exc
    config = {k: v for k, v in predictor.get_config().items() if k not in RUNTIME_CONFIG}
    config = json.loads(_canonical(config, f"config of predictor {job.predictor!r}"))
    bench = bench_mod.get(job.benchmark, **job.benchmark_options)
    semantic_options = {k: v for k, v in job.benchmark_options.items() if k not in LOCATION_OPTIONS}
    options = json.loads(_canonical({**semantic_options, **bench.options}, "benchmark options"))
    splits = [job.split] + (["train", "val"] if predictor.learned else [])
    data = {split: split_checksums(job.benchmark, job.benchmark_options, split, memo) for split in splits}
    from egotraj_bench import __version__

    identity = {
        "predictor": job.predictor, "config": config,
        "budget": job.budget if predictor.learned else None,
        "code_sha256": code_fingerprint(predictor),
        "benchmark": job.benchmark, "benchmark_version": bench.version, "benchmark_options": options,
        "data_sha256": data, "split": job.split, "seed": job.seed, "k_list": list(job.k_list),
        "stratify": job.stratify, "package_version": __version__,
    }
    if not predictor.batch_invariant:
        identity["batch_size"] = job.batch_size
    if job.scene_limit is not None:  # other numbers than the full split's: never the same record
        identity["scene_limit"] = int(job.scene_limit)
    predictor_config = dict(job.predictor_config)
    precision = getattr(predictor, "precision", None)
    if precision is not None and "precision" in predictor_config:
        predictor_config["precision"] = precision  # "auto" as resolved here, wherever the job runs
    if precision not in (None, "fp32"):
        identity["precision"] = precision
    return replace(job, identity=identity, learned=bool(predictor.learned), predictor_config=predictor_config,
                   budget=job.budget if predictor.learned else None)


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
    scene_limit: int | None = None,
) -> list[Job]:
    """The resolved job list, checked before any work. With benchmarks="all", benchmarks
    whose data is absent are skipped with a warning; otherwise missing data is an error.
    `shard=(i, n)` keeps the i-th (0-based) of n disjoint slices, assigned by job key.
    `scene_limit=N` plans smoke runs on the first N scenes of each split: the limit is part
    of the job key, and the leaderboard refuses such records."""
    import warnings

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
    config = dict(predictor_config or {})
    for name in config:
        if name not in names:
            raise PlanError(f"predictor_config names {name!r}, which is not among the predictors run")
        _canonical(config[name], f"config of predictor {name!r}")
    options = dict(benchmark_options or {})
    _canonical(options, "benchmark options")
    runnable = []
    memo: dict = {}
    for bench in bench_mod.expand(bench_names):
        check_options(bench.id, options)
        missing = data_problem(bench.id, split, options, memo)
        if missing is not None and not skip_unavailable:
            raise missing  # one clear message before any work, not one per job
        if missing is not None:
            warnings.warn(f"skipping {bench.id}: its data is not here (run `egotraj-bench download {bench.id}`)",
                          stacklevel=2)
            continue
        runnable.append(bench.id)
    jobs = [
        resolve(Job(name, bench_id, seed, split, k_values, budget, dict(config.get(name, {})), dict(options),
                    stratify, batch_size, scene_limit=scene_limit), memo)
        for bench_id in runnable for name in names for seed in seeds
    ]
    if shard is not None:
        jobs = [job for job in jobs if shard_of(job, shard[1]) == shard[0]]
    return jobs


def data_problem(benchmark_id: str, split: str = "test", options: dict[str, Any] | None = None,
                 memo: dict | None = None) -> DataNotFoundError | None:
    """None when a benchmark's split loads here (data present, or generated on demand)."""
    try:
        split_checksums(benchmark_id, options or {}, split, memo)
    except DataNotFoundError as exc:
        return exc
    return None
