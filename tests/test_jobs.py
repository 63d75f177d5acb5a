"""Job identity and planning (egotraj_bench.jobs), against hand-built references: the key is the
sha256 of a canonical JSON written out here, each semantic setting changes it and nothing else
does, shards split a plan disjointly and cover it, bad settings get their exact messages."""

from __future__ import annotations

import hashlib
import importlib
import math
import sys
import types
from pathlib import Path

import pytest

import egotraj_bench as eb
from egotraj_bench.benchmarks import Benchmark, register_benchmark
from egotraj_bench.errors import DataNotFoundError
from egotraj_bench.jobs import (
    Job,
    PlanError,
    _canonical,
    _checked_ints,
    _module_closure,
    _names,
    _package_of,
    check_options,
    code_fingerprint,
    data_problem,
    identity_key,
    parse_shard,
    plan_jobs,
    resolve,
    shard_of,
    split_checksums,
)
from egotraj_bench.records import failure_path, record_path
from egotraj_bench.registry import benchmark_registry, predictor_registry
from tests.fixtures import write_tbd

TBD = "EgoTraj-TBD-v0"
FIELDS = {"predictor", "config", "budget", "code_sha256", "benchmark", "benchmark_version", "benchmark_options",
          "data_sha256", "split", "seed", "k_list", "stratify", "package_version"}


@pytest.fixture
def tbd(tmp_path):
    return {"data_dir": str(write_tbd(tmp_path / "egotraj", num_scenes=4))}


