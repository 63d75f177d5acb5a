"""The repository carries its own documentation: every pointer to a document resolves.

Scans the repository's markdown files (outside fenced code blocks) and the docstrings and
comments of its Python files for references to `*.md` files and `docs/...` paths, and
checks that each one names a file of the repository (and, with `#anchor`, one of its
headings). It also checks that nothing points outside the repository: no development
machine paths, no private notes folder, no numbered sections of a specification that is
not part of the repository.
"""

from __future__ import annotations

import ast
import io
import re
import tokenize
from functools import cache
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
SKIP_DIRS = {"__pycache__", "build", "dist", "cache", "node_modules"}

# A path-like token ending in .md, optionally with an anchor; or a docs/... path.
MD_REF = re.compile(r"(?<![\w./-])((?:\.\.?/)*(?:[\w.-]+/)*[\w.-]+\.md)(#[\w-]+)?(?![\w])")
DOCS_REF = re.compile(r"(?<![\w./-])(docs/[\w./-]*[\w-])(#[\w-]+)?")
# Built from parts so this file does not match itself.
OUTSIDE = [re.compile(r"\b" + "shared" + "/"), re.compile("/" + "work" + "/")]
PRIVATE_SPEC = [
    re.compile(r"\bspec(?:\s+sections?)?\s*(?:\u00a7\s*)?\d", re.IGNORECASE),
    re.compile(r"\bspec\s+\u00a7", re.IGNORECASE),
    re.compile(r"\b(?:biflow|baselines)" + "_spec\\b"),
    re.compile(r"\bpitfall\s+\d", re.IGNORECASE),
]


def repo_files(suffix: str) -> list[Path]:
    out = []
    for path in sorted(REPO_ROOT.rglob(f"*{suffix}")):
        parts = path.relative_to(REPO_ROOT).parts[:-1]
        if any(p.startswith(".") or p in SKIP_DIRS or p.endswith(".egg-info") for p in parts):
            continue  # .venv*, .git, caches, build output
        out.append(path)
    return out


def python_prose(source: str) -> str:
    """Docstrings and comments of a Python source, one per line (the rest is code)."""
    pieces: list[str] = []
    try:
        tree = ast.parse(source)
    except SyntaxError:
        return source
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            doc = ast.get_docstring(node, clean=False)
            if doc:
                pieces.append(doc)
    for token in tokenize.generate_tokens(io.StringIO(source).readline):
        if token.type == tokenize.COMMENT:
            pieces.append(token.string)
    return "\n".join(pieces)


def markdown_prose(text: str) -> str:
    """Markdown without its fenced code blocks (examples may name files they create)."""
    kept, fenced = [], False
    for line in text.splitlines():
        if line.lstrip().startswith("```"):
            fenced = not fenced
            continue
        if not fenced:
            kept.append(line)
    return "\n".join(kept)


def prose_of(path: Path) -> str:
    text = path.read_text(encoding="utf-8")
    return python_prose(text) if path.suffix == ".py" else markdown_prose(text)


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = heading.strip().lower().replace("`", "")
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


@cache
def anchors_of(path: Path) -> frozenset[str]:
    seen: dict[str, int] = {}
    out = set()
    for line in markdown_prose(path.read_text(encoding="utf-8")).splitlines():
        match = re.match(r"#{1,6}\s+(.*)", line)
        if match:
            base = slug(match.group(1))
            count = seen.get(base, 0)
            seen[base] = count + 1
            out.add(base if count == 0 else f"{base}-{count}")
    return frozenset(out)


@cache
def files_by_name() -> dict[str, list[Path]]:
    out: dict[str, list[Path]] = {}
    for path in repo_files(".md") + repo_files(".py"):
        out.setdefault(path.name, []).append(path)
    return out


def resolve(ref: str, source: Path) -> Path | None:
    """The repository file a reference names: relative to its file, to the root, or (a bare
    file name) any file of that name in the repository."""
    for base in (source.parent, REPO_ROOT):
        candidate = (base / ref).resolve()
        if candidate.exists() and REPO_ROOT in candidate.parents:
            return candidate
    if "/" not in ref and ref in files_by_name():
        return files_by_name()[ref][0]
    return None


def references(path: Path) -> list[tuple[str, str | None]]:
    prose = prose_of(path)
    found = [(m.group(1), m.group(2)) for m in MD_REF.finditer(prose)]
    found += [(m.group(1), m.group(2)) for m in DOCS_REF.finditer(prose) if not m.group(1).endswith(".md")]
    return found


SOURCES = repo_files(".md") + repo_files(".py")


def test_the_docs_folder_exists():
    for name in ("README.md", "protocol.md", "egosim.md", "predictors.md"):
        assert (REPO_ROOT / "docs" / name).is_file(), name


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(REPO_ROOT)))
def test_every_referenced_document_exists(path: Path):
    problems = []
    for ref, anchor in references(path):
        target = resolve(ref, path)
        if target is None:
            problems.append(f"{ref}: no such file in the repository")
        elif anchor and target.suffix == ".md" and anchor[1:] not in anchors_of(target):
            problems.append(f"{ref}{anchor}: no such heading in {target.relative_to(REPO_ROOT)}")
    assert not problems, f"{path.relative_to(REPO_ROOT)}: " + "; ".join(problems)


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(REPO_ROOT)))
def test_nothing_points_outside_the_repository(path: Path):
    text = path.read_text(encoding="utf-8")
    prose = prose_of(path)
    problems = [m.group(0) for pattern in OUTSIDE for m in pattern.finditer(text)]
    problems += [m.group(0) for pattern in PRIVATE_SPEC for m in pattern.finditer(prose)]
    assert not problems, f"{path.relative_to(REPO_ROOT)} points outside the repository: {problems}"


def test_the_checks_catch_bad_pointers(tmp_path: Path):
    """The scanners see what they must: a missing file, a missing anchor, an outside path."""
    doc = tmp_path / "module.py"
    doc.write_text('"""See PROTOCOL.md and docs/protocol.md#no-such-heading."""\n'
                   "# spec section 4.2, and the notes in " + "shared" + "/docs\n")
    refs = references(doc)
    assert ("PROTOCOL.md", None) in refs and ("docs/protocol.md", "#no-such-heading") in refs
    assert resolve("PROTOCOL.md", doc) is None
    assert "no-such-heading" not in anchors_of(REPO_ROOT / "docs" / "protocol.md")
    assert "l2-file-format" in anchors_of(REPO_ROOT / "docs" / "protocol.md")
    prose = prose_of(doc)
    assert any(p.search(prose) for p in PRIVATE_SPEC)
    assert any(p.search(doc.read_text()) for p in OUTSIDE)
    code_only = tmp_path / "code.py"
    code_only.write_text('OUT = "results/LEADERBOARD.md"  # an output path in code is not a pointer\n')
    assert references(code_only) == []
