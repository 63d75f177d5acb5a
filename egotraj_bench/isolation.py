"""Isolated mode: an untrusted predictor runs in a worker process that sees observations only.

In the job's own process a predictor shares memory with everything evaluation holds: the
test split's future and clean past (`sys._getframe()` climbs to `run_job`'s `truth`,
`gc.get_objects()` finds the loaded `SceneSet`), and code it runs there could patch the
scorer. With `isolate=True` (`--isolate`) the predictor is built, trained and asked for
predictions in a fresh interpreter (`python -m egotraj_bench.isolation`; not a fork, which
would copy this process's memory, the loaded splits included). The worker is sent only

- the predictor's registered target ("module:Class") and config: its module is imported
  there; planning learns its config, code fingerprint and kind from the worker too;
- the train and val splits, for a learned predictor's `fit` (a predictor may learn from them);
- each test batch's `Observation` (noisy history, validity, ego flag, scene index).

It answers with plain arrays and JSON, read here with `allow_pickle=False`: nothing it sends
is unpickled, so it cannot run code in the scoring process, which checks and scores.

While a worker runs, the scoring process is made non-dumpable (Linux PR_SET_DUMPABLE), so
the worker, a process of the same user, cannot read its memory through `/proc/PID/mem` or
ptrace; a worker running as root could.

Not protected: the file system. The worker runs as the same user with the same environment,
so a predictor that opens the benchmark's data files itself reads the truth; keep the data
out of its reach by the operating system (another user, a container) when that matters.
Code that your own process imports (an `--import` file, a script defining the class) has
run there already: register an untrusted model by a lazy "module:Class" target (an entry
point, or `predictor_registry.register(name, "module:Class")`) so only the worker imports it.
"""

from __future__ import annotations

import importlib
import importlib.util
import io
import json
import os
import signal
import socket
import subprocess
import sys
import traceback
from functools import reduce
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from egotraj_bench.errors import EgoTrajError
from egotraj_bench.predictor import Prediction

MAX_REPLY_BYTES = 1 << 31  # a batch's candidates are megabytes; anything near this is not a reply


class IsolationError(EgoTrajError):
    """The isolated worker failed: the predictor raised there, or the worker ended early.
    `details` holds the worker's traceback (for the failure log; the console gets one line)."""

    def __init__(self, message: str, details: str = "", predictor: str | None = None, kind: str = "error"):
        super().__init__(message)
        self.details = details
        self.predictor = predictor
        self.kind = kind  # as `executors.JobFailure.kind`: crash when the worker was killed


# ------------------------------------------------------------------ the wire, worker -> parent
def encode(meta: dict[str, Any], arrays: dict[str, np.ndarray] | None = None) -> bytes:
    """A reply as npz bytes: JSON metadata plus plain numeric arrays (no objects, no pickle)."""
    members = {f"a_{name}": np.asarray(value) for name, value in (arrays or {}).items()}
    members["meta"] = np.frombuffer(json.dumps(meta, default=str).encode(), dtype=np.uint8)
    buffer = io.BytesIO()
    np.savez(buffer, **members)
    return buffer.getvalue()