def _sha(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


# ------------------------------------------------------------------------------- the key
def test_identity_key_is_the_sha256_of_compact_sorted_json():
    expected = hashlib.sha256(b'{"a":[1,2],"b":{"c":"x","d":null}}').hexdigest()[:16]
    assert identity_key({"b": {"d": None, "c": "x"}, "a": [1, 2]}) == expected
    assert len(identity_key({})) == 16
    with pytest.raises(ValueError):
        identity_key({"x": math.nan})


def test_a_job_without_identity_has_no_key_and_paths_use_the_key():
    job = Job("cv", TBD, seed=3, split="val")
    assert str(job) == "cv on EgoTraj-TBD-v0/val seed 3"
    with pytest.raises(PlanError, match=r"^cv on EgoTraj-TBD-v0/val seed 3 has no identity yet; build jobs with "
                                        r"plan_jobs\(\) or jobs.resolve\(\)$"):
        job.key  # noqa: B018
    planned = Job("cv", TBD, seed=3, split="val", identity={"x": 1})
    key = identity_key({"x": 1})
    assert planned.key == key
    assert planned.record_path("R") == record_path("R", TBD, "cv", "val", 3, key)
    assert planned.failure_path("R") == failure_path("R", TBD, "cv", "val", 3, key)


def test_the_identity_of_a_classical_job_holds_its_settings(tbd, tmp_path):
    job = resolve(Job("cv", TBD, seed=2, k_list=(1, 5), predictor_config={"window": 3}, benchmark_options=tbd,
                      stratify=True))
    identity = job.identity
    assert set(identity) == FIELDS  # cv is batch invariant: no batch_size; no precision
    assert identity["predictor"] == "cv" and identity["benchmark"] == TBD and identity["split"] == "test"
    assert identity["seed"] == 2 and identity["k_list"] == [1, 5] and identity["stratify"] is True
    assert identity["config"]["window"] == 3 and identity["config"] == eb.make_predictor("cv", window=3).get_config()
    assert identity["budget"] is None and job.budget is None and job.learned is False
    assert identity["benchmark_options"] == {}  # data_dir is where, not what
    assert identity["benchmark_version"] == eb.benchmarks.get(TBD, **tbd).version
    assert identity["package_version"] == eb.__version__
    test_file = tmp_path / "egotraj" / "egotraj_tbd_test.npz"
    assert identity["data_sha256"] == {"test": {"egotraj_tbd_test.npz": _sha(test_file)}}
    assert len(identity["code_sha256"]) == 64
    assert job.key == identity_key(identity)


def test_a_learned_job_reads_train_and_val_keeps_its_budget_and_strips_the_device(tbd, tmp_path):
    job = resolve(Job("moflow", TBD, budget="paper", batch_size=7, benchmark_options=tbd,
                      predictor_config={"device": "cpu"}))
    folder = tmp_path / "egotraj"
    assert job.identity["data_sha256"] == {s: {f"egotraj_tbd_{s}.npz": _sha(folder / f"egotraj_tbd_{s}.npz")}
                                           for s in ("test", "train", "val")}
    assert job.learned is True and job.budget == "paper" and job.identity["budget"] == "paper"
    assert set(job.identity) == FIELDS | {"batch_size"}  # moflow draws noise per batch
    assert job.identity["batch_size"] == 7 and "device" not in job.identity["config"]
    plain = resolve(Job("moflow", TBD, budget="paper", batch_size=7, benchmark_options=tbd))
    assert plain.key == job.key
    assert resolve(Job("moflow", TBD, budget="paper", batch_size=8, benchmark_options=tbd)).key != job.key
    assert resolve(Job("moflow", TBD, budget="test", batch_size=7, benchmark_options=tbd)).key != job.key


def test_precision_enters_the_key_resolved_and_only_when_not_fp32(tbd, monkeypatch):
    from egotraj_bench.predictors import torch_base

    default = resolve(Job("vrnn", TBD, benchmark_options=tbd))
    fp32 = resolve(Job("vrnn", TBD, predictor_config={"precision": "fp32"}, benchmark_options=tbd))
    bf16 = resolve(Job("vrnn", TBD, predictor_config={"precision": "bf16"}, benchmark_options=tbd))
    assert "precision" not in default.identity and default.key == fp32.key
    for native_bf16, resolved in ((False, fp32), (True, bf16)):  # a CPU without, then with, AVX512-BF16 / AMX
        monkeypatch.setattr(torch_base, "cpu_has_fast_bf16", lambda native=native_bf16: native)
        auto = resolve(Job("vrnn", TBD, predictor_config={"precision": "auto"}, benchmark_options=tbd))
        # resolved where planned: the key and config of the precision it will run at
        assert auto.predictor_config == {"precision": "bf16" if native_bf16 else "fp32"}
        assert auto.key == resolved.key
    assert default.predictor_config == {}  # nothing added that was not asked for
    assert bf16.identity["precision"] == "bf16" and bf16.key != default.key
    assert "precision" not in bf16.identity["config"]


def test_each_semantic_setting_changes_the_key_and_nothing_else_does(tbd):
    base = dict(predictor="kalman", benchmark=TBD, seed=0, split="test", k_list=(1, 5), benchmark_options=tbd)
    key = resolve(Job(**base)).key
    same = [{"batch_size": 3}, {"budget": "paper"}, {"save_predictions": True}, {"predictor_config": {"q": 0.5}}]
    for change in same:
        assert resolve(Job(**{**base, **change})).key == key, change
    differ = [{"seed": 1}, {"split": "val"}, {"k_list": (1, 5, 20)}, {"stratify": True},
              {"predictor_config": {"q": 0.25}}, {"predictor": "cv"}]
    keys = [resolve(Job(**{**base, **change})).key for change in differ]
    assert key not in keys and len(set(keys)) == len(keys)


# -------------------------------------------------------------------------- fingerprints
@pytest.mark.parametrize(("module", "package"), [
    ("egotraj_bench.predictors.cofe", "egotraj_bench.predictors"), ("egotraj_bench.metrics", "egotraj_bench"),
    ("egotraj_bench", "egotraj_bench"), ("predictors.vrnn", "predictors"), ("plugin.sub.model", "plugin"),
])
def test_package_of(module, package):
    assert _package_of(module) == package


def _module(name, file=True, **values):
    module = types.ModuleType(name)
    if file:
        module.__file__ = f"/nowhere/{name}.py"
    vars(module).update(values)
    return module


def test_the_module_closure_follows_its_own_package_transitively(monkeypatch):
    deep = _module("fakepkg.deep")
    helper = _module("fakepkg.helper", deep=deep)
    used = _module("fakepkg.used")

    def function():
        pass

    function.__module__ = "fakepkg.used"
    other = _module("otherpkg.thing")
    nofile = _module("fakepkg.nofile", file=False)
    unloaded = types.SimpleNamespace(__module__="fakepkg.unloaded")
    top = _module("fakepkg.top", helper=helper, function=function, other=other, nofile=nofile, unloaded=unloaded,
                  number=3)
    for module in (deep, helper, used, other, nofile, top):
        monkeypatch.setitem(sys.modules, module.__name__, module)
    found = _module_closure([top])
    assert sorted(found) == ["fakepkg.deep", "fakepkg.helper", "fakepkg.top", "fakepkg.used"]
    assert found["fakepkg.used"] is used
    assert _module_closure([nofile]) == {}
    assert sorted(_module_closure([top, helper])) == sorted(found)


def test_the_code_fingerprint_hashes_the_predictors_modules_and_follows_their_edits(tmp_path, monkeypatch):
    package = tmp_path / "fp_plugin"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "helper.py").write_text("STEP = 1\n")
    (package / "unused.py").write_text("X = 1\n")
    (package / "model.py").write_text(
        "import abc\nimport typing\n\nimport egotraj_bench as eb\nfrom fp_plugin import helper\n\n\n"
        "class Model(eb.Predictor):\n    def predict(self, obs, k):\n        return helper.STEP\n\n\n"
        "class Typed(eb.Predictor, typing.Generic[typing.TypeVar('T')], abc.ABC):\n    pass\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    model = importlib.import_module("fp_plugin.model")
    importlib.import_module("fp_plugin.unused")
    try:
        predictor = model.Model()
        first = code_fingerprint(predictor)
        assert len(first) == 64 and first == code_fingerprint(model.Model())
        assert code_fingerprint(model.Typed()) == first  # abc and typing are not the predictor's code
        (package / "unused.py").write_text("X = 2\n")  # not used by the model: not its code
        assert code_fingerprint(predictor) == first
        (package / "helper.py").write_text("STEP = 2\n")
        edited = code_fingerprint(predictor)
        assert edited != first
        (package / "model.py").write_text((package / "model.py").read_text() + "# comment\n")
        assert code_fingerprint(predictor) not in (first, edited)
    finally:
        for name in ("fp_plugin", "fp_plugin.model", "fp_plugin.helper", "fp_plugin.unused"):
            sys.modules.pop(name, None)


def test_a_wrapped_predictor_brings_its_base_models_code():
    cofe_moflow = code_fingerprint(eb.make_predictor("moflow+cofe"))
    assert cofe_moflow != code_fingerprint(eb.make_predictor("sgnet+cofe"))
    assert cofe_moflow != code_fingerprint(eb.make_predictor("moflow"))
    assert code_fingerprint(eb.make_predictor("cv")) == code_fingerprint(eb.make_predictor("cv", window=3))


# ------------------------------------------------------------------------ data checksums
def test_split_checksums_are_sorted_memoised_per_pass_and_reread_by_the_next(tbd, tmp_path):
    folder = tmp_path / "egotraj"
    assert split_checksums(TBD, tbd, "val") == {"egotraj_tbd_val.npz": _sha(folder / "egotraj_tbd_val.npz")}
    memo: dict = {}
    first = split_checksums(TBD, tbd, "test", memo)
    assert len(memo) == 1
    first["egotraj_tbd_test.npz"] = "changed by the caller"
    again = split_checksums(TBD, tbd, "test", memo)
    assert again == {"egotraj_tbd_test.npz": _sha(folder / "egotraj_tbd_test.npz")}  # the memo kept its copy
    (folder / "egotraj_tbd_test.npz").write_bytes((folder / "egotraj_tbd_train.npz").read_bytes())
    assert split_checksums(TBD, tbd, "test", memo) == again  # same pass: memoised
    assert split_checksums(TBD, tbd, "test", {}) == {"egotraj_tbd_test.npz": _sha(folder / "egotraj_tbd_train.npz")}
    assert split_checksums(TBD, tbd, "test") != again


def test_data_problem_says_what_is_missing_and_none_when_present(tbd, tmp_path):
    assert data_problem(TBD, "test", tbd) is None
    assert data_problem(TBD, "val", tbd, {}) is None
    problem = data_problem(TBD, "test", {"data_dir": str(tmp_path / "absent")})
    assert isinstance(problem, DataNotFoundError) and "egotraj-bench download EgoTraj-TBD-v0" in str(problem)
    (tmp_path / "egotraj" / "egotraj_tbd_val.npz").unlink()
    assert isinstance(data_problem(TBD, "val", tbd), DataNotFoundError)
    assert data_problem(TBD, options=tbd) is None  # the test split by default


# ------------------------------------------------------------------------ checked inputs
def test_canonical_json_takes_paths_and_refuses_the_rest(tmp_path):
    assert _canonical({"b": tmp_path, "a": [1, 2.5]}, "x") == f'{{"a": [1, 2.5], "b": "{tmp_path}"}}'
    with pytest.raises(PlanError, match=r"^config of p must be JSON values \(numbers, strings, lists, dicts\): "
                                        r".*object .* is not JSON-serialisable"):
        _canonical({"f": object()}, "config of p")
    with pytest.raises(PlanError, match="^opts must be JSON values"):
        _canonical({"f": math.inf}, "opts")


def test_names():
    assert _names("all", "predictors") == "all" and _names(all, "predictors") == "all"
    assert _names("cv", "predictors") == ["cv"]
    assert _names(("b", "a", "b", "c", "a"), "predictors") == ["b", "a", "c"]
    with pytest.raises(PlanError, match="^no benchmarks given$"):
        _names([], "benchmarks")


def test_checked_ints():
    assert _checked_ints([3, 1.0, 3, 0, 2], "seeds", 0) == [3, 1, 0, 2]
    assert all(type(v) is int for v in _checked_ints([1.0, 2], "K", 1))
    assert _checked_ints([1], "K values", 1) == [1]
    for bad in (True, False, 0.5, math.inf, -math.inf, math.nan, "1", None, -1):
        with pytest.raises(PlanError, match=rf"^seeds must be whole numbers >= 0, got {bad!r}$".replace("(", r"\(")):
            _checked_ints([1, bad], "seeds", 0)
    with pytest.raises(PlanError, match=r"^K values must be whole numbers >= 1, got 0$"):
        _checked_ints([0], "K values", 1)
    with pytest.raises(PlanError, match="^no seeds given$"):
        _checked_ints([], "seeds", 0)


@pytest.fixture
def benchmark_factories():
    names = []

    def register(name, factory, **defaults):
        register_benchmark(name, factory, replace=True, **defaults)
        names.append(name)

    yield register
    for name in names:
        benchmark_registry.unregister(name)


def test_check_options_names_the_unknown_and_the_known(benchmark_factories):
    def positional(size, noise=0.1, *rest, fixed=1):
        raise AssertionError("check_options never builds the benchmark")

    def anything(**options):
        raise AssertionError("never built")

    def nothing():
        raise AssertionError("never built")

    benchmark_factories("Opt-v0", positional, fixed=2)
    benchmark_factories("Any-v0", anything)
    benchmark_factories("None-v0", nothing)
    check_options("Opt-v0", {"size": 3, "noise": 0.2})
    check_options("Any-v0", {"whatever": 1})
    check_options("No-such-benchmark-v0", {})  # nothing to check: the id is not even looked up
    with pytest.raises(PlanError, match=r"^Opt-v0 takes no option color, depth \(its options: size, noise\)$"):
        check_options("Opt-v0", {"size": 3, "depth": 1, "color": "red"})
    with pytest.raises(PlanError, match=r"^None-v0 takes no option size \(its options: none\)$"):
        check_options("None-v0", {"size": 3})


def test_split_checksums_come_sorted_by_file(benchmark_factories, tbd):
    scenes = eb.load(TBD, "test", **tbd)
    scenes.provenance["sha256"] = {"b.npz": "2", "a.npz": "1", "c.npz": "3"}
    benchmark_factories("Sorted-v0", lambda: Benchmark("Sorted-v0", "three files", "test", loader=lambda split: scenes))
    answer = split_checksums("Sorted-v0", {}, "test")
    assert list(answer.items()) == [("a.npz", "1"), ("b.npz", "2"), ("c.npz", "3")]
    assert list(split_checksums("Sorted-v0", {}, "test", {})) == ["a.npz", "b.npz", "c.npz"]


# -------------------------------------------------------------------------------- shards
@pytest.mark.parametrize(("value", "expected"), [
    ("0/1", (0, 1)), ("2/3", (2, 3)), ((1, 4), (1, 4)), ([0, 2], (0, 2)), (None, None), (("1", "2"), (1, 2)),
])
def test_parse_shard_accepts(value, expected):
    assert parse_shard(value) == expected


@pytest.mark.parametrize("value", ["3/3", "-1/3", "0/0", "1", "1/2/3", "a/b", "1/x", (1.0, 2), (True, 2), (0, False),
                                   5, (1,), [], "", "/"])
def test_parse_shard_refuses(value):
    with pytest.raises(PlanError, match=r"^shard must be I/N with 0 <= I < N \(0-based: 0/4, 1/4, 2/4 and 3/4 are the "
                                        r"four shards of four\), got " + repr(value).replace("(", r"\(")
                       .replace(")", r"\)").replace("[", r"\[").replace("]", r"\]") + "$"):
        parse_shard(value)


def test_shards_split_by_key_disjointly_and_cover_every_job():
    jobs = [Job("p", "b", identity={"n": n}) for n in range(60)]
    for count in (1, 2, 3, 5):
        shards = [[j for j in jobs if shard_of(j, count) == index] for index in range(count)]
        assert sum(len(s) for s in shards) == len(jobs) and all(shards)  # each job once, no shard empty
        assert all(shard_of(j, count) == int(identity_key(j.identity), 16) % count for j in jobs)
    assert {shard_of(j, 1) for j in jobs} == {0}


# ------------------------------------------------------------------------------ planning
def test_plan_jobs_passes_every_setting_to_every_job(tbd):
    jobs = plan_jobs(TBD, ["kalman", "cv"], seeds=[1, 0], split="val", k_list=[20, 1, 5, 1], budget="paper",
                     predictor_config={"cv": {"window": 4}}, benchmark_options=tbd, stratify=True, batch_size=9)
    assert [(j.predictor, j.seed) for j in jobs] == [("kalman", 1), ("kalman", 0), ("cv", 1), ("cv", 0)]
    for job in jobs:
        assert (job.benchmark, job.split, job.k_list, job.stratify, job.batch_size) == (TBD, "val", (1, 5, 20), True, 9)
        assert job.benchmark_options == tbd and job.identity["k_list"] == [1, 5, 20]
        assert job.predictor_config == ({"window": 4} if job.predictor == "cv" else {})
        assert job.key == resolve(Job(job.predictor, TBD, job.seed, "val", (1, 5, 20), "paper",
                                      job.predictor_config, tbd, True, 9)).key
    assert len({j.key for j in jobs}) == 4
    learned = plan_jobs(TBD, ["vrnn"], budget="paper", benchmark_options=tbd)
    assert learned[0].budget == "paper" and learned[0].identity["budget"] == "paper"


def test_plan_jobs_shards_are_the_jobs_of_their_keys(tbd):
    full = plan_jobs(TBD, ["cv", "kalman", "interp-cv"], seeds=[0, 1, 2], benchmark_options=tbd)
    for index in range(3):
        part = plan_jobs(TBD, ["cv", "kalman", "interp-cv"], seeds=[0, 1, 2], benchmark_options=tbd,
                         shard=f"{index}/3")
        assert [j.key for j in part] == [j.key for j in full if int(j.key, 16) % 3 == index]


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"split": "dev"}, r"^unknown split 'dev'; splits are train, val, test$"),
    ({"predictors": ["cv", "no-such-predictor"]}, "no-such-predictor"),
    ({"predictors": []}, "^no predictors given$"),
    ({"benchmarks": []}, "^no benchmarks given$"),
    ({"predictor_config": {"kalman": {}}}, r"^predictor_config names 'kalman', which is not among the predictors run$"),
    ({"predictor_config": {"cv": {"f": object()}}}, r"^config of predictor 'cv' must be JSON values"),
    ({"benchmark_options": {"bad": object()}}, r"^benchmark options must be JSON values"),
    ({"benchmark_options": {"depth": 1}}, r"^EgoTraj-TBD-v0 takes no option depth \(its options: "),
    ({"seeds": []}, "^no seeds given$"),
    ({"k_list": [5, 0]}, r"^K values must be whole numbers >= 1, got 0$"),
    ({"shard": "4/4"}, r"^shard must be I/N"),
])
def test_plan_jobs_refuses_bad_settings_with_their_message(tbd, kwargs, message):
    settings = {"benchmarks": TBD, "predictors": ["cv"], **kwargs,
                "benchmark_options": {**tbd, **kwargs.get("benchmark_options", {})}}
    with pytest.raises(eb.EgoTrajError, match=message):
        plan_jobs(**settings)


