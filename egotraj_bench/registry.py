"""One registry pattern for benchmarks and predictors: versioned ids, lazy targets, plugins.

An id (`Name-v0` for benchmarks, a short lower-case name for predictors) is registered with
a target: a class or function, or a `"module:attribute"` string that is imported only when
the id is first made. Unknown ids raise an error that lists close matches; registering an id
twice raises unless `exist_ok=True` (keep the first) or `replace=True` (override it). A
registry with a `base_cls` checks every target against it, a lazy one when it is loaded.
The built-in ids are registered in `egotraj_bench/builtin.py`; third-party predictors are
found through the `egotraj_bench.predictors` entry-point group, read on first lookup.
"""

from __future__ import annotations

import difflib
import importlib
import re
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from importlib import metadata
from typing import Any

from egotraj_bench.errors import DuplicateIdError, InvalidIdError, UnknownIdError
from egotraj_bench.extras import missing_extra
from egotraj_bench.predictor import Predictor

ENTRY_POINT_GROUP = "egotraj_bench.predictors"
VERSIONED_ID = re.compile(r"^(?P<name>[A-Za-z0-9][A-Za-z0-9_.+-]*?)-v(?P<version>\d+)$")
MAX_ID_LENGTH = 100


def check_id(entry_id: object, kind: str = "entry") -> None:
    """Raise InvalidIdError naming the rule an id breaks.

    Ids end up in cache folders, checkpoint paths and result file names, so an id must be
    one harmless path component: not empty, no `/` or `\\`, not `.`/`..` nor containing `..`,
    no whitespace or control characters (NUL included), at most 100 characters.
    """
    if not isinstance(entry_id, str):
        raise InvalidIdError(f"{kind} id must be a string, got {type(entry_id).__name__} {entry_id!r}")
    if not entry_id:
        raise InvalidIdError(f"{kind} id must not be empty")
    if len(entry_id) > MAX_ID_LENGTH:
        raise InvalidIdError(f"{kind} id {entry_id[:40]!r}... is {len(entry_id)} characters long; "
                             f"the limit is {MAX_ID_LENGTH}")
    if "/" in entry_id or "\\" in entry_id:
        raise InvalidIdError(f"{kind} id {entry_id!r} must not contain '/' or '\\' (ids become file names)")
    if ".." in entry_id or entry_id == ".":
        raise InvalidIdError(f"{kind} id {entry_id!r} must not be '.' or contain '..' (ids become file names)")
    odd = [c for c in entry_id if c.isspace() or not c.isprintable()]
    if odd:
        raise InvalidIdError(f"{kind} id {entry_id!r} must not contain whitespace or control characters "
                             f"(found {odd[0]!r})")


def parse_id(entry_id: str) -> tuple[str, int | None]:
    """Split `Name-v3` into ("Name", 3); ids without a version give (id, None)."""
    match = VERSIONED_ID.match(entry_id)
    if match is None:
        return entry_id, None
    return match.group("name"), int(match.group("version"))


def load_target(target: str | Callable) -> Callable:
    """Resolve a `"module:attribute"` string (or return a callable unchanged)."""
    if not isinstance(target, str):
        return target
    module_name, _, attribute = target.partition(":")
    if not attribute:
        raise ValueError(f"lazy target {target!r} must look like 'package.module:Name'")
    module = importlib.import_module(module_name)
    try:
        return getattr(module, attribute)
    except AttributeError as exc:
        raise ImportError(f"{module_name} has no attribute {attribute!r} (target {target!r})") from exc


@dataclass
class Spec:
    """What a registry knows of one id: target, default keyword arguments and metadata.

    `base_cls` (the registry's) is what a loaded target must subclass, if set.
    """

    id: str
    target: str | Callable
    kwargs: dict[str, Any] = field(default_factory=dict)
    metadata: dict[str, Any] = field(default_factory=dict)
    base_cls: type | None = None
    hooks: list[Callable[[Any], None]] = field(default_factory=list, repr=False)  # the registry's load hooks
    hooked: bool = field(default=False, repr=False)

    @property
    def name(self) -> str:
        return parse_id(self.id)[0]

    @property
    def version(self) -> int | None:
        return parse_id(self.id)[1]

    def load(self) -> Callable:
        """The target, imported on first use and checked against `base_cls`. A target that
        needs an optional dependency not installed here (torch) raises `MissingDependencyError`
        naming the extra to install."""
        try:
            target = load_target(self.target)
        except ImportError as exc:
            clear = missing_extra(exc, repr(self.id))
            if clear is None:
                raise
            raise clear from exc
        check_base(self.id, target, self.base_cls)
        self.target = target
        if not self.hooked:
            for hook in self.hooks:
                hook(target)
            self.hooked = True
        return target


def check_base(entry_id: str, target: Callable, base_cls: type | None) -> None:
    """Raise a TypeError naming the id when `target` is not a subclass of `base_cls`."""
    if base_cls is not None and not (isinstance(target, type) and issubclass(target, base_cls)):
        raise TypeError(f"{entry_id!r} is registered with {target!r}, which is not a subclass of {base_cls.__name__}")