def decode(data: bytes) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The inverse of `encode`, safe on hostile bytes: arrays are read with `allow_pickle=False`."""
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            members = {name: npz[name] for name in npz.files}
        meta = json.loads(members.pop("meta").tobytes().decode())
    except Exception as exc:  # noqa: BLE001 - any malformed reply is the worker's fault
        raise IsolationError(f"the isolated worker sent a malformed reply ({type(exc).__name__}: {exc})") from exc
    if not isinstance(meta, dict):
        raise IsolationError("the isolated worker sent a malformed reply (its metadata is not an object)")
    return meta, {name[2:]: value for name, value in members.items() if name.startswith("a_")}


# ------------------------------------------------------------------------- the parent's side
def target_of(name: str) -> dict[str, Any]:
    """How the worker finds a registered predictor without this process importing it: its
    lazy "module:attribute" target as registered, or the class's module and qualified name
    (with the module's file when the worker could not import it by name, as `--import FILE.py`)."""
    from egotraj_bench.registry import predictor_registry

    spec = predictor_registry.spec(name)
    target = spec.target
    described: dict[str, Any] = {"name": name, "kwargs": dict(spec.kwargs), "file": None,
                                 "path": import_path()}
    if isinstance(target, str):
        return {**described, "target": target}
    module_name, qualname = getattr(target, "__module__", None), getattr(target, "__qualname__", "")
    if module_name is None or "<locals>" in qualname or module_name == "__main__":
        where = "inside a function" if "<locals>" in qualname else "in the script being run"
        raise IsolationError(f"predictor {name!r} ({qualname}) is defined {where}; an isolated worker can only "
                             "import a class defined at the top of a module: move it into a module")
    module = sys.modules.get(module_name)
    file = getattr(module, "__file__", None)
    found = _found_on_path(module_name)
    by_name = found is not None and file is not None and os.path.realpath(found) == os.path.realpath(file)
    if not by_name and file is None:
        raise IsolationError(f"predictor {name!r} comes from module {module_name}, which has no file an "
                             "isolated worker could import")
    return {**described, "target": f"{module_name}:{qualname}", "file": None if by_name else file}


def _found_on_path(module_name: str) -> str | None:
    """The file a fresh interpreter would import `module_name` from (not `sys.modules`: a
    module loaded from a file path, as `--import FILE.py` does, is found there but nowhere else)."""
    from importlib.machinery import PathFinder

    parent, _, last = module_name.rpartition(".")
    try:
        path = getattr(sys.modules.get(parent), "__path__", None) if parent else None
        if parent and path is None:
            return None
        spec = PathFinder.find_spec(last if parent else module_name, path)
    except (ImportError, ValueError):
        return None
    return spec.origin if spec is not None else None


def import_path() -> list[str]:
    """This process's import path, the current folder spelled out."""
    return list(dict.fromkeys(os.getcwd() if entry == "" else entry for entry in sys.path))


def _worker_environment(path: list[str]) -> dict[str, str]:
    """This process's environment with an import path (the planning process's first, then this
    one's), so the worker imports what the process that registered the predictor did."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(dict.fromkeys(p for p in [*path, *import_path()] if p))
    return env


class Worker:
    """One isolated worker process and its connection; a context manager that ends it."""

    def __init__(self, path: list[str] | None = None) -> None:
        parent_end, child_end = socket.socketpair()
        try:
            self.process = subprocess.Popen(
                [sys.executable, "-m", "egotraj_bench.isolation", str(child_end.fileno())],
                pass_fds=(child_end.fileno(),), env=_worker_environment(path or []), stdin=subprocess.DEVNULL)
        except OSError as exc:
            parent_end.close()
            raise IsolationError(f"could not start the isolated worker ({exc})") from exc
        finally:
            child_end.close()
        self.conn = Connection(parent_end.detach())

    def ask(self, message: dict[str, Any]) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """Send one request, wait for its reply; a failure there raises IsolationError here."""
        try:
            self.conn.send(message)
            data = self.conn.recv_bytes(MAX_REPLY_BYTES)
        except (EOFError, OSError) as exc:
            message, kind = self._ended(exc)
            raise IsolationError(message, kind=kind) from None
        meta, arrays = decode(data)
        if "error" in meta:
            raise IsolationError(str(meta["error"]), f"\nin the isolated worker:\n{meta.get('traceback', '')}",
                                 meta.get("predictor") if isinstance(meta.get("predictor"), str) else None)
        return meta, arrays

    def _ended(self, exc: BaseException) -> tuple[str, str]:
        """Why the worker stopped answering, and the failure kind that makes."""
        try:
            code = self.process.wait(timeout=5)
        except subprocess.TimeoutExpired:
            return f"lost the connection to the isolated worker ({type(exc).__name__}: {exc})", "error"
        if code < 0:
            name = signal.Signals(-code).name if -code in signal.Signals._value2member_map_ else str(-code)
            return f"the isolated predictor's worker was killed by signal {name} before it answered", "crash"
        return (f"the isolated predictor's worker exited with code {code} before it answered "
                "(did the predictor call sys.exit or os._exit? it must raise an exception instead)"), "exit"

    def close(self) -> None:
        try:
            self.conn.send({"op": "close"})
        except OSError:
            pass
        self.conn.close()
        try:  # an idle worker ends at once; one still busy (the parent was interrupted) is killed
            self.process.wait(timeout=2)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()

    def __enter__(self) -> Worker:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def describe_isolated(names_and_configs: list[tuple[str, dict[str, Any]]]) -> list[dict[str, Any]]:
    """`jobs.describe_predictor` of each (name, config), computed in one isolated worker."""
    if not names_and_configs:
        return []
    from egotraj_bench.jobs import PredictorBuildError

    items = [{"target": target_of(name), "config": config} for name, config in names_and_configs]
    with Worker(import_path()) as worker:
        try:
            meta, _ = worker.ask({"op": "describe", "items": items})
        except IsolationError as exc:
            raise PredictorBuildError(str(exc), exc.details, exc.predictor) from None
    facts = meta.get("facts")
    kinds = {"config": dict, "learned": bool, "batch_invariant": bool, "code_sha256": str}
    if not isinstance(facts, list) or len(facts) != len(items) or not all(
            isinstance(f, dict) and all(isinstance(f.get(k), t) for k, t in kinds.items()) for f in facts):
        raise IsolationError("the isolated worker described the predictors in a malformed reply")
    return facts


PR_GET_DUMPABLE, PR_SET_DUMPABLE = 3, 4  # linux/prctl.h


def set_dumpable(dumpable: bool) -> bool | None:
    """Set whether other processes of this user may read this one's memory (`/proc/PID/mem`,
    ptrace; Linux's PR_SET_DUMPABLE; root may anyway); returns the previous setting, None
    where it cannot be set. Off while a job holding a test split has a worker running."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        previous = libc.prctl(PR_GET_DUMPABLE, 0, 0, 0, 0)
        if previous < 0 or libc.prctl(PR_SET_DUMPABLE, int(dumpable), 0, 0, 0) != 0:
            return None
    except (OSError, AttributeError):
        return None
    return bool(previous)


def learned_isolated(names: list[str]) -> dict[str, bool]:
    """Whether each predictor class is a learned one, read in an isolated worker (no build)."""
    if not names:
        return {}
    with Worker(import_path()) as worker:
        meta, _ = worker.ask({"op": "learned", "targets": [target_of(name) for name in names]})
    return dict(zip(names, (bool(flag) for flag in meta["learned"]), strict=True))


class RemotePredictor:
    """A predictor that lives in an isolated worker, with the `Predictor` methods `run_job`
    calls (`fit`, `seed`, `predict`, `get_config`); built there when this is made. `target`
    is `target_of(name)` as the planning process found it (a Ray worker may not know the name)."""

    def __init__(self, name: str, config: dict[str, Any], target: dict[str, Any] | None = None):
        self.name = name
        target = target or target_of(name)
        self._dumpable = set_dumpable(False)  # the worker is a process of this user: keep it out of our memory
        self.worker = Worker(target.get("path"))
        try:
            facts, _ = self.worker.ask({"op": "build", "target": target, "config": dict(config)})
        except BaseException:
            self.close()
            raise
        self._take(facts)

    def _take(self, facts: dict[str, Any]) -> None:
        self.learned = bool(facts["learned"])
        self.config = dict(facts["config"])
        self.device = facts.get("device", "cpu")
        self.precision = facts.get("precision")
        self.training_summary = facts.get("training_summary")

    def fit(self, train: Any, val: Any = None, *, seed: int = 0, budget: str = "cpu", **options: Any) -> RemotePredictor:
        facts, _ = self.worker.ask({"op": "fit", "train": train, "val": val, "seed": seed, "budget": budget,
                                    "options": options})
        self._take(facts)
        return self

    def seed(self, seed: int) -> None:
        self.worker.ask({"op": "seed", "seed": int(seed)})

    def predict(self, obs: Any, k: int) -> Prediction:
        meta, arrays = self.worker.ask({"op": "predict", "obs": obs, "k": int(k)})
        if "trajectories" not in arrays:
            raise IsolationError(f"predictor {self.name!r} returned {meta.get('returned', 'no trajectories')}, "
                                 "expected a Prediction")
        for name, value in arrays.items():
            if value.dtype.kind not in "fiu":
                raise IsolationError(f"predictor {self.name!r} returned {name} of dtype {value.dtype}, not numbers")
        return Prediction(arrays["trajectories"], arrays.get("scores"), arrays.get("history"))

    def get_config(self) -> dict[str, Any]:
        """The predictor's config as it is now (as `run_job` asks after predicting)."""
        facts, _ = self.worker.ask({"op": "facts"})
        self._take(facts)
        return dict(self.config)

    def close(self) -> None:
        self.worker.close()
        if self._dumpable is not None:
            set_dumpable(self._dumpable)


# ------------------------------------------------------------------------- the worker's side
def _load_target(target: dict[str, Any]) -> Any:
    module_name, _, qualname = target["target"].partition(":")
    if target.get("file") and module_name not in sys.modules:
        spec = importlib.util.spec_from_file_location(module_name, target["file"])
        if spec is None or spec.loader is None:
            raise EgoTrajError(f"cannot import {module_name} from {target['file']}")
        module = importlib.util.module_from_spec(spec)
        sys.modules[module_name] = module
        spec.loader.exec_module(module)
    module = importlib.import_module(module_name)
    return reduce(getattr, qualname.split("."), module)


def _build(target: dict[str, Any], config: dict[str, Any]) -> Any:
    from egotraj_bench.predictor import Predictor

    factory = _load_target(target)
    if not (isinstance(factory, type) and issubclass(factory, Predictor)):
        raise EgoTrajError(f"{target['target']} is not a Predictor subclass")
    from egotraj_bench.registry import predictor_registry

    for hook in predictor_registry.load_hooks:  # as the registry's own load runs them (budget_table)
        hook(factory)
    predictor = factory(**{**target["kwargs"], **config})
    predictor.name = target["name"]
    return predictor


def _facts(predictor: Any) -> dict[str, Any]:
    return {"learned": bool(predictor.learned), "config": predictor.get_config(),
            "device": str(getattr(predictor, "device", "cpu")), "precision": getattr(predictor, "precision", None),
            "training_summary": getattr(predictor, "training_summary", None)}


def _prediction_arrays(prediction: Any) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    if not isinstance(prediction, Prediction):
        return {"returned": type(prediction).__name__}, {}
    arrays = {"trajectories": np.asarray(prediction.trajectories, dtype=np.float64)}
    for name in ("scores", "history"):
        value = getattr(prediction, name)
        if value is not None:
            arrays[name] = np.asarray(value, dtype=np.float64)
    return {}, arrays


def _handle(message: dict[str, Any], state: dict[str, Any]) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    op = message["op"]
    if op == "describe":
        from egotraj_bench.jobs import build_for_plan, describe_built

        facts = []
        for item in message["items"]:
            name = item["target"]["name"]
            built = build_for_plan(name, lambda item=item: _build(item["target"], item["config"]))
            facts.append(describe_built(built, name))
        return {"facts": facts}, {}
    if op == "learned":
        return {"learned": [bool(getattr(_load_target(target), "learned", False)) for target in message["targets"]]}, {}
    if op == "build":
        state["predictor"] = _build(message["target"], message["config"])
        return _facts(state["predictor"]), {}
    predictor = state["predictor"]
    if op == "fit":
        from egotraj_bench.evaluate import _takes_progress

        options = {k: v for k, v in message["options"].items() if k != "progress" or _takes_progress(predictor)}
        state["predictor"] = predictor.fit(message["train"], message["val"], seed=message["seed"],
                                           budget=message["budget"], **options) or predictor
        return _facts(state["predictor"]), {}
    if op == "facts":
        return _facts(predictor), {}
    if op == "seed":
        predictor.seed(message["seed"])
        return {}, {}
    if op == "predict":
        return _prediction_arrays(predictor.predict(message["obs"], message["k"]))
    raise EgoTrajError(f"unknown request {op!r}")


def serve(conn: Connection) -> None:
    """Answer the parent's requests until it says close or goes away."""
    state: dict[str, Any] = {}
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):
            return
        if message.get("op") == "close":
            return
        try:
            reply = encode(*_handle(message, state))
        except BaseException as exc:  # noqa: BLE001 - sys.exit in a predictor is its failure, said to the parent
            text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
            if isinstance(exc, SystemExit):
                text = f"the predictor called sys.exit({exc.code!r}); it must raise an exception instead"
            elif not isinstance(exc, EgoTrajError) or not text:
                text = f"{type(exc).__name__}: {text}".rstrip(": ")
            reply = encode({"error": text, "traceback": getattr(exc, "details", "") or traceback.format_exc(),
                            "predictor": getattr(exc, "predictor", None)})
        conn.send_bytes(reply)


def main(argv: list[str]) -> None:
    from egotraj_bench.executors import die_with_parent

    die_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C stops the parent, which ends this worker
    conn = Connection(int(argv[0]))
    try:
        serve(conn)
    finally:
        conn.close()


if __name__ == "__main__":
    main(sys.argv[1:])
