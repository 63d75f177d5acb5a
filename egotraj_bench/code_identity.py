"""What code a predictor runs, beyond its own package: the part of its job key that says
"this code", so an edited helper module means a new job and never a reused record.

`jobs.code_fingerprint` hashes the predictor's classes' modules and the modules of their
own package they use (as it always has). This module finds the rest: every module those
modules import (their globals, and every `import` in their source, also inside functions),
followed transitively, that is *user code*, i.e. whose file lies outside the interpreter's
own library. Left out, because a version already names them:

- the standard library and everything installed in site-packages (numpy, torch, a plugin
  installed with `pip install` without `-e`): versions, not code, recorded in the record's
  provenance;
- the `egotraj_bench` package itself: its version is in every job's identity (so the keys
  of the built-in predictors are exactly what they were before this module existed).

A module without a file (defined in an interactive session, made with `exec`) is named by
its source where `inspect` can find it (a notebook cell's class), else refused: a record of
code that cannot be named could never be told from a record of other code.
"""

from __future__ import annotations

import ast
import importlib.util
import inspect
import os
import site
import sys
import sysconfig
from collections.abc import Iterable
from functools import lru_cache
from pathlib import Path
from types import ModuleType

from egotraj_bench.errors import EgoTrajError

FRAMEWORK = "egotraj_bench"  # versioned by `package_version` in the job identity


class CodeIdentityError(EgoTrajError, ValueError):
    """A predictor's code that cannot be fingerprinted (a module without a file or source)."""


@lru_cache(maxsize=8)
def _library_roots(path: tuple[str, ...]) -> tuple[str, ...]:
    """Folders of the interpreter's own library: stdlib, site-packages (of this environment,
    of its base, of the user, and any site-packages folder on sys.path)."""
    roots: set[str] = set()
    schemes = [sysconfig.get_paths(),
               sysconfig.get_paths(vars={"base": sys.base_prefix, "platbase": sys.base_exec_prefix})]
    for paths in schemes:
        roots.update(paths[key] for key in ("stdlib", "platstdlib", "purelib", "platlib") if paths.get(key))
    try:
        roots.update(site.getsitepackages())
        roots.add(site.getusersitepackages())
    except AttributeError:  # pragma: no cover - an embedded interpreter without site
        pass
    roots.update(p for p in path if Path(p).name in ("site-packages", "dist-packages") or p.endswith(".zip"))
    return tuple(sorted({os.path.join(os.path.realpath(root), "") for root in roots if root}))


def is_library_file(file: str | os.PathLike) -> bool:
    """Whether a module file belongs to the interpreter's library (not user code)."""
    real = os.path.realpath(file)
    return any(real.startswith(root) for root in _library_roots(tuple(sys.path)))


@lru_cache(maxsize=4096)
def _imports_in(file: str, stamp: tuple[int, int], package: str) -> tuple[str, ...]:
    """Module names a source file imports anywhere (candidates: `from a import b` gives `a`
    and `a.b`, which may be a submodule). `stamp` (mtime, size) renews the memo on edits."""
    del stamp
    try:
        tree = ast.parse(Path(file).read_bytes())
    except (OSError, SyntaxError, ValueError):
        return ()
    names: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.extend(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                try:
                    base = importlib.util.resolve_name("." * node.level + base, package)
                except (ImportError, ValueError):
                    continue
            if base:
                names.append(base)
                names.extend(f"{base}.{alias.name}" for alias in node.names if alias.name != "*")
    return tuple(dict.fromkeys(names))


def _referenced(module: ModuleType | None, name: str, file: str | None, package: str) -> list[str]:
    """The module names a module uses: what its globals hold, and what its source imports."""
    names: list[str] = []
    if module is not None:
        for value in list(vars(module).values()):
            try:
                used = value.__name__ if isinstance(value, ModuleType) else getattr(value, "__module__", None)
            except Exception:  # noqa: BLE001 - a proxy object whose attributes raise is not a module
                continue
            if isinstance(used, str) and used != name and not used.startswith(name + "."):
                names.append(used)  # a package's submodules are its attributes once imported, used or not
    if file is not None and file.endswith(".py"):
        try:
            info = os.stat(file)
        except OSError:
            info = None
        if info is not None:
            names.extend(_imports_in(file, (info.st_mtime_ns, info.st_size), package))
    return names


def _find(name: str) -> tuple[ModuleType | None, str | None, str]:
    """(module if imported, its file, its package) for a module name; (None, None, "") when
    it is no module. A module not imported yet (a lazy import) is found without running it."""
    module = sys.modules.get(name)
    if module is not None:
        spec = getattr(module, "__spec__", None)
        package = getattr(module, "__package__", None) or (name if hasattr(module, "__path__") else
                                                            name.rpartition(".")[0])
        file = getattr(module, "__file__", None)
        if file is None and spec is not None and spec.origin not in (None, "built-in", "frozen") \
                and spec.has_location:
            file = spec.origin
        return module, file, package
    parent = name.rpartition(".")[0]
    if parent and parent not in sys.modules:
        return None, None, ""  # finding it would import its parent
    try:
        spec = importlib.util.find_spec(name)
    except (ImportError, ValueError, AttributeError):
        return None, None, ""
    if spec is None or not spec.has_location or spec.origin is None:
        return None, None, ""
    package = name if spec.submodule_search_locations is not None else parent
    return None, spec.origin, package


def _is_library_module(name: str) -> bool:
    top = name.partition(".")[0]
    if top == FRAMEWORK or name in sys.builtin_module_names or top in getattr(sys, "stdlib_module_names", ()):
        return True
    root = sys.modules.get(top)
    file = getattr(root, "__file__", None) if root is not None else None
    return file is not None and name != top and is_library_file(file)


def _source_without_file(module: ModuleType, classes: Iterable[type]) -> bytes:
    """The source of a module that has no file: the module's own, else its predictor classes'."""
    spec = getattr(module, "__spec__", None)
    if spec is not None and spec.origin in ("built-in", "frozen"):
        return b""
    try:
        return inspect.getsource(module).encode()
    except (OSError, TypeError):
        pass
    mine = [cls for cls in classes if cls.__module__ == module.__name__]
    try:
        if mine:
            return "\n".join(inspect.getsource(cls) for cls in mine).encode()
    except (OSError, TypeError):
        pass
    what = f"class {mine[0].__qualname__} is defined" if mine else "code is defined"
    raise CodeIdentityError(
        f"the predictor's {what} in module {module.__name__!r}, which has no file and no source that Python "
        "can show (an interactive session or exec'd code), so a record of it could never be told from a record "
        "of other code: put it in a .py file and import it (or pass --import FILE.py)")


def user_code(modules: Iterable[ModuleType], classes: Iterable[type]) -> dict[str, bytes]:
    """Module name -> source of every user-code module the given modules use, transitively
    (the given ones included unless they are library or framework modules)."""
    classes = list(classes)
    found: dict[str, bytes] = {}
    todo = [module.__name__ for module in modules]
    seen: set[str] = set()
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        if _is_library_module(name):
            continue
        module, file, package = _find(name)
        if file is not None:
            if is_library_file(file):
                continue
            try:
                found[name] = Path(file).read_bytes()
            except OSError:
                found[name] = b"<unreadable>"
        elif module is not None:
            if hasattr(module, "__path__"):  # a namespace package: folders, no code
                continue
            found[name] = _source_without_file(module, classes)
        else:
            continue
        todo.extend(_referenced(module, name, file, package))
    return found