class Registry:
    """A named collection of specs with make/spec/list and did-you-mean errors.

    `loaders` register more ids on the first lookup (the entry-point plugins).
    """

    def __init__(self, kind: str, *, versioned: bool, base_cls: type | None = None,
                 loaders: tuple[Callable[[], None], ...] = ()):
        self.kind = kind
        self.versioned = versioned
        self.base_cls = base_cls
        self._entries: dict[str, Spec] = {}
        self._loaders = list(loaders)
        self._loaded = False
        self.load_hooks: list[Callable[[Any], None]] = []  # called with each target when it first loads

    # ------------------------------------------------------------ register
    def register(
        self, entry_id: str, target: str | Callable, *, replace: bool = False, exist_ok: bool = False,
        kwargs: dict[str, Any] | None = None, **meta: Any,
    ) -> Spec:
        check_id(entry_id, self.kind)
        if self.versioned and parse_id(entry_id)[1] is None:
            raise ValueError(f"{self.kind} id {entry_id!r} needs a version suffix, e.g. '{entry_id}-v0'")
        if entry_id in self._entries and exist_ok and not replace:
            return self._entries[entry_id]
        if entry_id in self._entries and not replace:
            raise DuplicateIdError(
                f"{self.kind} {entry_id!r} is already registered (target {self._entries[entry_id].target!r}); "
                f"pass exist_ok=True to keep it or replace=True to override it"
            )
        if not isinstance(target, str):
            check_base(entry_id, target, self.base_cls)
        entry = Spec(entry_id, target, dict(kwargs or {}), dict(meta), self.base_cls, self.load_hooks)
        self._entries[entry_id] = entry
        return entry

    def unregister(self, entry_id: str) -> None:
        self._entries.pop(entry_id, None)

    def add_loader(self, loader: Callable[[], None]) -> None:
        """A function that registers entries on first lookup (built-ins, entry points)."""
        self._loaders.append(loader)
        self._loaded = False

    def add_load_hook(self, hook: Callable[[Any], None]) -> None:
        """`hook(target)` runs once per id when its target first loads (e.g. `budget_table.install`)."""
        self.load_hooks.append(hook)

    def _ensure_loaded(self) -> None:
        if self._loaded:
            return
        self._loaded = True
        for loader in list(self._loaders):
            loader()

    # --------------------------------------------------------------- query
    def spec(self, entry_id: str) -> Spec:
        self._ensure_loaded()
        if entry_id in self._entries:
            return self._entries[entry_id]
        folded = {key.lower(): key for key in self._entries}
        if entry_id.lower() in folded:
            raise UnknownIdError(
                f"unknown {self.kind} {entry_id!r}; ids are case-sensitive: did you mean {folded[entry_id.lower()]!r}?"
            )
        name, version = parse_id(entry_id)
        same_name = [k for k in self._entries if parse_id(k)[0] == name]
        if self.versioned and same_name:
            raise UnknownIdError(
                f"unknown {self.kind} {entry_id!r}: version v{version} does not exist; "
                f"available versions: {', '.join(sorted(same_name))}"
            )
        close = difflib.get_close_matches(entry_id, list(self._entries), n=3, cutoff=0.5)
        hint = f"; did you mean {', '.join(repr(c) for c in close)}?" if close else ""
        raise UnknownIdError(
            f"unknown {self.kind} {entry_id!r}{hint} (run `egotraj-bench list` to see every id)"
        )

    def make(self, entry_id: str, **kwargs: Any) -> Any:
        entry = self.spec(entry_id)
        factory = entry.load()
        return factory(**{**entry.kwargs, **kwargs})

    def ids(self) -> list[str]:
        self._ensure_loaded()
        return list(self._entries)

    def __contains__(self, entry_id: object) -> bool:
        """Whether the id is registered now (runs no loaders: use `ids()` for the full list)."""
        return entry_id in self._entries

    def __iter__(self) -> Iterator[str]:
        return iter(self.ids())

    def __len__(self) -> int:
        return len(self.ids())


def _load_entry_point_predictors() -> None:
    """Register predictors that installed packages declare in the entry-point group."""
    for point in metadata.entry_points(group=ENTRY_POINT_GROUP):
        try:
            predictor_registry.register(point.name, point.value, exist_ok=True,
                                        plugin=point.dist.name if point.dist else None)
        except Exception as exc:  # a broken plugin must not break the built-ins
            warnings.warn(f"skipping predictor plugin {point.name!r}: {exc}", stacklevel=2)


predictor_registry = Registry("predictor", versioned=False, base_cls=Predictor,
                              loaders=(_load_entry_point_predictors,))
benchmark_registry = Registry("benchmark", versioned=True)


def register_predictor(name: str, *aliases: str, replace: bool = False, **meta: Any):
    """Decorator: `@register_predictor("my-model")` on a `Predictor` subclass."""

    def decorate(cls):
        if not (isinstance(cls, type) and issubclass(cls, Predictor)):
            raise TypeError(f"@register_predictor({name!r}) needs a Predictor subclass, got {cls!r}")
        for entry_id in (name, *aliases):
            predictor_registry.register(entry_id, cls, replace=replace, **meta)
        if not getattr(cls, "name", None) or cls.name == "predictor":
            cls.name = name
        return cls

    return decorate


def make_predictor(name: str, **config: Any):
    """Build a registered predictor by name with config overrides."""
    predictor = predictor_registry.make(name, **config)
    predictor.name = name
    return predictor


def list_predictors() -> list[str]:
    return sorted(predictor_registry.ids())
