"""Registry behaviour: versioned ids, lazy targets, duplicates, did-you-mean, entry points."""

from __future__ import annotations

from importlib import metadata

import pytest

import egotraj_bench as eb
from egotraj_bench.errors import DuplicateIdError, UnknownIdError
from egotraj_bench.registry import Registry, parse_id, predictor_registry


def test_parse_id():
    assert parse_id("EgoTraj-TBD-v0") == ("EgoTraj-TBD", 0)
    assert parse_id("T2FPV-ETH-Hotel-v12") == ("T2FPV-ETH-Hotel", 12)
    assert parse_id("cv") == ("cv", None)


def test_versioned_registry_rejects_ids_without_version():
    reg = Registry("thing", versioned=True)
    with pytest.raises(ValueError, match="version suffix"):
        reg.register("Thing", dict)


def test_duplicates_raise_unless_replaced():
    reg = Registry("thing", versioned=False)
    reg.register("a", dict)
    with pytest.raises(DuplicateIdError, match="already registered"):
        reg.register("a", list)
    reg.register("a", list, replace=True)
    assert reg.make("a") == []


def test_lazy_targets_import_on_first_make():
    reg = Registry("thing", versioned=False)
    reg.register("od", "collections:OrderedDict", kwargs={"a": 1})
    entry = reg.spec("od")
    assert entry.target == "collections:OrderedDict"
    assert reg.make("od", b=2) == {"a": 1, "b": 2}
    assert entry.target is not str


def test_unknown_ids_list_close_matches():
    with pytest.raises(UnknownIdError, match="did you mean 'ETH-UCY-Hotel-v0'"):
        eb.get("ETH-UCY-Hotl-v0")
    with pytest.raises(UnknownIdError, match="version v3 does not exist; available versions: ETH-UCY-Hotel-v0"):
        eb.get("ETH-UCY-Hotel-v3")
    with pytest.raises(UnknownIdError, match="case-sensitive"):
        eb.get("eth-ucy-hotel-v0")
    with pytest.raises(UnknownIdError, match="kalman"):
        eb.make_predictor("kalmann")


def test_register_predictor_decorator_and_errors():
    @eb.register_predictor("test-zero", replace=True)
    class Zero(eb.Predictor):
        def predict(self, obs, k):
            import numpy as np

            return eb.Prediction(np.zeros((obs.num_agents, k, 12, 2)))

    try:
        assert "test-zero" in eb.list_predictors()
        assert isinstance(eb.make_predictor("test-zero"), Zero)
        with pytest.raises(DuplicateIdError):
            eb.register_predictor("test-zero")(Zero)
        with pytest.raises(TypeError, match="Predictor subclass"):
            eb.register_predictor("not-a-predictor")(dict)
    finally:
        predictor_registry.unregister("test-zero")


def test_entry_point_plugins_are_found(monkeypatch):
    point = metadata.EntryPoint("plugin-cv", "egotraj_bench.predictors.classical:ConstantVelocity", "egotraj_bench.predictors")

    def fake_entry_points(group=None, **_):
        return [point] if group == "egotraj_bench.predictors" else []

    monkeypatch.setattr(metadata, "entry_points", fake_entry_points)
    from egotraj_bench.registry import _load_entry_point_predictors

    try:
        _load_entry_point_predictors()
        assert type(eb.make_predictor("plugin-cv")).__name__ == "ConstantVelocity"
    finally:
        predictor_registry.unregister("plugin-cv")


@pytest.mark.parametrize(
    "bad, words",
    [
        ("", "must not be empty"),
        ("a/b", "must not contain '/'"),
        ("a\\b", "must not contain '/' or '\\'"),
        (".", "must not be '.'"),
        ("..", "contain '..'"),
        ("up..down", "contain '..'"),
        ("nul\x00byte", "control characters (found '\\x00')"),
        ("tab\tid", "whitespace or control characters"),
        ("new\nline", "whitespace or control characters"),
        ("two words", "whitespace or control characters (found ' ')"),
        ("x" * 101, "is 101 characters long; the limit is 100"),
        (None, "must be a string"),
    ],
)
def test_unsafe_ids_are_refused_at_registration(bad, words):
    from egotraj_bench.errors import EgoTrajError, InvalidIdError

    reg = Registry("thing", versioned=False)
    with pytest.raises(InvalidIdError) as info:
        reg.register(bad, dict)
    assert words in str(info.value) and isinstance(info.value, EgoTrajError | ValueError)
    assert reg.ids() == []


def test_safe_ids_and_every_builtin_id_pass_the_rules():
    from egotraj_bench.registry import benchmark_registry, check_id

    reg = Registry("thing", versioned=False)
    for good in ("vrnn+cofe", "ac-vrnn+cofe-fv", "a.b_c", "x" * 100):
        reg.register(good, dict)
    assert len(reg.ids()) == 4
    for entry_id in predictor_registry.ids() + benchmark_registry.ids():
        check_id(entry_id)
    assert "vrnn+cofe" in predictor_registry.ids()


def test_a_versioned_registry_checks_the_id_first():
    from egotraj_bench.errors import InvalidIdError

    with pytest.raises(InvalidIdError, match="contain '..'"):
        Registry("benchmark", versioned=True).register("..Evil-v0", dict)


def test_exist_ok_keeps_the_first_registration():
    reg = Registry("thing", versioned=False)
    first = reg.register("a", dict, summary="first")
    assert reg.register("a", list, exist_ok=True) is first
    assert reg.make("a") == {}
    with pytest.raises(DuplicateIdError, match="exist_ok=True"):
        reg.register("a", list)


def test_contains_runs_no_loaders():
    calls = []
    reg = Registry("thing", versioned=False, loaders=(lambda: calls.append(1) or reg.register("late", dict),))
    assert "late" not in reg and calls == []
    assert "late" in reg.ids() and calls == [1]
    assert "late" in reg


def test_targets_must_subclass_the_base_class():
    reg = Registry("predictor", versioned=False, base_cls=eb.Predictor)
    with pytest.raises(TypeError, match="'eager' is registered with .*not a subclass of Predictor"):
        reg.register("eager", dict)
    reg.register("lazy", "collections:OrderedDict")  # checked when it is loaded, not before
    with pytest.raises(TypeError, match="'lazy' is registered with .*OrderedDict.*not a subclass of Predictor"):
        reg.make("lazy")
    reg.register("cv", "egotraj_bench.predictors.classical:ConstantVelocity")
    assert isinstance(reg.make("cv"), eb.Predictor)


def test_spec_is_what_the_registry_knows_of_an_id():
    from egotraj_bench.registry import Spec

    spec = predictor_registry.spec("vrnn+cofe")
    assert isinstance(spec, Spec) and spec.kwargs == {"base": "vrnn", "mode": "e2e"}


def test_listing_everything_imports_no_model_code(tmp_path):
    """The built-in table holds lazy targets: `import egotraj_bench` and listing need no torch."""
    import subprocess
    import sys

    code = ("import sys, egotraj_bench as eb; eb.list_predictors(); eb.list_benchmarks(); "
            "assert 'torch' not in sys.modules and 'egotraj_bench.predictors.classical' not in sys.modules")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert done.returncode == 0, done.stderr