def test_missing_data_fails_a_named_benchmark_and_skips_with_a_warning_when_asked(tmp_path):
    absent = {"data_dir": str(tmp_path / "absent")}
    with pytest.raises(DataNotFoundError, match="egotraj_tbd_test.npz not found"):
        plan_jobs(TBD, ["cv"], benchmark_options=absent)
    with pytest.warns(UserWarning, match=r"^skipping 1 benchmark\(s\) whose data is not here \(EgoTraj-TBD-v0\); "
                                         r"`egotraj-bench download ID` fetches it$"):
        assert plan_jobs(TBD, ["cv"], benchmark_options=absent, skip_unavailable=True) == []


def test_a_predictor_registered_with_an_unknown_name_fails_before_reading_data(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr("egotraj_bench.jobs.data_problem", lambda *a, **k: calls.append(a))
    with pytest.raises(eb.EgoTrajError):
        plan_jobs(TBD, ["no-such-predictor"], benchmark_options={"data_dir": str(tmp_path)})
    assert calls == []


def test_a_config_the_predictor_does_not_take_is_a_plan_error(tbd):
    class Strict(eb.Predictor):
        def __init__(self, *, width: int = 1):
            super().__init__(width=width)

        def predict(self, obs, k):
            raise AssertionError("planning predicts nothing")

    predictor_registry.register("strict-config", Strict, replace=True)
    try:
        assert resolve(Job("strict-config", TBD, predictor_config={"width": 2}, benchmark_options=tbd)).identity[
            "config"] == {"width": 2}
        with pytest.raises(PlanError, match=r"^predictor 'strict-config' does not take this config: .*widht"):
            plan_jobs(TBD, ["strict-config"], predictor_config={"strict-config": {"widht": 2}}, benchmark_options=tbd)
    finally:
        predictor_registry.unregister("strict-config")


def test_plan_jobs_defaults_run_every_predictor_with_the_documented_settings(tbd):
    jobs = plan_jobs(TBD, benchmark_options=tbd)
    assert [j.predictor for j in jobs] == eb.list_predictors()
    for job in jobs:
        assert (job.seed, job.split, job.k_list, job.stratify, job.batch_size) == (0, "test", eb.metrics.DEFAULT_K,
                                                                                    False, 256)
        assert job.budget == ("cpu" if job.learned else None)
    moflow = next(j for j in jobs if j.predictor == "moflow")
    assert moflow.identity["batch_size"] == 256 and moflow.identity["budget"] == "cpu"


def test_plan_jobs_defaults_to_every_benchmark_and_skips_the_absent(monkeypatch):
    asked = []

    def expand(ids):
        asked.append(ids)
        return []

    monkeypatch.setattr("egotraj_bench.jobs.bench_mod.expand", expand)
    assert plan_jobs(predictors=["cv"]) == [] and asked == ["all"]


def test_a_path_names_a_custom_benchmark(tmp_path):
    from egotraj_bench.custom import id_for_path

    path = write_tbd(tmp_path / "egotraj", num_scenes=4) / "egotraj_tbd_test.npz"
    benchmark_id = id_for_path(path)
    try:
        (job,) = plan_jobs(str(path), ["cv"])
        assert job.benchmark == benchmark_id != str(path)
        assert job.identity["data_sha256"] == {"test": {path.name: _sha(path)}}
    finally:
        benchmark_registry.unregister(benchmark_id)
    with pytest.raises(DataNotFoundError, match="no such L2 file or folder"):
        plan_jobs(str(tmp_path / "absent.npz"), ["cv"])


def test_data_problem_fills_the_planning_memo(tbd):
    memo: dict = {}
    assert data_problem(TBD, "test", tbd, memo) is None
    assert list(memo) == [(TBD, _canonical(tbd, "options"), "test")]


class Opaque:
    def __repr__(self):
        return "<opaque thing>"


def test_a_value_json_cannot_hold_is_named_with_its_type():
    with pytest.raises(PlanError, match=r": Opaque <opaque thing> is not JSON-serialisable$"):
        _canonical({"f": Opaque()}, "config")


def test_every_benchmark_by_default_skips_each_absent_one_with_a_warning_for_the_caller(monkeypatch):
    monkeypatch.setattr("egotraj_bench.jobs.bench_mod.expand",
                        lambda ids: [eb.benchmarks.get(TBD), eb.benchmarks.get("EgoSim-Crowd-v0")] if ids == "all" else [])
    monkeypatch.setattr("egotraj_bench.jobs.data_problem", lambda bench_id, *a: DataNotFoundError(f"{bench_id} absent"))
    with pytest.warns(UserWarning) as caught:
        assert plan_jobs(predictors=["cv"]) == []
    assert [str(w.message) for w in caught] == ["skipping 2 benchmark(s) whose data is not here (EgoTraj-TBD-v0, "
                                                "EgoSim-Crowd-v0); `egotraj-bench download ID` fetches it"]
    assert "jobs.py" not in {Path(w.filename).name for w in caught}  # the caller's line, not the library's


def test_a_bad_config_is_refused_before_any_data_is_read(tmp_path):
    with pytest.raises(PlanError, match="config of predictor 'cv' must be JSON values"):
        plan_jobs(TBD, ["cv"], predictor_config={"cv": {"f": object()}},
                  benchmark_options={"data_dir": str(tmp_path / "absent")})


def test_a_planning_pass_reads_each_split_once(tbd, monkeypatch):
    from egotraj_bench.benchmarks import Benchmark

    reads = []
    load = Benchmark.load
    monkeypatch.setattr(Benchmark, "load", lambda self, split: reads.append(split) or load(self, split))
    jobs = plan_jobs(TBD, ["cv", "kalman", "vrnn"], seeds=[0, 1], benchmark_options=tbd)
    assert len(jobs) == 6 and sorted(reads) == ["test", "train", "val"]


def test_the_identity_holds_the_options_the_benchmark_resolves(benchmark_factories, tbd):
    scenes = eb.load(TBD, "test", **tbd)

    def factory(scale=1, extra=None):
        options = {"scale": scale, "preset": "resolved"} if extra is None else {"scale": scale, "extra": extra}
        return Benchmark("Scaled-v3", "scaled", "test", loader=lambda split: scenes, options=options)

    benchmark_factories("Scaled-v3", factory)
    job = resolve(Job("cv", "Scaled-v3", benchmark_options={"scale": 2}))
    assert job.identity["benchmark_options"] == {"scale": 2, "preset": "resolved"}
    assert job.identity["benchmark_version"] == 3
    assert resolve(Job("cv", "Scaled-v3")).identity["benchmark_options"] == {"scale": 1, "preset": "resolved"}
    with pytest.raises(PlanError, match=r"^benchmark options must be JSON values"):
        resolve(Job("cv", "Scaled-v3", benchmark_options={"extra": 1, "scale": object()}))
    with pytest.raises(PlanError, match=r"^benchmark options must be JSON values"):
        resolve(Job("cv", "Scaled-v3", benchmark_options={"extra": Opaque()}))


class TakesAnything(eb.Predictor):
    """A user predictor that keeps any config it is given (the base class does)."""

    def predict(self, obs, k):
        return eb.make_predictor("cv").predict(obs, k)


def test_resolve_alone_refuses_a_config_json_cannot_hold(tbd):
    predictor_registry.register("takes-anything", TakesAnything, replace=True)
    try:
        with pytest.raises(PlanError, match=r"^config of predictor 'takes-anything' must be JSON values"):
            resolve(Job("takes-anything", TBD, predictor_config={"f": Opaque()}, benchmark_options=tbd))
    finally:
        predictor_registry.unregister("takes-anything")


def test_the_memo_tells_splits_and_option_sets_apart(tbd, tmp_path):
    other = {"data_dir": str(write_tbd(tmp_path / "other", num_scenes=5, seed=7))}
    memo: dict = {}
    answers = [split_checksums(TBD, options, split, memo) for options in (tbd, other) for split in ("test", "val")]
    assert answers == [split_checksums(TBD, options, split) for options in (tbd, other) for split in ("test", "val")]
    assert len({json_value for a in answers for json_value in a.values()}) == 4 and len(memo) == 4
    with pytest.raises(PlanError, match=r"^benchmark options must be JSON values"):
        split_checksums(TBD, {"x": Opaque()}, "test", memo)


def test_the_code_fingerprint_ends_on_predictors_that_refer_to_each_other():
    class Loop(eb.Predictor):
        def predict(self, obs, k):
            raise AssertionError("never called")

    first, second = Loop(), Loop()
    first.partner, second.partner = second, first
    assert code_fingerprint(first) == code_fingerprint(Loop())


def test_the_code_fingerprint_follows_user_modules_outside_the_predictors_package(tmp_path, monkeypatch):
    """Issue 38.2: a helper module beside the model (another top-level module, imported at the
    top or inside a function) is the predictor's code; numpy (site-packages) and egotraj_bench
    (versioned in the identity) are not."""
    (tmp_path / "fp_model.py").write_text(
        "import numpy as np\n\nimport egotraj_bench as eb\nfrom fp_helper import step\n\n\n"
        "class Model(eb.Predictor):\n    def predict(self, obs, k):\n        import fp_lazy\n\n"
        "        return step() + fp_lazy.X + np.zeros(1)\n")
    (tmp_path / "fp_helper.py").write_text("def step():\n    return 1\n")
    (tmp_path / "fp_lazy.py").write_text("X = 1\n")
    (tmp_path / "fp_other.py").write_text("X = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        model = importlib.import_module("fp_model")
        importlib.import_module("fp_other")
        first = code_fingerprint(model.Model())
        (tmp_path / "fp_other.py").write_text("X = 2\n")  # imported by no one the model uses
        assert code_fingerprint(model.Model()) == first
        (tmp_path / "fp_helper.py").write_text("def step():\n    return 2\n")
        helper_edited = code_fingerprint(model.Model())
        assert helper_edited != first
        (tmp_path / "fp_lazy.py").write_text("X = 2\n")  # never imported yet: found from the source
        assert code_fingerprint(model.Model()) not in (first, helper_edited)
        assert "fp_lazy" not in sys.modules  # found without running it
    finally:
        for name in ("fp_model", "fp_helper", "fp_lazy", "fp_other"):
            sys.modules.pop(name, None)


def test_a_predictor_in_a_module_without_a_file_or_source_is_refused_with_the_reason():
    """Issue 38.2: such a module contributed nothing to the fingerprint, so edits to it
    reused old records; now planning says why it cannot be named."""
    module = types.ModuleType("fp_nowhere")
    exec("import egotraj_bench as eb\n\nclass Ghost(eb.Predictor):\n    def predict(self, obs, k):\n"
         "        raise AssertionError\n", vars(module))
    sys.modules["fp_nowhere"] = module
    try:
        with pytest.raises(PlanError, match=r"class Ghost is defined in module 'fp_nowhere', which has no file "
                                            r"and no source .* put it in a \.py file"):
            code_fingerprint(module.Ghost())
    finally:
        sys.modules.pop("fp_nowhere")


def test_the_builtin_predictors_bring_no_code_beyond_their_package():
    """Their fingerprints (and so the committed records' keys) are what they were before user
    modules counted: every module they use is theirs, the framework's or the library's."""
    from egotraj_bench.code_identity import user_code

    def module_of(target):
        return target.partition(":")[0] if isinstance(target, str) else target.__module__

    builtin = [name for name in eb.list_predictors()  # not those other tests registered
               if module_of(predictor_registry.spec(name).target).startswith("egotraj_bench.")]
    assert len(builtin) >= 19
    for name in builtin:
        predictor = eb.make_predictor(name)
        classes = [c for c in type(predictor).__mro__ if c.__module__ not in ("builtins", "abc", "typing")]
        modules = [sys.modules[c.__module__] for c in classes]
        assert user_code(modules, classes) == {}, name
